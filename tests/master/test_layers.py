"""The layers of docs/architecture.md hold: no import cycle among the project's modules, the master
core imports nothing robot-specific, and no private name crosses a module boundary."""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("orchestrator", "fmus")
#: The generic master: knows FMUs, variables and scenarios, nothing about robots.
CORE = {f"asmc_cosim.orchestrator.{name}" for name in (
    "scenario", "builder", "fmu", "algorithms", "executor", "observers", "execution", "manipulators", "provenance",
    "heartbeat", "errors", "stop_signals", "extras", "realtime", "step_loop", "programs", "fmi", "fmi.types",
    "fmi.binding", "fmi.model_exchange", "loops", "step_control")}
#: Outside the core, what it may use: compiling and caching a C library (its step loop's), the time grid and
#: the results' indexing (each one rule with the direct simulator), nothing robot-specific.
GENERIC = {"asmc_cosim.fmus.native", "asmc_cosim.fmus.time_grid", "asmc_cosim.fmus.signals"}


def _modules() -> dict[str, Path]:
    found = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            found[".".join(("asmc_cosim", *(parts[:-1] if parts[-1] == "__init__" else parts)))] = path
    return found


MODULES = _modules()


def _imports(name: str) -> list[tuple[str, list[str], str]]:
    """(imported project module, names taken from it, the name it is bound to when the module itself
    is imported) for every import statement, at any depth."""
    path = MODULES[name]
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    result = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            result += [(alias.name, [], alias.asname or "") for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package.split(".")[: len(package.split(".")) - node.level + 1] if node.level else []
            target = ".".join(base + ([node.module] if node.module else []))
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                result.append((sub, [], alias.asname or alias.name) if sub in MODULES else (target, [alias.name], ""))
    return [(_owner(t), names, bound) for t, names, bound in result if _owner(t)]


def _owner(target: str) -> str:
    while target and target not in MODULES:
        target = target.rpartition(".")[0]
    return target


GRAPH = {name: {t for t, _, _ in _imports(name) if t != name} for name in MODULES}


def test_the_import_graph_is_seen_whole():
    assert len(MODULES) > 40 and "asmc_cosim.orchestrator.execution" in GRAPH
    assert "asmc_cosim.orchestrator.executor" in GRAPH["asmc_cosim.orchestrator.execution"]  # real edges are found


def test_no_import_cycle_among_the_project_modules():
    order, state = [], {}

    def visit(node, path):
        if state.get(node) == "done":
            return
        assert state.get(node) != "active", "import cycle: " + " -> ".join(path[path.index(node):] + [node])
        state[node] = "active"
        for target in sorted(GRAPH[node]):
            visit(target, path + [node])
        state[node] = "done"
        order.append(node)

    for name in sorted(GRAPH):
        visit(name, [])
    assert len(order) == len(GRAPH)


def test_the_master_core_imports_nothing_robot_specific():
    for name in sorted(CORE):
        outside = sorted(t for t in GRAPH[name] if t not in CORE | GENERIC)
        assert not outside, f"{name} imports {outside}: the core may import only the core (and {sorted(GENERIC)})"


def test_the_fmus_never_import_the_master():
    for name in MODULES:
        if name.startswith("asmc_cosim.fmus"):
            assert not [t for t in GRAPH[name] if t.startswith("asmc_cosim.orchestrator")], name


def test_no_private_name_is_imported_across_modules():
    crossings = []
    for name in MODULES:
        imports = _imports(name)
        for target, names, _ in imports:
            for taken in names:
                if taken.startswith("_"):
                    crossings.append(f"{name}: from {target} import {taken}")
        bound = {alias: target for target, _, alias in imports if alias}
        for node in ast.walk(ast.parse(MODULES[name].read_text())):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in bound
                    and node.attr.startswith("_") and not node.attr.startswith("__")):
                crossings.append(f"{name}: {node.value.id}.{node.attr} ({bound[node.value.id]})")
    assert not crossings, crossings
