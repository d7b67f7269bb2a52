"""RobotPlant FMU: the uncertain differential-drive robot with torque disturbances.

Inputs are the wheel torques; outputs are the pose, the velocities, the
disturbance applied at the current time and the mean accelerations over the
last step (what the robot did with the torque held: a controller's estimate of
its uncertainty is judged against them).  The outputs depend only on the
state (no direct feedthrough).
"""
from __future__ import annotations

import math

from .fmi.slave import GuardedSlave
from .fmi.variables import declared_pairs, declared_parameters, output, parameter, real_input
from .model.robot import Disturbance, PlantOptions, RobotParams, RobotPlant

_TORQUE_RANGE = 1e6  # N m: anything beyond is a broken master, not a torque
#: FMU parameter stems of the Disturbance fields (each a pair: stem_l, stem_r).
DISTURBANCE_NAMES = {"constant": "tau_d_const", "amplitude": "tau_d_amp", "omega": "tau_d_omega",
                     "phase": "tau_d_phase"}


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
        output("vdot_mean", "m/s2", "mean forward acceleration over the last step, (v(t) - v(t - h)) / h; 0 before it"),
        output("wdot_mean", "rad/s2", "mean angular acceleration over the last step, (w(t) - w(t - h)) / h; 0 before it"),
        *declared_parameters(RobotParams),
        *declared_pairs(Disturbance, DISTURBANCE_NAMES),
        # The FMU encodes "no saturation" as 0 (PlantOptions: inf), a value a parameter dialog can show.
        parameter("torque_limit", 0.0, "N.m", "actuator saturation |tau_i| <= torque_limit; 0 means none", min=0.0),
        *declared_parameters(PlantOptions, ("wheel_friction", "max_internal_step")),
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
            params=self._params(),
            disturbance=self._disturbance(),
            options=PlantOptions(torque_limit=limit if limit > 0.0 else math.inf,
                                 wheel_friction=v("wheel_friction"), max_internal_step=v("max_internal_step")),
            initial_state=(v("x0"), v("y0"), v("theta0"), v("v0"), v("w0")))
        self._vr_tau = (self.vr["tau_l"], self.vr["tau_r"])
        self._mean_acceleration = (0.0, 0.0)  # over the last step [m/s^2, rad/s^2]

    def _disturbance(self) -> Disturbance:
        v = self.value
        return Disturbance(**{name: (v(f"{stem}_l"), v(f"{stem}_r")) for name, stem in DISTURBANCE_NAMES.items()})

    def _params(self) -> RobotParams:
        v = self.value
        return RobotParams(m=v("m"), I=v("I"), r=v("r"), R=v("R"), d=v("d"))

    def tunable_changed(self, name: str) -> None:
        if name in ("m", "I"):  # a payload: the plant's parameters from now on, its state kept
            self.plant.change_params(self._params())
        else:
            self.plant.disturbance = self._disturbance()

    def compute_outputs(self):
        return (*self.plant.state, *self.plant.disturbance.evaluate(self._time), *self._mean_acceleration)

    def model_step(self, t: float, h: float):
        vl, vr = self._vr_tau
        v, w = self.plant.state[3:]
        state = self.plant.step(t, h, self._values[vl], self._values[vr])
        if not math.isfinite(sum(state)):
            return "plant state " + repr(state)
        self._mean_acceleration = ((state[3] - v) / h, (state[4] - w) / h)
        return None

    def model_get_state(self):
        return [*self.plant.state, *self._mean_acceleration]

    def model_set_state(self, state) -> None:
        self.plant.state, self._mean_acceleration = tuple(state[:5]), tuple(state[5:])

    def model_snapshot(self):
        return self.plant.state, self._mean_acceleration  # immutable tuples: no copy needed

    def model_restore(self, snapshot) -> None:
        self.plant.state, self._mean_acceleration = snapshot
