"""Reference trajectories: closed-form unicycle motions with their derivatives.

Each trajectory gives, at time t [s], a :class:`ReferenceSample`: pose
(x [m], y [m], theta [rad]), velocities (v [m/s], w [rad/s]) and their
derivatives (vdot [m/s^2], wdot [rad/s^2]); it obeys the same nonholonomic
kinematics as the robot, so its polar form follows from the Cartesian one.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from . import _checks
from .quantity import GREATER_THAN_ZERO, check_declared, declare
from .polar import from_polar


class ReferenceSample(NamedTuple):
    x: float
    y: float
    theta: float
    v: float
    w: float
    vdot: float
    wdot: float


def _sinc(u: float) -> float:
    """sin(u)/u, continuous at 0."""
    return math.sin(u) / u if abs(u) > 1e-8 else 1.0 - u * u / 6.0


@dataclass(frozen=True)
class ArcReference:
    """Constant (v, w): a circular arc, or a straight line when w = 0.

    Attributes:
        v: speed [m/s], default 5 (the paper's v_r).
        w: turn rate [rad/s], default -0.1 (the paper's w_r).
        x0, y0, theta0: initial pose [m, m, rad]; defaults are the paper's
            polar start (rho, phi, theta) = (1, pi/4, 1.46).
    """

    v: float = declare(5.0, "m/s", "arc: speed")
    w: float = declare(-0.1, "rad/s", "arc: turn rate (0 gives a straight line)")
    x0: float = declare(math.cos(math.pi / 4), "m", "arc: initial x")
    y0: float = declare(math.sin(math.pi / 4), "m", "arc: initial y")
    theta0: float = declare(1.46, "rad", "arc: initial heading")

    def __post_init__(self) -> None:
        check_declared(self)

    @classmethod
    def from_polar(cls, v: float, w: float, rho0: float, phi0: float, theta0: float) -> "ArcReference":
        """The same arc with its initial pose given as (rho [m], phi [rad], theta [rad])."""
        x0, y0, theta0 = from_polar(_checks.nonnegative("rho0", rho0), phi0, theta0)
        return cls(v=v, w=w, x0=x0, y0=y0, theta0=theta0)

    def evaluate(self, t: float) -> ReferenceSample:
        # (sin(th0 + w t) - sin th0) / w = t cos(th0 + w t/2) sinc(w t/2): exact, no 1/w.
        half = 0.5 * self.w * t
        chord = self.v * t * _sinc(half)
        mid = self.theta0 + half
        return ReferenceSample(self.x0 + chord * math.cos(mid), self.y0 + chord * math.sin(mid),
                               self.theta0 + self.w * t, self.v, self.w, 0.0, 0.0)


@dataclass(frozen=True)
class FigureEightReference:
    """A figure-eight (Lissajous 1:2) with time-varying speed and turn rate::

        x = center_x + amplitude_x sin(omega t),  y = center_y + amplitude_y sin(2 omega t)

    The speed never vanishes.  Keep the whole figure away from the origin
    (the polar chart is singular at rho = 0): defaults centre it at (10, 10) m
    with amplitudes (4, 2) m and omega = 0.2 rad/s.
    """

    center_x: float = declare(10.0, "m", "figure-eight: centre x")
    center_y: float = declare(10.0, "m", "figure-eight: centre y")
    amplitude_x: float = declare(4.0, "m", "figure-eight: half width", min=GREATER_THAN_ZERO)
    amplitude_y: float = declare(2.0, "m", "figure-eight: half height", min=GREATER_THAN_ZERO)
    omega: float = declare(0.2, "rad/s", "figure-eight: angular frequency", min=GREATER_THAN_ZERO)

    def __post_init__(self) -> None:
        check_declared(self)

    def evaluate(self, t: float) -> ReferenceSample:
        a, b, om = self.amplitude_x, self.amplitude_y, self.omega
        s1, c1 = math.sin(om * t), math.cos(om * t)
        s2, c2 = math.sin(2.0 * om * t), math.cos(2.0 * om * t)
        xd, xdd, xddd = a * om * c1, -a * om * om * s1, -a * om ** 3 * c1
        yd, ydd, yddd = 2.0 * b * om * c2, -4.0 * b * om * om * s2, -8.0 * b * om ** 3 * c2
        v2 = xd * xd + yd * yd
        v = math.sqrt(v2)
        cross = xd * ydd - yd * xdd
        dot = xd * xdd + yd * ydd
        return ReferenceSample(self.center_x + a * s1, self.center_y + b * s2, math.atan2(yd, xd),
                               v, cross / v2, dot / v,
                               (xd * yddd - yd * xddd) / v2 - 2.0 * cross * dot / (v2 * v2))


#: Trajectory kinds by name (as used by the reference FMU and scenario files).
REFERENCE_KINDS = {"arc": ArcReference, "figure_eight": FigureEightReference}
