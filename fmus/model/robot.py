"""Differential-drive robot: reduced dynamics, disturbances and an RK4 stepper.

Reduced dynamics (control specification section 2)::

    H zdot + F(z) + tau_d = tau,   z = (v, w),  tau = (tau_l, tau_r)
    m vdot - m d w^2 = (tau_l + tau_r) / r
    I wdot + m d v w = R (tau_r - tau_l) / r

with kinematics ``xdot = v cos(theta)``, ``ydot = v sin(theta)``,
``thetadot = w``.  The state is Cartesian, ``(x, y, theta, v, w)`` in
(m, m, rad, m/s, rad/s): Cartesian coordinates have no singularity.

Hot path: :meth:`RobotPlant.step` is called every communication step, so it is
written in plain floats (several times faster than small numpy arrays here), and runs in
``robot_kernel.c`` where that library loads (:mod:`.robot_kernel`; bit-identical, about 6x faster).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from . import _checks, robot_kernel
from .quantity import GREATER_THAN_ZERO, check_declared, declare

#: Order of the plant state vector.
STATE_NAMES = ("x", "y", "theta", "v", "w")


@dataclass(frozen=True)
class RobotParams:
    """Physical parameters of the actual (plant) robot.

    Attributes:
        m: mass [kg], default 12 (the paper's actual value).
        I: yaw inertia about the axle midpoint [kg m^2], default 2.5.
        r: wheel radius [m], default 0.05.
        R: half the track, axle midpoint to each wheel [m], default 0.25.
        d: centre of mass ahead of the axle midpoint [m], default 0.
    """

    m: float = declare(12.0, "kg", "actual mass (tunable: a payload picked up or put down)", min=GREATER_THAN_ZERO,
                       tunable=True)
    I: float = declare(2.5, "kg.m2", "actual yaw inertia about the axle midpoint (tunable, as the mass)",
                       min=GREATER_THAN_ZERO, tunable=True)
    r: float = declare(0.05, "m", "wheel radius", min=GREATER_THAN_ZERO)
    R: float = declare(0.25, "m", "half the track (axle midpoint to each wheel)", min=GREATER_THAN_ZERO)
    d: float = declare(0.0, "m", "centre of mass ahead of the axle midpoint")

    def __post_init__(self) -> None:
        check_declared(self)

    def inertia_matrix(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """H = (r/2) [[m, -I/R], [m, I/R]] (maps zdot to wheel torques)."""
        half_r = 0.5 * self.r
        return ((half_r * self.m, -half_r * self.I / self.R),
                (half_r * self.m, half_r * self.I / self.R))

    def velocity_terms(self, v: float, w: float) -> tuple[float, float]:
        """F(z) = T [-m d w^2, m d v w] with T = (r/2) [[1, -1/R], [1, 1/R]] (N m)."""
        f_v = -self.m * self.d * w * w
        f_w = self.m * self.d * v * w
        half_r = 0.5 * self.r
        return (half_r * (f_v - f_w / self.R), half_r * (f_v + f_w / self.R))


@dataclass(frozen=True)
class Disturbance:
    """External torque disturbance, per wheel channel i in (left, right)::

        tau_d_i(t) = constant_i + amplitude_i cos(omega_i t + phase_i)   [N m]

    ``Disturbance()`` is no disturbance; :meth:`paper_constant` and
    :meth:`paper_sinusoidal` are the paper's two cases.
    """

    constant: tuple[float, float] = declare((0.0, 0.0), "N.m", "constant disturbance", tunable=True)
    amplitude: tuple[float, float] = declare((0.0, 0.0), "N.m", "sinusoidal disturbance amplitude", tunable=True)
    omega: tuple[float, float] = declare((0.0, 0.0), "rad/s", "sinusoidal disturbance angular frequency",
                                         tunable=True)
    phase: tuple[float, float] = declare((0.0, 0.0), "rad", "sinusoidal disturbance phase", tunable=True)

    def __post_init__(self) -> None:
        for name in ("constant", "amplitude", "omega", "phase"):
            object.__setattr__(self, name, _checks.pair(f"disturbance.{name}", getattr(self, name)))

    @classmethod
    def paper_constant(cls) -> "Disturbance":
        """tau_d = (0.5, 2) N m."""
        return cls(constant=(0.5, 2.0))

    @classmethod
    def paper_sinusoidal(cls) -> "Disturbance":
        """tau_d = (2 cos 2t, 2 sin 2t) N m."""
        return cls(amplitude=(2.0, 2.0), omega=(2.0, 2.0), phase=(0.0, -0.5 * math.pi))

    def evaluate(self, t: float) -> tuple[float, float]:
        """Disturbance torques (left, right) at time t [s], in N m."""
        (c_l, c_r), (a_l, a_r) = self.constant, self.amplitude
        (w_l, w_r), (p_l, p_r) = self.omega, self.phase
        return (c_l + a_l * math.cos(w_l * t + p_l), c_r + a_r * math.cos(w_r * t + p_r))


@dataclass(frozen=True)
class PlantOptions:
    """Extra, off-by-default uncertainty and the integrator's resolution.

    Attributes:
        torque_limit: actuator saturation |tau_i| <= torque_limit [N m];
            ``inf`` (default) means none.
        wheel_friction: viscous friction per wheel, torque -b * wheel speed
            [N m s/rad]; 0 (default) means none.
        max_internal_step: longest RK4 sub-step [s], default 1e-3, at least
            1e-6 (finer is no more accurate here, only slower: 1e-300 would
            never finish a step); a communication step h is split into
            ceil(h / max_internal_step) equal sub-steps.
    """

    torque_limit: float = math.inf  # the FMU's torque_limit encodes "none" as 0 (robot_plant_fmu.py)
    wheel_friction: float = declare(0.0, "N.m.s/rad", "viscous friction per wheel (0: none)", min=0.0)
    max_internal_step: float = declare(1e-3, "s", "longest RK4 sub-step (at least 1 us)", min=1e-6)

    def __post_init__(self) -> None:
        object.__setattr__(self, "torque_limit", _checks.positive_or_inf("torque_limit", self.torque_limit))
        check_declared(self)


@dataclass
class RobotPlant:
    """The uncertain robot: state, parameters, disturbance, RK4 stepping.

    ``step(t, h, tau_l, tau_r)`` advances the state from t to t + h with the
    torques held constant over the step (zero-order hold) and the disturbance
    evaluated at every RK4 stage time.  It runs in the compiled kernel this process
    found (:func:`.robot_kernel.default`), or in Python where there is none; ``kernel``
    (``self.kernel``) says which.
    """

    params: RobotParams = field(default_factory=RobotParams)
    disturbance: Disturbance = field(default_factory=Disturbance)
    options: PlantOptions = field(default_factory=PlantOptions)
    initial_state: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        state = tuple(self.initial_state)
        if len(state) != 5:
            raise ValueError(f"parameter 'initial_state' must have 5 entries {STATE_NAMES}, got {len(state)}")
        self.initial_state = tuple(_checks.finite(f"initial_state.{n}", s) for n, s in zip(STATE_NAMES, state))
        p = self.params
        # Constants of the hot path, precomputed once.
        self._inv_rm = 1.0 / (p.r * p.m)
        self._R_over_rI = p.R / (p.r * p.I)
        self._md_over_I = p.m * p.d / p.I
        self._d = p.d
        self._b_over_r = self.options.wheel_friction / p.r
        self._R = p.R
        self._tau_max = self.options.torque_limit
        self.kernel = robot_kernel.default()
        self._compiled = None if self.kernel is None else robot_kernel.CompiledPlantStep(self.kernel, {
            "inv_rm": self._inv_rm, "R_over_rI": self._R_over_rI, "md_over_I": self._md_over_I, "d": self._d,
            "b_over_r": self._b_over_r, "R": self._R, "tau_max": self._tau_max})
        self._compiled_disturbance = None  # the disturbance the kernel was last given
        self.reset()

    def __getstate__(self) -> dict:
        # A copy or an unpickled plant is compiled, or not, as this one is, with its own process's library
        return {"compiled": self.kernel is not None,
                **{name: getattr(self, name) for name in ("params", "disturbance", "options", "initial_state",
                                                          "state")}}

    def __setstate__(self, saved: dict) -> None:
        saved = dict(saved)
        state, compiled = saved.pop("state"), saved.pop("compiled")
        self.__dict__.update(saved)
        self.__post_init__()
        if not compiled:
            self.kernel = self._compiled = None
        self.state = state

    def reset(self) -> None:
        """Back to the initial state."""
        self.state = self.initial_state

    def change_params(self, params: RobotParams) -> None:
        """New physical parameters from now on (a payload picked up: mass and inertia), the state kept; the
        constants of the hot path and the kernel's copy of them are made again, as at construction."""
        state, compiled = self.state, self.kernel is not None
        self.params = params
        self.__post_init__()
        if not compiled:
            self.kernel = self._compiled = None
        self.state = state

    def applied_torque(self, tau_l: float, tau_r: float) -> tuple[float, float]:
        """Actuator torques after saturation (identity when there is no limit)."""
        lim = self._tau_max
        return (min(max(tau_l, -lim), lim), min(max(tau_r, -lim), lim))

    def derivative(self, t: float, state, tau_l: float, tau_r: float) -> tuple[float, ...]:
        """Time derivative of the state for applied (saturated) torques at time t."""
        _, _, theta, v, w = state
        d_l, d_r = self.disturbance.evaluate(t)
        b_r = self._b_over_r
        net_l = tau_l - d_l - b_r * (v - self._R * w)
        net_r = tau_r - d_r - b_r * (v + self._R * w)
        return (v * math.cos(theta), v * math.sin(theta), w,
                self._d * w * w + (net_l + net_r) * self._inv_rm,
                (net_r - net_l) * self._R_over_rI - self._md_over_I * v * w)

    def step(self, t: float, h: float, tau_l: float, tau_r: float) -> tuple[float, ...]:
        """Advance from t to t + h [s] with torques (tau_l, tau_r) [N m] held; return the new state."""
        n_sub = max(1, math.ceil(h / self.options.max_internal_step - 1e-9))
        dt = h / n_sub
        compiled = self._compiled
        if compiled is not None and n_sub < 1 << 53:  # the kernel counts sub-steps in a double
            if self.disturbance is not self._compiled_disturbance:
                compiled.set_disturbance(self.disturbance)
                self._compiled_disturbance = self.disturbance
            s = compiled(self.state, t, dt, n_sub, tau_l, tau_r)
            if s is not None:
                self.state = s
                return s
        tau_l, tau_r = self.applied_torque(tau_l, tau_r)
        f = self.derivative
        s = self.state
        for i in range(n_sub):
            ts = t + i * dt
            k1 = f(ts, s, tau_l, tau_r)
            k2 = f(ts + 0.5 * dt, tuple(a + 0.5 * dt * b for a, b in zip(s, k1)), tau_l, tau_r)
            k3 = f(ts + 0.5 * dt, tuple(a + 0.5 * dt * b for a, b in zip(s, k2)), tau_l, tau_r)
            k4 = f(ts + dt, tuple(a + dt * b for a, b in zip(s, k3)), tau_l, tau_r)
            s = tuple(a + dt / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                      for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4))
        self.state = s
        return s
