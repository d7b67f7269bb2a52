"""Sliding surface S, its derivative Sdot = A zdot + Phi0, and the smoothing functions.

Control specification sections 4, 5 and 7.  With e = q_c - q_r (angles wrapped)::

    s   = edot + K e                               K = diag(k1, k2, k3)
    b   = (sgn rho_e, sgn(phi_e) / rho_c, 0)
    sig = s + k0 |s_th| b
    S   = M(q_c) sig                               (2-vector, the velocity error
                                                    against a virtual command)
    Sdot = A zdot_c + Phi0
    A    = [[1, k0 sgn(s_th) beta1], [0, 1 + k0 sgn(s_th) beta2]],  beta = M(q_c) b

Departure from the paper's letter: M and the 1/rho in b use the robot's posture
q_c, not the error (rho_e, phi_e, theta_e); with rho_e the surface is singular
exactly at the goal.  rho_c is clamped to rho_min.

Every sgn and |.| is replaced by a smooth function whose derivative is used
consistently in A and Phi0 (eps = 0 gives the pure function).

Hot path: :func:`sliding_surface` runs at every controller sample, so it is
written in plain floats.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from . import _checks
from .polar import wrap_angle


def smooth_sign(x: float, eps: float) -> tuple[float, float]:
    """tanh(x / eps) and its derivative; the pure sign (derivative 0) when eps = 0."""
    if eps > 0.0:
        t = math.tanh(x / eps)
        return t, (1.0 - t * t) / eps
    return (1.0 if x > 0.0 else -1.0 if x < 0.0 else 0.0), 0.0


def smooth_abs(x: float, eps: float) -> tuple[float, float]:
    """sqrt(x^2 + eps^2) - eps and its derivative; |x| and sgn(x) when eps = 0."""
    if eps > 0.0:
        root = math.sqrt(x * x + eps * eps)
        return root - eps, x / root
    return abs(x), (1.0 if x > 0.0 else -1.0 if x < 0.0 else 0.0)


def saturation(x: float, width: float) -> float:
    """sat(x / width) = clip(x / width, -1, 1); the pure sign when width = 0."""
    if width > 0.0:
        y = x / width
        return 1.0 if y > 1.0 else -1.0 if y < -1.0 else y
    return 1.0 if x > 0.0 else -1.0 if x < 0.0 else 0.0


@dataclass(frozen=True)
class SurfaceParams:
    """Gains and smoothing of the sliding surface (paper values as defaults).

    Attributes:
        k0: coupling gain of |s_th| into the position channels (> 1 for the
            proof), default 1.1.
        k1, k2, k3: error gains for rho [1/s], phi [1/s], theta [1/s];
            defaults 2, 2, 0.002.
        eps_e: width of tanh replacing sgn(rho_e) [m] and sgn(phi_e) [rad],
            default 0.05; 0 gives the pure sign.
        eps_t: smoothing of |s_th| [rad/s], default 0.05; 0 gives |.|.
        rho_min: lower clamp of the robot's rho [m], default 1e-3.
    """

    k0: float = 1.1
    k1: float = 2.0
    k2: float = 2.0
    k3: float = 0.002
    eps_e: float = 0.05
    eps_t: float = 0.05
    rho_min: float = 1e-3

    def __post_init__(self) -> None:
        for name in ("k0", "k1", "k2", "k3", "rho_min"):
            object.__setattr__(self, name, _checks.positive(name, getattr(self, name)))
        for name in ("eps_e", "eps_t"):
            object.__setattr__(self, name, _checks.nonnegative(name, getattr(self, name)))


class SurfaceTerms(NamedTuple):
    """Everything the control law and the diagnostics need at one sample."""

    S1: float
    S2: float
    A12: float
    A22: float
    Phi0_1: float
    Phi0_2: float
    rho_e: float    # m
    phi_e: float    # rad, wrapped
    theta_e: float  # rad, wrapped
    s_theta: float  # rad/s


def sliding_surface(p: SurfaceParams,
                    x: float, y: float, theta: float, v: float, w: float,
                    x_r: float, y_r: float, theta_r: float, v_r: float, w_r: float,
                    vdot_r: float, wdot_r: float) -> SurfaceTerms:
    """S, A and Phi0 for the robot state (x, y, theta, v, w) and the reference.

    Units: m, rad, m/s, rad/s; reference accelerations vdot_r [m/s^2], wdot_r [rad/s^2].
    """
    k0, k1, k2, k3 = p.k0, p.k1, p.k2, p.k3
    # Robot in polar coordinates, rho clamped so that nothing divides by zero.
    rho = math.hypot(x, y)
    rho_clamped = rho < p.rho_min
    if rho_clamped:
        rho = p.rho_min
    phi = math.atan2(y, x)
    a = phi - theta
    sa, ca = math.sin(a), math.cos(a)
    rhod = 0.0 if rho_clamped else v * ca
    phid = -v * sa / rho
    # Reference in polar coordinates.
    rho_r = max(math.hypot(x_r, y_r), p.rho_min)
    phi_r = math.atan2(y_r, x_r)
    a_r = phi_r - theta_r
    sa_r, ca_r = math.sin(a_r), math.cos(a_r)
    rhod_r = v_r * ca_r
    phid_r = -v_r * sa_r / rho_r
    # Errors and their rates.
    e_rho = rho - rho_r
    e_phi = wrap_angle(phi - phi_r)
    e_th = wrap_angle(theta - theta_r)
    ed_rho, ed_phi, ed_th = rhod - rhod_r, phid - phid_r, w - w_r
    s_rho, s_phi, s_th = ed_rho + k1 * e_rho, ed_phi + k2 * e_phi, ed_th + k3 * e_th
    # Smoothed switching functions.
    sg_rho, dsg_rho = smooth_sign(e_rho, p.eps_e)
    sg_phi, dsg_phi = smooth_sign(e_phi, p.eps_e)
    ab_th, dab_th = smooth_abs(s_th, p.eps_t)
    b1, b2 = sg_rho, sg_phi / rho
    sig1 = s_rho + k0 * ab_th * b1
    sig2 = s_phi + k0 * ab_th * b2
    sig3 = s_th
    # S = M(q_c) sig and beta = M(q_c) b.
    rsa, rca = rho * sa, rho * ca
    S1 = ca * sig1 - rsa * sig2
    S2 = sa * sig1 + rca * sig2 + sig3
    beta1 = ca * b1 - rsa * b2
    beta2 = sa * b1 + rca * b2
    gain = k0 * dab_th
    A12 = gain * beta1
    A22 = 1.0 + gain * beta2
    # Phi0 = Mdot sig + M inner + k0 sgn'(s_th)(k3 thd_e - wdot_r) beta + k0 |s_th| M bdot
    ad = phid - w
    Md11, Md12 = -sa * ad, -rhod * sa - rca * ad
    Md21, Md22 = ca * ad, rhod * ca - rsa * ad
    vv = v * v
    c_rho = vv / rho * sa * sa + v * w * sa
    c_phi = 2.0 * vv / (rho * rho) * sa * ca + v * w * ca / rho
    vvr = v_r * v_r
    cr_rho = vvr / rho_r * sa_r * sa_r + v_r * w_r * sa_r
    cr_phi = 2.0 * vvr / (rho_r * rho_r) * sa_r * ca_r + v_r * w_r * ca_r / rho_r
    in1 = c_rho - vdot_r * ca_r - cr_rho + k1 * ed_rho
    in2 = c_phi + vdot_r * sa_r / rho_r - cr_phi + k2 * ed_phi
    in3 = -wdot_r + k3 * ed_th
    bd1 = dsg_rho * ed_rho
    bd2 = dsg_phi * ed_phi / rho - sg_phi * rhod / (rho * rho)
    coupling = gain * (k3 * ed_th - wdot_r)
    kab = k0 * ab_th
    Phi0_1 = (Md11 * sig1 + Md12 * sig2
              + ca * in1 - rsa * in2
              + coupling * beta1
              + kab * (ca * bd1 - rsa * bd2))
    Phi0_2 = (Md21 * sig1 + Md22 * sig2
              + sa * in1 + rca * in2 + in3
              + coupling * beta2
              + kab * (sa * bd1 + rca * bd2))
    return SurfaceTerms(S1, S2, A12, A22, Phi0_1, Phi0_2, e_rho, e_phi, e_th, s_th)
