"""Figures (PNG and SVG) of recorded runs; plotting stays apart from the math.

Lines are drawn at screen resolution: a series longer than :data:`SCREEN_POINTS`
is reduced to the minimum and maximum of each of that many buckets (every
spike stays visible), so a 20 s run at 1 ms draws as fast as a short one.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping, Optional

import numpy as np

from ..observers import replacing
from .metrics import steady_window_start

#: Controller diagnostics drawn when recorded, with their labels and units.
DIAGNOSTICS = (("controller.S1", "S1 [m/s]"), ("controller.S2", "S2 [rad/s]"),
               ("controller.W_norm1", "|W1| [m/s²]"), ("controller.W_norm2", "|W2| [rad/s²]"),
               ("controller.V", "V (S·S/2 + weight terms; mixed units)"))
SCREEN_POINTS = 1500  # buckets per drawn series (two points each)
#: Line styles of the variants of a comparison, so that curves which coincide stay distinguishable.
STYLES = ("-", "--", ":", "-.")
#: Scientific notation (a factor such as 1e5 above the axis) from 1e5 and below 1e-4, and an offset (such
#: as -1e-3 above the axis) as soon as it saves 2 digits, so that tick labels stay short enough for the
#: fixed margins of grid_layout (a signal settling at -0.001 with 1e-5 of ripple gave -0.0010125).
PANEL_STYLE = {"axes.formatter.limits": (-4, 5), "axes.formatter.offset_threshold": 2}


def pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def save_figure(fig, stem: Path) -> list[Path]:
    paths = [stem.with_suffix(".png"), stem.with_suffix(".svg")]
    for path in paths:
        with replacing(path) as partial:  # an interrupted drawing leaves no half-written image
            fig.savefig(partial, dpi=130, format=path.suffix[1:])  # the margins are set: no bbox_inches
    return paths


def grid_layout(fig, rows: int, cols: int, titled_rows: bool = False) -> None:
    """Fixed margins for a grid of panels with tick labels, axis labels and a title on top: the same
    room every time, so they are set in inches.  (tight_layout measures every text of the figure to
    find them: about a third of the drawing time of a run's figure.)  ``titled_rows``: every panel has
    a title, so the rows need room for one more line."""
    width, height = fig.get_size_inches()
    # [in]: room for y tick labels of up to 8 characters (-0.00125) and the y label; x labels; a title
    left, right, bottom, top = 1.1, 0.25, 0.6, 0.5
    row_gap, col_gap = 0.8 + (0.3 if titled_rows else 0.0), 1.15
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


def comparison_figure(runs: Mapping[str, tuple], tracking: Mapping, stem: Path, title: str = "",
                      failed: Optional[Mapping[str, str]] = None) -> list[Path]:
    """The paper's Fig. 1 style for several variants: x-y paths, position and heading errors, both wheel
    torques over the run and, at the scale of the steady behaviour, in the steady window.

    ``runs`` maps a label to (time, signals).  Each variant has its own colour and line style; a variant
    whose curves lie on another's line (within COINCIDE of their span) says so in the legend.  ``failed``
    maps each variant that did not complete to why: not drawn, named with its reason at the top.
    """
    plt = pyplot()
    with plt.rc_context(PANEL_STYLE):
        fig, axes = plt.subplots(2, 3, figsize=(16, 9))
    (ax_xy, ax_err, ax_head), (ax_tl, ax_tr, ax_steady) = axes
    first_time, first = next(iter(runs.values()))
    same = _coinciding(runs, tracking)
    ax_xy.plot(*_path(first[tracking["x_r"]], first[tracking["y_r"]]), "k--", lw=2, label="reference")
    start = steady_window_start(first_time, tracking)
    for k, (label, (time, signals)) in enumerate(runs.items()):
        style = dict(color=f"C{k}", ls=STYLES[k % len(STYLES)], lw=max(2.2 - 0.5 * k, 0.8))
        name = f"{label} (on {same[label]}'s line: within {COINCIDE:.0%})" if label in same else label
        ax_xy.plot(*_path(signals[tracking["x"]], signals[tracking["y"]]), label=name, **style)
        ax_err.plot(*screen(time, _position_error(signals, tracking)), label=name, **style)
        ax_head.plot(*screen(time, _heading_error(signals, tracking)), label=name, **style)
        ax_tl.plot(*screen(time, signals[tracking["tau_l"]]), label=name, **style)
        ax_tr.plot(*screen(time, signals[tracking["tau_r"]]), label=name, **style)
        steady = time >= start
        ax_steady.plot(*screen(time[steady], signals[tracking["tau_l"]][steady]), label=f"{label} tau_l", **style)
        ax_steady.plot(*screen(time[steady], signals[tracking["tau_r"]][steady]), alpha=0.6,
                       label=f"{label} tau_r (faint)", **style)
    ax_xy.plot(first[tracking["x"]][0], first[tracking["y"]][0], "ko", label="robot start")
    ax_xy.set(xlabel="x [m]", ylabel="y [m]", title=title or "x-y plot", aspect="equal")
    ax_err.set(xlabel="t [s]", ylabel="position error [m]", yscale="log", title="position error")
    ax_head.set(xlabel="t [s]", ylabel="heading error [rad]", title="heading error")
    ax_tl.set(xlabel="t [s]", ylabel="tau_l [N m]", title="left wheel torque")
    ax_tr.set(xlabel="t [s]", ylabel="tau_r [N m]", title="right wheel torque")
    ax_steady.set(xlabel="t [s]", ylabel="torque [N m]",
                  title=f"both wheels in the steady window [{start:g}, {first_time[-1]:g}] s")
    for ax in axes.ravel():
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    grid_layout(fig, 2, 3, titled_rows=True)
    if failed:
        reasons = "; ".join(f"{name}: {_first_clause(why)}" for name, why in failed.items())
        fig.text(0.005, 0.995, f"did not complete, not drawn: {reasons}", ha="left", va="top", fontsize=9,
                 color="C3")
    paths = save_figure(fig, Path(stem))
    plt.close(fig)
    return paths


def run_figures(time, signals: Mapping, tracking: Mapping, stem: Path, title: str = "") -> list[Path]:
    """One run: x-y path, errors, torques and (when recorded) sliding variables, weight norms and V;
    one panel each, three to a row, no empty row."""
    plt = pyplot()
    extra = [(name, label) for name, label in DIAGNOSTICS if name in signals]
    panels = 4 + len(extra)
    rows = math.ceil(panels / 3)
    with plt.rc_context(PANEL_STYLE):
        fig, axes = plt.subplots(rows, 3, figsize=(15, 4 * rows))
    axes = axes.ravel()
    ax = axes[0]
    ax.plot(*_path(signals[tracking["x_r"]], signals[tracking["y_r"]]), "k--", label="reference")
    ax.plot(*_path(signals[tracking["x"]], signals[tracking["y"]]), label="robot")
    ax.set(xlabel="x [m]", ylabel="y [m]", title=title or "x-y plot", aspect="equal")
    ax.legend(fontsize=8)
    axes[1].plot(*screen(time, _position_error(signals, tracking)))
    axes[1].set(xlabel="t [s]", ylabel="position error [m]", yscale="log")
    axes[2].plot(*screen(time, _heading_error(signals, tracking)))
    axes[2].set(xlabel="t [s]", ylabel="heading error [rad]")
    axes[3].plot(*screen(time, signals[tracking["tau_l"]]), label="tau_l")
    axes[3].plot(*screen(time, signals[tracking["tau_r"]]), label="tau_r")
    axes[3].set(xlabel="t [s]", ylabel="torque [N m]")
    axes[3].legend(fontsize=8)
    for ax, (name, label) in zip(axes[4:], extra):
        ax.plot(*screen(time, signals[name]))
        ax.set(xlabel="t [s]", ylabel=label)
    for ax in axes[panels:]:
        fig.delaxes(ax)  # the last row's unused places (none are left blank in between)
    for ax in axes[:panels]:
        ax.grid(True, alpha=0.3)
    grid_layout(fig, rows, 3)
    paths = save_figure(fig, Path(stem))
    plt.close(fig)
    return paths
