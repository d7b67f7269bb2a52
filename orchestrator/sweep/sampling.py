"""Sampling plans for sweeps: Latin hypercube, plain random and full grids (pure numpy, no FMI).

A plan is a list of :class:`Dimension` objects, one per entry of the sweep
file's ``[parameters]`` table.  :func:`sample_cases` turns them into one dict
per case mapping every target ``"component.variable"`` (and the auxiliary
columns of compound dimensions, such as a ring's radius and angle) to its
value.  The same plan and seed give the same cases on every machine.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from statistics import NormalDist
from typing import Any, Sequence

import numpy as np

from ..errors import InputError

METHODS = ("lhs", "random", "grid")
KINDS = ("uniform", "loguniform", "normal", "integers", "values", "linspace", "ring")
_U_EPS = 1e-12  # keeps the normal inverse CDF finite at u = 0


@dataclass(frozen=True)
class Dimension:
    """One sampled entry.

    ``kind`` is one of :data:`KINDS`; ``args`` its numbers (or values);
    ``targets`` the scenario variables it sets: for scalar kinds the entry's
    own and those of its ``also`` list, all to the same value (or an ``also``
    table's, each the value times its factor); (x, y) or (x, y, heading) for
    ``ring``, whose ``args`` are (centre x, centre y, radius low, radius high)
    and whose heading is uniform in ``heading``.  ``name`` is the entry's key
    in the file.
    """
    name: str
    kind: str
    args: tuple
    targets: tuple[str, ...]
    #: per target, the factor its value is the entry's value times (an ``also`` table); empty: all 1
    factors: tuple[float, ...] = ()
    #: a ring's heading range [rad], low and high (default the whole turn, [-pi, pi))
    heading: tuple[float, float] = (-math.pi, math.pi)

    @property
    def width(self) -> int:
        """How many unit-interval coordinates one sample of this dimension uses."""
        return (3 if len(self.targets) == 3 else 2) if self.kind == "ring" else 1

    def columns(self) -> list[str]:
        """Summary columns this dimension fills (targets first, then auxiliary draws)."""
        if self.kind == "ring":
            return [*self.targets, f"{self.name}.radius", f"{self.name}.angle"]
        return list(self.targets)

    def grid_values(self) -> list:
        if self.kind == "values":
            return list(self.args)
        if self.kind == "linspace":
            low, high, count = self.args
            return [float(v) for v in np.linspace(low, high, int(count))]
        if self.kind == "integers":
            low, high = self.args
            return list(range(int(low), int(high) + 1))
        raise InputError(f"parameter {self.name!r}: a grid needs values, linspace or integers, not {self.kind}")

    def from_unit(self, u: Sequence[float]) -> dict[str, Any]:
        """Map unit-interval coordinates (``width`` of them) to this dimension's columns."""
        kind, a = self.kind, self.args
        if kind == "ring":
            return self._ring(u)
        if kind == "uniform":
            value = a[0] + (a[1] - a[0]) * u[0]
        elif kind == "loguniform":
            value = math.exp(math.log(a[0]) + (math.log(a[1]) - math.log(a[0])) * u[0])
        elif kind == "normal":
            value = NormalDist(a[0], a[1]).inv_cdf(min(max(u[0], _U_EPS), 1 - _U_EPS))
        elif kind == "integers":
            low, high = int(a[0]), int(a[1])
            value = min(high, low + int(u[0] * (high - low + 1)))
        elif kind in ("values", "linspace"):
            values = self.grid_values()
            value = values[min(len(values) - 1, int(u[0] * len(values)))]
        else:
            raise InputError(f"unknown distribution {kind!r}")
        return self.setting(value)

    def setting(self, value: Any) -> dict[str, Any]:
        """A scalar kind's value on every one of its targets (times the target's factor, where it has one)."""
        if not self.factors:
            return {target: value for target in self.targets}
        return {target: value if factor == 1 else value * factor for target, factor in zip(self.targets, self.factors)}

    def _ring(self, u: Sequence[float]) -> dict[str, Any]:
        cx, cy, r_low, r_high = self.args
        radius = r_low + (r_high - r_low) * u[0]
        angle = 2.0 * math.pi * u[1]
        out = {self.targets[0]: cx + radius * math.cos(angle), self.targets[1]: cy + radius * math.sin(angle)}
        if len(self.targets) == 3:
            low, high = self.heading
            out[self.targets[2]] = low + (high - low) * u[2]  # heading uniform in [low, high) (default [-pi, pi))
        out[f"{self.name}.radius"] = radius
        out[f"{self.name}.angle"] = angle
        return out


def unit_samples(width: int, samples: int, method: str, rng: np.random.Generator) -> np.ndarray:
    """``samples`` x ``width`` points in [0, 1): Latin hypercube (one point per stratum and axis) or random."""
    if method == "random":
        return rng.random((samples, width))
    if method == "lhs":
        out = np.empty((samples, width))
        for j in range(width):
            out[:, j] = (rng.permutation(samples) + rng.random(samples)) / samples
        return out
    raise InputError(f"unknown sampling method {method!r} (use {', '.join(METHODS)})")


def sample_cases(dimensions: Sequence[Dimension], method: str, samples: int | None, seed: int) -> list[dict]:
    """Every case of the plan, in case order: a dict of column -> value per case."""
    if method == "grid":
        axes = [d.grid_values() for d in dimensions]
        return [{k: v for d, value in zip(dimensions, combo) for k, v in d.setting(value).items()}
                for combo in itertools.product(*axes)]
    if samples is None or samples < 1:
        raise InputError("samples must be a positive integer")
    rng = np.random.Generator(np.random.PCG64(seed))
    width = sum(d.width for d in dimensions)
    unit = unit_samples(width, samples, method, rng)
    cases = []
    for row in unit:
        case, col = {}, 0
        for d in dimensions:
            case.update(d.from_unit(row[col:col + d.width]))
            col += d.width
        cases.append({k: _plain(v) for k, v in case.items()})
    return cases


def _plain(value: Any) -> Any:
    """numpy scalars to Python ones (TOML, JSON and FMI setters take plain values)."""
    return value.item() if isinstance(value, np.generic) else value
