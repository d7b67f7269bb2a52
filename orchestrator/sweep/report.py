"""The sweep report: figures and a Markdown summary (plotting apart from the sweep itself).

Written to ``<out>/report/``:

- ``metrics.png``: per variant, box plots of each reported metric;
- ``histograms.png``: per metric, one histogram per variant;
- ``scatter.png``: the convergence metric against each sampled column;
- ``tradeoff.png``: the convergence metric against the steady torque
  variation rate and the peak torque, one colour per variant (each point
  labelled with its sampled values when there are at most
  :data:`LABELLED_CASES` cases, as in a small grid);
- ``report.md``: per variant cases, failures, converged fraction and the
  metric's median / 90th percentile / worst; the worst cases with the
  ``asmc-cosim run`` command that reruns each.
"""
from __future__ import annotations

import math
import shlex
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from ..analysis.plots import PANEL_STYLE, metric_label, pyplot, save_figure
from ..observers import replacing

#: Metrics shown in the box plots and histograms (when collected).
REPORT_METRICS = ("rms_position_error_steady_m", "final_position_error_m", "max_position_error_steady_m",
                  "rms_torque_Nm", "torque_variation_rate_steady_Nm_per_s", "settling_time_s")
WORST = 10
#: The effort metrics the trade-off figure sets the convergence metric against.
TRADEOFF_METRICS = ("torque_variation_rate_steady_Nm_per_s", "peak_torque_Nm")
#: Up to this many cases, the trade-off points carry their sampled values and report.md lists every run.
LABELLED_CASES = 12


def _values(rows: list[dict], variant, metric: str) -> np.ndarray:
    v = np.array([r.get(metric, math.nan) for r in rows if r["variant"] == variant], dtype=float)
    return v[np.isfinite(v)]


def variant_statistics(rows: list[dict], variants: list, metric: str) -> dict:
    """Per variant: cases, failed, diverged, converged fraction, and the median, p90, p95 and max of ``metric``."""
    out = {}
    for variant in variants:
        mine = [r for r in rows if r["variant"] == variant]
        values = _values(rows, variant, metric)
        out[variant] = {"cases": len(mine), "failed": sum(r["status"] != "completed" for r in mine),
                        "converged_fraction": (sum(bool(r["converged"]) for r in mine) / len(mine)) if mine else
                        math.nan,
                        "diverged": sum(r["status"] == "diverged" for r in mine),
                        "median": float(np.median(values)) if len(values) else math.nan,
                        "p90": float(np.percentile(values, 90)) if len(values) else math.nan,
                        "p95": float(np.percentile(values, 95)) if len(values) else math.nan,
                        "max": float(values.max()) if len(values) else math.nan}
    return out


def worst_cases(rows: list[dict], variant, metric: str, count: int = WORST) -> list[dict]:
    """Failed cases first, then the largest ``metric``."""
    mine = [r for r in rows if r["variant"] == variant]
    key = lambda r: (r["status"] == "completed", -(r.get(metric) if _finite(r.get(metric)) else math.inf))
    return sorted(mine, key=key)[:count]


def _finite(value) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value)


def rerun_command(sweep, row: dict) -> str:
    """The ``asmc-cosim run`` command line that reproduces one case."""
    parts = ["asmc-cosim", "run", str(sweep.scenario.path or sweep.scenario.name)]
    if row["variant"]:
        parts += ["--variant", row["variant"]]
    exp = sweep.scenario.experiment
    parts += ["--stop", repr(exp.stop), "--step", repr(row.get("experiment.step", exp.step))]
    for target in sweep.targets:
        if target == "experiment.step":
            continue
        value = row[target]
        text = f'"{value}"' if isinstance(value, str) else repr(value)
        parts += ["--set", f"{target}={text}"]
    return " ".join(shlex.quote(p) for p in parts)


def histogram_edges(data: list[np.ndarray]) -> Optional[np.ndarray]:
    """Bin edges shared by every variant of a panel (so bars compare); a panel whose values are all equal
    gets one bin of visible width around them, never a zero-width one."""
    values = np.concatenate([d for d in data if len(d)]) if any(len(d) for d in data) else np.empty(0)
    if not len(values):
        return None
    low, high = float(values.min()), float(values.max())
    if high - low <= 1e-12 * max(abs(low), abs(high), 1e-300):
        half = max(abs(low) * 0.05, 1e-12)
        return np.array([low - half, high + half])
    return np.histogram_bin_edges(values, bins=min(30, max(5, len(values) // (4 * max(1, len(data))))))


#: A box plot's values spanning more than this ratio get a log axis: a lost run (metres) would otherwise
#: flatten every box of the runs that track (centimetres) onto zero.
LOG_SPAN = 100.0


def _log_if_wide(ax, data: Sequence[np.ndarray]) -> None:
    """A log y axis, labelled in plain numbers, where every value is positive and they span > LOG_SPAN."""
    from matplotlib.ticker import FuncFormatter, NullFormatter
    values = np.concatenate([np.asarray(d, dtype=float) for d in data if len(d)] or [np.empty(0)])
    values = values[np.isfinite(values)]
    if len(values) and values.min() > 0.0 and values.max() / values.min() > LOG_SPAN:
        ax.set_yscale("log")
        ax.yaxis.set_major_formatter(FuncFormatter(lambda value, _: f"{value:g}"))
        ax.yaxis.set_minor_formatter(NullFormatter())


def write_report(sweep, rows: list[dict], folder: Path, partial: str = "",
                 formats: Sequence[str] = ("png",)) -> list[Path]:
    """report/: box plots, histograms, scatter plots (in each of ``formats``) and report.md; ``partial`` (why
    the sweep ended early, with how many of its runs) is said at the top of report.md."""
    plt = pyplot()
    with plt.rc_context(PANEL_STYLE):  # no offset notation on any axis
        return _write_report(plt, sweep, rows, Path(folder) / "report", partial, formats)


def _write_report(plt, sweep, rows: list[dict], out: Path, partial: str, formats: Sequence[str]) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    labels = [v or "base" for v in sweep.variants]
    metrics = [m for m in REPORT_METRICS if m in sweep.metrics] or sweep.metrics[:6]
    paths: list[Path] = []

    fig, axes = plt.subplots(1, len(metrics), figsize=(3.2 * len(metrics), 4.0), squeeze=False)
    for ax, metric in zip(axes[0], metrics):
        data = [_values(rows, v, metric) for v in sweep.variants]
        ax.boxplot([d if len(d) else [math.nan] for d in data], tick_labels=labels)
        ax.tick_params(axis="x", labelrotation=25, labelsize=8)  # variant names side by side would overlap
        ax.set_title(metric_label(metric), fontsize=8)
        ax.set(xlabel="variant", ylabel=metric_label(metric))
        _log_if_wide(ax, data)
        ax.grid(alpha=0.3)
    fig.suptitle(f"{sweep.name}: metric distributions per variant ({len(rows)} runs)")
    fig.tight_layout()
    paths += save_figure(fig, out / "metrics", formats)
    plt.close(fig)

    fig, axes = plt.subplots(1, len(metrics), figsize=(3.2 * len(metrics), 3.2), squeeze=False)
    for ax, metric in zip(axes[0], metrics):
        data = [_values(rows, v, metric) for v in sweep.variants]
        edges = histogram_edges(data)
        for k, (values, label) in enumerate(zip(data, labels)):
            if len(values) and edges is not None:  # one colour per variant in every panel, one set of bins
                ax.hist(values, bins=edges, alpha=0.55, color=f"C{k}", label=label, edgecolor=f"C{k}")
        ax.set_title(metric_label(metric), fontsize=8)
        ax.set(xlabel=metric_label(metric), ylabel="runs")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.tight_layout()
    paths += save_figure(fig, out / "histograms", formats)
    plt.close(fig)

    columns = [c for c in sweep.columns if any(_finite(r.get(c)) for r in rows)]
    if columns:
        fig, axes = plt.subplots(1, len(columns), figsize=(3.2 * len(columns), 3.2), squeeze=False, sharey=True)
        for ax, column in zip(axes[0], columns):
            for k, (variant, label) in enumerate(zip(sweep.variants, labels)):
                mine = [r for r in rows if r["variant"] == variant and _finite(r.get(column))]
                ax.scatter([r[column] for r in mine], [r.get(sweep.converged_metric, math.nan) for r in mine],
                           s=8, alpha=0.6, color=f"C{k}", label=label)
            ax.set_xlabel(column)
            ax.grid(alpha=0.3)
        axes[0][0].set_ylabel(metric_label(sweep.converged_metric))
        axes[0][0].axhline(sweep.converged_below, color="k", lw=0.8, ls="--")
        if axes[0][0].get_legend_handles_labels()[0]:
            axes[0][0].legend(fontsize=7)
        fig.tight_layout()
        paths += save_figure(fig, out / "scatter", formats)
        plt.close(fig)

    effort = _effort_metrics(sweep)
    if effort:
        paths += _tradeoff_figure(sweep, rows, effort, labels, out / "tradeoff", formats)

    report = out / "report.md"
    with replacing(report) as written:
        written.write_text(markdown_report(sweep, rows, partial))
    paths.append(report)
    return paths


def _effort_metrics(sweep) -> list[str]:
    """The effort metrics of the trade-off figure that the sweep collects (none without its convergence metric)."""
    if sweep.converged_metric not in sweep.metrics:
        return []
    return [m for m in TRADEOFF_METRICS if m in sweep.metrics]


def _dimension_names(dimension) -> str:
    """'lambda1=lambda2': the variables a dimension sets to its one value (a ring: its x)."""
    targets = dimension.targets if dimension.kind != "ring" else dimension.targets[:1]
    return "=".join(t.split(".", 1)[-1] for t in targets)


def _case_label(sweep, row: dict, names: bool = True) -> str:
    """'lambda1=lambda2=0.3, m=12' (or '0.3, 12' without the names): each dimension's value."""
    parts = []
    for d in sweep.dimensions:
        value = row.get(d.targets[0])
        shown_value = f"{value:g}" if _finite(value) else str(value)
        parts.append(f"{_dimension_names(d)}={shown_value}" if names else shown_value)
    return ", ".join(parts)


def _tradeoff_figure(sweep, rows: list[dict], effort: list[str], labels: list[str], stem: Path,
                     formats: Sequence[str] = ("png",)) -> list[Path]:
    """The convergence metric against each effort metric, one colour per variant."""
    plt = pyplot()
    label_points = len({r["case"] for r in rows}) <= LABELLED_CASES
    # a line through the points only when they lie along one sampled axis (else it would zig-zag)
    joined = label_points and len(sweep.dimensions) == 1
    fig, axes = plt.subplots(1, len(effort), figsize=(4.6 * len(effort), 3.8), squeeze=False, sharey=True)
    for ax, metric in zip(axes[0], effort):
        for k, (variant, label) in enumerate(zip(sweep.variants, labels)):
            mine = [r for r in rows if r["variant"] == variant and _finite(r.get(metric))
                    and _finite(r.get(sweep.converged_metric))]
            xs, ys = [r[metric] for r in mine], [r[sweep.converged_metric] for r in mine]
            # one marker shape per variant, later ones smaller and hollow: coinciding points stay visible
            ax.plot(xs, ys, marker="osD^v"[k % 5], ms=max(3.0, 7.0 - 1.5 * k), mfc="none" if k else f"C{k}",
                    ls="-" if joined else "none", lw=0.8, color=f"C{k}", label=label)
            if label_points:
                for row, x, y in zip(mine, xs, ys):
                    ax.annotate(_case_label(sweep, row, names=False), (x, y), textcoords="offset points",
                                xytext=(4, 3), fontsize=7, color=f"C{k}")
        if label_points:
            ax.set_title("points labelled " + ", ".join(_dimension_names(d) for d in sweep.dimensions), fontsize=8)
        ax.set_xlabel(metric_label(metric))
        ax.set_yscale("log")
        ax.margins(x=0.12)  # room for the labels of the outermost points
        ax.grid(alpha=0.3, which="both")
    axes[0][0].set_ylabel(f"{metric_label(sweep.converged_metric)} (log scale)")
    axes[0][0].legend(fontsize=7)
    fig.suptitle(f"{sweep.name}: accuracy against control effort ({len(rows)} runs)", fontsize=9)
    fig.tight_layout()
    paths = save_figure(fig, stem, formats)
    plt.close(fig)
    return paths


#: The distribution table of a report: (metric, scale, unit shown) for each column collected.
DISTRIBUTIONS = (("rms_position_error_steady_m", 100.0, "cm"), ("max_position_error_steady_m", 100.0, "cm"),
                 ("rms_torque_Nm", 1.0, "N m"), ("torque_reversals_steady_per_s", 1.0, "1/s"))


def _distributions(sweep, rows: list[dict]) -> list[str]:
    """Per variant: median, p95 and worst of each metric of :data:`DISTRIBUTIONS` the sweep collects, over
    the completed runs, with how many runs diverged (a non-finite value) or failed otherwise."""
    shown = [(m, scale, unit) for m, scale, unit in DISTRIBUTIONS if m in sweep.metrics]
    if not shown:
        return []
    head = " | ".join(f"{metric_label(m).rsplit(' [', 1)[0]} [{unit}]: median, p95, worst" for m, _, unit in shown)
    lines = ["", "## Distributions over the completed runs", "",
             f"| variant | runs | diverged | other failures | {head} |", "|---" * (4 + len(shown)) + "|"]
    for variant in sweep.variants:
        cells = []
        for metric, scale, _ in shown:
            s = variant_statistics(rows, [variant], metric)[variant]
            cells.append(", ".join(f"{s[k] * scale:.3g}" for k in ("median", "p95", "max")))
        s = variant_statistics(rows, [variant], sweep.converged_metric)[variant]
        lines.append(f"| {variant or 'base'} | {s['cases']} | {s['diverged']} | {s['failed'] - s['diverged']} | "
                     + " | ".join(cells) + " |")
    return lines


def _every_run(sweep, rows: list[dict]) -> list[str]:
    """A table of every run (small sweeps): what was sampled, the status and the reported metrics."""
    metrics = [m for m in (sweep.converged_metric, *TRADEOFF_METRICS) if m in sweep.metrics]
    lines = ["", "## Every run", "", "| case | sampled | variant | status | " + " | ".join(metrics) + " |",
             "|---" * (4 + len(metrics)) + "|"]
    for row in sorted(rows, key=lambda r: (r["case"], sweep.variants.index(r["variant"]))):
        values = " | ".join(f"{row[m]:.4g}" if _finite(row.get(m)) else "-" for m in metrics)
        lines.append(f"| {row['case']} | {_case_label(sweep, row)} | {row['variant'] or 'base'} | {row['status']} | "
                     f"{values} |")
    return lines


def markdown_report(sweep, rows: list[dict], partial: str = "") -> str:
    metric = sweep.converged_metric
    stats = variant_statistics(rows, sweep.variants, metric)
    warning = [f"**Partial report: {partial}.** Rerun the sweep with `--resume` to complete it.", ""] if partial else []
    lines = [f"# Sweep {sweep.name}", "", *warning, sweep.description, "",
             f"Scenario `{sweep.scenario.name}`, {sweep.method} sampling, seed {sweep.seed}, "
             f"{len({r['case'] for r in rows})} cases. A case converges when `{metric}` < {sweep.converged_below:g}.",
             "", "![metrics](metrics.png)", "", "![scatter](scatter.png)", "",
             *(["![trade-off](tradeoff.png)", ""] if _effort_metrics(sweep) else []),
             f"| variant | runs | failed | converged | median {metric} | p90 | worst |", "|---|---|---|---|---|---|---|"]
    for variant, s in stats.items():
        lines.append(f"| {variant or 'base'} | {s['cases']} | {s['failed']} | {100 * s['converged_fraction']:.1f} % | "
                     f"{s['median']:.4g} | {s['p90']:.4g} | {s['max']:.4g} |")
    lines += _distributions(sweep, rows)
    if len({r["case"] for r in rows}) <= LABELLED_CASES:
        lines += _every_run(sweep, rows)
    for variant in sweep.variants:
        lines += ["", f"## Worst cases, {variant or 'base'}", ""]
        for row in worst_cases(rows, variant, metric):
            value = row.get(metric)
            what = f"{metric} = {value:.4g}" if _finite(value) else f"{row['status']}: {row['message']}"
            lines += [f"- case {row['case']}: {what}", "", f"      {rerun_command(sweep, row)}", ""]
    return "\n".join(lines) + "\n"
