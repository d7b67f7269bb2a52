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

A cycle of feedthrough dependencies is an algebraic loop, which this master
rejects (it does not iterate).
"""
from __future__ import annotations

from collections import defaultdict

from .scenario import Connection, Scenario, ScenarioError


def feedthrough_inputs(model_description) -> dict[str, set[str]]:
    """For each output: the names of the inputs it depends on directly."""
    inputs = {v.name for v in model_description.modelVariables if v.causality == "input"}
    result = {v.name: set(inputs) for v in model_description.modelVariables if v.causality == "output"}
    for unknown in model_description.outputs:
        if unknown.dependencies is not None:
            result[unknown.variable.name] = {d.name for d in unknown.dependencies if d.name in inputs}
    return result


def exchange_order(scenario: Scenario) -> list[Connection]:
    """Connections in an order where every feedthrough output is read after the inputs it depends on."""
    deps = {name: feedthrough_inputs(c.archive.model_description) for name, c in scenario.components.items()}
    feeding = {(c.dst, c.dst_var): c for c in scenario.connections}
    # c depends on c' when c reads an output whose value depends on the input c' sets.
    after = {c: [feeding[(c.src, i)] for i in sorted(deps[c.src].get(c.src_var, ())) if (c.src, i) in feeding]
             for c in scenario.connections}
    order, state = [], {}

    def visit(c: Connection, path: list[Connection]) -> None:
        if state.get(c) == "done":
            return
        if state.get(c) == "active":
            loop = path[path.index(c):] + [c]
            raise ScenarioError(f"{scenario.path or '<scenario>'}: algebraic loop of direct-feedthrough outputs: "
                                + " ; ".join(str(x) for x in loop))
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
