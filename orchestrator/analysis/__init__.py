"""Robot-specific analysis of recorded results: tracking metrics, figures, comparisons.

The master knows FMUs and variables only; this layer knows which recorded
signals are the robot's pose, the reference and the torques (the scenario's
``[analysis.tracking]`` table) and uses :mod:`fmus.model.metrics`.
"""
from .metrics import tracking_metrics_of
from .plots import comparison_figure, run_figures

__all__ = ["tracking_metrics_of", "comparison_figure", "run_figures"]
