"""Reference trajectories: closed forms obey the unicycle kinematics and their own derivatives."""
import math

import numpy as np
import pytest

from asmc_cosim.fmus.model import ArcReference, FigureEightReference
from asmc_cosim.fmus.model.polar import wrap_angle


def _finite_difference(traj, t, delta=1e-5):
    a, b = traj.evaluate(t - delta), traj.evaluate(t + delta)
    return [(b[i] - a[i]) / (2 * delta) if i != 2 else wrap_angle(b[2] - a[2]) / (2 * delta) for i in range(7)]


@pytest.mark.parametrize("traj", [ArcReference(), ArcReference(v=2.0, w=0.0, theta0=0.3),
                                  ArcReference(v=1.0, w=1e-10), FigureEightReference(),
                                  FigureEightReference(center_x=-5, amplitude_x=1.0, amplitude_y=3.0, omega=0.7)],
                         ids=["paper-arc", "line", "nearly-line", "figure-eight", "figure-eight-2"])
def test_reference_is_a_consistent_unicycle_motion(traj):
    for t in np.linspace(0.0, 40.0, 57):
        s = traj.evaluate(t)
        d = _finite_difference(traj, t)
        assert d[0] == pytest.approx(s.v * math.cos(s.theta), abs=1e-7)
        assert d[1] == pytest.approx(s.v * math.sin(s.theta), abs=1e-7)
        assert d[2] == pytest.approx(s.w, rel=1e-6, abs=1e-6)
        assert d[3] == pytest.approx(s.vdot, rel=1e-6, abs=1e-6)
        assert d[4] == pytest.approx(s.wdot, rel=1e-6, abs=1e-6)
        assert s.v > 0


def test_paper_arc_starts_at_the_papers_polar_pose_and_is_a_circle():
    arc = ArcReference.from_polar(5.0, -0.1, 1.0, math.pi / 4, 1.46)
    s0 = arc.evaluate(0.0)
    assert (math.hypot(s0.x, s0.y), math.atan2(s0.y, s0.x), s0.theta) == pytest.approx((1.0, math.pi / 4, 1.46))
    radius = 5.0 / 0.1
    cx, cy = s0.x + radius * math.sin(s0.theta), s0.y - radius * math.cos(s0.theta)
    for t in np.linspace(0, 60, 13):
        s = arc.evaluate(t)
        assert math.hypot(s.x - cx, s.y - cy) == pytest.approx(radius, rel=1e-12)
        assert (s.v, s.w, s.vdot, s.wdot) == (5.0, -0.1, 0.0, 0.0)


def test_straight_line_is_exact():
    line = ArcReference(v=2.0, w=0.0, x0=1.0, y0=-1.0, theta0=0.5)
    s = line.evaluate(3.0)
    assert (s.x, s.y) == pytest.approx((1.0 + 6.0 * math.cos(0.5), -1.0 + 6.0 * math.sin(0.5)), rel=1e-15)


def test_figure_eight_has_time_varying_velocities():
    traj = FigureEightReference()
    samples = np.array([traj.evaluate(t) for t in np.linspace(0, 31.4, 200)])
    assert np.ptp(samples[:, 3]) > 0.5 and np.ptp(samples[:, 4]) > 0.5
    assert np.abs(samples[:, 5]).max() > 0.1 and np.abs(samples[:, 6]).max() > 0.1
    assert np.hypot(samples[:, 0], samples[:, 1]).min() > 5.0  # stays off the polar singularity
