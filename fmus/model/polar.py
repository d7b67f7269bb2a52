"""Polar-coordinate kinematics of a unicycle (control specification section 3).

Posture q = (rho, phi, theta): rho = hypot(x, y) [m], phi = atan2(y, x) [rad],
theta the heading [rad]; a = phi - theta.  The paper's eq. (6)-(7) dropped the
1/rho in phidot; it is restored here::

    rhodot = v cos a,   phidot = -(v / rho) sin a,   thetadot = w
    qddot  = J(q) zdot + c(q, z)
"""
from __future__ import annotations

import math

TWO_PI = 2.0 * math.pi


def wrap_angle(angle: float) -> float:
    """Wrap an angle [rad] to (-pi, pi]."""
    if -math.pi < angle <= math.pi:
        return angle  # exact for the common case: fmod would round small angles
    wrapped = math.fmod(angle + math.pi, TWO_PI)
    if wrapped <= 0.0:
        wrapped += TWO_PI
    return wrapped - math.pi


def to_polar(x: float, y: float, theta: float) -> tuple[float, float, float]:
    """Cartesian posture (x [m], y [m], theta [rad]) -> polar (rho, phi, theta)."""
    return (math.hypot(x, y), math.atan2(y, x), theta)


def from_polar(rho: float, phi: float, theta: float) -> tuple[float, float, float]:
    """Polar posture (rho [m], phi [rad], theta [rad]) -> Cartesian (x, y, theta)."""
    return (rho * math.cos(phi), rho * math.sin(phi), theta)


def polar_rates(rho: float, phi: float, theta: float, v: float, w: float) -> tuple[float, float, float]:
    """qdot = J(q) z = (v cos a, -(v/rho) sin a, w)."""
    a = phi - theta
    return (v * math.cos(a), -v * math.sin(a) / rho, w)


def polar_jacobian(rho: float, phi: float, theta: float) -> tuple[tuple[float, float], ...]:
    """J(q) = [[cos a, 0], [-(sin a)/rho, 0], [0, 1]] (3x2)."""
    a = phi - theta
    return ((math.cos(a), 0.0), (-math.sin(a) / rho, 0.0), (0.0, 1.0))


def polar_curvature_terms(rho: float, phi: float, theta: float, v: float, w: float) -> tuple[float, float, float]:
    """c(q, z) in qddot = J(q) zdot + c(q, z)."""
    a = phi - theta
    sa, ca = math.sin(a), math.cos(a)
    return (v * v / rho * sa * sa + v * w * sa,
            2.0 * v * v / (rho * rho) * sa * ca + v * w * ca / rho,
            0.0)


def surface_map(rho: float, phi: float, theta: float) -> tuple[tuple[float, float, float], ...]:
    """M(q) = [[cos a, -rho sin a, 0], [sin a, rho cos a, 1]] (2x3); M(q) J(q) = I."""
    a = phi - theta
    sa, ca = math.sin(a), math.cos(a)
    return ((ca, -rho * sa, 0.0), (sa, rho * ca, 1.0))
