"""Issue 36 item 2: the polar coordinates' origin (``pole_x``, ``pole_y``) is a controller parameter.  The
surface is singular at the pole (1/rho terms); the paper's pole is the world origin, which the envelope's
starts pass near.  Moving the pole is a change of coordinates of the same motion, and keeps the singularity
away from the robot."""
import numpy as np
import pytest

from asmc_cosim.fmus.model import SimulationDiverged, simulate
from asmc_cosim.fmus.model.control import ControllerParams, TrackingController
from asmc_cosim.fmus.model.paper import IMPROVED, paper_controller, paper_reference
from asmc_cosim.fmus.model.reference import ArcReference
from asmc_cosim.fmus.model.robot import Disturbance, RobotParams, RobotPlant

RNG = np.random.default_rng(36)


def test_a_pole_is_the_surface_of_robot_and_reference_taken_relative_to_it():
    """compute() with a pole p equals compute() with the world's pole on positions less p, bit for bit."""
    pole = (-100.0, -37.5)
    moved = TrackingController(ControllerParams(pole_x=pole[0], pole_y=pole[1]))
    origin = TrackingController(ControllerParams())
    for _ in range(50):
        x, y, x_r, y_r = RNG.uniform(-5.0, 5.0, size=4)
        theta, v, w, theta_r, v_r, w_r, vdot_r, wdot_r = RNG.uniform(-2.0, 2.0, size=8)
        a = moved.compute(x, y, theta, v, w, x_r, y_r, theta_r, v_r, w_r, vdot_r, wdot_r)
        b = origin.compute(x - pole[0], y - pole[1], theta, v, w, x_r - pole[0], y_r - pole[1], theta_r, v_r, w_r,
                           vdot_r, wdot_r)
        assert (a.tau_l, a.tau_r, a.surface) == (b.tau_l, b.tau_r, b.surface)


def _from(start, **overrides):
    plant = RobotPlant(params=RobotParams(), disturbance=Disturbance.paper_constant(),
                       initial_state=(*start, 0.0, 0.0))
    return simulate(plant, paper_controller("asmc-improved", **overrides), paper_reference(), 20.0, 1e-3)


def test_a_start_near_the_worlds_origin_diverges_with_the_papers_pole_and_tracks_with_the_shipped_one():
    """0.28 m from the world's origin, 1.3 m from the reference's start: measured, the paper's pole diverges
    at 1.08 s; the shipped pole (IMPROVED, 141 m away) tracks to 1.3 cm with at most 11 N m."""
    start = (-0.2, -0.2, 1.0)
    with pytest.raises(SimulationDiverged):
        _from(start, pole_x=0.0, pole_y=0.0)
    run = _from(start)
    steady = run["position_error"][run.time >= 10.0]
    assert np.sqrt(np.mean(steady ** 2)) < 0.02
    assert max(np.abs(run["tau_l"]).max(), np.abs(run["tau_r"]).max()) < 20.0


def test_the_shipped_pole_is_far_from_the_papers_workspace():
    """The reference arc (radius 50 m, 20 s at up to twice the paper's speed) and every envelope start stay
    more than 100 m from it."""
    pole = np.array([IMPROVED["pole_x"], IMPROVED["pole_y"]])
    for speed_factor in (0.5, 1.0, 2.0):
        arc = ArcReference(v=5.0 * speed_factor, w=-0.1 * speed_factor)
        points = np.array([(p.x, p.y) for p in (arc.evaluate(t) for t in np.linspace(0.0, 20.0, 401))])
        assert np.hypot(*(points - pole).T).min() > 100.0
    assert np.hypot(*(np.array([0.7071, 0.7071]) - pole)) - 2.0 > 100.0  # the starts: within 2 m of the arc's
