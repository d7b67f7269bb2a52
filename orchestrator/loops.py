"""Algebraic loops: feedthrough outputs that depend on each other, solved at every communication point.

A loop is a strongly connected component of the connections' feedthrough dependencies
(:func:`.algorithms.algebraic_loops`): output ``a.y`` depends directly on input ``a.u``, which ``b.y``
feeds, which depends on ``b.u``, which ``a.y`` feeds.  No order of gets and sets makes such values
consistent; the master tears the loop at its connections and solves u = F(u), u the values the loop's
connections carry and F one evaluation (set every input of the loop from u, get every output).  Setting
inputs and getting outputs again at one communication point is what FMI allows between doSteps (FMI 2.0
section 4.2.4, FMI 3.0 Step Mode), so no FMU state is saved or restored.

- ``fixed-point``: Gauss-Seidel sweeps: each connection in turn, in the loop's dependency order, gets its
  source's output (with the inputs the sweep set before it) and sets its target, the value relaxed to
  v_old + w (v_new - v_old), w in (0, 1] (default 1, plain substitution); one evaluation per sweep; a sweep
  carries each value once around the loop, so the error shrinks by the loop's gain per iteration: it
  converges where the gain is below 1 (with w < 1, also for some above);
- ``newton``: u <- u - (J - I)^-1 (F(u) - u), J the finite-difference Jacobian of F (one evaluation per
  torn value and iteration, steps sqrt(eps) max(1, |u_j|)); converges quadratically near a regular root,
  whatever the loop's gain.

Converged when the change of every torn value over an iteration (fixed point: a sweep; Newton: |F(u) - u|)
is within tolerance max(1, |value|).  The first guess is the values the loop carried at the previous point
(Newton: the outputs read with the inputs as they are, at t0 their start values).  A loop that does not converge in ``max_iterations``, whose values become non-finite, or whose
Jacobian is singular stops the run (exit 1) naming the loop's connections, the residual, the value it is
largest at and the iterations: :class:`LoopNotConverged`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Optional, Sequence

import numpy as np

from .fmu import FmuError

#: The loop solvers (``[experiment] loop_solver``).
LOOP_SOLVERS = ("fixed-point", "newton")


@dataclass(frozen=True)
class LoopSettings:
    """How algebraic loops are solved: ``method`` (:data:`LOOP_SOLVERS`), ``tolerance`` on each torn value's
    residual relative to max(1, |value|) (default 1e-10), at most ``max_iterations`` (default 50),
    ``relaxation`` w of the fixed-point update (default 1.0; fixed-point only)."""

    method: str
    tolerance: float = 1e-10
    max_iterations: int = 50
    relaxation: float = 1.0

    def problem(self) -> Optional[str]:
        """What is wrong with these settings (as ``[experiment]`` keys), or None."""
        if self.method not in LOOP_SOLVERS:
            return f"loop_solver must be one of {', '.join(LOOP_SOLVERS)}, got {self.method!r}"
        if not _number(self.tolerance) or not 0 < self.tolerance < 1:
            return f"loop_tolerance must be a number in (0, 1), got {self.tolerance!r}"
        if isinstance(self.max_iterations, bool) or not isinstance(self.max_iterations, int) \
                or not 1 <= self.max_iterations <= 10_000:
            return f"loop_max_iterations must be a whole number from 1 to 10000, got {self.max_iterations!r}"
        if not _number(self.relaxation) or not 0 < self.relaxation <= 1:
            return f"loop_relaxation must be a number in (0, 1], got {self.relaxation!r}"
        if self.method == "newton" and self.relaxation != 1.0:
            return "loop_relaxation is a fixed-point setting (Newton takes full steps)"
        return None

    def described(self) -> dict:
        out = {"method": self.method, "tolerance": self.tolerance, "max_iterations": self.max_iterations}
        return {**out, "relaxation": self.relaxation} if self.method == "fixed-point" else out


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


class LoopNotConverged(RuntimeError):
    """An algebraic loop that the solver did not solve at a communication point: the run stops there."""


class LoopSolver:
    """Solves one loop at each communication point on the executor's Real buffer.

    ``slots``: the buffer slots of the torn values (each loop connection's); ``evaluate_gets(t)`` reads every
    output of the loop into its slot, ``evaluate_sets(t)`` sets every input of the loop from its slot (the
    executor's programs, statuses handled there); ``names``: each slot's connection, for messages."""

    def __init__(self, settings: LoopSettings, buffer: np.ndarray, slots: Sequence[int], names: Sequence[str],
                 connections: Sequence[str], run_gets: Callable[[float], None], run_sets: Callable[[float], None],
                 pairs: Sequence[tuple[Callable[[float], None], Callable[[float], None], int]] = ()) -> None:
        """``pairs``: per connection batch in the loop's dependency order, its get, its set and the number of
        its values (their slots are the next ones of ``slots``): a fixed-point sweep's calls."""
        self.settings, self.buffer, self.names = settings, buffer, list(names)
        self.label = " ; ".join(connections)  # the loop's connections, as messages name it
        self.slots = np.array(slots, dtype=np.intp)
        self.run_gets, self.run_sets = run_gets, run_sets
        self.pairs, start = [], 0
        for get, set_, count in pairs:
            self.pairs.append((get, set_, self.slots[start:start + count]))
            start += count
        self.iterations = 0         # in all, over the run (the metadata's count)
        self.evaluations = 0
        self.worst_iterations = 0   # at any one point

    def evaluate(self, u: np.ndarray, t: float) -> np.ndarray:
        """F(u): the loop's inputs set from ``u``, its outputs read."""
        self.buffer[self.slots] = u
        self.run_sets(t)
        self.run_gets(t)
        self.evaluations += 1
        return self.buffer[self.slots].copy()

    def sweep(self, t: float) -> np.ndarray:
        """One Gauss-Seidel sweep (fixed point): the change of each torn value."""
        buffer, relaxation = self.buffer, self.settings.relaxation
        before = buffer[self.slots]
        for get, set_, slots in self.pairs:
            old = buffer[slots]
            get(t)
            if relaxation != 1.0:
                buffer[slots] = old + relaxation * (buffer[slots] - old)
            set_(t)
        self.evaluations += 1
        return buffer[self.slots] - before

    def solve(self, t: float) -> None:
        """The loop's values at ``t``: the buffer then holds them, and the inputs they feed are set.  Raises
        LoopNotConverged."""
        try:
            if self.settings.method == "fixed-point":
                self._solve_by_sweeps(t)
            else:
                self._solve_by_newton(t)
        except FmuError as err:  # an FMU refused an iterate (an input out of its range, say): say where
            raise FmuError(err.component, err.call, err.status, err.time,
                           f"{err.detail} (an iterate of the algebraic loop {self.label}, solved by "
                           f"{self.settings.method})") from None

    def _solve_by_newton(self, t: float) -> None:
        settings = self.settings
        self.run_gets(t)
        u = self.buffer[self.slots].copy()
        residual = np.full_like(u, math.inf)
        for iteration in range(1, settings.max_iterations + 1):
            value = self.evaluate(u, t)
            residual = value - u
            if not np.isfinite(residual).all():
                self._fail(t, iteration, residual, "its values are no longer finite", value)
            if (np.abs(residual) <= settings.tolerance * np.maximum(1.0, np.abs(value))).all():
                self._count(iteration)
                return
            u = u + self._newton_step(u, value, residual, t, iteration)
        self._fail(t, settings.max_iterations, residual, f"{settings.max_iterations} newton iterations did "
                                                         "not converge")

    def _solve_by_sweeps(self, t: float) -> None:
        settings = self.settings
        change = np.full(len(self.slots), math.inf)
        for iteration in range(1, settings.max_iterations + 1):
            change = self.sweep(t)
            values = self.buffer[self.slots]
            if not np.isfinite(values).all():
                self._fail(t, iteration, change, "its values are no longer finite", values)
            if (np.abs(change) <= settings.tolerance * np.maximum(1.0, np.abs(values))).all():
                self._count(iteration)
                return
        self._fail(t, settings.max_iterations, change, f"{settings.max_iterations} fixed-point iterations did "
                                                       "not converge")

    def _newton_step(self, u: np.ndarray, value: np.ndarray, residual: np.ndarray, t: float,
                     iteration: int) -> np.ndarray:
        """-(J - I)^-1 r, with J by forward differences of F."""
        n = len(u)
        jacobian = np.empty((n, n))
        for j in range(n):
            delta = math.sqrt(np.finfo(float).eps) * max(1.0, abs(u[j]))
            shifted = u.copy()
            shifted[j] += delta
            jacobian[:, j] = (self.evaluate(shifted, t) - value) / delta
        try:
            step = np.linalg.solve(jacobian - np.eye(n), -residual)
        except np.linalg.LinAlgError:
            self._fail(t, iteration, residual, "its Jacobian J - I is singular (no unique solution near "
                                               "these values)")
        if not np.isfinite(step).all():
            self._fail(t, iteration, residual, "the Newton step is not finite")
        return step

    def _count(self, iterations: int) -> None:
        self.iterations += iterations
        self.worst_iterations = max(self.worst_iterations, iterations)

    def _fail(self, t: float, iterations: int, residual: np.ndarray, why: str,
              values: Optional[np.ndarray] = None) -> None:
        loop = f"algebraic loop {self.label} not solved at t = {t:.9g} s"
        if values is not None:  # where a value first stopped being finite: the connection that carried it
            bad = int(np.flatnonzero(~np.isfinite(values))[0])
            raise LoopNotConverged(f"{loop}: {why}: {self.names[bad]} carries {float(values[bad])!r} after "
                                   f"{iterations} iteration(s); the run stops at this step")
        magnitude = np.where(np.isfinite(residual), np.abs(residual), math.inf)
        worst = int(np.argmax(magnitude))
        raise LoopNotConverged(
            f"{loop}: {why} (after {iterations} iteration(s) the largest residual is {float(residual[worst]):.3g} "
            f"at {self.names[worst]}; tolerance {self.settings.tolerance:g}); the run stops at this step")
