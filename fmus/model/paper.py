"""The paper's experiment (control specification section 9) as ready-made objects.

Robot at (rho, phi, theta) = (7.3, 2.38, -0.38), at rest; reference from
(1, pi/4, 1.46) with (v_r, w_r) = (5, -0.1); actual m = 12 kg, I = 2.5 kg m^2;
nominal m0 = 8 kg, I0 = 5 kg m^2; 20 s at 1 ms.
"""
from __future__ import annotations

import math

from .control import ControllerParams, TrackingController, robust_switching_gains
from .polar import from_polar
from .reference import ArcReference
from .robot import Disturbance, PlantOptions, RobotParams, RobotPlant

ROBOT_START_POLAR = (7.3, 2.38, -0.38)
REFERENCE_START_POLAR = (1.0, math.pi / 4, 1.46)
REFERENCE_VELOCITY = (5.0, -0.1)
T_STOP = 20.0
STEP = 1e-3

DISTURBANCES = {"none": Disturbance, "constant": Disturbance.paper_constant,
                "sinusoidal": Disturbance.paper_sinusoidal}
#: The switching gains of the fair SMC baseline: Chwa's condition on both of the paper's disturbances, for
#: the nominal model (12.0 m/s^2 and 4.8 rad/s^2; the scenario files carry these values, a test checks them).
ROBUST_GAINS = tuple(round(p, 12) for p in robust_switching_gains(  # as written: 12.0, not 11.999999999999998
    (Disturbance.paper_constant(), Disturbance.paper_sinusoidal()), ControllerParams().nominal_model()))
#: ``asmc-improved``, the law shipped for the operating envelope (docs/control.md section 8): the paper's ASMC
#: with parameter projection (lambda = 1), switching gains by Chwa's condition (as smc-robust), the polar
#: coordinates' pole 141 m away from the paper's workspace (their singularity never near the robot),
#: |s_theta| smoothed over 1 rad/s (its slope, in A22, below 1 in the transients that made A22 negative),
#: twice the paper's linear reaching gain in channel 2 (a start-up lost at 5 ms, S2 growing while the torques
#: saturate) and channel 2's boundary layer at least 4 h p2 (its input gain A22 I0 / I reaches 8 in the
#: envelope: the sampled switching term flips sign at every step of 5 ms without it).
IMPROVED = {"algorithm": "asmc", "adaptation": "projection", "p1": ROBUST_GAINS[0], "p2": ROBUST_GAINS[1],
            "pole_x": -100.0, "pole_y": -100.0, "eps_t": 1.0, "q2": 2.0, "gain_bound2": 4.0}
#: Controller variants of the comparison: the SMC baseline (the paper's gains), SMC with the gains from
#: Chwa's condition (``smc-robust``, a fair baseline beyond the paper), ASMC with the tuned learning rate
#: (lambda = 1), ASMC with the paper's lambda = 0.003, and, beyond the paper, ``asmc-improved`` (IMPROVED)
#: and the projection law alone (``asmc-projection``).
VARIANTS = {"smc": lambda **kw: ControllerParams(algorithm="smc", **kw),
            "smc-robust": lambda **kw: ControllerParams(**{"algorithm": "smc", "p1": ROBUST_GAINS[0],
                                                           "p2": ROBUST_GAINS[1], **kw}),
            "asmc": lambda **kw: ControllerParams(algorithm="asmc", **kw),
            "asmc-literal": lambda **kw: ControllerParams.paper_literal(algorithm="asmc", **kw),
            "asmc-improved": lambda **kw: ControllerParams(**{**IMPROVED, **kw}),
            # the projection law alone, everything else the paper's (asmc-improved before the envelope): the
            # adaptation-law comparison of docs/control.md section 5; in the direct simulator only
            "asmc-projection": lambda **kw: ControllerParams(**{"algorithm": "asmc", "adaptation": "projection",
                                                                **kw})}


def paper_plant(disturbance: str = "constant", params: RobotParams | None = None,
                options: PlantOptions | None = None) -> RobotPlant:
    """The paper's robot (actual parameters unless given) under a named disturbance."""
    if disturbance not in DISTURBANCES:
        raise ValueError(f"unknown disturbance {disturbance!r}; choose one of {', '.join(DISTURBANCES)}")
    x, y, theta = from_polar(*ROBOT_START_POLAR)
    return RobotPlant(params=params or RobotParams(), disturbance=DISTURBANCES[disturbance](),
                      options=options or PlantOptions(), initial_state=(x, y, theta, 0.0, 0.0))


def paper_reference() -> ArcReference:
    """The paper's reference arc."""
    return ArcReference.from_polar(*REFERENCE_VELOCITY, *REFERENCE_START_POLAR)


def paper_controller(variant: str = "asmc", **overrides) -> TrackingController:
    """A controller of one of :data:`VARIANTS`, with optional parameter overrides."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; choose one of {', '.join(VARIANTS)}")
    return TrackingController(VARIANTS[variant](**overrides))
