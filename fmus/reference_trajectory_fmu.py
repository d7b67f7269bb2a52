"""ReferenceTrajectory FMU: closed-form reference motions with their derivatives (no inputs)."""
from __future__ import annotations

import math

from .fmi.slave import GuardedSlave
from .fmi.variables import declared_parameters, output, parameter
from .model.reference import REFERENCE_KINDS, ArcReference, FigureEightReference


class ReferenceTrajectorySlave(GuardedSlave):
    author = "asmc-cosim"
    description = ("Reference trajectory for a unicycle: constant-velocity arc or line, or a figure-eight with "
                   "time-varying speed and turn rate; pose, velocities and their derivatives")

    VARIABLES = (
        output("x_r", "m", "reference x"),
        output("y_r", "m", "reference y"),
        output("theta_r", "rad", "reference heading"),
        output("v_r", "m/s", "reference forward speed"),
        output("w_r", "rad/s", "reference turn rate"),
        output("vdot_r", "m/s2", "reference forward acceleration"),
        output("wdot_r", "rad/s2", "reference turn acceleration"),
        output("rho_r", "m", "reference distance from the origin (polar)"),
        output("phi_r", "rad", "reference polar angle"),
        parameter("trajectory", "arc", None, "trajectory kind: 'arc' (constant v, w) or 'figure_eight'"),
        *declared_parameters(ArcReference),
        *declared_parameters(FigureEightReference),
    )

    def build_model(self) -> None:
        v = self.value
        kind = v("trajectory")
        if kind not in REFERENCE_KINDS:
            raise ValueError(f"parameter 'trajectory' must be one of {', '.join(REFERENCE_KINDS)}; got {kind!r}")
        if kind == "arc":
            self.trajectory = ArcReference(v=v("v"), w=v("w"), x0=v("x0"), y0=v("y0"), theta0=v("theta0"))
        else:
            self.trajectory = FigureEightReference(center_x=v("center_x"), center_y=v("center_y"),
                                                   amplitude_x=v("amplitude_x"), amplitude_y=v("amplitude_y"),
                                                   omega=v("omega"))

    def compute_outputs(self):
        s = self.trajectory.evaluate(self._time)
        return (*s, math.hypot(s.x, s.y), math.atan2(s.y, s.x))
