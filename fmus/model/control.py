"""SMC and ASMC-WNN tracking controllers (control specification sections 6-8).

Computed torque with the nominal model::

    tau = H0 (zdot_r + u) + F0(z)

- ``algorithm="smc"`` (the baseline of [5]): u = -Q S - P sat(S/phi_b) + Psi
- ``algorithm="asmc"`` (the paper's law):    u = -g_hat - Q S - P sat(S/phi_b) + Psi

with the default Psi = -Phi0 - zdot_r (A treated as I, as in the paper), or
with ``invert_A=True``: u = A^-1 (-Q S - P sat(S/phi_b) - Phi0) - zdot_r - g_hat,
where |A22| is kept >= a22_min (sign kept) and each guarded sample is counted.

The controller is sampled: :meth:`TrackingController.compute` gives the torques
for the current inputs without changing any state (direct feedthrough), and
:meth:`TrackingController.advance` integrates the adaptation over the sample.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import NamedTuple, Optional

from . import _checks, robot_kernel
from .quantity import GREATER_THAN_ZERO as _POS
from .quantity import check_declared, declare
from .robot import RobotParams
from .surface import SurfaceParams, SurfaceTerms, saturation, sliding_surface
from .wnn import ADAPTATION_LAWS, PAPER_LAMBDAS, WaveletNetwork, WnnEvaluation, WnnParams

ALGORITHMS = ("smc", "asmc")
#: Chwa's condition asks the switching gains to exceed the bound of the matched uncertainty; this margin
#: over the disturbance's bound (20 %) leaves room for the model mismatch the bound does not count.
ROBUST_MARGIN = 1.2


def robust_switching_gains(disturbances, nominal: RobotParams, margin: float = ROBUST_MARGIN) -> tuple[float, float]:
    """Switching gains (p1 [m/s^2], p2 [rad/s^2]) that exceed, by ``margin``, the bound of the disturbance
    as the controller's channels see it, over every one of ``disturbances`` (:class:`~.robot.Disturbance`).

    With the nominal model, tau_d enters the (v, w) channels as f = H0^-1 tau_d (control spec section 6):
    f1 = (tau_d_l + tau_d_r) / (r0 m0), f2 = R0 (tau_d_r - tau_d_l) / (r0 I0).  Each wheel's torque is at
    most |constant| + |amplitude|, so |f1| <= sum / (r0 m0) and |f2| <= R0 sum / (r0 I0), with sum the two
    wheels' bounds: the worst case over time and phase.  Chwa's condition P > sup |f| (his sliding-mode
    design, ref. [5] of the paper) then makes the surface reach the boundary layer; the paper's p = 2.5 is
    below the constant disturbance's f1 = 6.25, which is SMC's steady lag.
    """
    wheel_sum = max(sum(abs(c) + abs(a) for c, a in zip(d.constant, d.amplitude)) for d in disturbances)
    return (margin * wheel_sum / (nominal.r * nominal.m), margin * nominal.R * wheel_sum / (nominal.r * nominal.I))


def boundary_layer(phi_b: float, gain_bound: float, switching_gain: float, step: float) -> float:
    """The boundary layer of one channel's sat(S/phi) at a step ``step`` [s]: phi_b, or gain_bound h p where
    that is wider (:class:`ControllerParams`, ``gain_bound1``, ``gain_bound2``)."""
    return max(phi_b, gain_bound * step * switching_gain)


@dataclass(frozen=True)
class ControllerParams:
    """Every controller parameter, flat (one FMU parameter each); paper values as defaults.

    Attributes:
        algorithm: "asmc" (default) or "smc".
        k0, k1, k2, k3, eps_e, eps_t, rho_min: sliding surface, see
            :class:`~.surface.SurfaceParams`.
        q1, q2: linear reaching gains Q [1/s], default 1.
        p1, p2: switching gains P [m/s^2, rad/s^2], default 2.5.
        phi_b: boundary layer of sat(S/phi_b), default 0.05; 0 gives sgn(S).
        gain_bound1, gain_bound2: bounds of the plant's true over its nominal input gain in each
            channel [1], default 0 (off, the paper's). Where given, the layer of channel i is
            max(phi_b, gain_bound_i h p_i) at the step h of the last sample: inside it one step of the
            sampled law moves S_i by at most b_i / gain_bound_i times its distance to 0 (b_i the true
            input gain ratio), below 2 where b_i < 2 gain_bound_i, so the torque does not flip sign at
            every step (the discrete-time chattering of a coarse step; docs/control.md section 8).
        pole_x, pole_y: origin of the polar coordinates [m], default (0, 0), the paper's; the
            surface is written for robot and reference relative to it.
        invert_A: use the A^-1 law instead of the paper's (default False).
        a22_min: guard |A22| >= a22_min of the invert_A law, default 0.2.
        m0, I0, r0, R0, d0: nominal model known to the controller [kg, kg m^2,
            m, m, m], defaults 8, 5, 0.05, 0.25, 0.
        nodes, seed, lambda1, lambda2, adaptation, sigma, weight_max,
        translation_max, dilation_max, s_scale, v_scale, w_scale,
        dilation_init, dilation_min, translation_range: wavelet networks, see
            :class:`~.wnn.WnnParams` (lambda defaults 1, the tuned value;
            :meth:`paper_literal` gives the paper's 0.003).
    """

    algorithm: str = declare("asmc", None, "'asmc' (adaptive, with the wavelet networks) or 'smc' (the baseline)",
                             choices=ALGORITHMS)
    # Defaults come from the parts, so that each default has one source; the declared ranges are
    # those the parts accept (tests/model/test_declared_parameters.py probes every bound).
    k0: float = declare(SurfaceParams.k0, "1", "coupling gain of |s_theta| in the surface (> 1)", min=_POS)
    k1: float = declare(SurfaceParams.k1, "1/s", "rho error gain", min=_POS)
    k2: float = declare(SurfaceParams.k2, "1/s", "phi error gain", min=_POS)
    k3: float = declare(SurfaceParams.k3, "1/s", "theta error gain", min=_POS)
    eps_e: float = declare(SurfaceParams.eps_e, None, "tanh width replacing sgn(rho_e), sgn(phi_e) (0: pure sign)",
                           min=0.0)
    eps_t: float = declare(SurfaceParams.eps_t, "rad/s", "smoothing of |s_theta| (0: pure |.|)", min=0.0)
    rho_min: float = declare(SurfaceParams.rho_min, "m", "lower clamp of the robot's rho", min=_POS)
    q1: float = declare(1.0, "1/s", "linear reaching gain, channel 1", min=0.0, tunable=True)
    q2: float = declare(1.0, "1/s", "linear reaching gain, channel 2", min=0.0, tunable=True)
    p1: float = declare(2.5, "m/s2", "switching gain, channel 1", min=0.0, tunable=True)
    p2: float = declare(2.5, "rad/s2", "switching gain, channel 2", min=0.0, tunable=True)
    phi_b: float = declare(0.05, None, "boundary layer of sat(S/phi_b) (0: pure sign)", min=0.0)
    gain_bound1: float = declare(0.0, "1", "bound of the true over the nominal input gain, channel 1 (m0/m): "
                                 "the layer is at least gain_bound1 h p1 at a step h (0: phi_b at any step)", min=0.0)
    gain_bound2: float = declare(0.0, "1", "bound of the true over the nominal input gain, channel 2 (A22 I0/I): "
                                 "the layer is at least gain_bound2 h p2 at a step h (0: phi_b at any step)", min=0.0)
    # The polar coordinates are singular at their origin (1/rho terms in J, c and b): a robot that passes
    # near it gets unbounded torques.  The paper's origin is the world's; a pole far from the workspace keeps
    # every term bounded (docs/control.md section 8).
    pole_x: float = declare(0.0, "m", "x of the origin of the polar coordinates (paper: 0)")
    pole_y: float = declare(0.0, "m", "y of the origin of the polar coordinates (paper: 0)")
    invert_A: bool = declare(False, None, "use the A^-1 law")
    a22_min: float = declare(0.2, "1", "guard |A22| >= a22_min of the invert_A law", min=_POS)
    m0: float = declare(8.0, "kg", "nominal mass", min=_POS)
    I0: float = declare(5.0, "kg.m2", "nominal yaw inertia", min=_POS)
    r0: float = declare(RobotParams.r, "m", "nominal wheel radius", min=_POS)
    R0: float = declare(RobotParams.R, "m", "nominal half track", min=_POS)
    d0: float = declare(RobotParams.d, "m", "nominal centre-of-mass offset")
    nodes: int = declare(WnnParams.nodes, None, "wavelet nodes per network", min=1, integer=True)
    seed: int = declare(WnnParams.seed, None, "seed of the initial translations", min=0, integer=True)
    lambda1: float = declare(WnnParams.lambdas[0], None, "learning rate, channel 1 (paper: 0.003)", min=0.0)
    lambda2: float = declare(WnnParams.lambdas[1], None, "learning rate, channel 2 (paper: 0.003)", min=0.0)
    adaptation: str = declare(WnnParams.adaptation, None,
                              "weight-update law: 'sigma' (the paper's sigma-modification), 'e-modification' "
                              "or 'projection'", choices=ADAPTATION_LAWS)
    sigma: float = declare(WnnParams.sigma, None, "leakage gain of the 'sigma' and 'e-modification' laws", min=0.0)
    weight_max: float = declare(WnnParams.weight_max, None, "'projection' law: bound of each |W_k|", min=_POS)
    translation_max: float = declare(WnnParams.translation_max, "1",
                                     "'projection' law: bound of each |m_ij| (there >= translation_range)", min=_POS)
    dilation_max: float = declare(WnnParams.dilation_max, "1",
                                  "'projection' law: upper bound of the dilations (there >= dilation_init)", min=_POS)
    s_scale: float = declare(WnnParams.input_scale[0], None, "WNN input scale of S1, S2", min=_POS)
    v_scale: float = declare(WnnParams.input_scale[2], "m/s", "WNN input scale of v", min=_POS)
    w_scale: float = declare(WnnParams.input_scale[3], "rad/s", "WNN input scale of w", min=_POS)
    dilation_init: float = declare(WnnParams.dilation_init, "1", "initial dilations (>= dilation_min)", min=_POS)
    dilation_min: float = declare(WnnParams.dilation_min, "1", "lower bound of the dilations", min=_POS)
    translation_range: float = declare(WnnParams.translation_range, "1",
                                       "initial translations uniform in [-range, range]", min=0.0)

    def __post_init__(self) -> None:
        _checks.choice("algorithm", self.algorithm, ALGORITHMS)
        check_declared(self)
        object.__setattr__(self, "invert_A", bool(self.invert_A))
        # Building the parts validates their fields with the parts' own names.
        self.surface_params(), self.nominal_model(), self.wnn_params()
        if self.k0 <= 1.0:
            warnings.warn(f"parameter 'k0' = {self.k0} <= 1: the sliding-surface argument needs k0 > 1 "
                          "(position errors may not decay on S = 0)", UserWarning, stacklevel=3)

    @classmethod
    def paper_literal(cls, **overrides) -> "ControllerParams":
        """ASMC with the paper's learning rate lambda = 0.003 (too slow; see docs/control.md)."""
        lam1, lam2 = PAPER_LAMBDAS
        return cls(**{"lambda1": lam1, "lambda2": lam2, **overrides})

    def surface_params(self) -> SurfaceParams:
        return SurfaceParams(k0=self.k0, k1=self.k1, k2=self.k2, k3=self.k3,
                             eps_e=self.eps_e, eps_t=self.eps_t, rho_min=self.rho_min)

    def nominal_model(self) -> RobotParams:
        return RobotParams(m=self.m0, I=self.I0, r=self.r0, R=self.R0, d=self.d0)

    def wnn_params(self) -> WnnParams:
        return WnnParams(nodes=self.nodes, seed=self.seed, lambdas=(self.lambda1, self.lambda2),
                         adaptation=self.adaptation, sigma=self.sigma, weight_max=self.weight_max,
                         translation_max=self.translation_max, dilation_max=self.dilation_max,
                         input_scale=(self.s_scale, self.s_scale, self.v_scale, self.w_scale),
                         dilation_init=self.dilation_init, dilation_min=self.dilation_min,
                         translation_range=self.translation_range)


class ControlOutput(NamedTuple):
    """Torques and diagnostics of one controller sample."""

    tau_l: float         # N m
    tau_r: float         # N m
    surface: SurfaceTerms
    g_hat1: float        # m/s^2
    g_hat2: float        # rad/s^2
    guard_active: bool   # |A22| was lifted to a22_min (invert_A law only)
    wnn: Optional[WnnEvaluation]


class TrackingController:
    """One controller object for both algorithms; state = WNN weights and the guard counter."""

    def __init__(self, params: ControllerParams | None = None) -> None:
        self.params = p = params or ControllerParams()
        self._surface = p.surface_params()
        self._pole_moved = (p.pole_x, p.pole_y) != (0.0, 0.0)  # the paper's pole: nothing to subtract
        self._widens = p.gain_bound1 > 0.0 or p.gain_bound2 > 0.0  # not tunable: fixed for the instance
        #: The compiled kernel of the sliding surface (:mod:`.robot_kernel`), or None (Python).
        self.kernel = robot_kernel.default()
        self._sliding_surface = robot_kernel.surface_function(self.kernel, self._surface, sliding_surface)
        nominal = p.nominal_model()
        self._H0 = nominal.inertia_matrix()
        self._nominal = nominal
        self._adaptive = p.algorithm == "asmc"
        self.network = WaveletNetwork(p.wnn_params()) if self._adaptive else None
        self._wnn_error_uses_AT = p.invert_A
        self.reset()

    def __getstate__(self) -> dict:
        # A copy or an unpickled controller is compiled, or not, as this one is, with its own process's library
        saved = {name: value for name, value in self.__dict__.items() if name != "_sliding_surface"}
        saved["kernel"] = self.kernel is not None
        return saved

    def __setstate__(self, saved: dict) -> None:
        saved = dict(saved)
        compiled = saved.pop("kernel")
        self.__dict__.update(saved)
        self.kernel = robot_kernel.default() if compiled else None
        self._sliding_surface = robot_kernel.surface_function(self.kernel, self._surface, sliding_surface)

    def reset(self) -> None:
        """Weights back to their seeded initial values, guard counter and last step to zero."""
        self.guard_count = 0
        #: The step of the last sample committed [s] (0 before the first): the boundary layer's widening.
        self.last_step = 0.0
        if self.network is not None:
            self.network.reset()

    def compute(self, x: float, y: float, theta: float, v: float, w: float,
                x_r: float, y_r: float, theta_r: float, v_r: float, w_r: float,
                vdot_r: float, wdot_r: float) -> ControlOutput:
        """Torques for the current robot state and reference; changes no state."""
        p = self.params
        if self._pole_moved:  # robot and reference in the frame of the pole: a translation, the same motion
            x, y, x_r, y_r = x - p.pole_x, y - p.pole_y, x_r - p.pole_x, y_r - p.pole_y
        st = self._sliding_surface(x, y, theta, v, w, x_r, y_r, theta_r, v_r, w_r, vdot_r, wdot_r)
        S1, S2 = st.S1, st.S2
        layer1 = layer2 = p.phi_b
        if self._widens:  # the boundary layers at the last step (ControllerParams.gain_bound1, gain_bound2)
            layer1 = boundary_layer(layer1, p.gain_bound1, p.p1, self.last_step)
            layer2 = boundary_layer(layer2, p.gain_bound2, p.p2, self.last_step)
        r1 = -p.q1 * S1 - p.p1 * saturation(S1, layer1) - st.Phi0_1
        r2 = -p.q2 * S2 - p.p2 * saturation(S2, layer2) - st.Phi0_2
        guard = False
        if p.invert_A:
            a22 = st.A22
            if abs(a22) < p.a22_min:
                a22 = math.copysign(p.a22_min, a22)
                guard = True
            acc2 = r2 / a22
            acc1 = r1 - st.A12 * acc2
        else:
            acc1, acc2 = r1, r2  # Psi = -Phi0 - zdot_r: zdot_r + u needs no zdot_r
        if self._adaptive:
            ev = self.network.evaluate((S1, S2, v, w))
            g1, g2 = ev.g_hat
            acc1 -= g1
            acc2 -= g2
        else:
            ev, g1, g2 = None, 0.0, 0.0
        (h11, h12), (h21, h22) = self._H0
        f_l, f_r = self._nominal.velocity_terms(v, w) if self._nominal.d != 0.0 else (0.0, 0.0)
        return ControlOutput(h11 * acc1 + h12 * acc2 + f_l, h21 * acc1 + h22 * acc2 + f_r,
                             st, g1, g2, guard, ev)

    def wnn_error(self, out: ControlOutput) -> tuple[float, float]:
        """Error driving adaptation: e = S (paper's law) or e = A^T S (invert_A law)."""
        st = out.surface
        if self._wnn_error_uses_AT:
            return (st.S1, st.A12 * st.S1 + st.A22 * st.S2)
        return (st.S1, st.S2)

    def advance(self, out: ControlOutput, h: float) -> bool:
        """Commit the sample ``out`` over [t_k, t_k + h]: adapt the weights, count the guard, keep h.

        Returns False, and changes nothing, when the weight update is not finite.
        """
        if out.wnn is not None and not self.network.adapt(out.wnn, self.wnn_error(out), h):
            return False
        self.last_step = h
        if out.guard_active:
            self.guard_count += 1
        return True

    def lyapunov(self, out: ControlOutput) -> float:
        """V = S.S/2 + the weight term of :meth:`~.wnn.WaveletNetwork.lyapunov_weight_term`."""
        st = out.surface
        value = 0.5 * (st.S1 * st.S1 + st.S2 * st.S2)
        if self.network is not None:
            value += self.network.lyapunov_weight_term()
        return value

    def weight_norms(self) -> tuple[float, float]:
        """|W_1|, |W_2| (zeros for SMC)."""
        return self.network.weight_norms() if self.network is not None else (0.0, 0.0)
