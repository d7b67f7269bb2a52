"""Master algorithms: the order in which values are exchanged at a communication point.

At every communication point t_k the master exchanges values along the
connections, then every FMU steps over [t_k, t_k + h].

- ``gauss-seidel``: connections are processed in dependency order.  An output
  that depends directly on inputs (feedthrough, from the modelDescription's
  ``dependencies``; a missing attribute means "all inputs") is read only after
  those inputs were set at t_k.  So a sampled controller sees the plant's
  state at t_k, and its torque is held over the step.
- ``jacobi``: every output is read first, then every input is set.  A
  feedthrough output therefore reaches its consumer one step late, a
  first-order error in h.  The first exchange (t0) is in dependency order,
  so that the run starts from consistent values, as after initialisation
  mode; this is what Ecos does.

A cycle of feedthrough dependencies is an algebraic loop.  It is refused unless
``[experiment] loop_solver`` is set; then each loop (a strongly connected
component of the dependencies) is solved at every communication point, in
the exchange's dependency order, by :mod:`.loops`.
"""
from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from typing import Callable, Optional, Sequence

from .fmi import NUMERIC_KINDS
from .scenario import Connection, Scenario, ScenarioError, element_names, movable, value_count


def feedthrough_inputs(model_description) -> dict[str, set[str]]:
    """For each output: the names of the inputs it depends on directly."""
    inputs = {v.name for v in model_description.modelVariables if v.causality == "input"}
    result = {v.name: set(inputs) for v in model_description.modelVariables if v.causality == "output"}
    for unknown in model_description.outputs:
        if unknown.dependencies is not None:
            result[unknown.variable.name] = {d.name for d in unknown.dependencies if d.name in inputs}
    return result


def _dependencies(scenario: Scenario) -> dict[Connection, list[Connection]]:
    """For each connection, the connections it depends on: c depends on c' when c reads an output whose value
    depends directly on the input c' sets."""
    deps = {name: feedthrough_inputs(c.archive.model_description) for name, c in scenario.components.items()}
    feeding = {(c.dst, c.dst_var): c for c in scenario.connections}
    return {c: [feeding[(c.src, i)] for i in sorted(deps[c.src].get(c.src_var, ())) if (c.src, i) in feeding]
            for c in scenario.connections}


def dependency_blocks(scenario: Scenario) -> list[list[Connection]]:
    """The strongly connected components of the connections' dependencies (Tarjan's algorithm), each after
    every block it depends on; a block of more than one connection, or of one that depends on itself, is an
    algebraic loop (:func:`is_loop`)."""
    after = _dependencies(scenario)
    index: dict[Connection, int] = {}
    low: dict[Connection, int] = {}
    stack: list[Connection] = []
    on_stack: set[Connection] = set()
    blocks: list[list[Connection]] = []

    def visit(c: Connection) -> None:
        index[c] = low[c] = len(index)
        stack.append(c)
        on_stack.add(c)
        for before in after[c]:
            if before not in index:
                visit(before)
                low[c] = min(low[c], low[before])
            elif before in on_stack:
                low[c] = min(low[c], index[before])
        if low[c] == index[c]:  # c is the root of a block: what it depends on was emitted before
            block = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                block.append(member)
                if member == c:
                    break
            blocks.append(sorted(block, key=position.get))

    position = {c: i for i, c in enumerate(scenario.connections)}
    for c in scenario.connections:
        if c not in index:
            visit(c)
    return blocks


def _sweep_order(block: Sequence[Connection], after: dict[Connection, list[Connection]]) -> list[Connection]:
    """A loop's connections in an order where each comes after those it depends on, but for the one
    dependency that closes each cycle: a fixed-point sweep in this order carries every value on around the
    loop within the sweep (Gauss-Seidel), not one connection per iteration."""
    inside, order, seen = set(block), [], set()

    def visit(c: Connection) -> None:
        if c not in seen:
            seen.add(c)
            for before in after[c]:
                if before in inside:
                    visit(before)
            order.append(c)

    for c in block:
        visit(c)
    return order


def is_loop(block: Sequence[Connection], after: dict[Connection, list[Connection]]) -> bool:
    """Whether a block of :func:`dependency_blocks` is an algebraic loop (``after``: :func:`_dependencies`)."""
    return len(block) > 1 or block[0] in after[block[0]]


def algebraic_loops(scenario: Scenario) -> list[list[Connection]]:
    """The scenario's algebraic loops, each as its connections (in the scenario's order)."""
    after = _dependencies(scenario)
    return [block for block in dependency_blocks(scenario) if is_loop(block, after)]


def exchange_order(scenario: Scenario) -> list[Connection]:
    """Connections in an order where every feedthrough output is read after the inputs it depends on; with a
    loop solver, each algebraic loop's connections together, after what the loop depends on.  Without one,
    an algebraic loop is refused, naming it."""
    if scenario.experiment.loop is not None:
        return [c for block in dependency_blocks(scenario) for c in block]
    after = _dependencies(scenario)
    order, state = [], {}

    def visit(c: Connection, path: list[Connection]) -> None:
        if state.get(c) == "done":
            return
        if state.get(c) == "active":
            loop = path[path.index(c):]
            raise ScenarioError(f"{scenario.path or '<scenario>'}: algebraic loop of direct-feedthrough outputs: "
                                + " ; ".join(str(x) for x in loop) + f" (and back to {loop[0]}); to solve it at "
                                "every communication point, set [experiment] loop_solver = \"fixed-point\" or "
                                "\"newton\"")
        state[c] = "active"
        for before in after[c]:
            visit(before, path + [c])
        state[c] = "done"
        order.append(c)

    for c in scenario.connections:
        visit(c, [])
    return order


def batches(order: list[Connection]) -> list[tuple[str, str, list[Connection]]]:
    """Group consecutive connections with the same (source, target) so each group is one get and one set.

    A connection may move ahead of others when nothing it depends on is still
    pending; the dependency order is preserved.
    """
    pending = list(order)
    position = {c: i for i, c in enumerate(order)}
    needs = defaultdict(set)
    for i, c in enumerate(order):
        for earlier in order[:i]:
            if earlier.dst == c.src:
                needs[c].add(earlier)
    done: set = set()
    groups: list[tuple[str, str, list[Connection]]] = []
    while pending:
        first = pending[0]
        group = [c for c in pending if (c.src, c.dst) == (first.src, first.dst) and needs[c] <= done | {first}]
        group.sort(key=position.get)
        groups.append((first.src, first.dst, group))
        done.update(group)
        pending = [c for c in pending if c not in done]
    return groups


# --- the exchange plan -----------------------------------------------------------------------------
#: Types the exchange moves (:data:`.fmi.NUMERIC_KINDS`, Real first); an Enumeration travels as the integer
#: its FMI version sets it as (FMI 2.0: Integer, FMI 3.0: Int64).
KINDS = tuple(k for k in NUMERIC_KINDS if not k.startswith("Enumeration"))
_AS = {"Enumeration": "Integer", "Enumeration (Int64)": "Int64"}


@dataclass(frozen=True)
class Transfer:
    """One get or set of ``variables`` of ``component``, whose values occupy ``buffer[kind][slot:slot + n]``."""

    op: str                           # "get" or "set"
    component: str
    kind: str                         # one of KINDS
    variables: tuple[str, ...]
    slot: int
    connections: tuple[str, ...] = ()  # for a set: the connections it completes ("a.y -> b.u")
    counts: tuple[int, ...] = ()       # values per variable (an array: its elements); () all scalars

    @property
    def values(self) -> int:
        """How many values the transfer moves: slots ``slot`` to ``slot + values``."""
        return sum(self.counts) if self.counts else len(self.variables)


@dataclass(frozen=True)
class ExchangePlan:
    """What the executor does at every communication point, and where each value lives.

    ``first`` is the exchange at t0 (dependency order whatever the algorithm: a
    consistent start); ``later`` the exchange at every later point (Jacobi: every
    get, then every set); ``record_after`` the gets of recorded values that the
    exchange does not read, done after it.  ``layout[kind]`` names the
    (component, variable) of each buffer slot; ``record`` gives each recorded
    column's (kind, slot) (an array's elements are consecutive slots, one column each).  ``steps`` is the order in which components step.
    """

    first: tuple[Transfer, ...]
    later: tuple[Transfer, ...]
    record_after: tuple[Transfer, ...]
    layout: dict[str, tuple[tuple[str, str], ...]]
    record: tuple[tuple[str, int], ...]
    steps: tuple[str, ...]
    loops: tuple["LoopPlan", ...] = ()  # algebraic loops, solved between the transfers of first (= later)


@dataclass(frozen=True)
class LoopPlan:
    """An algebraic loop in the exchange: solved (:mod:`.loops`) once ``at`` transfers of the exchange are
    made.  ``gets`` read every output the loop's connections carry into the Real buffer's ``slots`` (one per
    value), ``sets`` set every input they feed from there; ``names``: each slot's connection."""

    connections: tuple[str, ...]
    gets: tuple[Transfer, ...]
    sets: tuple[Transfer, ...]
    slots: tuple[int, ...]
    names: tuple[str, ...]
    at: int


def component_order(scenario: Scenario) -> Optional[list[str]]:
    """Components ordered so that each feedthrough component is read after all that feed it; None on a cycle."""
    feeders = {name: set() for name in scenario.components}
    for c in scenario.connections:
        feeders[c.dst].add(c.src)
    needs = {}
    for name, comp in scenario.components.items():
        has_feedthrough = any(feedthrough_inputs(comp.archive.model_description).values())
        needs[name] = feeders[name] if has_feedthrough else set()
    order, done = [], set()
    while len(order) < len(needs):
        ready = [n for n in scenario.components if n not in done and needs[n] <= done]
        if not ready:
            return None
        order.extend(ready)
        done.update(ready)
    return order


class _Layout:
    """Buffer slots per kind, handed out in order."""

    def __init__(self) -> None:
        self.slots: dict[str, list[tuple[str, str]]] = {kind: [] for kind in KINDS}

    def take(self, kind: str, component: str, variables, names: Callable[[str, str], list[str]]) -> int:
        """Slots for ``variables`` of ``component`` (an array: one per element, named by ``names``)."""
        start = len(self.slots[kind])
        self.slots[kind].extend((component, element) for v in variables for element in names(component, v))
        return start


def exchange_plan(scenario: Scenario, kind_of: Callable[[str, str], str]) -> ExchangePlan:
    """The scenario's exchange plan; ``kind_of(component, variable)`` gives the variable's type.

    When the components can be ordered (no cycle through feedthrough
    components), each component's exchanged and recorded Real outputs are read
    by one get per kind, in component order, and every set reads its slice of
    that segment.  Otherwise each (source, target) batch of
    :func:`exchange_order` is one get and one set, and everything recorded is
    read after the exchange.
    """
    maker = _PlanMaker(scenario, kind_of)
    if scenario.experiment.loop is not None:
        blocks = dependency_blocks(scenario)
        after = _dependencies(scenario)
        if any(is_loop(block, after) for block in blocks):
            return maker.looped(blocks, after)
    order = component_order(scenario)
    gets_sets = maker.ordered(order) if order is not None else maker.batched()
    first = tuple(t for get, sets in gets_sets for t in (get, *sets))
    if scenario.experiment.algorithm == "jacobi":
        later = tuple(get for get, _ in gets_sets) + tuple(s for _, sets in gets_sets for s in sets)
    else:
        later = first
    record_after = maker.record_after(order is not None)
    # one recorded column per value: an array's elements from its first slot on
    record = tuple((k, slot + i) for key in maker.recorded for k, slot in [maker.in_exchange[key]]
                   for i in range(value_count(maker.variable(*key))))
    return ExchangePlan(first, later, tuple(record_after), {k: tuple(s) for k, s in maker.layout.slots.items()},
                        record, tuple(scenario.components))


class _PlanMaker:
    """What :func:`exchange_plan` builds its transfers from: the variables' kinds and value counts, the slot
    layout, the recorded numbers, and where the exchange already reads each (component, variable)."""

    def __init__(self, scenario: Scenario, kind_of: Callable[[str, str], str]) -> None:
        self.scenario, self.kind_of = scenario, kind_of
        self.layout = _Layout()
        # the numbers recorded (a String or Binary is read apart from the plan: execution.TextReader)
        self.recorded = [(comp, v) for comp, v in scenario.record if movable(self.variable(comp, v))]
        self.in_exchange: dict[tuple[str, str], tuple[str, int]] = {}

    def kind(self, component: str, variable: str) -> str:
        k = self.kind_of(component, variable)
        return _AS.get(k, k)

    def variable(self, component: str, name: str):
        return self.scenario.components[component].archive.variables[name]

    def names(self, component: str, name: str) -> list[str]:
        return element_names(name, self.variable(component, name))

    def transfer(self, op: str, component: str, k: str, variables, slot: int, connections=()) -> Transfer:
        counts = tuple(value_count(self.variable(component, v)) for v in variables)
        return Transfer(op, component, k, tuple(variables), slot, tuple(connections),
                        counts if any(c != 1 for c in counts) else ())

    def ordered(self, order: Sequence[str]) -> list[tuple[Transfer, list[Transfer]]]:
        """One get per (component, kind) in component order, the recorded Real outputs riding along, each
        with the sets that read their slice of it."""
        scenario = self.scenario
        outputs = {name: {v.name for v in c.archive.variables.values() if v.causality == "output"}
                   for name, c in scenario.components.items()}
        gets_sets = []
        for name in order:
            targets: dict[str, list[Connection]] = {}
            for c in scenario.connections:
                if c.src == name:
                    targets.setdefault(c.dst, []).append(c)
            for k in KINDS:
                segment: list[str] = []
                sets = []
                for dst, conns in targets.items():
                    typed = [c for c in conns if self.kind(name, c.src_var) == k]
                    if typed:
                        sets.append((dst, len(segment), typed))
                        segment.extend(c.src_var for c in typed)
                if k == "Real":  # recorded Real outputs ride along in the same get
                    segment.extend(v for comp, v in self.recorded if comp == name and v in outputs[name]
                                   and self.kind(name, v) == "Real" and v not in segment)
                if segment:
                    gets_sets.append(self._segment(name, k, segment, sets))
        return gets_sets

    def _segment(self, name: str, k: str, segment: list[str], sets: list) -> tuple[Transfer, list[Transfer]]:
        offsets = [0]  # the first slot of each variable of the segment, relative to its start
        for v in segment:
            offsets.append(offsets[-1] + value_count(self.variable(name, v)))
        start = self.layout.take(k, name, segment, self.names)
        for position, v in enumerate(segment):
            self.in_exchange.setdefault((name, v), (k, start + offsets[position]))
        get = self.transfer("get", name, k, segment, start)
        return get, [self.transfer("set", dst, k, [c.dst_var for c in typed], start + offsets[position],
                                   [str(c) for c in typed]) for dst, position, typed in sets]

    def batched(self, order: Optional[Sequence[Connection]] = None) -> list[tuple[Transfer, list[Transfer]]]:
        """One get and one set per (source, target) batch of ``order`` (default :func:`exchange_order`) and kind."""
        gets_sets = []
        for src, dst, group in batches(list(exchange_order(self.scenario) if order is None else order)):
            for k in KINDS:
                typed = [c for c in group if self.kind(src, c.src_var) == k]
                if typed:
                    start = self.layout.take(k, src, [c.src_var for c in typed], self.names)
                    gets_sets.append((self.transfer("get", src, k, [c.src_var for c in typed], start),
                                      [self.transfer("set", dst, k, [c.dst_var for c in typed], start,
                                                     [str(c) for c in typed])]))
        return gets_sets

    def looped(self, blocks: Sequence[Sequence[Connection]], after: dict[Connection, list[Connection]]) -> ExchangePlan:
        """The plan of a scenario with algebraic loops: the blocks in dependency order, each run of blocks
        that are no loop batched, each loop a :class:`LoopPlan` (Real values only); everything recorded is
        read after the exchange."""
        transfers: list[Transfer] = []
        loops: list[LoopPlan] = []
        pending: list[Connection] = []
        for block in [*blocks, None]:
            if block is not None and not is_loop(block, after):
                pending.extend(block)
                continue
            transfers.extend(t for get, sets in self.batched(pending) for t in (get, *sets))
            pending = []
            if block is not None:
                loops.append(self._loop(block, _sweep_order(block, after), len(transfers)))
        record_after = self.record_after(False)
        record = tuple((k, slot + i) for key in self.recorded for k, slot in [self.in_exchange[key]]
                       for i in range(value_count(self.variable(*key))))
        return ExchangePlan(tuple(transfers), tuple(transfers), tuple(record_after),
                            {k: tuple(s) for k, s in self.layout.slots.items()}, record,
                            tuple(self.scenario.components), tuple(loops))

    def _loop(self, block: Sequence[Connection], sweep: Sequence[Connection], at: int) -> LoopPlan:
        """``block`` in the scenario's order (how messages name the loop), ``sweep`` in the order of its transfers."""
        for c in block:
            if self.kind(c.src, c.src_var) != "Real":
                raise ScenarioError(f"{self.scenario.path or '<scenario>'}: algebraic loop through {c}, a "
                                    f"{self.kind(c.src, c.src_var)} connection: the loop solver iterates Real "
                                    "(Float64) values only")
        gets, sets, slots, names = [], [], [], []
        for get, (set_,) in self.batched(sweep):
            gets.append(get)
            sets.append(set_)
            slots.extend(range(get.slot, get.slot + get.values))
            names.extend(connection for connection, count in zip(set_.connections, set_.counts or
                                                                  (1,) * len(set_.connections))
                         for _ in range(count))
        return LoopPlan(tuple(str(c) for c in block), tuple(gets), tuple(sets), tuple(slots), tuple(names), at)

    def record_after(self, ordered: bool) -> list[Transfer]:
        """Everything recorded that the exchange does not read (with no order: everything recorded): one get
        per (component, kind), after the exchange."""
        pending: dict[tuple[str, str], list[str]] = {}
        for comp, v in self.recorded:
            if (comp, v) not in self.in_exchange or not ordered:
                pending.setdefault((comp, self.kind(comp, v)), []).append(v)
        gets = []
        for (comp, k), variables in pending.items():
            start = self.layout.take(k, comp, variables, self.names)
            gets.append(self.transfer("get", comp, k, variables, start))
            for v in variables:
                self.in_exchange[(comp, v)] = (k, start)
                start += value_count(self.variable(comp, v))
        return gets
