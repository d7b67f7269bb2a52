"""Robot-specific analysis of recorded results: tracking metrics, figures, comparisons.

The master knows FMUs and variables only; this layer knows which recorded
signals are the robot's pose, the reference and the torques (the scenario's
``[analysis.tracking]`` table) and uses :mod:`fmus.model.metrics`.

Its names are imported when first used (PEP 562): a command that prints a table (``analysis.tables``)
does not load numpy and the metrics for it, which were most of the command line's start-up.
"""
from importlib import import_module

#: The package's public names and the module each lives in.
_HOMES = {"tracking_metrics_of": "metrics", "comparison_figure": "plots", "run_figures": "plots"}
__all__ = list(_HOMES)


def __getattr__(name: str):
    if name in _HOMES:
        return getattr(import_module(f"{__name__}.{_HOMES[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
