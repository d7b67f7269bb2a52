"""Wavelet networks: gradients by finite differences, sigma-decay, adaptation direction, bounds, state (check 7)."""
import math

import numpy as np
import pytest

from asmc_cosim.fmus.model import WaveletNetwork, WnnParams, wnn_kernel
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


def _plain_step(net, theta, inputs, error, h):
    """One evaluate + adapt written plainly from the adaptation laws (new arrays everywhere), in the
    operation order the network documents; returns (g_hat, new theta)."""
    p, n = net.params, net.params.nodes
    size = 4 * n
    w, m, d = theta[:, :n], theta[:, n:n + size].reshape(2, 4, n), theta[:, n + size:].reshape(2, 4, n)
    x = np.multiply(inputs, 1.0 / np.asarray(p.input_scale))
    z = (x[:, None] - m) / d
    z2 = z * z
    gauss = np.exp(z2 * -0.5)
    psi = (1.0 - z2) * gauss
    phi = np.prod(psi, axis=1)
    g_hat = (float(np.dot(w[0], phi[0])), float(np.dot(w[1], phi[1])))
    before, after = np.ones_like(psi), np.ones_like(psi)
    before[:, 1:] = np.cumprod(psi[:, :-1], axis=1)
    after[:, -2::-1] = np.cumprod(psi[:, :0:-1], axis=1)
    slope = (z2 - 3.0) * z * gauss * before * after / d
    h_lambdas = h * np.asarray(p.lambdas).reshape(2, 1)
    lam_e = h_lambdas * np.array(error).reshape(2, 1)
    grad = np.concatenate([phi * lam_e, (slope * ((-lam_e) * w)[:, None, :]).reshape(2, size),
                           (slope * ((-lam_e) * w)[:, None, :] * z).reshape(2, size)], axis=1)
    if p.adaptation == "sigma":
        decay = 1.0 - h_lambdas * p.sigma
        new = theta * decay + grad + (h_lambdas * p.sigma) * net.theta0
        new[:, n + size:] = np.maximum(new[:, n + size:], p.dilation_min)
    elif p.adaptation == "e-modification":
        leak = (h_lambdas * p.sigma) * np.abs(np.array(error)).reshape(2, 1)
        new = theta * (1.0 - leak) + grad + net.theta0 * leak
        new[:, n + size:] = np.maximum(new[:, n + size:], p.dilation_min)
    else:
        new = theta + grad
        new[:, n:n + size] = np.clip(new[:, n:n + size], -p.translation_max, p.translation_max)
        new[:, n + size:] = np.clip(new[:, n + size:], p.dilation_min, p.dilation_max)
        for k in range(2):
            norm = np.linalg.norm(new[k, :n])
            if norm > p.weight_max:
                new[k, :n] = new[k, :n] * (p.weight_max / norm)
    return g_hat, new


#: Every law, with bounds small enough that the projection acts during the 400 steps.
LAWS = {"sigma": WnnParams(lambdas=(1.0, 0.5), sigma=0.1),
        "e-modification": WnnParams(lambdas=(1.0, 0.5), sigma=0.3, adaptation="e-modification"),
        "projection onto the ball": WnnParams(lambdas=(1.0, 0.5), adaptation="projection", weight_max=0.02),
        "projection onto the boxes": WnnParams(lambdas=(50.0, 20.0), adaptation="projection",
                                               translation_max=1.0, dilation_max=2.001)}


@pytest.mark.parametrize("law", LAWS)
@pytest.mark.parametrize("implementation", ["numpy", "compiled kernel"])
def test_the_buffered_step_is_bit_identical_to_the_laws_written_plainly(law, implementation):
    """The hot path reuses buffers and views, or runs in the compiled kernel; every value it produces,
    over 400 adapted steps with varied inputs and errors, equals the plain formulation of its law (the
    module docstring) bit for bit."""
    kernel = None if implementation == "numpy" else wnn_kernel.default()
    if implementation != "numpy":
        assert kernel is not None, wnn_kernel.describe()  # CI has a compiler: the kernel must be in use
    net = WaveletNetwork(LAWS[law], kernel=kernel)
    assert net.kernel is kernel
    rng = np.random.default_rng(7)
    theta = net.theta.copy()
    at_bound = 0
    for _ in range(400):
        inputs = tuple(rng.normal(size=4) * (2.0, 2.0, 3.0, 1.0))
        error = (float(rng.normal()), float(rng.normal()) * 10.0)
        expected_g, theta = _plain_step(net, theta, inputs, error, 1e-3)
        ev = net.evaluate(inputs)
        assert ev.g_hat == expected_g
        assert net.adapt(ev, error, 1e-3)
        assert np.array_equal(net.theta, theta)
        at_bound += max(net.weight_norms()) >= LAWS[law].weight_max * (1 - 1e-12)
        at_bound += np.abs(net.translations).max() == 1.0 and net.dilations.max() == 2.001
    if law.startswith("projection"):
        assert at_bound > 100  # the projection acted, not only the plain gradient step
