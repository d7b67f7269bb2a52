"""What a figure's caption says about the run it shows: the scenario, the disturbance, the variant's
settings and every override; and the controller's boundary layer for the sliding-variable panels.

Robot-specific (like tracking.py): the plant is the component of ``[analysis.tracking] x``, the
controller that of ``tau_l``; the disturbance is every parameter of the plant whose name starts with
``tau_d`` (the RobotPlant FMU's ``tau_d_const_*``, ``tau_d_amp_*``, ...), its non-zero values listed.
"""
from __future__ import annotations

import math
import textwrap
from typing import Any, Mapping, Optional, Sequence

from asmc_cosim.fmus.model.control import boundary_layer

from ..scenario import Scenario

DISTURBANCE_PREFIX = "tau_d"
CAPTION_WIDTH = 200  # characters per caption line (a 15-16 in wide figure at 8 pt)
BOUNDARY_LAYER = "phi_b"  # the controller's boundary layer of sat(S/phi_b) [same unit as S]


def start_value(scenario: Scenario, component: str, variable: str) -> Any:
    """The value ``variable`` of ``component`` starts with in this scenario: its start value if the scenario
    sets one, else the FMU's declared start (None when neither exists)."""
    comp = scenario.components.get(component)
    if comp is None:
        return None
    if variable in comp.parameters:
        return comp.parameters[variable]
    declared = comp.archive.variables.get(variable)
    return getattr(declared, "start", None) if declared is not None else None


def _number(value: Any) -> Optional[float]:
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    return number if math.isfinite(number) else None


def _settings(values: Mapping[tuple[str, str], Any]) -> str:
    def shown(value: Any) -> str:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return f"{value:g}"
        return str(value)
    return ", ".join(f"{c}.{v} = {shown(value)}" for (c, v), value in values.items())


def disturbance(scenario: Scenario) -> str:
    """The plant's disturbance parameters that are not zero, e.g. "tau_d_const_l = 0.5, tau_d_const_r = 2"."""
    tracking = scenario.analysis.get("tracking") or {}
    plant = str(tracking.get("x", "")).split(".", 1)[0]
    comp = scenario.components.get(plant)
    if comp is None:
        return ""
    names = sorted(n for n, v in comp.archive.variables.items()
                   if n.startswith(DISTURBANCE_PREFIX) and getattr(v, "causality", "") == "parameter")
    values = {n: _number(start_value(scenario, plant, n)) for n in names}
    shown = [f"{n} = {v:g}" for n, v in values.items() if v]
    return ", ".join(shown) if names else ""


def setup_caption(scenario: Scenario, variants: Sequence[str] = (), overrides: Mapping[tuple[str, str], Any] = None
                  ) -> str:
    """Two or three lines: the scenario and its experiment; the disturbance; the variant's settings (or each
    compared variant's) and the ``--set`` overrides.  ``scenario`` is the scenario as run (a variant
    applied, for one run) or the base one (a compare, with ``variants`` and ``overrides``)."""
    exp = scenario.experiment
    lines = [f"scenario {scenario.name}" + (f": {scenario.description}" if scenario.description else "") +
             f"  ({exp.stop - exp.start:g} s at a {exp.step * 1e3:g} ms step, {exp.algorithm})"]
    acting = disturbance(scenario)
    lines.append(f"disturbance: {acting} [N m]" if acting else "disturbance: none")
    if scenario.events:  # what changes during the run: the figure's curves bend there
        lines += textwrap.wrap("events: " + "; ".join(f"at {e.time:g} s {_settings(e.values)}" for e in scenario.events),
                               CAPTION_WIDTH)
    settings = []
    if scenario.variant and not variants:
        settings.append(f"variant {scenario.variant}: {_settings(scenario.variants.get(scenario.variant, {}))}")
    for name in variants:
        settings.append(f"{name}: {_settings(scenario.variants.get(name, {})) or 'the scenario as it is'}")
    given = overrides if overrides is not None else scenario.overrides
    if given:
        settings.append(f"--set: {_settings(given)}")
    if settings:
        lines += textwrap.wrap("; ".join(settings), CAPTION_WIDTH)
    return "\n".join(lines)


def number_start_value(scenario: Scenario, component: str, variable: str) -> Optional[float]:
    """:func:`start_value` as a finite float, else None."""
    return _number(start_value(scenario, component, variable))


def boundary_layers(scenario: Scenario) -> Optional[tuple[float, float]]:
    """The controller's boundary layer of S1 and of S2 at the scenario's step [same units as S], if it has one
    (our AsmcController), else None: phi_b, or gain_bound_i h p_i where that is wider (ControllerParams)."""
    tracking = scenario.analysis.get("tracking") or {}
    controller = str(tracking.get("tau_l", "")).split(".", 1)[0]
    phi_b = number_start_value(scenario, controller, BOUNDARY_LAYER)
    if not phi_b or phi_b <= 0:
        return None
    step = scenario.experiment.step
    layers = []
    for channel in (1, 2):
        bound = number_start_value(scenario, controller, f"gain_bound{channel}") or 0.0
        gain = number_start_value(scenario, controller, f"p{channel}") or 0.0
        layers.append(boundary_layer(phi_b, bound, gain, step))  # the controller's own rule
    return layers[0], layers[1]
