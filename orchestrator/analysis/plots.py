"""Figures of recorded runs (PNG, and SVG on request); plotting stays apart from the math.

Lines are drawn at screen resolution: a series longer than :data:`SCREEN_POINTS`
is reduced to the minimum and maximum of each of that many buckets (every
spike stays visible), so a 20 s run at 1 ms draws as fast as a short one.
"""
from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Mapping, Optional, Sequence, Union

import numpy as np

from ..observers import replacing
from .metrics import steady_window_start, tracking_metrics_of

#: Controller diagnostics drawn when recorded, with their labels and units.  A panel whose signal is
#: zero throughout (SMC has no network: its weight norms) is left out, and the caption says so.
DIAGNOSTICS = (("controller.S1", "sliding variable S1 [m/s]"), ("controller.S2", "sliding variable S2 [rad/s]"),
               ("controller.W_norm1", "network weight norm |W1| [m/s²]"),
               ("controller.W_norm2", "network weight norm |W2| [rad/s²]"),
               ("controller.V", "V = S·S/2 + weight terms (mixed units)"))
#: Sliding variables drawn against the boundary layer ±phi_b of sat(S/phi_b), when the caller knows phi_b.
SLIDING = ("controller.S1", "controller.S2")
#: Each metric in words, with its unit: axis labels and table headings (fmus/model/metrics.py defines them).
METRIC_LABELS = {
    "rms_position_error_m": "RMS position error [m]",
    "rms_position_error_steady_m": "steady RMS position error [m]",
    "max_position_error_steady_m": "steady peak position error [m]",
    "final_position_error_m": "final position error [m]",
    "rms_heading_error_rad": "RMS heading error [rad]",
    "rms_heading_error_steady_rad": "steady RMS heading error [rad]",
    "final_heading_error_rad": "final heading error [rad]",
    "rms_torque_Nm": "RMS torque [N m]",
    "peak_torque_Nm": "peak torque [N m]",
    "torque_variation_rate_steady_Nm_per_s": "steady torque variation rate [N m/s]",
    "torque_reversals_steady_per_s": "steady torque sign reversals [1/s]",
    "settling_time_s": "settling time [s]",
    "steady_window_start_s": "steady window start [s]",
    "steady_window_end_s": "steady window end [s]",
}


def metric_label(key: str) -> str:
    """A metric's label in words with its unit (the key itself for one :data:`METRIC_LABELS` lacks)."""
    return METRIC_LABELS.get(key, key)


#: The start-up (its torque spike) gets a panel of its own: this fraction of the run, at most STARTUP_MAX_S.
STARTUP_FRACTION, STARTUP_MAX_S = 0.1, 2.0
SCREEN_POINTS = 1500  # buckets per drawn series (two points each)
#: Line styles of the variants of a comparison, so that curves which coincide stay distinguishable.
STYLES = ("-", "--", ":", "-.")
#: Scientific notation (a factor such as 1e5 above the axis) from 1e5 and below 1e-4, and never an offset
#: (a reader cannot be asked to add "+1.131e2" to every tick label).  Titles at a fixed height above their
#: panel: matplotlib otherwise measures every panel's tick labels at each drawing to place them (a fifth of a
#: run figure's drawing time), for panels that have nothing above them that a title could overlap.
PANEL_STYLE = {"axes.formatter.limits": (-4, 5), "axes.formatter.useoffset": False, "axes.titley": 1.0}


def pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def panel_style(draw):
    """``draw`` (a function that makes and saves a figure) run under :data:`PANEL_STYLE`."""
    @functools.wraps(draw)
    def drawn(*args, **kwargs):
        with pyplot().rc_context(PANEL_STYLE):
            return draw(*args, **kwargs)
    return drawn


#: The formats a figure can be written in.  PNG is the default; SVG is on request (``--svg``): drawing it
#: again as SVG costs about half as much as the PNG (benchmarks/bench_orchestrator.py).
FIGURE_FORMATS = ("png", "svg")
FIGURE_DPI = 100  # pixels per inch of a PNG (a 15 in wide figure: 1500 pixels)
Plots = Union[bool, Sequence[str]]  # True: PNG; False or (): no figures; else the formats to write


def figure_formats(plots: Plots) -> tuple[str, ...]:
    """The formats ``plots`` asks for (True: PNG only, False: none), checked against :data:`FIGURE_FORMATS`."""
    if plots is True:
        return ("png",)
    if not plots:
        return ()
    formats = tuple(dict.fromkeys(plots))
    unknown = [f for f in formats if f not in FIGURE_FORMATS]
    if unknown:
        raise ValueError(f"figure format {unknown[0]!r} is not one of {', '.join(FIGURE_FORMATS)}")
    return formats


def save_figure(fig, stem: Path, formats: Sequence[str] = ("png",)) -> list[Path]:
    """``fig`` as ``stem.png`` (and the other ``formats``), each written whole or not at all."""
    paths = [stem.with_suffix(f".{f}") for f in formats]
    for path in paths:
        with replacing(path) as partial:  # an interrupted drawing leaves no half-written image
            # the margins are set: no bbox_inches; PNG at zlib level 1: a fifth of the encoding time of the
            # default level 6, for a file about a third larger
            options = {"pil_kwargs": {"compress_level": 1}} if path.suffix == ".png" else {}
            fig.savefig(partial, dpi=FIGURE_DPI, format=path.suffix[1:], **options)
    return paths


def grid_layout(fig, rows: int, cols: int, titled_rows: bool = False, caption_lines: int = 0) -> None:
    """Fixed margins for a grid of panels with tick labels, axis labels and a title on top: the same
    room every time, so they are set in inches.  (tight_layout measures every text of the figure to
    find them: about a third of the drawing time of a run's figure.)  ``titled_rows``: every panel has
    a title, so the rows need room for one more line; ``caption_lines``: room at the bottom for a caption."""
    width, height = fig.get_size_inches()
    # [in]: room for y tick labels of up to 9 characters (-0.001005) and the y label; x labels; a title
    left, right, bottom, top = 1.3, 0.25, 0.6 + (0.15 * caption_lines + 0.2 if caption_lines else 0.0), 0.5
    row_gap, col_gap = 0.8 + (0.3 if titled_rows else 0.0), 1.4
    panel_height = (height - bottom - top - row_gap * (rows - 1)) / rows
    panel_width = (width - left - right - col_gap * (cols - 1)) / cols
    fig.subplots_adjust(left=left / width, right=1 - right / width, bottom=bottom / height, top=1 - top / height,
                        hspace=row_gap / panel_height, wspace=col_gap / panel_width)


def _first_clause(text: str, limit: int = 90) -> str:
    """A failure's message cut for a figure: its first line, up to the first ": [" (where an FMU's own log
    text starts) and at most ``limit`` characters."""
    line = text.splitlines()[0] if text else ""
    line = line.split(": [", 1)[0]
    return line if len(line) <= limit else line[:limit - 3] + "..."


def screen(time: np.ndarray, values: np.ndarray, points: int = SCREEN_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """``(time, values)`` reduced to the minimum and maximum of each of ``points`` buckets, in time order."""
    n = len(time)
    if n <= 2 * points:
        return time, values
    size = -(-n // points)  # equal buckets, the last one padded with the last value
    padded = np.concatenate([values, np.full(size * points - n, values[-1])]).reshape(points, size)
    starts = np.arange(points) * size
    low, high = starts + np.argmin(padded, axis=1), starts + np.argmax(padded, axis=1)
    keep = np.unique(np.minimum(np.r_[low, high, n - 1], n - 1))
    return time[keep], values[keep]


def _path(x: np.ndarray, y: np.ndarray, points: int = 4 * SCREEN_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """An x-y path by stride (a path has no time axis to bucket), its last point kept."""
    if len(x) <= points:
        return x, y
    keep = np.unique(np.r_[np.arange(0, len(x), len(x) // points), len(x) - 1])
    return x[keep], y[keep]


def _position_error(signals, tracking):
    return np.hypot(signals[tracking["x"]] - signals[tracking["x_r"]], signals[tracking["y"]] - signals[tracking["y_r"]])


def _heading_error(signals, tracking):
    return np.angle(np.exp(1j * (signals[tracking["theta"]] - signals[tracking["theta_r"]])))


COINCIDE = 1e-2  # curves closer than this fraction of their span (a few pixels) are one line on screen


def _coinciding(runs: Mapping[str, tuple], tracking: Mapping) -> dict[str, str]:
    """For each variant whose position error and torques cannot be told from an earlier variant's on
    screen (everywhere within COINCIDE of their span): that earlier variant."""
    keys = (tracking["tau_l"], tracking["tau_r"])
    seen: list[tuple[str, list[np.ndarray]]] = []
    same = {}
    for label, (_, signals) in runs.items():
        curves = [_position_error(signals, tracking), *(signals[k] for k in keys)]
        for other, other_curves in seen:
            if all(len(a) == len(b) and np.max(np.abs(a - b)) <= COINCIDE * max(np.ptp(b), 1e-12)
                   for a, b in zip(curves, other_curves)):
                same[label] = other
                break
        seen.append((label, curves))
    return same


def startup_end(time: np.ndarray, steady_start: float) -> float:
    """End of the start-up window [s] drawn at full scale: :data:`STARTUP_FRACTION` of the run, at most
    :data:`STARTUP_MAX_S`, never past the steady window's start."""
    t0, t1 = float(time[0]), float(time[-1])
    return min(t0 + min(STARTUP_FRACTION * (t1 - t0), STARTUP_MAX_S), steady_start)


def _window(time: np.ndarray, values: np.ndarray, start: float, end: float = math.inf):
    keep = (time >= start) & (time <= end)
    return screen(time[keep], values[keep])


def _label_inside(ax, text: str) -> None:
    ax.text(0.01, 0.96, text, transform=ax.transAxes, ha="left", va="top", fontsize=7,
            bbox=dict(boxstyle="round,pad=0.2", fc="white", ec="0.7", alpha=0.85))


def _caption(fig, caption: str, failed: Optional[Mapping[str, str]]) -> None:
    """What the figure shows (scenario, disturbance, overrides) at the bottom; what is not drawn, at the top."""
    if caption:
        fig.text(0.005, 0.004, caption, ha="left", va="bottom", fontsize=8, wrap=True,
                 bbox=dict(boxstyle="round,pad=0.3", fc="0.96", ec="0.75"))
    if failed:
        reasons = "; ".join(f"{name}: {_first_clause(why)}" for name, why in failed.items())
        fig.text(0.005, 0.995, f"did not complete, not drawn: {reasons}", ha="left", va="top", fontsize=9,
                 color="C3")


def _metrics_table(ax, runs: Mapping[str, tuple], tracking: Mapping,
                   metrics_of: Optional[Mapping[str, Optional[Mapping]]]) -> None:
    """Per variant: the steady window's RMS and peak position error, the RMS torque and torque sign
    reversals per second of both wheels (the chattering count); the run's own metrics where given."""
    columns = (("rms_position_error_steady_m", "steady RMS\nerror [cm]", 100.0),
               ("max_position_error_steady_m", "steady peak\nerror [cm]", 100.0),
               ("rms_torque_Nm", "RMS torque\n[N m]", 1.0),
               ("torque_reversals_steady_per_s", "reversals\n[1/s]", 1.0))
    cells = []
    for label, (time, signals) in runs.items():
        metrics = (metrics_of or {}).get(label) or tracking_metrics_of(time, signals, tracking) or {}
        cells.append([label] + [f"{metrics.get(key, math.nan) * scale:.3g}" for key, _, scale in columns])
    ax.axis("off")
    table = ax.table(cellText=cells, colLabels=["variant"] + [heading for _, heading, _ in columns],
                     loc="upper center", cellLoc="center", colWidths=[0.24, 0.19, 0.19, 0.19, 0.17])
    table.auto_set_font_size(False)
    table.set_fontsize(8)
    table.scale(1.0, 2.2)
    for (row, _), cell in table.get_celld().items():
        if row == 0:
            cell.set_height(cell.get_height() * 1.6)  # two-line headings
    ax.set_title("steady window, per variant")


@panel_style
def comparison_figure(runs: Mapping[str, tuple], tracking: Mapping, stem: Path, title: str = "",
                      failed: Optional[Mapping[str, str]] = None, caption: str = "",
                      formats: Sequence[str] = ("png",),
                      metrics: Optional[Mapping[str, Optional[Mapping]]] = None) -> list[Path]:
    """The paper's Fig. 1 for several variants, drawn for a control reviewer, three rows:

    - x-y paths; position error and heading error (absolute) on log axes, over the whole run;
    - both wheels' torques in the start-up (its spike at full scale), then each wheel after it, at the
      scale of what follows;
    - the steady window per variant (each at its own scale): position error, both torques; and a table
      of the steady metrics and torque sign reversals per second.

    ``runs`` maps a label to (time, signals).  Each variant has its own colour and line style; a variant
    whose curves lie on another's line (within COINCIDE of their span) says so in the legend.  ``failed``
    maps each variant that did not complete to why: not drawn, named with its reason at the top.
    ``caption``: what the run was (scenario, disturbance, overrides; :func:`setup_caption`), at the bottom.
    ``metrics``: each variant's tracking metrics, as its run computed them (else computed here).
    """
    plt = pyplot()
    count = len(runs)
    fig = plt.figure(figsize=(16, 14 + 0.4 * max(count - 3, 0) + 0.15 * len(caption.splitlines())))
    grid = fig.add_gridspec(3, 3, height_ratios=(1.0, 1.0, 1.25))
    ax_xy, ax_err, ax_head = (fig.add_subplot(grid[0, k]) for k in range(3))
    ax_start, ax_tl, ax_tr = (fig.add_subplot(grid[1, k]) for k in range(3))
    steady_err = _stack(fig, grid[2, 0], count)
    steady_tau = _stack(fig, grid[2, 1], count)
    ax_table = fig.add_subplot(grid[2, 2])
    first_time, first = next(iter(runs.values()))
    same = _coinciding(runs, tracking)
    ax_xy.plot(*_path(first[tracking["x_r"]], first[tracking["y_r"]]), "k--", lw=2, label="reference")
    steady = steady_window_start(first_time, tracking)
    start_end = startup_end(first_time, steady)
    for k, (label, (time, signals)) in enumerate(runs.items()):
        name = f"{label} (on {same[label]}'s line: within {COINCIDE:.0%})" if label in same else label
        _draw_variant(k, label, name, time, signals, tracking, (ax_xy, ax_err, ax_head, ax_start, ax_tl, ax_tr),
                      (steady_err[k], steady_tau[k]), start_end, steady)
    ax_xy.plot(first[tracking["x"]][0], first[tracking["y"]][0], "ko", label="robot start")
    ax_xy.set(xlabel="x [m]", ylabel="y [m]", title=title or "x-y paths", aspect="equal")
    ax_err.set(xlabel="time [s]", ylabel="position error [m]", yscale="log", title="position error (log scale)")
    ax_head.set(xlabel="time [s]", ylabel="|heading error| [rad]", yscale="log", title="heading error (log scale)")
    ax_start.set(xlabel="time [s]", ylabel="wheel torque [N m]",
                 title=f"start-up [{first_time[0]:g}, {start_end:g}] s at full scale (faint: right wheel)")
    ax_tl.set(xlabel="time [s]", ylabel="left wheel torque [N m]", title=f"left wheel torque after {start_end:g} s")
    ax_tr.set(xlabel="time [s]", ylabel="right wheel torque [N m]", title=f"right wheel torque after {start_end:g} s")
    steady_err[0].set_title(f"position error in the steady window [{steady:g}, {first_time[-1]:g}] s, per variant")
    steady_tau[0].set_title("wheel torques about their means, steady window")
    steady_err[-1].set_xlabel("time [s]")
    steady_tau[-1].set_xlabel("time [s]")
    _stack_ylabel(steady_err, "position error [m]")
    _stack_ylabel(steady_tau, "torque - its mean [N m]")
    steady_tau[0].legend(fontsize=6, loc="upper right")
    _metrics_table(ax_table, runs, tracking, metrics)
    for ax in (ax_xy, ax_err, ax_head, ax_start, ax_tl, ax_tr):
        _plain_ticks(ax)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    for ax in (*steady_err, *steady_tau):
        ax.grid(True, alpha=0.3)
    grid_layout(fig, 3, 3, titled_rows=True, caption_lines=len(caption.splitlines()) if caption else 0)
    _caption(fig, caption, failed)
    paths = save_figure(fig, Path(stem), formats)
    plt.close(fig)
    return paths


def _draw_variant(k: int, label: str, name: str, time, signals: Mapping, tracking: Mapping, panels: tuple,
                  steady_panels: tuple, start_end: float, steady: float) -> None:
    """The ``k``-th variant of a comparison in each of its panels: (x-y, position error, heading error,
    start-up torques, left and right torque after it) in its own colour and line style, and its steady
    window's error and torques about their means in a panel of its own."""
    ax_xy, ax_err, ax_head, ax_start, ax_tl, ax_tr = panels
    steady_err, steady_tau = steady_panels
    style = dict(color=f"C{k}", ls=STYLES[k % len(STYLES)], lw=max(2.2 - 0.5 * k, 0.8))
    error, tau_l, tau_r = _position_error(signals, tracking), signals[tracking["tau_l"]], signals[tracking["tau_r"]]
    ax_xy.plot(*_path(signals[tracking["x"]], signals[tracking["y"]]), label=name, **style)
    ax_err.plot(*screen(time, error), label=name, **style)
    ax_head.plot(*screen(time, np.abs(_heading_error(signals, tracking))), label=name, **style)
    ax_start.plot(*_window(time, tau_l, time[0], start_end), label=label, **style)
    ax_start.plot(*_window(time, tau_r, time[0], start_end), alpha=0.45, **style)
    ax_tl.plot(*_window(time, tau_l, start_end), label=name, **style)
    ax_tr.plot(*_window(time, tau_r, start_end), label=name, **style)
    solid = dict(color=f"C{k}", lw=1.0)
    steady_err.plot(*_window(time, error, steady), **solid)
    # each wheel about its own mean: the ripple (chattering) at the scale it has, the means in the label
    means = []
    for values, alpha, wheel in ((tau_l, 1.0, "left"), (tau_r, 0.5, "right (faint)")):
        t_w, v_w = _window(time, values, steady)
        mean = float(np.mean(values[time >= steady]))
        steady_tau.plot(t_w, v_w - mean, alpha=alpha, label=wheel, **solid)
        means.append(mean)
    _label_inside(steady_err, label)
    _label_inside(steady_tau, f"{label}: means {means[0]:.3g}, {means[1]:.3g} N m")


def _symlog_ticks(values: np.ndarray, linear: float) -> list[float]:
    """0, the layer's edges ±``linear`` and the powers of ten beyond them up to the data's extent."""
    top = float(np.nanmax(np.abs(values))) if len(values) else linear
    powers = [10.0 ** k for k in range(math.ceil(math.log10(linear * 3.0)), math.ceil(math.log10(max(top, linear))) + 1)]
    return sorted({0.0, linear, -linear, *powers, *(-p for p in powers)})


def _plain_ticks(ax) -> None:
    """Log and symlog axes labelled "0.01", "1e-05" in plain text: matplotlib's "$10^{-2}$" goes through its
    TeX parser, a fifth of a figure's drawing time.  No minor ticks on them: eight per decade over five
    decades, each a tick object of its own, were a third of a run figure's drawing time."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullLocator
    if ax.get_yscale() in ("log", "symlog"):
        if ax.get_yscale() == "log":
            low, high = ax.get_ylim()
            if high / low < 1e3:  # a decade or two: labelled 1, 2, 5 steps in place of the minor ticks
                ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
        ax.yaxis.set_major_formatter(FuncFormatter(lambda value, _: f"{value:g}"))
        ax.yaxis.set_minor_locator(NullLocator())


def _stack(fig, cell, count: int) -> list:
    """``count`` panels stacked in one grid cell, sharing the time axis (only the lowest shows its ticks)."""
    from matplotlib.ticker import FuncFormatter
    inner = cell.subgridspec(count, 1, hspace=0.12)
    axes = [fig.add_subplot(inner[0])]
    axes += [fig.add_subplot(inner[k], sharex=axes[0]) for k in range(1, count)]
    for ax in axes[:-1]:
        ax.tick_params(labelbottom=False)
    for ax in axes:
        ax.tick_params(axis="y", labelsize=7)
        ax.yaxis.get_major_locator().set_params(nbins=3)
        # each tick its own short number: no "1e-5" multiplier over a thin panel, on the one above it
        ax.yaxis.set_major_formatter(FuncFormatter(lambda value, _: f"{value:.3g}"))
    return axes


def _stack_ylabel(axes: list, text: str) -> None:
    """One y label for a stack of panels, beside its middle one."""
    axes[len(axes) // 2].set_ylabel(text)


@panel_style
def run_figures(time, signals: Mapping, tracking: Mapping, stem: Path, title: str = "", caption: str = "",
                boundary_layers: Optional[tuple[float, float]] = None,
                learned: Optional[Mapping[str, tuple[np.ndarray, np.ndarray]]] = None,
                formats: Sequence[str] = ("png",)) -> list[Path]:
    """One run: x-y path, position and heading error (log scales), the torques in the start-up and after
    it, and (when recorded) the sliding variables S1, S2 against their boundary layers ``boundary_layers``
    (of sat(S/phi), when given), the weight norms and V; and, per channel of ``learned`` ({label: (g_hat,
    true uncertainty)}, analysis/uncertainty.py), the network's estimate against the truth after the
    start-up.  One panel each, three to a row, no empty row.  A diagnostic that is zero throughout (SMC
    has no network) is left out and the caption says so."""
    plt = pyplot()
    recorded = [(name, label) for name, label in DIAGNOSTICS if name in signals]
    extra = [(name, label) for name, label in recorded if np.any(signals[name] != 0)]
    zero = [name.split(".", 1)[-1] for name, _ in recorded if (name, _) not in extra]
    if zero:
        caption = (caption + "\n" if caption else "") + f"not drawn, zero throughout: {', '.join(zero)}"
    learned = {label: pair for label, pair in (learned or {}).items() if np.any(pair[0] != 0)}
    panels = 5 + len(extra) + len(learned)
    rows = math.ceil(panels / 3)
    fig = plt.figure(figsize=(15, 4 * rows + 0.15 * len(caption.splitlines())))
    axes = [fig.add_subplot(rows, 3, k + 1) for k in range(panels)]  # the last row's unused places left out
    steady = steady_window_start(time, tracking)
    start_end = startup_end(time, steady)
    tau_l, tau_r = signals[tracking["tau_l"]], signals[tracking["tau_r"]]
    ax = axes[0]
    ax.plot(*_path(signals[tracking["x_r"]], signals[tracking["y_r"]]), "k--", label="reference")
    ax.plot(*_path(signals[tracking["x"]], signals[tracking["y"]]), label="robot")
    ax.set(xlabel="x [m]", ylabel="y [m]", title=title or "x-y path", aspect="equal")
    ax.legend(fontsize=8)
    axes[1].plot(*screen(time, _position_error(signals, tracking)))
    axes[1].set(xlabel="time [s]", ylabel="position error [m]", yscale="log", title="position error (log scale)")
    axes[2].plot(*screen(time, np.abs(_heading_error(signals, tracking))))
    axes[2].set(xlabel="time [s]", ylabel="|heading error| [rad]", yscale="log", title="heading error (log scale)")
    for ax, begin, end, what in ((axes[3], time[0], start_end, f"start-up [{time[0]:g}, {start_end:g}] s, full scale"),
                                 (axes[4], start_end, math.inf, f"after {start_end:g} s")):
        ax.plot(*_window(time, tau_l, begin, end), label="left")
        ax.plot(*_window(time, tau_r, begin, end), label="right")
        ax.set(xlabel="time [s]", ylabel="wheel torque [N m]", title=f"wheel torques, {what}")
        ax.legend(fontsize=8)
    for ax, (name, label) in zip(axes[5:], extra):
        ax.plot(*screen(time, signals[name]))
        if boundary_layers and name in SLIDING:
            layer = boundary_layers[SLIDING.index(name)]
            # linear inside the layer, logarithmic outside: the start-up's excursion and the layer both legible
            ax.set_yscale("symlog", linthresh=layer)
            ax.set_yticks(_symlog_ticks(signals[name], layer))
            ax.axhspan(-layer, layer, color="C2", alpha=0.2,
                       label=f"boundary layer ±{layer:g} (linear scale inside)")
            ax.legend(fontsize=8)
        ax.set(xlabel="time [s]", ylabel=label)
    for ax, (label, (estimate, truth)) in zip(axes[5 + len(extra):], learned.items()):
        ax.plot(*_window(time, truth, start_end), color="0.6", lw=0.8, label="true uncertainty (plant)")
        ax.plot(*_window(time, estimate, start_end), color="C3", label="network estimate g_hat")
        ax.set(xlabel="time [s]", ylabel=label, title=f"learned vs true, {label.split(' [')[0]}, after {start_end:g} s")
        ax.legend(fontsize=8)
    for ax in axes:
        _plain_ticks(ax)
        ax.grid(True, alpha=0.3)
    grid_layout(fig, rows, 3, titled_rows=True, caption_lines=len(caption.splitlines()) if caption else 0)
    _caption(fig, caption, None)
    paths = save_figure(fig, Path(stem), formats)
    plt.close(fig)
    return paths
