"""Wavelet neural networks estimating the lumped uncertainty, one per channel.

Control specification section 8 (the paper gives neither the structure nor
the adaptation laws).  For channel k = 1, 2::

    x      = (S1/2, S2/2, v/5, w/1)                scaled inputs, n = 4
    z_ij   = (x_i - m_ij) / d_ij                   j = 1..N nodes
    psi(z) = (1 - z^2) exp(-z^2 / 2)               Mexican hat
    Phi_j  = prod_i psi(z_ij),   g_hat_k = W_k . Phi_k

All weights theta_k = (W_k, m_k, d_k) adapt, Euler-integrated at the control
rate, by one of three laws (``adaptation``, docs/control.md section 5)::

    sigma          (paper, default)  theta_k' = lambda_k ( grad_k e_k - sigma (theta_k - theta_k0) )
    e-modification                   theta_k' = lambda_k ( grad_k e_k - sigma |e_k| (theta_k - theta_k0) )
    projection                       theta_k' = lambda_k grad_k e_k, then theta_k projected onto
                                     |W_k| <= weight_max, |m_ij| <= translation_max,
                                     d_min <= d_ij <= dilation_max

with grad_k = (Phi_k, (dPhi/dm) W_k, (dPhi/dd) W_k) and d >= d_min under every law.

Both channels are stored in arrays of shape (2, n, N) so that one numpy
operation serves every node of both networks.  Where a C compiler is found, the
forward pass and the adaptation step run in a compiled kernel on the same
buffers (:mod:`.wnn_kernel`; the ASMC step about 2.5x faster); the numpy code
is the reference and the fallback, and the two give bit-identical results.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from . import _checks, wnn_kernel

N_INPUTS = 4
#: The weight-update laws, the paper's sigma-modification first (the default).
ADAPTATION_LAWS = ("sigma", "e-modification", "projection")


@dataclass(frozen=True)
class WnnParams:
    """Size, initialisation and learning of the two wavelet networks.

    Attributes:
        nodes: wavelet nodes N per network, default 16.
        seed: seed of the generator drawing the initial translations, default 0.
        lambdas: the learning rates (lambda_1, lambda_2), default (1, 1); the
            FMU parameters lambda1, lambda2.  The paper's value
            0.003 is too slow for a 20 s run (docs/control.md); see
            :data:`PAPER_LAMBDAS`.
        adaptation: the weight-update law, one of :data:`ADAPTATION_LAWS`,
            default "sigma" (the paper's sigma-modification).
        sigma: leakage gain of the "sigma" and "e-modification" laws (per
            unit lambda), default 0.1; unused by "projection".
        weight_max: bound of |W_k| under "projection" [m/s^2 for channel 1,
            rad/s^2 for channel 2], default 20.
        translation_max: bound of |m_ij| under "projection" (scaled input
            units), default 3; under "projection" at least ``translation_range``.
        dilation_max: upper bound of every d_ij under "projection", default
            10; under "projection" at least ``dilation_init``.
        input_scale: divisors of (S1, S2, v, w), default (2, 2, 5, 1).
        dilation_init: initial dilation d_ij, default 2.
        dilation_min: lower bound of every dilation, default 0.2.
        translation_range: initial translations uniform in [-range, range], default 1.
    """

    nodes: int = 16
    seed: int = 0
    lambdas: tuple[float, float] = (1.0, 1.0)
    adaptation: str = "sigma"
    sigma: float = 0.1
    weight_max: float = 20.0
    translation_max: float = 3.0
    dilation_max: float = 10.0
    input_scale: tuple[float, float, float, float] = (2.0, 2.0, 5.0, 1.0)
    dilation_init: float = 2.0
    dilation_min: float = 0.2
    translation_range: float = 1.0

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "nodes", _checks.positive_int("nodes", self.nodes))
        seed = _checks.finite("seed", self.seed)
        if seed != int(seed) or seed < 0:
            raise ValueError(f"parameter 'seed' must be an integer >= 0, got {self.seed!r}")
        set_(self, "seed", int(seed))
        set_(self, "lambdas", _checks.pair("lambdas", self.lambdas, _checks.nonnegative))
        set_(self, "sigma", _checks.nonnegative("sigma", self.sigma))
        scale = tuple(self.input_scale)
        if len(scale) != N_INPUTS:
            raise ValueError(f"parameter 'input_scale' must have {N_INPUTS} entries, got {len(scale)}")
        set_(self, "input_scale", tuple(_checks.positive(f"input_scale[{i}]", s) for i, s in enumerate(scale)))
        set_(self, "dilation_min", _checks.positive("dilation_min", self.dilation_min))
        set_(self, "dilation_init", _checks.positive("dilation_init", self.dilation_init))
        if self.dilation_init < self.dilation_min:
            raise ValueError(f"parameter 'dilation_init' ({self.dilation_init}) must be >= "
                             f"'dilation_min' ({self.dilation_min})")
        set_(self, "translation_range", _checks.nonnegative("translation_range", self.translation_range))
        _checks.choice("adaptation", self.adaptation, ADAPTATION_LAWS)
        set_(self, "weight_max", _checks.positive("weight_max", self.weight_max))
        for bound, name, start, start_name in ((self.translation_max, "translation_max", self.translation_range,
                                                "translation_range"),
                                               (self.dilation_max, "dilation_max", self.dilation_init,
                                                "dilation_init")):
            set_(self, name, _checks.positive(name, bound))
            # The projection set must hold the initial weights (W0 = 0, m0, d0), the point V is measured
            # from; the other laws never use the bounds, so their settings are not constrained by them.
            if self.adaptation == "projection" and getattr(self, name) < start:
                raise ValueError(f"parameter {name!r} ({bound}) must be >= {start_name!r} ({start}) "
                                 f"under adaptation = 'projection'")


#: The learning rate printed in the paper (lambda_1 = lambda_2 = 0.003).
PAPER_LAMBDAS = (0.003, 0.003)


def mexican_hat(z: np.ndarray) -> np.ndarray:
    """psi(z) = (1 - z^2) exp(-z^2/2)."""
    z2 = z * z
    return (1.0 - z2) * np.exp(-0.5 * z2)


class WnnEvaluation(NamedTuple):
    """One forward pass; kept so that adaptation reuses it (no second pass)."""

    g_hat: tuple[float, float]
    z: np.ndarray      # (2, n, N)
    z2: np.ndarray     # z^2
    gauss: np.ndarray  # exp(-z^2/2)
    psi: np.ndarray    # (2, n, N)
    phi: np.ndarray    # (2, N) node activations Phi


class WaveletNetwork:
    """Two multi-input single-output wavelet networks (channels 1 and 2).

    All adapted quantities of channel k live in one vector ``theta[k]`` =
    (W_k, m_k, d_k); ``weights``, ``translations`` and ``dilations`` are views
    into it, so that the sigma-modification, the Euler step and the Lyapunov
    term each take one numpy operation for everything.

    ``kernel``: "auto" (the default) uses the compiled kernel this process
    found (:func:`.wnn_kernel.default`) or numpy where there is none; None
    uses numpy; a :class:`.wnn_kernel.Kernel` uses that library.  The one in
    use is ``self.kernel`` (None: numpy).
    """

    def __init__(self, params: WnnParams | None = None, kernel: wnn_kernel.Kernel | None | str = "auto") -> None:
        self.params = p = params or WnnParams()
        n_nodes, size = p.nodes, N_INPUTS * p.nodes
        self._slices = (slice(0, n_nodes), slice(n_nodes, n_nodes + size), slice(n_nodes + size, n_nodes + 2 * size))
        rng = np.random.default_rng(p.seed)
        theta0 = np.zeros((2, n_nodes + 2 * size))
        m0 = rng.uniform(-p.translation_range, p.translation_range, size=(2, N_INPUTS, n_nodes))
        m0[:, :, 0] = 0.0  # node 0 at the origin
        theta0[:, self._slices[1]] = m0.reshape(2, size)
        theta0[:, self._slices[2]] = p.dilation_init
        self.theta0 = theta0
        self.theta = theta0.copy()
        self._grad = np.empty_like(theta0)
        self._deviation = np.empty_like(theta0)  # theta - theta0, of the Lyapunov term
        self._deviation_rows = (self._deviation[0], self._deviation[1])
        self._grad_flat, self._zeros = self._grad.reshape(-1), np.zeros(theta0.size)
        self._inv_scale = 1.0 / np.asarray(p.input_scale)
        self._lambdas = np.asarray(p.lambdas).reshape(2, 1)
        self._inv_2lambdas = tuple(1.0 / (2.0 * lam) if lam > 0.0 else 0.0 for lam in p.lambdas)
        self._prefix = np.ones((2, N_INPUTS, n_nodes))
        self._suffix = np.ones((2, N_INPUTS, n_nodes))
        self._step_cached = None
        shape = (2, N_INPUTS, n_nodes)
        self._pass = (np.empty(shape), np.empty(shape), np.empty(shape), np.empty(shape), np.empty((2, n_nodes)))
        # Hot-path buffers and the views into them, made once: a step then allocates nothing and
        # builds no view (each costs as much as the arithmetic on arrays this small).
        self._x = np.empty(N_INPUTS)
        self._x_column = self._x[:, None]
        self._slope = np.empty(shape)
        self._lam_e = np.empty((2, 1))
        self._neg_lam_e = np.empty((2, 1))
        self._leak = np.empty((2, 1))
        self._leak_pull = np.empty_like(theta0)
        self._lam_w = np.empty((2, n_nodes))
        self._lam_w_wide = self._lam_w[:, None, :]
        _, _, _, psi, phi = self._pass
        self._phi_rows = (phi[0], phi[1])
        self._cumprod_views = (psi[:, :-1], self._prefix[:, 1:], psi[:, :0:-1], self._suffix[:, -2::-1])
        self._bind_views()
        self.kernel = wnn_kernel.default() if kernel == "auto" else kernel
        self._compiled = None
        if self.kernel is not None:
            z, z2, gauss, psi, phi = self._pass
            self._compiled = wnn_kernel.BoundStep(
                self.kernel, n_nodes, p.adaptation, (p.dilation_min, p.dilation_max, p.translation_max),
                {"inv_scale": self._inv_scale, "theta": self.theta, "theta0": self.theta0, "z": z, "z2": z2,
                 "gauss": gauss, "psi": psi, "phi": phi, "grad": self._grad})

    def __reduce__(self):
        # A copy or an unpickled network is built afresh and given the weights: its views and the
        # kernel's pointers must refer to its own buffers, not to copies of this one's.
        return _rebuilt, (self.params, self.theta.copy(), self.kernel is not None)

    def _bind_views(self) -> None:
        sw, sm, sd = self._slices
        shape = (2, N_INPUTS, self.params.nodes)
        self.weights = self.theta[:, sw]
        self.translations = self.theta[:, sm].reshape(shape)
        self.dilations = self.theta[:, sd].reshape(shape)
        self._grad_w = self._grad[:, sw]
        self._grad_m = self._grad[:, sm].reshape(shape)
        self._grad_d = self._grad[:, sd].reshape(shape)
        self._weight_rows = (self.weights[0], self.weights[1])

    def reset(self) -> None:
        """Weights back to their initial values (drawn from the seed)."""
        self.theta[:] = self.theta0

    # --- forward pass and gradients -------------------------------------------------
    def evaluate(self, inputs) -> WnnEvaluation:
        """g_hat for raw inputs (S1, S2, v, w); returns the pass for :meth:`adapt`.

        The pass lives in buffers owned by the network (no allocation on the
        hot path): it stays valid until the next call of ``evaluate``.
        """
        z, z2, gauss, psi, phi = self._pass
        compiled = self._compiled
        if compiled is not None:
            x = compiled.x
            x[0], x[1], x[2], x[3] = inputs
            compiled.prepare(compiled.reference)
            np.exp(gauss, out=gauss)  # numpy's own exp, whose last bit differs between CPUs, as below
            compiled.activate(compiled.reference)
            (w1, w2), (phi1, phi2) = self._weight_rows, self._phi_rows
            return WnnEvaluation((float(w1.dot(phi1)), float(w2.dot(phi2))), z, z2, gauss, psi, phi)
        x = self._x
        x[0], x[1], x[2], x[3] = inputs  # into the buffer: no array made from the tuple
        x *= self._inv_scale
        np.subtract(self._x_column, self.translations, out=z)
        z /= self.dilations
        np.multiply(z, z, out=z2)
        np.multiply(z2, -0.5, out=gauss)
        np.exp(gauss, out=gauss)
        np.subtract(1.0, z2, out=psi)
        psi *= gauss
        np.multiply.reduce(psi, axis=1, out=phi)  # np.prod without its Python-level wrapper
        (w1, w2), (phi1, phi2) = self._weight_rows, self._phi_rows
        return WnnEvaluation((float(w1.dot(phi1)), float(w2.dot(phi2))), z, z2, gauss, psi, phi)

    def _activation_slope(self, ev: WnnEvaluation) -> np.ndarray:
        """dPhi_j/dz_ij / d_ij; then dPhi/dm = -slope and dPhi/dd = -slope z."""
        # Product over the other inputs i' != i, without dividing by psi (which can be 0):
        # exclusive prefix and suffix products; their borders stay 1.
        psi_head, before_tail, psi_reversed_tail, after_reversed = self._cumprod_views
        # np.cumprod is multiply.accumulate behind a Python-level wrapper that costs more than the product
        np.multiply.accumulate(psi_head, axis=1, out=before_tail)
        np.multiply.accumulate(psi_reversed_tail, axis=1, out=after_reversed)
        slope = np.subtract(ev.z2, 3.0, out=self._slope)
        slope *= ev.z
        slope *= ev.gauss   # psi'(z) = z (z^2 - 3) exp(-z^2/2)
        slope *= self._prefix
        slope *= self._suffix
        slope /= self.dilations
        return slope

    def activation_gradients(self, ev: WnnEvaluation) -> tuple[np.ndarray, np.ndarray]:
        """dPhi_j/dm_ij and dPhi_j/dd_ij, each (2, n, N), at the pass ``ev`` (new arrays)."""
        slope = self._activation_slope(ev)
        return -slope, -slope * ev.z

    # --- adaptation -----------------------------------------------------------------
    def adapt(self, ev: WnnEvaluation, error: tuple[float, float], h: float) -> bool:
        """One explicit Euler step of length h [s] of the adaptation law for error e = (e1, e2).

        The gradient term h lambda_k e_k grad_k is taken before anything moves.
        "sigma" is evaluated as theta = (1 - h lambda sigma) theta + h lambda e grad
        + h lambda sigma theta0 (the paper's law; bit-identical to every earlier
        release); "e-modification" the same with sigma |e_k| for sigma; "projection" adds
        the gradient term and projects onto the bounded set.  Returns False, and
        changes nothing, when an element of the increment is not finite.
        """
        if h != self._step_cached:
            self._cache_step(h)
        if ev.z is not self._pass[0]:
            # A pass that is not in this network's buffers (a copy's sample): the slope's products and the
            # kernel read the buffers, so its values go there first.
            for buffer, values in zip(self._pass, ev[1:]):
                buffer[...] = values
            ev = WnnEvaluation(ev.g_hat, *self._pass)
        if self._compiled is not None:
            return self._adapt_compiled(error)
        slope = self._activation_slope(ev)
        # h lambda_k e_k as Python floats: the same IEEE products numpy would form, without arrays
        lam_e, neg = self._lam_e, self._neg_lam_e
        (h_lam1, h_lam2), (e1, e2) = self._h_lambda_floats, error
        lam_e[0, 0], lam_e[1, 0] = h_lam1 * e1, h_lam2 * e2
        neg[0, 0], neg[1, 0] = -lam_e[0, 0], -lam_e[1, 0]
        np.multiply(ev.phi, lam_e, out=self._grad_w)
        np.multiply(neg, self.weights, out=self._lam_w)
        np.multiply(slope, self._lam_w_wide, out=self._grad_m)
        np.multiply(self._grad_m, ev.z, out=self._grad_d)
        if not math.isfinite(self._grad_flat.dot(self._zeros)):  # NaN when an element is NaN or infinite
            return False
        law = self.params.adaptation
        if law == "sigma":
            self.theta *= self._decay
            self.theta += self._grad
            self.theta += self._pull
            np.maximum(self.dilations, self.params.dilation_min, out=self.dilations)
        elif law == "e-modification":
            keep, pull = self._leakage((self._h_lambda_sigma[0] * abs(e1), self._h_lambda_sigma[1] * abs(e2)))
            self.theta *= keep
            self.theta += self._grad
            self.theta += pull
            np.maximum(self.dilations, self.params.dilation_min, out=self.dilations)
        else:
            self.theta += self._grad
            self.project()
        return True

    def _adapt_compiled(self, error: tuple[float, float]) -> bool:
        """:meth:`adapt` in the kernel, with the same products formed in the same order."""
        compiled = self._compiled
        (h_lam1, h_lam2), (e1, e2) = self._h_lambda_floats, error
        lam_e = compiled.h_lambda_e
        lam_e[0], lam_e[1] = h_lam1 * e1, h_lam2 * e2
        if self.params.adaptation == "e-modification":
            rate1, rate2 = self._h_lambda_sigma[0] * abs(e1), self._h_lambda_sigma[1] * abs(e2)
            decay, pull = compiled.decay, compiled.pull
            decay[0], decay[1], pull[0], pull[1] = 1.0 - rate1, 1.0 - rate2, rate1, rate2
        if not compiled.adapt(compiled.reference):
            return False
        if self.params.adaptation == "projection":
            self._project_weights()  # the kernel projected onto the boxes
        return True

    def _leakage(self, rates: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
        """(1 - rate_k) and rate_k theta_k0 of a leakage step toward the start, in buffers (no allocation)."""
        keep, pull = self._leak, self._leak_pull
        keep[0, 0], keep[1, 0] = rates
        np.multiply(self.theta0, keep, out=pull)
        np.subtract(1.0, keep, out=keep)
        return keep, pull

    def project(self) -> None:
        """Euclidean projection of theta onto the "projection" law's set (both channels).

        The set is a product of a ball (|W_k| <= weight_max) and boxes (m, d), so
        its projection is the product of theirs.  It is convex and holds the
        initial weights, so projecting never moves theta farther from any point
        of the set (the step of the Lyapunov argument, docs/control.md).
        """
        p = self.params
        np.clip(self.translations, -p.translation_max, p.translation_max, out=self.translations)
        np.clip(self.dilations, p.dilation_min, p.dilation_max, out=self.dilations)
        self._project_weights()

    def _project_weights(self) -> None:
        """The ball |W_k| <= weight_max of :meth:`project`."""
        p = self.params
        for row in self._weight_rows:
            norm = math.sqrt(float(row.dot(row)))
            if norm > p.weight_max:
                row *= p.weight_max / norm

    def _cache_step(self, h: float) -> None:
        self._step_cached = h
        self._h_lambdas = h * self._lambdas
        self._h_lambda_floats = (float(self._h_lambdas[0, 0]), float(self._h_lambdas[1, 0]))
        self._h_lambda_sigma = tuple(lam * self.params.sigma for lam in self._h_lambda_floats)
        self._decay = 1.0 - self._h_lambdas * self.params.sigma
        self._pull = (self._h_lambdas * self.params.sigma) * self.theta0
        if self._compiled is not None:
            # "sigma": theta <- decay theta + grad + pull theta0, the products of the numpy code; "projection"
            # does not read these, "e-modification" sets them at each step
            self._compiled.decay[:] = self._decay.ravel().tolist()
            self._compiled.pull[:] = (self._h_lambdas * self.params.sigma).ravel().tolist()

    # --- diagnostics and state ------------------------------------------------------
    def weight_norms(self) -> tuple[float, float]:
        """Euclidean norms |W_1|, |W_2| of the output weights."""
        w1, w2 = self._weight_rows
        return math.sqrt(w1.dot(w1)), math.sqrt(w2.dot(w2))

    def lyapunov_weight_term(self) -> float:
        """sum_k (|W_k - W_k0|^2 + |m_k - m_k0|^2 + |d_k - d_k0|^2) / (2 lambda_k).

        The ideal weights W* are unknown, so the deviation is measured from the
        initial values (the point the leakage laws pull toward, and a point of
        the projection set).  Channels
        with lambda_k = 0 do not adapt and contribute nothing.
        """
        np.subtract(self.theta, self.theta0, out=self._deviation)
        dev1, dev2 = self._deviation_rows
        c1, c2 = self._inv_2lambdas
        return float(dev1.dot(dev1) * c1 + dev2.dot(dev2) * c2)

    def all_finite(self) -> bool:
        """True when no weight is NaN or infinite."""
        return bool(np.isfinite(self.theta).all())

    def get_state(self) -> list:
        """JSON-able copy of every adapted quantity (for FMU get/set state)."""
        return self.theta.tolist()

    def set_state(self, state: list) -> None:
        """Restore a state produced by :meth:`get_state` of a network of the same size."""
        value = np.array(state, dtype=float)
        if value.shape != self.theta.shape:
            raise ValueError(f"WNN state has shape {value.shape}, expected {self.theta.shape}")
        self.theta[:] = value


def _rebuilt(params: WnnParams, theta: np.ndarray, with_kernel: bool) -> WaveletNetwork:
    """A network of ``params`` with weights ``theta``, compiled where a kernel loads (copy and pickle)."""
    network = WaveletNetwork(params, "auto" if with_kernel else None)
    network.theta[:] = theta
    return network
