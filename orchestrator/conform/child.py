"""One conformance check in a process of its own (``python -m asmc_cosim.orchestrator.conform.child PLAN``).

The plan (a JSON file written by the runner) names the check, the FMU, its extracted folder and the
stepping plan.  Every FMI call is appended to ``calls.jsonl`` as it returns, so the runner knows how far
a check got when the FMU crashes or hangs; the verdict goes to ``result.json`` at the end.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path


class CallLog(list):
    """The calls of a check, each also written to a file at once (it survives a crash of the FMU)."""

    def __init__(self, path: Path) -> None:
        super().__init__()
        self._file = open(path, "a", encoding="utf-8")

    def begin(self, text: str) -> None:
        """A call is about to be made (the last line, if the FMU never returns from it)."""
        self._file.write(json.dumps({"begin": text}) + "\n")
        self._file.flush()

    def append(self, call) -> None:
        super().append(call)
        self._file.write(json.dumps(call.as_dict()) + "\n")
        self._file.flush()


def run_check(plan: dict, calls: list) -> tuple[str, str, "str | None"]:
    """Run the check ``plan["check"]`` as the plan says, appending each FMI call to ``calls``; return
    (verdict, what the FMU did, whose obligation the finding breaks when it is not the check's).  Shared by
    the child process and the runner's in-process mode."""
    from fmpy import read_model_description

    from .checks import UNDEFINED, CHECKS_BY_ID, Context, InputTable, NonFiniteOutput, NotApplicable, Outcome, Violation
    check = CHECKS_BY_ID[plan["check"]]
    try:
        md = read_model_description(plan["fmu"], validate=False)
        ctx = Context(md, plan["unzip_dir"], InputTable(md, Path(plan["inputs"]) if plan["inputs"] else None),
                      plan["start_time"], plan["step_size"], plan["steps"], Path(plan["fmu"]), calls=calls)
        outcome = check.run(ctx)
    except NotApplicable as reason:
        outcome = Outcome("not applicable", str(reason))
    except NonFiniteOutput as published:
        outcome = Outcome("fail", str(published), UNDEFINED)
    except Violation as violation:
        outcome = Outcome("fail", str(violation))
    except NotImplementedError as missing:
        outcome = Outcome("not applicable", f"the checker does not handle {missing}")
    except Exception as err:  # a defect of the checker, never of the FMU: said as such
        import traceback
        traceback.print_exc()
        outcome = Outcome("checker error", f"{type(err).__name__}: {err}")
    return outcome.verdict, outcome.observed, outcome.obligation


def main(plan_path: str) -> int:
    plan = json.loads(Path(plan_path).read_text())
    folder = Path(plan["folder"])
    verdict, observed, obligation = run_check(plan, CallLog(folder / "calls.jsonl"))
    (folder / "result.json").write_text(json.dumps({"verdict": verdict, "observed": observed,
                                                    "obligation": obligation}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
