"""AsmcController FMU: the ASMC-WNN tracking controller, with the SMC baseline as a parameter.

The torques are direct feedthrough: they are computed from the current inputs
on every fmi2GetReal; fmi2DoStep then integrates the adaptation over the step.
"""
from __future__ import annotations

import dataclasses


from .fmi.slave import GuardedSlave
from .fmi.variables import output, parameter, real_input
from .model.control import ControllerParams, TrackingController

_D = ControllerParams()
_POSITION, _SPEED, _RATE = 1e6, 1e3, 1e3  # input ranges [m, m/s, rad/s]: beyond them the master is broken

#: Parameters whose value may change between steps (gains of the reaching law).
TUNABLE = ("q1", "q2", "p1", "p2")

_UNITS = {"k1": "1/s", "k2": "1/s", "k3": "1/s", "q1": "1/s", "q2": "1/s", "p1": "m/s2", "p2": "rad/s2",
          "eps_e": None, "eps_t": "rad/s", "rho_min": "m", "m0": "kg", "I0": "kg.m2", "r0": "m", "R0": "m",
          "d0": "m", "v_scale": "m/s", "w_scale": "rad/s", "k0": "1", "a22_min": "1",
          "dilation_init": "1", "dilation_min": "1", "translation_range": "1"}
#: Parameters and outputs whose unit differs between the two channels (or is a mix): no unit declared.
MIXED_UNITS = ("phi_b", "eps_e", "s_scale", "lambda1", "lambda2", "sigma", "V")
_DESCRIPTIONS = {
    "algorithm": "'asmc' (adaptive, with the wavelet networks) or 'smc' (the baseline)",
    "k0": "coupling gain of |s_theta| in the surface (> 1)", "k1": "rho error gain", "k2": "phi error gain",
    "k3": "theta error gain", "eps_e": "tanh width replacing sgn(rho_e), sgn(phi_e) (0: pure sign)",
    "eps_t": "smoothing of |s_theta| (0: pure |.|)", "rho_min": "lower clamp of the robot's rho",
    "q1": "linear reaching gain, channel 1", "q2": "linear reaching gain, channel 2",
    "p1": "switching gain, channel 1", "p2": "switching gain, channel 2",
    "phi_b": "boundary layer of sat(S/phi_b) (0: pure sign)", "invert_A": "use the A^-1 law",
    "a22_min": "guard |A22| >= a22_min of the invert_A law", "m0": "nominal mass", "I0": "nominal yaw inertia",
    "r0": "nominal wheel radius", "R0": "nominal half track", "d0": "nominal centre-of-mass offset",
    "nodes": "wavelet nodes per network", "seed": "seed of the initial translations",
    "lambda1": "learning rate, channel 1 (paper: 0.003)", "lambda2": "learning rate, channel 2 (paper: 0.003)",
    "sigma": "sigma-modification gain", "s_scale": "WNN input scale of S1, S2",
    "v_scale": "WNN input scale of v", "w_scale": "WNN input scale of w",
    "dilation_init": "initial dilations", "dilation_min": "lower bound of the dilations",
    "translation_range": "initial translations uniform in [-range, range]",
}
_MIN_ZERO = {"q1", "q2", "p1", "p2", "phi_b", "eps_e", "eps_t", "lambda1", "lambda2", "sigma"}

INPUTS = ("x", "y", "theta", "v", "w", "x_r", "y_r", "theta_r", "v_r", "w_r", "vdot_r", "wdot_r")


def _parameters():
    for f in dataclasses.fields(ControllerParams):
        default = getattr(_D, f.name)
        if f.name in ("nodes", "seed"):
            default = int(default)
        yield parameter(f.name, default, _UNITS.get(f.name), _DESCRIPTIONS[f.name],
                        min=0.0 if f.name in _MIN_ZERO else None, tunable=f.name in TUNABLE)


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
        *_parameters(),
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
        return {"guard_count": ctrl.guard_count,
                "theta": ctrl.network.get_state() if ctrl.network is not None else None,
                "params": {n: getattr(ctrl.params, n) for n in TUNABLE}}

    def model_set_state(self, state) -> None:
        ctrl = self.controller
        ctrl.params = dataclasses.replace(ctrl.params, **state["params"])
        ctrl.guard_count = state["guard_count"]
        if state["theta"] is not None:
            ctrl.network.set_state(state["theta"])
        self._last = None

    def model_snapshot(self):
        return None  # advance() changes nothing when it fails, so there is nothing to roll back

    def model_restore(self, snapshot) -> None:
        self._last = None
