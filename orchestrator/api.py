"""The Python API: run a scenario file (or a loaded Scenario) like the CLI does.

    from asmc_cosim.orchestrator.api import run_scenario
    result = run_scenario("scenarios/paper-constant.toml", variant="smc", out="out/smc")
    result["plant.x"], result.metrics["rms_position_error_steady_m"]
"""
from __future__ import annotations

import contextlib
import json
import sys
from pathlib import Path
from typing import Any, Callable, Mapping, Optional, Sequence

from .analysis import tracking_metrics_of
from .analysis.captions import boundary_layers, setup_caption
from .analysis.uncertainty import learned_against_truth
from .analysis.figure_process import FigureProcess, draw_here, worth_a_process
from .analysis.plots import Plots, figure_formats
from .errors import WRITE_ERRNOS, VariantsFailed, WriteFailed
from .execution import RunResult, SimulationFailed, TimeLimit, run
from .heartbeat import FINISHED
from .observers import CsvObserver, MetadataObserver, Observer, ParquetObserver, TextObserver, write_json
from .results_folder import ResultsFolder
from .scenario import Scenario, ScenarioError, check_name, configure, text_columns
from .scenario_files import load_scenario, override_pairs
from .stop_signals import INTERRUPTS, deferred, last_received


def plots_asked(args) -> Plots:
    """The figures a command's ``--no-plots`` and ``--svg`` ask for (:data:`~.analysis.plots.Plots`)."""
    if getattr(args, "no_plots", False):
        return False
    return ("png", "svg") if getattr(args, "svg", False) else True


def _scenario(scenario: Scenario | str | Path, step: Optional[float] = None) -> Scenario:
    return scenario if isinstance(scenario, Scenario) else load_scenario(scenario, step=step)


def run_scenario(scenario: Scenario | str | Path, variant: Optional[str] = None,
                 overrides: Mapping[str, Any] | Sequence[str] | None = None, out: Path | str | None = None,
                 parquet: bool = False, plots: Plots = True, strict: bool = False,
                 progress: Optional[Callable[[int, int], None]] = None,
                 observers: Sequence[Observer] = (), stop: Optional[float] = None,
                 step: Optional[float] = None, time_limit: Optional[TimeLimit] = None,
                 realtime: Optional[float] = None, output_interval: Optional[float] = None) -> RunResult:
    """Run one variant; with ``out``, write results.csv (or .parquet), metadata.json, metrics.json and figures.

    ``overrides``: {"comp.var": value} or ["comp.var=value", ...] (the CLI's --set).
    ``plots``: True draws the figures as PNG, a sequence of formats (``("png", "svg")``, the CLI's --svg)
    in each of them, False none.
    ``realtime``: pace to the wall clock, this many times real time (the CLI's --realtime).
    ``stop``, ``step`` [s]: replace the scenario's (the CLI's --stop and --step); ``output_interval`` [s]: record
    every point this far apart, a whole multiple of the step (the CLI's --output-interval; the metrics are
    computed from the recorded rows).
    ``time_limit``: past it the run stops at a step boundary, "timed out" (:class:`TimeLimit`).
    The metadata is written whatever happens; on failure the partial results
    are on disk and :class:`SimulationFailed` is raised.
    """
    figure_formats(plots)  # a format we cannot write is refused before anything runs
    sc = _scenario(scenario, step)
    base = configure(sc, variant, override_pairs(overrides), stop=stop, step=step, output_interval=output_interval)
    if out is None:
        return _run_into(sc, base, None, observers, parquet, plots, strict, progress, time_limit, realtime)
    with ResultsFolder(out):  # locked for this run, and cleared of an earlier run's files
        return _run_into(sc, base, Path(out), observers, parquet, plots, strict, progress, time_limit, realtime)


def _write_failed_metadata(path: Path, metadata: dict) -> None:
    """The metadata of a failed run; when even it cannot be written (the disk is full), say so."""
    try:
        write_json(path, metadata)
    except OSError as err:
        print(f"asmc-cosim: {path} could not be written either ({err.strerror}); the run's status is only in "
              "this message", file=sys.stderr)


def _run_into(sc: Scenario, base: Scenario, folder: Optional[Path], observers: Sequence[Observer], parquet: bool,
              plots: Plots, strict: bool, progress, time_limit: Optional[TimeLimit],
              realtime: Optional[float] = None) -> RunResult:
    sinks = list(observers)
    variant = base.variant
    if folder is not None:
        sinks.append(ParquetObserver(folder / "results.parquet") if parquet else CsvObserver(folder / "results.csv"))
        texts = text_columns(base)
        if texts:  # String and Binary outputs: a file of their own, whatever the results format
            sinks.append(TextObserver(folder / "texts.csv", [f"{c}.{v}" for c, v, _ in texts]))
        sinks.append(MetadataObserver(folder / "metadata.json"))  # written as the run finishes, after the results
    formats = figure_formats(plots) if folder is not None else ()
    # matplotlib imported on another core while the run simulates
    drawer = FigureProcess() if formats and worth_a_process() else None
    try:
        result = run(base, observers=sinks, strict=strict, progress=progress, time_limit=time_limit, realtime=realtime)
        result.metrics = tracking_metrics_of(result.time, result.signals, base.analysis.get("tracking"))
        if folder is not None and result.metrics is not None:
            with _after_the_run(folder, "metrics.json"):
                write_json(folder / "metrics.json", result.metrics)
            if formats:
                title = f"{sc.name}" + (f" ({variant})" if variant else "") + (" with --set" if base.overrides else "")
                draw = drawer.call if drawer is not None else draw_here
                with _after_the_run(folder, "figure.png"):
                    draw("run_figures", result.time, result.signals, base.analysis["tracking"], folder / "figure",
                         title, caption=setup_caption(base), boundary_layers=boundary_layers(base),
                         learned=learned_against_truth(base, result.signals), formats=formats)
    except SimulationFailed as failure:
        if folder is not None:
            with deferred():  # the final word on the run (a results file that failed to finish, for one)
                _write_failed_metadata(folder / "metadata.json", failure.result.metadata)
        raise
    except INTERRUPTS:  # after the run was complete on disk: say what is missing rather than leave it unsaid
        if folder is not None:
            _note_interrupted_after_the_run(folder / "metadata.json")
        raise
    finally:
        if drawer is not None:
            drawer.close()
    return result


@contextlib.contextmanager
def _after_the_run(folder: Path, name: str):
    """Writing ``name`` after the run completed: a full disk (or a read-only one) there is WriteFailed naming
    the file, and metadata.json says the command failed (run_status: completed), as its exit code will."""
    try:
        yield
    except OSError as err:
        if err.errno not in WRITE_ERRNOS:
            raise
        path = Path(err.filename) if err.filename else folder / name
        failed = WriteFailed(path, err)
        with deferred():
            try:
                metadata = json.loads((folder / "metadata.json").read_text())
                metadata.update(run_status=metadata.get("status"), status="failed",
                                message=f"{metadata.get('message', '')}; then {failed}".lstrip("; "),
                                outputs=f"failed after the run completed: {failed}")
                write_json(folder / "metadata.json", metadata)
            except (OSError, ValueError):
                print(f"asmc-cosim: {folder / 'metadata.json'} could not be updated either: it says the run "
                      "completed, which it did; the files after it are missing", file=sys.stderr)
        raise failed from None


def _note_interrupted_after_the_run(path: Path) -> None:
    """A stop signal came after the run completed, with its results and metadata on disk (or before it began,
    with neither): its metadata says that metrics.json or figures may be missing."""
    with deferred():
        try:
            metadata = json.loads(path.read_text())
        except (OSError, ValueError):
            return  # nothing was written: nothing to describe
        if isinstance(metadata, dict) and metadata.get("status") in FINISHED:
            # the status says how the command ended (exit 1), run_status that every step was done
            metadata["run_status"], metadata["status"] = metadata["status"], "interrupted"
            metadata["outputs"] = (f"interrupted ({last_received() or 'Ctrl-C'}) after the run completed: "
                                   "metrics.json or figures may be missing")
            write_json(path, metadata)


def compare_scenario(scenario: Scenario | str | Path, out: Path | str | None = None,
                     variants: Optional[Sequence[str]] = None, overrides=None, plots: Plots = True,
                     progress_factory: Optional[Callable[[str], Callable[[int, int], None]]] = None,
                     stop: Optional[float] = None, step: Optional[float] = None,
                     time_limit: Optional[TimeLimit] = None,
                     output_interval: Optional[float] = None) -> dict[str, RunResult]:
    """Run every variant (or the named ones); with ``out``, one folder per variant plus the overlay figure
    ``comparison.png`` (and ``.svg`` when ``plots`` asks for it) and ``metrics.json`` keyed by variant.  Other
    arguments as :func:`run_scenario`.
    A variant that fails does not stop the others: the comparison holds the completed ones, then
    :class:`~.errors.VariantsFailed` says which failed and why, carrying the completed results."""
    figure_formats(plots)
    sc = _scenario(scenario, step)
    names = compare_names(sc, variants)
    settings = dict(stop=stop, step=step, time_limit=time_limit, output_interval=output_interval)
    if out is None:
        return _compare_into(sc, names, None, overrides, plots, progress_factory, settings)
    with ResultsFolder(out, keep=names):
        return _compare_into(sc, names, Path(out), overrides, plots, progress_factory, settings)


def _compare_into(sc: Scenario, names: list[str], folder: Optional[Path], overrides, plots: Plots, progress_factory,
                  settings: dict) -> dict[str, RunResult]:
    """Every variant runs whatever another does; the comparison shows the completed ones.  A stop signal
    ends the compare (the user's); past ``time_limit`` no further variant starts.  ``settings``: the
    experiment settings and time limit of :func:`run_scenario`."""
    time_limit = settings["time_limit"]
    results: dict[str, RunResult] = {}
    failed: dict[str, str] = {}
    for name in names:
        if time_limit is not None and time_limit.passed():
            failed[name] = f"not started: {time_limit.name} {time_limit.seconds:g} s had passed"
            continue
        progress = progress_factory(name) if progress_factory else None
        try:
            results[name] = run_scenario(sc, variant=name, overrides=overrides,
                                         out=folder / name if folder is not None else None, plots=plots,
                                         progress=progress, **settings)
        except SimulationFailed as failure:
            if failure.result.status == "interrupted":
                raise  # a stop signal: the user's, for the whole command
            failed[name] = str(failure)
    if folder is not None:
        write_comparison(sc, {name: (r.time, r.signals, r.metrics) for name, r in results.items()}, folder, plots,
                         failed, overrides)
    if failed:
        raise VariantsFailed(results, failed)
    return results


def compare_names(sc: Scenario, variants: Optional[Sequence[str]]) -> list[str]:
    """The variants a compare runs: the named ones (checked as folder names) or all of the scenario's."""
    names = list(variants or sc.variants)
    if not names:
        raise ScenarioError(f"{sc.path or '<scenario>'}: the scenario defines no [variants.*] to compare")
    for name in names:  # the scenario's variant names are checked when it is built; these come from the caller
        check_name(name, "variant", sc.where())
    return names


def write_comparison(sc: Scenario, runs: Mapping[str, tuple], folder: Path, plots: Plots,
                     failed: Optional[Mapping[str, str]] = None, overrides=None,
                     drawer: Optional[FigureProcess] = None) -> None:
    """A compare's own files: ``metrics.json`` keyed by variant and the overlay figure ``comparison`` of the
    completed variants.  ``runs`` maps each completed variant to (time, signals, metrics); ``failed`` each
    other to why, written as ``{"status": "failed", "message": why}`` in metrics.json.  ``drawer``: the
    figure is drawn there (else in this process)."""
    write_json(folder / "metrics.json", {**{name: metrics for name, (_, _, metrics) in runs.items()},
                                         **{name: {"status": "failed", "message": why}
                                            for name, why in (failed or {}).items()}})
    tracking = sc.analysis.get("tracking")
    if figure_formats(plots) and tracking and runs:
        given = override_pairs(overrides)
        shown = configure(sc, None, given) if given else sc  # the disturbance as --set left it
        draw = drawer.call if drawer is not None else draw_here
        draw("comparison_figure", {name: (time, signals) for name, (time, signals, _) in runs.items()}, tracking,
             folder / "comparison", title=sc.name + (" with --set" if given else ""), failed=failed,
             caption=setup_caption(shown, [*runs, *(failed or {})], given),
             formats=figure_formats(plots), metrics={name: m for name, (_, _, m) in runs.items()})

