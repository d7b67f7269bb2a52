"""Issue 37: no function of the project's code is longer than MAX_LINES, so that each reads as one step
(the run's lifecycle, the parser, the exchange plan and the sweep engine were split to get there).  No
exception is needed today; one that is would be named here with why."""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
MAX_LINES = 80
#: "path:function" -> why it may be longer (none today).
EXCEPTIONS: dict[str, str] = {}


def _functions():
    for package in ("orchestrator", "fmus"):
        for path in sorted((ROOT / package).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    yield f"{path.relative_to(ROOT)}:{node.name}", node.end_lineno - node.lineno + 1


def test_the_functions_are_seen():
    found = dict(_functions())
    assert len(found) > 500 and "orchestrator/execution.py:run" in found


def test_no_function_is_longer_than_80_lines():
    too_long = {name: lines for name, lines in _functions() if lines > MAX_LINES and name not in EXCEPTIONS}
    assert not too_long, f"longer than {MAX_LINES} lines (split it, or name it in EXCEPTIONS with why): {too_long}"
