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

from . import _checks
from .robot import RobotParams
from .surface import SurfaceParams, SurfaceTerms, saturation, sliding_surface
from .wnn import PAPER_LEARNING_RATE, WaveletNetwork, WnnEvaluation, WnnParams

ALGORITHMS = ("smc", "asmc")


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
        invert_A: use the A^-1 law instead of the paper's (default False).
        a22_min: guard |A22| >= a22_min of the invert_A law, default 0.2.
        m0, I0, r0, R0, d0: nominal model known to the controller [kg, kg m^2,
            m, m, m], defaults 8, 5, 0.05, 0.25, 0.
        nodes, seed, lambda1, lambda2, sigma, s_scale, v_scale, w_scale,
        dilation_init, dilation_min, translation_range: wavelet networks, see
            :class:`~.wnn.WnnParams` (lambda defaults 1, the tuned value;
            :meth:`paper_literal` gives the paper's 0.003).
    """

    algorithm: str = "asmc"
    # Defaults come from the parts, so that each default has one source.
    k0: float = SurfaceParams.k0
    k1: float = SurfaceParams.k1
    k2: float = SurfaceParams.k2
    k3: float = SurfaceParams.k3
    eps_e: float = SurfaceParams.eps_e
    eps_t: float = SurfaceParams.eps_t
    rho_min: float = SurfaceParams.rho_min
    q1: float = 1.0
    q2: float = 1.0
    p1: float = 2.5
    p2: float = 2.5
    phi_b: float = 0.05
    invert_A: bool = False
    a22_min: float = 0.2
    m0: float = 8.0
    I0: float = 5.0
    r0: float = RobotParams.r
    R0: float = RobotParams.R
    d0: float = RobotParams.d
    nodes: int = WnnParams.nodes
    seed: int = WnnParams.seed
    lambda1: float = WnnParams.learning_rate[0]
    lambda2: float = WnnParams.learning_rate[1]
    sigma: float = WnnParams.sigma
    s_scale: float = WnnParams.input_scale[0]
    v_scale: float = WnnParams.input_scale[2]
    w_scale: float = WnnParams.input_scale[3]
    dilation_init: float = WnnParams.dilation_init
    dilation_min: float = WnnParams.dilation_min
    translation_range: float = WnnParams.translation_range

    def __post_init__(self) -> None:
        _checks.choice("algorithm", self.algorithm, ALGORITHMS)
        for name in ("q1", "q2", "p1", "p2", "phi_b"):
            object.__setattr__(self, name, _checks.nonnegative(name, getattr(self, name)))
        object.__setattr__(self, "a22_min", _checks.positive("a22_min", self.a22_min))
        object.__setattr__(self, "invert_A", bool(self.invert_A))
        # Building the parts validates their fields with the parts' own names.
        self.surface_params(), self.nominal_model(), self.wnn_params()
        if self.k0 <= 1.0:
            warnings.warn(f"parameter 'k0' = {self.k0} <= 1: the sliding-surface argument needs k0 > 1 "
                          "(position errors may not decay on S = 0)", UserWarning, stacklevel=3)

    @classmethod
    def paper_literal(cls, **overrides) -> "ControllerParams":
        """ASMC with the paper's learning rate lambda = 0.003 (too slow; see docs/control.md)."""
        lam1, lam2 = PAPER_LEARNING_RATE
        return cls(**{"lambda1": lam1, "lambda2": lam2, **overrides})

    def surface_params(self) -> SurfaceParams:
        return SurfaceParams(k0=self.k0, k1=self.k1, k2=self.k2, k3=self.k3,
                             eps_e=self.eps_e, eps_t=self.eps_t, rho_min=self.rho_min)

    def nominal_model(self) -> RobotParams:
        return RobotParams(m=self.m0, I=self.I0, r=self.r0, R=self.R0, d=self.d0)

    def wnn_params(self) -> WnnParams:
        return WnnParams(nodes=self.nodes, seed=self.seed, learning_rate=(self.lambda1, self.lambda2),
                         sigma=self.sigma, input_scale=(self.s_scale, self.s_scale, self.v_scale, self.w_scale),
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
        nominal = p.nominal_model()
        self._H0 = nominal.inertia_matrix()
        self._nominal = nominal
        self._adaptive = p.algorithm == "asmc"
        self.network = WaveletNetwork(p.wnn_params()) if self._adaptive else None
        self._wnn_error_uses_AT = p.invert_A
        self.reset()

    def reset(self) -> None:
        """Weights back to their seeded initial values, guard counter to zero."""
        self.guard_count = 0
        if self.network is not None:
            self.network.reset()

    def compute(self, x: float, y: float, theta: float, v: float, w: float,
                x_r: float, y_r: float, theta_r: float, v_r: float, w_r: float,
                vdot_r: float, wdot_r: float) -> ControlOutput:
        """Torques for the current robot state and reference; changes no state."""
        p = self.params
        st = sliding_surface(self._surface, x, y, theta, v, w, x_r, y_r, theta_r, v_r, w_r, vdot_r, wdot_r)
        S1, S2 = st.S1, st.S2
        r1 = -p.q1 * S1 - p.p1 * saturation(S1, p.phi_b) - st.Phi0_1
        r2 = -p.q2 * S2 - p.p2 * saturation(S2, p.phi_b) - st.Phi0_2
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
        """Commit the sample ``out`` over [t_k, t_k + h]: adapt the weights, count the guard.

        Returns False, and changes nothing, when the weight update is not finite.
        """
        if out.wnn is not None and not self.network.adapt(out.wnn, self.wnn_error(out), h):
            return False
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
