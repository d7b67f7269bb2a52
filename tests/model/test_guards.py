"""Guards (check 10): A22 -> 0 under the invert_A law, rho_c = 0, guard counter."""
import math

import numpy as np
import pytest

from asmc_cosim.fmus.model import ControllerParams, FigureEightReference, SurfaceParams, TrackingController, sliding_surface


def _state_with_singular_A22(params: SurfaceParams):
    """A robot state where A22 = 1 + k0 sgn'(s_th) beta2 is zero to round-off (bisection on w)."""
    rng = np.random.default_rng(2)
    ref = FigureEightReference().evaluate(3.0)
    while True:
        rho, phi = rng.uniform(2, 15), rng.uniform(-np.pi, np.pi)
        x, y, th, v = rho * math.cos(phi), rho * math.sin(phi), rng.uniform(-np.pi, np.pi), rng.uniform(0, 5)
        lo, hi = -20.0, 20.0  # s_th sweeps from very negative to very positive with w
        a22 = lambda w: sliding_surface(params, x, y, th, v, w, *ref).A22
        if a22(lo) * a22(hi) < 0:
            break
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if a22(lo) * a22(mid) <= 0:
            hi = mid
        else:
            lo = mid
    return (x, y, th, v, 0.5 * (lo + hi)), ref


def test_invert_A_law_guards_a_singular_A22_and_counts_it():
    ctrl = TrackingController(ControllerParams(invert_A=True))
    state, ref = _state_with_singular_A22(ctrl._surface)
    out = ctrl.compute(*state, *ref)
    assert abs(out.surface.A22) < 1e-9
    assert out.guard_active
    assert math.isfinite(out.tau_l) and math.isfinite(out.tau_r)
    assert ctrl.guard_count == 0  # compute changes no state
    ctrl.advance(out, 1e-3)
    assert ctrl.guard_count == 1
    ctrl.reset()
    assert ctrl.guard_count == 0


def test_paper_law_needs_no_guard_at_the_same_state():
    ctrl = TrackingController(ControllerParams(invert_A=False))
    state, ref = _state_with_singular_A22(ctrl._surface)
    out = ctrl.compute(*state, *ref)
    assert not out.guard_active and math.isfinite(out.tau_l) and math.isfinite(out.tau_r)
    ctrl.advance(out, 1e-3)
    assert ctrl.guard_count == 0


@pytest.mark.parametrize("robot_xy, ref_xy", [((0.0, 0.0), (1.0, 1.0)), ((0.0, 0.0), (0.0, 0.0)),
                                               ((1e-300, -1e-300), (2.0, 0.0))])
def test_rho_at_the_origin_is_clamped_and_nothing_divides_by_zero(robot_xy, ref_xy):
    for algorithm in ("smc", "asmc"):
        ctrl = TrackingController(ControllerParams(algorithm=algorithm, invert_A=True))
        out = ctrl.compute(*robot_xy, 0.3, 1.0, 0.2, *ref_xy, 1.0, 5.0, -0.1, 0.0, 0.0)
        values = [out.tau_l, out.tau_r, *out.surface]
        assert all(math.isfinite(v) for v in values)
        ctrl.advance(out, 1e-3)
        assert ctrl.network is None or ctrl.network.all_finite()

