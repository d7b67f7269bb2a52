"""Polar kinematics: angle wrapping, J(q) z and c(q, z) by finite differences, M(q) J(q) = I."""
import math

import numpy as np
import pytest

from asmc_cosim.fmus.model import FigureEightReference
from asmc_cosim.fmus.model.polar import (from_polar, polar_curvature_terms, polar_jacobian, polar_rates, surface_map,
                              to_polar, wrap_angle)


@pytest.mark.parametrize("angle", [0.0, 1e-17, -1e-17, math.pi, -math.pi, 3 * math.pi, -3.2, 7.0, 1e6, -1e6])
def test_wrap_angle_lands_in_half_open_interval_and_keeps_the_angle(angle):
    wrapped = wrap_angle(angle)
    assert -math.pi < wrapped <= math.pi
    assert math.cos(wrapped) == pytest.approx(math.cos(angle), abs=1e-9)
    assert math.sin(wrapped) == pytest.approx(math.sin(angle), abs=1e-9)


def test_small_angles_are_not_rounded_by_wrapping():
    assert wrap_angle(1e-17) == 1e-17


def test_polar_round_trip():
    for rho, phi, theta in [(7.3, 2.38, -0.38), (1.0, math.pi / 4, 1.46), (0.5, -3.0, 2.0)]:
        assert to_polar(*from_polar(rho, phi, theta)) == pytest.approx((rho, phi, theta), rel=1e-14)


def _polar_path(t):
    """Polar coordinates along a figure-eight: a unicycle motion with time-varying (v, w)."""
    ref = FigureEightReference(center_x=6.0, center_y=-4.0).evaluate(t)
    rho, phi, theta = to_polar(ref.x, ref.y, ref.theta)
    return np.array([rho, phi, theta]), ref


def test_polar_rates_equal_finite_differences_along_a_unicycle_motion():
    delta = 1e-5
    for t in np.linspace(0.0, 30.0, 41):
        (q_plus, _), (q_minus, _) = _polar_path(t + delta), _polar_path(t - delta)
        q, ref = _polar_path(t)
        fd = (q_plus - q_minus) / (2 * delta)
        fd[1:] = [(wrap_angle(q_plus[i] - q_minus[i])) / (2 * delta) for i in (1, 2)]
        rates = np.array(polar_rates(*q, ref.v, ref.w))
        J = np.array(polar_jacobian(*q))
        assert rates == pytest.approx(J @ np.array([ref.v, ref.w]), rel=1e-14)
        assert np.abs(fd - rates).max() < 1e-7 * max(1.0, np.abs(rates).max())


def test_polar_accelerations_equal_second_differences():
    delta = 1e-4
    for t in np.linspace(0.5, 30.0, 23):
        qs = [_polar_path(t + k * delta)[0] for k in (-1, 0, 1)]
        q, ref = _polar_path(t)
        second = np.array([qs[2][0] - 2 * qs[1][0] + qs[0][0],
                           wrap_angle(qs[2][1] - qs[1][1]) - wrap_angle(qs[1][1] - qs[0][1]),
                           wrap_angle(qs[2][2] - qs[1][2]) - wrap_angle(qs[1][2] - qs[0][2])]) / delta ** 2
        J = np.array(polar_jacobian(*q))
        model = J @ np.array([ref.vdot, ref.wdot]) + np.array(polar_curvature_terms(*q, ref.v, ref.w))
        assert np.abs(second - model).max() < 1e-5 * max(1.0, np.abs(model).max())


def test_surface_map_is_a_left_inverse_of_the_jacobian():
    rng = np.random.default_rng(3)
    for _ in range(100):
        q = (rng.uniform(0.01, 50), rng.uniform(-np.pi, np.pi), rng.uniform(-np.pi, np.pi))
        product = np.array(surface_map(*q)) @ np.array(polar_jacobian(*q))
        assert np.abs(product - np.eye(2)).max() < 1e-13
