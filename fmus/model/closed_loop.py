"""Direct closed-loop simulator (no FMI): the reference the co-simulation is checked against.

Sampled-data semantics, exactly those of a Gauss-Seidel co-simulation at a
fixed communication step h: at every t_k = t_start + k h (an integer step
counter, so no drift) the reference and the plant state are sampled, the
controller computes the torques from them, the torques are held over
[t_k, t_k + h] while the plant integrates, and the controller then adapts over
the same interval.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Mapping, Optional, Sequence

import numpy as np

from ..signals import Signals
from ..time_grid import communication_steps, point_at_or_after
from .control import TrackingController
from .polar import wrap_angle
from .robot import Disturbance, RobotPlant

#: Recorded signals, in column order.  Units: m, rad, m/s, rad/s, N m; S in
#: (m/s, rad/s); g_hat in (m/s^2, rad/s^2); V dimensionless mix (see docs).
SIGNALS = ("x", "y", "theta", "v", "w",
           "x_r", "y_r", "theta_r", "v_r", "w_r",
           "rho_e", "phi_e", "theta_e", "position_error", "heading_error",
           "S1", "S2", "A22", "tau_l", "tau_r", "tau_d_l", "tau_d_r",
           "g_hat1", "g_hat2", "W_norm1", "W_norm2", "V", "guard_count")
#: Derived from the rows after the run: the mean accelerations over the step ending at each sample (0 at the
#: first), the plant FMU's outputs of the same names [m/s^2, rad/s^2].
DERIVED = ("vdot_mean", "wdot_mean")


@dataclass
class ClosedLoopResult(Signals):
    """Time series of a run: ``result["S1"]`` is one signal, ``result.time`` the sample times [s]."""

    time: np.ndarray
    signals: dict[str, np.ndarray] = field(default_factory=dict)
    completed: bool = True



class SimulationDiverged(RuntimeError):
    """A signal became NaN or infinite; ``partial`` holds every finite sample before it."""

    def __init__(self, time: float, step: int, signal: str, partial: ClosedLoopResult) -> None:
        super().__init__(f"simulation diverged at t = {time:.6g} s (step {step}): "
                         f"signal {signal!r} is not finite; {len(partial.time)} finite samples kept")
        self.time, self.step, self.signal, self.partial = time, step, signal, partial


def step_count(t_start: float, t_stop: float, step: float) -> int:
    """Number of steps of length ``step`` [s] from t_start to t_stop; it must be a whole number (the master's
    rule: :func:`~asmc_cosim.fmus.time_grid.communication_steps`)."""
    return communication_steps(t_start, t_stop, step, names=("t_start", "t_stop"))


@dataclass(frozen=True)
class ParameterChange:
    """A timed event of the direct simulator, as the master's ``[[events]]``: at the first sample at or after
    ``time`` [s] (one rule for both: :func:`~asmc_cosim.fmus.time_grid.point_at_or_after`), before that
    sample's control, the plant's physical parameters (:class:`.RobotParams` fields, e.g. ``{"m": 18.0}``) and
    the controller's (:class:`.ControllerParams` fields) named take new values, and the plant's disturbance
    the one given (None: it is kept)."""
    time: float
    plant: Mapping[str, float] = field(default_factory=dict)
    controller: Mapping[str, float] = field(default_factory=dict)
    disturbance: Optional[Disturbance] = None


def simulate(plant: RobotPlant, controller: TrackingController, reference,
             t_stop: float, step: float, t_start: float = 0.0,
             changes: Sequence[ParameterChange] = ()) -> ClosedLoopResult:
    """Run the sampled closed loop from t_start to t_stop [s] with communication step ``step`` [s].

    Plant and controller are reset first; ``changes`` are applied at their samples, and the parameters
    they changed are given back at the end.  Returns every signal of :data:`SIGNALS` at the n + 1 sample
    times.  Raises :class:`SimulationDiverged` at the first non-finite sample, carrying the finite part of
    the run.
    """
    n = step_count(t_start, t_stop, step)
    plant.reset()
    controller.reset()
    if not changes:
        return _run(plant, controller, reference, t_start, step, n, {})
    due: dict[int, list[ParameterChange]] = {}
    for change in sorted(changes, key=lambda c: c.time):
        due.setdefault(point_at_or_after(t_start, step, n, change.time), []).append(change)
    params = (plant.params, controller.params, plant.disturbance)
    try:
        return _run(plant, controller, reference, t_start, step, n, due)
    finally:
        plant.change_params(params[0])
        controller.params, plant.disturbance = params[1:]


def _apply(changes: list[ParameterChange], plant: RobotPlant, controller: TrackingController) -> None:
    for change in changes:
        if change.plant:
            plant.change_params(replace(plant.params, **change.plant))
        if change.controller:
            controller.params = replace(controller.params, **change.controller)
        if change.disturbance is not None:
            plant.disturbance = change.disturbance


def _run(plant: RobotPlant, controller: TrackingController, reference, t_start: float, step: float, n: int,
         due: dict[int, list[ParameterChange]]) -> ClosedLoopResult:
    rows = np.empty((n + 1, len(SIGNALS)))
    disturbance = plant.disturbance.evaluate
    for k in range(n + 1):
        t = t_start + k * step
        if due and k in due:
            _apply(due[k], plant, controller)
            disturbance = plant.disturbance.evaluate
        ref = reference.evaluate(t)
        x, y, theta, v, w = plant.state
        out = controller.compute(x, y, theta, v, w, *ref)
        st = out.surface
        d_l, d_r = disturbance(t)
        w1, w2 = controller.weight_norms()
        row = (x, y, theta, v, w, ref.x, ref.y, ref.theta, ref.v, ref.w,
               st.rho_e, st.phi_e, st.theta_e, math.hypot(x - ref.x, y - ref.y), wrap_angle(theta - ref.theta),
               st.S1, st.S2, st.A22, out.tau_l, out.tau_r, d_l, d_r,
               out.g_hat1, out.g_hat2, w1, w2, controller.lyapunov(out), controller.guard_count)
        if not math.isfinite(sum(row)):
            bad = next(name for name, value in zip(SIGNALS, row) if not math.isfinite(value))
            raise SimulationDiverged(t, k, bad, _result(t_start, step, rows[:k], completed=False))
        rows[k] = row
        if k < n:
            plant.step(t, step, out.tau_l, out.tau_r)
            if not controller.advance(out, step):
                raise SimulationDiverged(t, k, "WNN weight update", _result(t_start, step, rows[:k + 1], completed=False))
    return _result(t_start, step, rows, completed=True)


def _result(t_start: float, step: float, rows: np.ndarray, completed: bool) -> ClosedLoopResult:
    time = t_start + np.arange(len(rows)) * step
    signals = {name: rows[:, i].copy() for i, name in enumerate(SIGNALS)}
    for name, velocity in zip(DERIVED, ("v", "w")):  # as the plant FMU outputs them
        mean = np.zeros(len(rows))
        mean[1:] = (signals[velocity][1:] - signals[velocity][:-1]) / step
        signals[name] = mean
    return ClosedLoopResult(time, signals, completed)
