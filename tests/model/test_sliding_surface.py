"""Sliding surface: the identity of spec check 3 and Sdot = A zdot + Phi0 by central differences (check 4)."""
import math

import numpy as np
import pytest
from tiers import require_extra

from asmc_cosim.fmus.model import ArcReference, FigureEightReference, SurfaceParams, sliding_surface
from asmc_cosim.fmus.model.polar import polar_rates, surface_map, to_polar, wrap_angle
from asmc_cosim.fmus.model.surface import saturation, smooth_abs, smooth_sign


def random_robot_state(rng):
    rho, phi = rng.uniform(2.0, 20.0), rng.uniform(-np.pi, np.pi)
    return (rho * math.cos(phi), rho * math.sin(phi), rng.uniform(-np.pi, np.pi),
            rng.uniform(-3, 6), rng.uniform(-2, 2))


def test_surface_identity_velocity_error_against_virtual_command():
    """S = z_c - M(q_c) (qdot_r - K e - k0 |s_th| b), computed here from first principles."""
    rng = np.random.default_rng(7)
    ref_traj = FigureEightReference()
    for p in (SurfaceParams(), SurfaceParams(eps_e=0.0, eps_t=0.0), SurfaceParams(k0=1.5, k1=1, k2=3, k3=0.5)):
        for _ in range(100):
            x, y, th, v, w = random_robot_state(rng)
            ref = ref_traj.evaluate(rng.uniform(0, 30))
            st = sliding_surface(p, x, y, th, v, w, *ref)
            q_c, q_r = np.array(to_polar(x, y, th)), np.array(to_polar(ref.x, ref.y, ref.theta))
            e = np.array([q_c[0] - q_r[0], wrap_angle(q_c[1] - q_r[1]), wrap_angle(q_c[2] - q_r[2])])
            qdot_r = np.array(polar_rates(*q_r, ref.v, ref.w))
            edot = np.array(polar_rates(*q_c, v, w)) - qdot_r
            K = np.diag([p.k1, p.k2, p.k3])
            s = edot + K @ e
            sgn = (lambda z: math.tanh(z / p.eps_e)) if p.eps_e else np.sign
            abs_ = (lambda z: math.hypot(z, p.eps_t) - p.eps_t) if p.eps_t else abs
            b = np.array([sgn(e[0]), sgn(e[1]) / q_c[0], 0.0])
            virtual = qdot_r - K @ e - p.k0 * abs_(s[2]) * b
            expected = np.array([v, w]) - np.array(surface_map(*q_c)) @ virtual
            assert np.array([st.S1, st.S2]) == pytest.approx(expected, rel=1e-10, abs=1e-10)
            assert (st.rho_e, st.phi_e, st.theta_e) == pytest.approx(tuple(e), abs=1e-12)


def unicycle_path(state0, accel, delta):
    """Robot state at -delta and +delta along the exact motion with constant (vdot, wdot)."""
    def rhs(t, s):
        return [s[3] * math.cos(s[2]), s[3] * math.sin(s[2]), s[4], accel[0], accel[1]]
    out = []
    for t_end in (-delta, delta):
        solve_ivp = require_extra("scipy.integrate").solve_ivp  # the independent integrator
        sol = solve_ivp(rhs, (0.0, t_end), state0, method="DOP853", rtol=1e-13, atol=1e-15)
        out.append(sol.y[:, -1])
    return out


@pytest.mark.parametrize("params, reference", [
    (SurfaceParams(), FigureEightReference()),
    (SurfaceParams(), ArcReference()),
    (SurfaceParams(k0=1.8, k1=0.7, k2=3.0, k3=0.4, eps_e=0.2, eps_t=0.02), FigureEightReference(omega=0.5)),
], ids=["defaults-figure-eight", "defaults-arc", "other-gains"])
def test_sdot_equals_A_zdot_plus_phi0_by_central_differences(params, reference):
    rng = np.random.default_rng(11)
    delta = 1e-5
    worst = 0.0
    for _ in range(150):
        state = np.array(random_robot_state(rng))
        accel = rng.uniform(-3, 3, 2)
        t = rng.uniform(1, 30)
        minus, plus = unicycle_path(state, accel, delta)
        s_plus = sliding_surface(params, *plus, *reference.evaluate(t + delta))
        s_minus = sliding_surface(params, *minus, *reference.evaluate(t - delta))
        fd = np.array([s_plus.S1 - s_minus.S1, s_plus.S2 - s_minus.S2]) / (2 * delta)
        st = sliding_surface(params, *state, *reference.evaluate(t))
        A = np.array([[1.0, st.A12], [0.0, st.A22]])
        model = A @ accel + np.array([st.Phi0_1, st.Phi0_2])
        worst = max(worst, np.abs(fd - model).max() / max(1.0, np.abs(model).max()))
    assert worst < 1e-5


def test_sdot_with_pure_sign_functions_away_from_switching():
    """eps = 0: the switching functions are constant between switches, so the same identity holds there."""
    params = SurfaceParams(eps_e=0.0, eps_t=0.0)
    reference = FigureEightReference()
    rng = np.random.default_rng(5)
    delta, checked = 1e-6, 0
    while checked < 60:
        state = np.array(random_robot_state(rng))
        accel = rng.uniform(-3, 3, 2)
        t = rng.uniform(1, 30)
        st = sliding_surface(params, *state, *reference.evaluate(t))
        if min(abs(st.rho_e), abs(st.phi_e), abs(st.s_theta)) < 1e-2:
            continue  # too close to a switch for a clean difference
        minus, plus = unicycle_path(state, accel, delta)
        s_plus = sliding_surface(params, *plus, *reference.evaluate(t + delta))
        s_minus = sliding_surface(params, *minus, *reference.evaluate(t - delta))
        fd = np.array([s_plus.S1 - s_minus.S1, s_plus.S2 - s_minus.S2]) / (2 * delta)
        model = np.array([[1.0, st.A12], [0.0, st.A22]]) @ accel + np.array([st.Phi0_1, st.Phi0_2])
        assert np.abs(fd - model).max() < 1e-5 * max(1.0, np.abs(model).max())
        checked += 1


def test_smoothing_functions_and_their_derivatives():
    for eps in (0.05, 0.3):
        for x in np.linspace(-1, 1, 41):
            h = 1e-6
            for fn in (smooth_sign, smooth_abs):
                value, slope = fn(x, eps)
                assert slope == pytest.approx((fn(x + h, eps)[0] - fn(x - h, eps)[0]) / (2 * h), rel=1e-6, abs=1e-8)
    assert smooth_sign(0.3, 0.0) == (1.0, 0.0) and smooth_sign(-0.3, 0.0) == (-1.0, 0.0)
    assert smooth_abs(-0.3, 0.0) == (0.3, -1.0)
    assert smooth_abs(0.0, 0.05) == (0.0, 0.0)
    assert saturation(0.01, 0.05) == pytest.approx(0.2) and saturation(1.0, 0.05) == 1.0
    assert saturation(-1.0, 0.05) == -1.0 and saturation(-2.0, 0.0) == -1.0 and saturation(0.0, 0.0) == 0.0
