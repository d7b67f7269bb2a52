"""RobotPlant FMU: the uncertain differential-drive robot with torque disturbances.

Inputs are the wheel torques; outputs are the pose, the velocities and the
disturbance applied at the current time.  The outputs depend only on the
state (no direct feedthrough).
"""
from __future__ import annotations

import math

from .fmi.slave import GuardedSlave
from .fmi.variables import output, parameter, real_input
from .model.robot import Disturbance, PlantOptions, RobotParams, RobotPlant

_TORQUE_RANGE = 1e6  # N m: anything beyond is a broken master, not a torque


class RobotPlantSlave(GuardedSlave):
    author = "asmc-cosim"
    description = ("Differential-drive robot with uncertain mass and inertia and external torque disturbances: "
                   "H zdot + F(z) + tau_d = tau, RK4 with torques held over the step")

    VARIABLES = (
        real_input("tau_l", 0.0, "N.m", "left wheel torque", min=-_TORQUE_RANGE, max=_TORQUE_RANGE),
        real_input("tau_r", 0.0, "N.m", "right wheel torque", min=-_TORQUE_RANGE, max=_TORQUE_RANGE),
        output("x", "m", "position of the axle midpoint, x"),
        output("y", "m", "position of the axle midpoint, y"),
        output("theta", "rad", "heading (not wrapped)"),
        output("v", "m/s", "forward speed"),
        output("w", "rad/s", "turn rate"),
        output("tau_d_l", "N.m", "disturbance torque applied on the left wheel at the current time"),
        output("tau_d_r", "N.m", "disturbance torque applied on the right wheel at the current time"),
        parameter("m", RobotParams.m, "kg", "actual mass", min=0.0),
        parameter("I", RobotParams.I, "kg.m2", "actual yaw inertia about the axle midpoint", min=0.0),
        parameter("r", RobotParams.r, "m", "wheel radius", min=0.0),
        parameter("R", RobotParams.R, "m", "half the track (axle midpoint to each wheel)", min=0.0),
        parameter("d", RobotParams.d, "m", "centre of mass ahead of the axle midpoint"),
        parameter("tau_d_const_l", 0.0, "N.m", "constant disturbance, left", tunable=True),
        parameter("tau_d_const_r", 0.0, "N.m", "constant disturbance, right", tunable=True),
        parameter("tau_d_amp_l", 0.0, "N.m", "sinusoidal disturbance amplitude, left", tunable=True),
        parameter("tau_d_amp_r", 0.0, "N.m", "sinusoidal disturbance amplitude, right", tunable=True),
        parameter("tau_d_omega_l", 0.0, "rad/s", "sinusoidal disturbance angular frequency, left", tunable=True),
        parameter("tau_d_omega_r", 0.0, "rad/s", "sinusoidal disturbance angular frequency, right", tunable=True),
        parameter("tau_d_phase_l", 0.0, "rad", "sinusoidal disturbance phase, left", tunable=True),
        parameter("tau_d_phase_r", 0.0, "rad", "sinusoidal disturbance phase, right", tunable=True),
        parameter("torque_limit", 0.0, "N.m", "actuator saturation |tau_i| <= torque_limit; 0 means none", min=0.0),
        parameter("wheel_friction", 0.0, "N.m.s/rad", "viscous friction per wheel (0: none)", min=0.0),
        parameter("max_internal_step", 1e-3, "s", "longest RK4 sub-step", min=0.0),
        parameter("x0", 0.0, "m", "initial x"),
        parameter("y0", 0.0, "m", "initial y"),
        parameter("theta0", 0.0, "rad", "initial heading"),
        parameter("v0", 0.0, "m/s", "initial forward speed"),
        parameter("w0", 0.0, "rad/s", "initial turn rate"),
    )

    def build_model(self) -> None:
        v = self.value
        limit = v("torque_limit")
        self.plant = RobotPlant(
            params=RobotParams(m=v("m"), I=v("I"), r=v("r"), R=v("R"), d=v("d")),
            disturbance=self._disturbance(),
            options=PlantOptions(torque_limit=limit if limit > 0.0 else math.inf,
                                 wheel_friction=v("wheel_friction"), max_internal_step=v("max_internal_step")),
            initial_state=(v("x0"), v("y0"), v("theta0"), v("v0"), v("w0")))
        self._vr_tau = (self.vr["tau_l"], self.vr["tau_r"])

    def _disturbance(self) -> Disturbance:
        v = self.value
        return Disturbance(constant=(v("tau_d_const_l"), v("tau_d_const_r")),
                           amplitude=(v("tau_d_amp_l"), v("tau_d_amp_r")),
                           omega=(v("tau_d_omega_l"), v("tau_d_omega_r")),
                           phase=(v("tau_d_phase_l"), v("tau_d_phase_r")))

    def tunable_changed(self, name: str) -> None:
        self.plant.disturbance = self._disturbance()

    def compute_outputs(self):
        return (*self.plant.state, *self.plant.disturbance.evaluate(self._time))

    def model_step(self, t: float, h: float):
        vl, vr = self._vr_tau
        state = self.plant.step(t, h, self._values[vl], self._values[vr])
        if not math.isfinite(sum(state)):
            return "plant state " + repr(state)
        return None

    def model_get_state(self):
        return list(self.plant.state)

    def model_set_state(self, state) -> None:
        self.plant.state = tuple(state)

    def model_snapshot(self):
        return self.plant.state  # an immutable tuple: no copy needed

    def model_restore(self, snapshot) -> None:
        self.plant.state = snapshot
