"""Pure plant, reference and controller math (no FMI); see docs/control.md."""
from .closed_loop import SIGNALS, ClosedLoopResult, ParameterChange, SimulationDiverged, simulate, step_count
from .control import ControllerParams, ControlOutput, TrackingController
from .metrics import METRIC_DESCRIPTIONS, result_metrics, tracking_metrics
from .reference import ArcReference, FigureEightReference, ReferenceSample
from .robot import Disturbance, PlantOptions, RobotParams, RobotPlant
from .surface import SurfaceParams, sliding_surface
from .wnn import PAPER_LAMBDAS, WaveletNetwork, WnnParams

__all__ = [
    "SIGNALS", "ClosedLoopResult", "ParameterChange", "SimulationDiverged", "simulate", "step_count",
    "ControllerParams", "ControlOutput", "TrackingController",
    "METRIC_DESCRIPTIONS", "result_metrics", "tracking_metrics",
    "ArcReference", "FigureEightReference", "ReferenceSample",
    "Disturbance", "PlantOptions", "RobotParams", "RobotPlant",
    "SurfaceParams", "sliding_surface",
    "PAPER_LAMBDAS", "WaveletNetwork", "WnnParams",
]
