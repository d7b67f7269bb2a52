"""Wavelet networks: gradients by finite differences, sigma-decay, adaptation direction, bounds, state (check 7)."""
import math

import numpy as np
import pytest

from asmc_cosim.fmus.model import WaveletNetwork, WnnParams
from asmc_cosim.fmus.model.wnn import mexican_hat


def test_mexican_hat_values():
    assert mexican_hat(np.array([0.0, 1.0, -1.0]))[0] == 1.0
    assert mexican_hat(np.array([1.0]))[0] == 0.0
    assert mexican_hat(np.array([2.0]))[0] == pytest.approx(-3 * math.exp(-2))


def _activations(net: WaveletNetwork, inputs):
    return net.evaluate(inputs).phi.copy()


def test_activation_gradients_match_finite_differences():
    net = WaveletNetwork(WnnParams(nodes=6, seed=4))
    rng = np.random.default_rng(0)
    net.translations[:] += rng.uniform(-0.3, 0.3, net.translations.shape)
    net.dilations[:] = rng.uniform(0.5, 3.0, net.dilations.shape)
    inputs = (0.7, -1.3, 4.0, 0.4)
    dphi_dm, dphi_dd = net.activation_gradients(net.evaluate(inputs))
    h = 1e-6
    for array, grad in ((net.translations, dphi_dm), (net.dilations, dphi_dd)):
        for k, i, j in [(0, 0, 0), (1, 3, 5), (0, 2, 3), (1, 1, 2), (0, 3, 1)]:
            saved = array[k, i, j]
            array[k, i, j] = saved + h
            up = _activations(net, inputs)[k, j]
            array[k, i, j] = saved - h
            down = _activations(net, inputs)[k, j]
            array[k, i, j] = saved
            assert grad[k, i, j] == pytest.approx((up - down) / (2 * h), rel=1e-6, abs=1e-10)


def test_gradients_stay_finite_where_a_factor_is_zero():
    """psi(z) = 0 at |z| = 1: the product over the other inputs must not divide by it."""
    net = WaveletNetwork(WnnParams(nodes=3, seed=1))
    net.translations[:, 0, :] = 0.0
    net.dilations[:, 0, :] = 1.0
    ev = net.evaluate((2.0, 0.1, 0.2, 0.3))  # z_0j = 1 exactly
    dphi_dm, _ = net.activation_gradients(ev)
    assert np.all(ev.phi == 0.0)
    assert np.all(np.isfinite(dphi_dm)) and np.any(dphi_dm[:, 0, :] != 0.0)


def test_with_zero_error_weights_decay_as_exp_minus_lambda_sigma_t():
    lam, sigma, h, t_end = 0.8, 0.1, 1e-3, 5.0
    net = WaveletNetwork(WnnParams(lambdas=(lam, lam), sigma=sigma, seed=2))
    rng = np.random.default_rng(1)
    start = net.theta0 + rng.uniform(-1, 1, net.theta.shape)
    net.theta[:] = start
    ev = net.evaluate((0.1, 0.2, 1.0, 0.0))
    for _ in range(round(t_end / h)):
        net.adapt(ev, (0.0, 0.0), h)
    clamped = net.dilations <= net.params.dilation_min  # the floor may hold some dilations
    free = np.ones_like(net.theta, dtype=bool)
    free[:, net._slices[2]] = ~clamped.reshape(2, -1)
    deviation, initial = (net.theta - net.theta0)[free], (start - net.theta0)[free]
    # Euler at the control rate: exactly (1 - h lambda sigma)^n, within O(h) of exp(-lambda sigma t).
    assert np.abs(deviation - initial * (1 - h * lam * sigma) ** round(t_end / h)).max() < 1e-12
    assert np.abs(deviation - initial * np.exp(-lam * sigma * t_end)).max() < 1e-4 * np.abs(initial).max()
    assert free.mean() > 0.9


def test_a_persistent_positive_error_raises_the_estimate():
    net = WaveletNetwork(WnnParams(lambdas=(1.0, 1.0)))
    inputs = (0.3, -0.2, 4.0, -0.1)
    history = []
    for _ in range(2000):
        ev = net.evaluate(inputs)
        history.append(ev.g_hat)
        net.adapt(ev, (1.0, 0.5), 1e-3)
    g1, g2 = np.array(history).T
    assert g1[0] == 0.0 and g2[0] == 0.0
    assert np.all(np.diff(g1) > 0) and np.all(np.diff(g2) > 0)
    net.reset()
    for _ in range(500):
        net.adapt(net.evaluate(inputs), (-1.0, 0.0), 1e-3)
    assert net.evaluate(inputs).g_hat[0] < 0.0


def test_dilations_never_fall_below_the_floor():
    net = WaveletNetwork(WnnParams(lambdas=(200.0, 200.0), dilation_min=0.2))
    rng = np.random.default_rng(9)
    for _ in range(3000):
        inputs = rng.uniform(-3, 3, 4)
        net.adapt(net.evaluate(inputs), tuple(rng.uniform(-20, 20, 2)), 1e-3)
    assert net.dilations.min() >= 0.2
    assert net.all_finite()


def test_initialisation_is_seeded_with_node_zero_at_the_origin():
    a, b, c = (WaveletNetwork(WnnParams(seed=s)) for s in (3, 3, 4))
    assert np.array_equal(a.translations, b.translations)
    assert not np.array_equal(a.translations, c.translations)
    assert np.all(a.translations[:, :, 0] == 0.0)
    assert np.all(np.abs(a.translations) <= 1.0)
    assert np.all(a.dilations == 2.0) and np.all(a.weights == 0.0)


def test_state_round_trip_and_reset():
    net = WaveletNetwork()
    for _ in range(50):
        net.adapt(net.evaluate((0.2, 0.4, 3.0, 0.1)), (0.5, -0.5), 1e-3)
    saved = net.get_state()
    norms = net.weight_norms()
    net.reset()
    assert net.weight_norms() == (0.0, 0.0)
    net.set_state(saved)
    assert net.weight_norms() == norms
    with pytest.raises(ValueError, match="shape"):
        net.set_state([[0.0]])


def test_lyapunov_weight_term_measures_deviation_from_initial_values():
    net = WaveletNetwork(WnnParams(lambdas=(0.5, 2.0)))
    assert net.lyapunov_weight_term() == 0.0
    net.weights[0, 0] = 1.0
    net.weights[1, 0] = 2.0
    assert net.lyapunov_weight_term() == pytest.approx(1.0 / (2 * 0.5) + 4.0 / (2 * 2.0))
