"""Velocities from angle readings: the weights of polynomial stencils on readings, as the
discrete plant holds its velocity (the backward difference over its step), their truncation
errors, and the blend of two estimates that minimises the expected squared error under the
readings' noise (docs/sensors.md). The encoders (:mod:`~dmp_drake.online.encoder`) and the
sampled estimators (:mod:`~dmp_drake.online.sampled`) read velocities through these."""

from __future__ import annotations

import math

import numpy as np

#: How far (in standard deviations of its noise) two velocity estimates must differ before the
#: difference is read as their truncation error (``min_mse_blend``): one difference is a noisy
#: measure of it, beyond 1 sigma a third of the time without any truncation, and a blend that
#: reads noise as truncation takes the noisier estimate (docs/sensors.md has the measurements).
TRUNCATION_SIGMAS = 5.0


def derivative_weights(nodes, u: float) -> np.ndarray:
    """Weights w_l with sum_l w_l x(l) = p'(u) for the polynomial p through (l, x(l)) at the
    ``nodes`` (Lagrange): exact for polynomials of degree len(nodes) - 1."""
    nodes = np.asarray(nodes, dtype=float)
    w = np.empty(nodes.size)
    for j, xj in enumerate(nodes):
        others = np.delete(nodes, j)
        w[j] = sum(np.prod(u - np.delete(others, l)) for l in range(others.size)) \
            / np.prod(xj - others)
    return w


def fit_step_difference_weights(nodes, degree: int, step: float) -> np.ndarray:
    """Weights with sum_l w_l x(l) = (p(0) - p(-step)) / step, p the least-squares polynomial of
    ``degree`` through (l, x(l)) at the ``nodes`` (the interpolant when there are degree + 1;
    step 0: p'(0))."""
    nodes = np.asarray(nodes, dtype=float)
    fit = np.linalg.pinv(np.vander(nodes, degree + 1, increasing=True))  # coefficients of p
    powers = np.arange(degree + 1)
    if step <= 0:
        return fit[1]
    return (np.where(powers == 0, 0.0, -(-float(step)) ** powers) / float(step)) @ fit


def truncation_coefficient(times_s, weights, step_s: float, degree: int) -> float:
    """The error of the velocity ``weights`` on readings at ``times_s`` (relative to the
    instant the velocity is for) on x = t^degree / degree!, against the backward difference over
    ``step_s`` (the derivative at 0 for step 0): times the degree-th derivative, the leading
    error of weights exact for lower degrees."""
    t = np.asarray(times_s, dtype=float)
    x = t ** degree / math.factorial(degree)
    want = (0.0 if degree > 1 else 1.0) if step_s <= 0 else \
        -((-step_s) ** degree) / math.factorial(degree) / step_s
    return float(np.asarray(weights) @ x - want)


def min_mse_blend(va, vb, wa, wb, ea: float, eb: float, variance):
    """(v, a) per entry: v = a va + (1 - a) vb, the blend of two velocity estimates of the same
    readings (weights ``wa``, ``wb``; each reading of ``variance``, independent) that minimises
    the expected squared error, their truncation errors ea J and eb J (J the leading
    derivative), J^2 read off their difference where it stands out of its noise,
    max(0, (va - vb)^2 - n^2 var(va - vb)) / (ea - eb)^2, n = ``TRUNCATION_SIGMAS``:

        a = (var_b - cov - J^2 (ea - eb) eb) / (J^2 (ea - eb)^2 + var_a + var_b - 2 cov),

    clipped to [0, 1]. Noise-free readings take the estimate of the smaller truncation error,
    noise over a smooth motion the less noisy one."""
    s2 = np.asarray(variance, dtype=float)
    var_a, var_b, cov = s2 * (wa @ wa), s2 * (wb @ wb), s2 * (wa @ wb)
    var_d = var_a + var_b - 2.0 * cov
    diff = ea - eb
    j2 = np.maximum(0.0, (va - vb) ** 2 - TRUNCATION_SIGMAS ** 2 * var_d) / (diff * diff)
    num = var_b - cov - j2 * diff * eb
    den = j2 * diff * diff + var_d
    a = np.clip(np.divide(num, den, out=np.zeros_like(va * den), where=den > 0), 0.0, 1.0)
    return a * va + (1.0 - a) * vb, a
