"""Two revisions side by side in one run: the paper scenario's wall time, co-simulated and direct.

    python benchmarks/bench_revisions.py BEFORE [--after REV] [--repeat 5] [--stop 20]

It also times the command line's start-up per side: ``asmc-cosim run --help`` and a one-step run as typed
(a supervised child), each in a fresh process.

BEFORE (and ``--after``, default: the working tree) is checked out in a temporary git worktree; each
measurement is a fresh process that imports that checkout's package instead of the installed one
(a ``sitecustomize`` strips the editable install's finder).  The two sides alternate, so the
machine's load falls on both alike; medians are quoted, with the ratio after / before.

``--sweep CASES`` also runs a Monte-Carlo sweep of CASES paper runs (mass and inertia sampled) on 1 and on
2 local Dask workers per side, alternating, and prints the busy-time runs per second (runs / the busiest
worker's summed run times: the cluster's start-up left out), issue 16's item 4.

A second figure that no load can disturb: ``--instructions`` also counts the instructions per
co-simulation step under valgrind's callgrind, between steps 200 and 1200 of one run (client requests
zero and dump the counts there; two runs of the same code agree within 0.02 %, where the difference of
two whole runs of different lengths varied by 15 %).  Needs gcc and valgrind's headers; about three
minutes per side.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

_SITECUSTOMIZE = '''
import os, sys
here = os.path.dirname(os.path.abspath(__file__))
sys.meta_path[:] = [f for f in sys.meta_path if "__editable__" not in (getattr(f, "__module__", "") or "")
                    and "__editable__" not in type(f).__module__]
sys.path_hooks[:] = [h for h in sys.path_hooks if "__editable__" not in (getattr(h, "__module__", "") or "")]
sys.path_importer_cache.clear()
if here not in sys.path:
    sys.path.insert(0, here)
'''

#: One measurement in a fresh process: argv = scenario, stop [s]; prints the two wall times as JSON.
_MEASURE = '''
import json, sys, time
from pathlib import Path
from asmc_cosim.fmus.model import simulate
from asmc_cosim.fmus.model.paper import paper_controller, paper_plant, paper_reference
from asmc_cosim.orchestrator.api import run_scenario
scenario, stop = Path(sys.argv[1]), float(sys.argv[2])
run_scenario(scenario, variant="asmc", stop=0.01, plots=False)  # the FMUs built and cached
start = time.perf_counter()
run_scenario(scenario, variant="asmc", stop=stop, plots=False)
cosim = time.perf_counter() - start
start = time.perf_counter()
simulate(paper_plant("constant"), paper_controller("asmc"), paper_reference(), stop, 1e-3)
print(json.dumps({"cosim": cosim, "direct": time.perf_counter() - start}))
'''

#: The instruction counts: a run of the paper scenario whose progress callback zeroes callgrind's counts
#: at step argv[3] and dumps them at step argv[4]; prints the steps counted.
_COUNTED_RUN = '''
import ctypes, sys
from pathlib import Path
from asmc_cosim.orchestrator.api import run_scenario
requests = ctypes.CDLL(sys.argv[2])
first, last = int(sys.argv[3]), int(sys.argv[4])
state = {}
def progress(k, n):
    if k >= first and "from" not in state:
        requests.zero_counts()
        state["from"] = k
    elif k >= last and "to" not in state:
        requests.dump_counts()
        state["to"] = k
        print(k - state["from"])
run_scenario(Path(sys.argv[1]), variant="asmc", stop=(last + 100) * 1e-3, plots=False, progress=progress)
'''

_CLIENT_REQUESTS = '''
#include <valgrind/callgrind.h>
void zero_counts(void) { CALLGRIND_ZERO_STATS; }
void dump_counts(void) { CALLGRIND_DUMP_STATS; }
'''


#: A command line in a fresh process, as typed (argv after the program's name).
_COMMAND = "import sys; from asmc_cosim.orchestrator.cli import main; sys.exit(main(sys.argv[1:]))"


class Side:
    """One revision: its package folder (imported instead of the installed one), in a worktree."""

    def __init__(self, name: str, rev: str | None, tmp: Path) -> None:
        self.name, self.rev = name, rev
        self.path = tmp / name
        (self.path / "asmc_cosim").mkdir(parents=True)
        if rev is None:
            checkout = ROOT
        else:
            checkout = tmp / f"{name}-checkout"
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(checkout), rev],
                           check=True)
            self.worktree = checkout
        self.scenario = str(checkout / "scenarios" / "paper-constant.toml")  # as that revision reads it
        for package in ("fmus", "orchestrator"):
            (self.path / "asmc_cosim" / package).symlink_to(checkout / package)
        (self.path / "sitecustomize.py").write_text(_SITECUSTOMIZE)
        self.env = {**os.environ, "PYTHONPATH": str(self.path), "PYTHONHASHSEED": "0"}

    def python(self, code: str, *args: str, prefix: tuple[str, ...] = ()) -> subprocess.CompletedProcess:
        done = subprocess.run([*prefix, sys.executable, "-c", code, *args], env=self.env, capture_output=True,
                              text=True)
        if done.returncode:
            sys.exit(f"bench_revisions: a measurement of {self.name} failed (exit {done.returncode}):\n{done.stderr}")
        return done

    def command_wall(self, *argv: str) -> float:
        """The wall time [s] of one ``asmc-cosim`` command in a fresh process: the CLI's start-up."""
        import time
        start = time.perf_counter()
        self.python(_COMMAND, *argv)
        return time.perf_counter() - start

    def instructions_per_step(self, scenario: str, first: int = 200, last: int = 1200) -> float:
        """Instructions per co-simulation step between steps ``first`` and ``last`` (callgrind)."""
        library = self.path / "libclient_requests.so"
        if not library.exists():
            source = self.path / "client_requests.c"
            source.write_text(_CLIENT_REQUESTS)
            subprocess.run(["gcc", "-O1", "-shared", "-fPIC", "-o", str(library), str(source)], check=True)
        counts = self.path / "callgrind.out"
        done = self.python(_COUNTED_RUN, scenario, str(library), str(first), str(last),
                           prefix=("valgrind", "--tool=callgrind", f"--callgrind-out-file={counts}"))
        steps = int(done.stdout.split()[-1])
        dumped = Path(f"{counts}.1").read_text()
        return int(re.search(r"^(?:summary|totals): (\d+)", dumped, re.M).group(1)) / steps

    def remove(self) -> None:
        if getattr(self, "worktree", None) is not None:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(self.worktree)], check=False)


#: One sweep in a fresh process: argv = scenario, cases, workers; prints the busy-time runs per second.
_SWEEP_MEASURE = '''
import json, sys, tempfile
from pathlib import Path
from asmc_cosim.orchestrator.sweep import parse_sweep, run_sweep
scenario, cases, workers = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
text = (f'[sweep]\\nname = "bench"\\nscenario = "{scenario}"\\nvariants = ["asmc"]\\nmethod = "lhs"\\n'
        f'samples = {cases}\\nseed = 1\\n[parameters]\\n"plant.m" = {{ uniform = [6.0, 18.0] }}\\n'
        '"plant.I" = { uniform = [1.0, 8.0] }\\n')
with tempfile.TemporaryDirectory() as tmp:
    run_sweep(parse_sweep(text, Path(tmp) / "bench.toml"), Path(tmp) / "out", workers=workers, plots=False)
    rows = [json.loads(line) for line in (Path(tmp) / "out" / "cases.jsonl").read_text().splitlines()]
busiest = max(sum(r["wall_s"] for r in rows if r["pid"] == pid) for pid in {r["pid"] for r in rows})
print(json.dumps(len(rows) / busiest))
'''


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before", help="git revision measured as 'before'")
    parser.add_argument("--after", default=None, help="git revision measured as 'after' (default: the working tree)")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--stop", type=float, default=20.0, help="simulated time [s] of each run")
    parser.add_argument("--instructions", action="store_true", help="also count instructions per step (valgrind)")
    parser.add_argument("--sweep", type=int, default=0, metavar="CASES",
                        help="also a sweep of CASES runs on 1 and 2 local workers per side (runs per second)")
    args = parser.parse_args()
    steps = round(args.stop / 1e-3)
    with tempfile.TemporaryDirectory(prefix="bench_revisions_") as tmp:
        sides = [Side("before", args.before, Path(tmp)), Side("after", args.after, Path(tmp))]
        try:
            times = {side.name: {"cosim": [], "direct": [], "help": [], "one step": []} for side in sides}
            for k in range(args.repeat):
                for side in (sides if k % 2 == 0 else sides[::-1]):  # alternate who goes first
                    measured = json.loads(side.python(_MEASURE, side.scenario, str(args.stop)).stdout)
                    for key, value in measured.items():
                        times[side.name][key].append(value)
                    times[side.name]["help"].append(side.command_wall("run", "--help"))
                    times[side.name]["one step"].append(side.command_wall(
                        "run", side.scenario, "--stop", "0.001", "--no-plots", "--quiet"))
            print(f"paper scenario, asmc, {args.stop:g} s at 1 ms; {args.repeat} fresh processes per side, "
                  f"alternating; medians")
            print(f"{'figure':<44} {'before':>10} {'after':>10} {'after/before':>13}")
            med = {name: {key: statistics.median(v) for key, v in t.items()} for name, t in times.items()}
            ratio = {name: statistics.median(c / d for c, d in zip(t["cosim"], t["direct"])) for name, t in times.items()}
            rows = [("co-simulation [s]", med["before"]["cosim"], med["after"]["cosim"]),
                    ("direct simulator [s]", med["before"]["direct"], med["after"]["direct"]),
                    ("co-simulation / direct", ratio["before"], ratio["after"]),
                    ("real-time factor", args.stop / med["before"]["cosim"], args.stop / med["after"]["cosim"]),
                    ("overhead per step, co-sim - direct [us]",
                     (med["before"]["cosim"] - med["before"]["direct"]) / steps * 1e6,
                     (med["after"]["cosim"] - med["after"]["direct"]) / steps * 1e6),
                    ("CLI start-up, `run --help` [s]", med["before"]["help"], med["after"]["help"]),
                    ("CLI one-step run as typed (supervised) [s]", med["before"]["one step"], med["after"]["one step"])]
            if args.sweep:
                rates = {side.name: {1: [], 2: []} for side in sides}
                for k in range(max(1, args.repeat // 2)):
                    for workers in (1, 2):
                        for side in (sides if k % 2 == 0 else sides[::-1]):
                            out = side.python(_SWEEP_MEASURE, side.scenario, str(args.sweep), str(workers)).stdout
                            rates[side.name][workers].append(json.loads(out.splitlines()[-1]))
                for workers in (1, 2):
                    rows.append((f"sweep, {workers} worker(s), runs/s (busy time)",
                                 *(statistics.median(rates[s.name][workers]) for s in sides)))
            if args.instructions:
                rows.append(("instructions per co-simulation step", *(s.instructions_per_step(s.scenario) for s in sides)))
            for name, before, after in rows:
                print(f"{name:<44} {before:>10.4g} {after:>10.4g} {after / before:>13.3f}")
        finally:
            for side in sides:
                side.remove()


if __name__ == "__main__":
    main()
