"""Figures (PNG and SVG) of recorded runs; plotting stays apart from the math."""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np

from ..observers import replacing

DIAGNOSTICS = (("controller.S1", "S1 [m/s]"), ("controller.S2", "S2 [rad/s]"),
               ("controller.W_norm1", "|W1|"), ("controller.W_norm2", "|W2|"), ("controller.V", "V"))


def pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def save_figure(fig, stem: Path) -> list[Path]:
    paths = [stem.with_suffix(".png"), stem.with_suffix(".svg")]
    for path in paths:
        with replacing(path) as partial:  # an interrupted drawing leaves no half-written image
            fig.savefig(partial, dpi=130, bbox_inches="tight", format=path.suffix[1:])
    return paths


def _position_error(signals, tracking):
    return np.hypot(signals[tracking["x"]] - signals[tracking["x_r"]], signals[tracking["y"]] - signals[tracking["y_r"]])


def comparison_figure(runs: Mapping[str, tuple], tracking: Mapping, stem: Path, title: str = "") -> list[Path]:
    """The paper's Fig. 1 style: x-y paths of the reference and of each variant, plus errors and torques.

    ``runs`` maps a label to (time, signals).
    """
    plt = pyplot()
    fig, (ax_xy, ax_err, ax_tau) = plt.subplots(1, 3, figsize=(16, 5))
    first_time, first = next(iter(runs.values()))
    ax_xy.plot(first[tracking["x_r"]], first[tracking["y_r"]], "k--", lw=2, label="reference")
    for label, (time, signals) in runs.items():
        ax_xy.plot(signals[tracking["x"]], signals[tracking["y"]], lw=1.3, label=label)
        ax_err.plot(time, _position_error(signals, tracking), lw=1.1, label=label)
        ax_tau.plot(time, signals[tracking["tau_r"]], lw=0.9, label=f"{label} tau_r")
    ax_xy.plot(first[tracking["x"]][0], first[tracking["y"]][0], "ko", label="robot start")
    ax_xy.set(xlabel="x [m]", ylabel="y [m]", title=title or "x-y plot", aspect="equal")
    ax_err.set(xlabel="t [s]", ylabel="position error [m]", yscale="log", title="tracking error")
    ax_tau.set(xlabel="t [s]", ylabel="tau_r [N m]", title="right wheel torque")
    for ax in (ax_xy, ax_err, ax_tau):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    paths = save_figure(fig, Path(stem))
    plt.close(fig)
    return paths


def run_figures(time, signals: Mapping, tracking: Mapping, stem: Path, title: str = "") -> list[Path]:
    """One run: x-y path, errors, torques and (when recorded) sliding variables, weight norms and V."""
    plt = pyplot()
    extra = [(name, label) for name, label in DIAGNOSTICS if name in signals]
    rows = 2 + (len(extra) + 2) // 3
    fig, axes = plt.subplots(rows, 3, figsize=(15, 4 * rows))
    axes = axes.ravel()
    ax = axes[0]
    ax.plot(signals[tracking["x_r"]], signals[tracking["y_r"]], "k--", label="reference")
    ax.plot(signals[tracking["x"]], signals[tracking["y"]], label="robot")
    ax.set(xlabel="x [m]", ylabel="y [m]", title=title or "x-y plot", aspect="equal")
    ax.legend(fontsize=8)
    axes[1].plot(time, _position_error(signals, tracking))
    axes[1].set(xlabel="t [s]", ylabel="position error [m]", yscale="log")
    heading = np.angle(np.exp(1j * (signals[tracking["theta"]] - signals[tracking["theta_r"]])))
    axes[2].plot(time, heading)
    axes[2].set(xlabel="t [s]", ylabel="heading error [rad]")
    axes[3].plot(time, signals[tracking["tau_l"]], label="tau_l")
    axes[3].plot(time, signals[tracking["tau_r"]], label="tau_r")
    axes[3].set(xlabel="t [s]", ylabel="torque [N m]")
    axes[3].legend(fontsize=8)
    for ax, (name, label) in zip(axes[4:], extra):
        ax.plot(time, signals[name])
        ax.set(xlabel="t [s]", ylabel=label)
    for ax in axes[4 + len(extra):]:
        ax.axis("off")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    paths = save_figure(fig, Path(stem))
    plt.close(fig)
    return paths
