"""AsmcController FMU: the ASMC-WNN tracking controller, with the SMC baseline as a parameter.

The torques are direct feedthrough: they are computed from the current inputs
on every fmi2GetReal; fmi2DoStep then integrates the adaptation over the step.
"""
from __future__ import annotations

import dataclasses

from .fmi.slave import GuardedSlave
from .fmi.variables import declared_parameters, output, real_input
from .model.control import ControllerParams, TrackingController
from .model.quantity import quantities

_POSITION, _SPEED, _RATE = 1e6, 1e3, 1e3  # input ranges [m, m/s, rad/s]: beyond them the master is broken

#: Parameters whose value may change between steps (gains of the reaching law), as ControllerParams declares.
TUNABLE = tuple(name for name, (_, quantity) in quantities(ControllerParams).items() if quantity.tunable)
#: Real variables whose unit differs between the two channels (or is a mix): no unit declared.
MIXED_UNITS = ("phi_b", "eps_e", "s_scale", "lambda1", "lambda2", "sigma", "weight_max", "V")

INPUTS = ("x", "y", "theta", "v", "w", "x_r", "y_r", "theta_r", "v_r", "w_r", "vdot_r", "wdot_r")


class AsmcControllerSlave(GuardedSlave):
    author = "asmc-cosim"
    description = ("Adaptive sliding-mode tracking controller with wavelet neural networks in polar coordinates "
                   "(and the classical SMC baseline); torques are direct feedthrough of the inputs")

    VARIABLES = (
        real_input("x", 0.0, "m", "robot x", min=-_POSITION, max=_POSITION),
        real_input("y", 0.0, "m", "robot y", min=-_POSITION, max=_POSITION),
        real_input("theta", 0.0, "rad", "robot heading", min=-_POSITION, max=_POSITION),
        real_input("v", 0.0, "m/s", "robot forward speed", min=-_SPEED, max=_SPEED),
        real_input("w", 0.0, "rad/s", "robot turn rate", min=-_RATE, max=_RATE),
        real_input("x_r", 0.0, "m", "reference x", min=-_POSITION, max=_POSITION),
        real_input("y_r", 0.0, "m", "reference y", min=-_POSITION, max=_POSITION),
        real_input("theta_r", 0.0, "rad", "reference heading", min=-_POSITION, max=_POSITION),
        real_input("v_r", 0.0, "m/s", "reference speed", min=-_SPEED, max=_SPEED),
        real_input("w_r", 0.0, "rad/s", "reference turn rate", min=-_RATE, max=_RATE),
        real_input("vdot_r", 0.0, "m/s2", "reference forward acceleration", min=-_SPEED, max=_SPEED),
        real_input("wdot_r", 0.0, "rad/s2", "reference turn acceleration", min=-_RATE, max=_RATE),
        output("tau_l", "N.m", "left wheel torque", feedthrough=True),
        output("tau_r", "N.m", "right wheel torque", feedthrough=True),
        output("S1", "m/s", "sliding variable, forward channel", feedthrough=True),
        output("S2", "rad/s", "sliding variable, turn channel", feedthrough=True),
        output("rho_e", "m", "polar error rho_c - rho_r", feedthrough=True),
        output("phi_e", "rad", "polar error phi_c - phi_r (wrapped)", feedthrough=True),
        output("theta_e", "rad", "heading error (wrapped)", feedthrough=True),
        output("A22", "1", "A22 entry of Sdot = A zdot + Phi0", feedthrough=True),
        output("g_hat1", "m/s2", "WNN estimate of the uncertainty, channel 1", feedthrough=True),
        output("g_hat2", "rad/s2", "WNN estimate of the uncertainty, channel 2", feedthrough=True),
        output("V", None, "Lyapunov function value S.S/2 + weight term", feedthrough=True),
        output("W_norm1", "m/s2", "norm of the output weights, channel 1"),
        output("W_norm2", "rad/s2", "norm of the output weights, channel 2"),
        output("guard_count", None, "samples at which the |A22| guard acted", type="Integer"),
        *declared_parameters(ControllerParams),
    )

    def build_model(self) -> None:
        names = [f.name for f in dataclasses.fields(ControllerParams)]
        self.controller = TrackingController(ControllerParams(**{n: self.value(n) for n in names}))
        first = self.vr[INPUTS[0]]
        assert [self.vr[n] for n in INPUTS] == list(range(first, first + len(INPUTS)))  # read by one slice
        self._inputs = slice(first, first + len(INPUTS))
        self._last = None

    def tunable_changed(self, name: str) -> None:
        ctrl = self.controller
        ctrl.params = dataclasses.replace(ctrl.params, **{name: self.value(name)})

    def _control(self):
        out = self.controller.compute(*self._values[self._inputs])
        self._last = out
        return out

    def compute_outputs(self):
        ctrl = self.controller
        out = self._control()
        st = out.surface
        w1, w2 = ctrl.weight_norms()
        return (out.tau_l, out.tau_r, st.S1, st.S2, st.rho_e, st.phi_e, st.theta_e, st.A22,
                out.g_hat1, out.g_hat2, ctrl.lyapunov(out), w1, w2, ctrl.guard_count)

    def model_step(self, t: float, h: float):
        # Outputs (and the WNN pass) must belong to the current inputs.
        out = self._last if not self._outputs_stale and self._last is not None else self._control()
        if not self.controller.advance(out, h):
            return "WNN weight update"  # refused before anything changed
        return None

    def model_get_state(self):
        ctrl = self.controller
        return {"guard_count": ctrl.guard_count, "last_step": ctrl.last_step,
                "theta": ctrl.network.get_state() if ctrl.network is not None else None,
                "params": {n: getattr(ctrl.params, n) for n in TUNABLE}}

    def model_set_state(self, state) -> None:
        ctrl = self.controller
        ctrl.params = dataclasses.replace(ctrl.params, **state["params"])
        ctrl.guard_count = state["guard_count"]
        ctrl.last_step = state["last_step"]
        if state["theta"] is not None:
            ctrl.network.set_state(state["theta"])
        self._last = None

    def model_snapshot(self):
        return None  # advance() changes nothing when it fails, so there is nothing to roll back

    def model_restore(self, snapshot) -> None:
        self._last = None
