"""Reference (elementwise) estimators of R-IW-PGPE: the Gaussian log density, eq. 4's
importance weights, the balance heuristic, Table 1's gradient, the optimal baseline and the
KL divergence, for tests and analysis; and the weighted statistics of the learner's fast
path (:mod:`rpgpe_learner.learning.pgpe`), which computes the same quantities on the
stacked database."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

# ---------------------------------------------------------------------------------------------
# Reference (elementwise) estimators: eq. 4, the balance heuristic, Table 1, for tests and
# analysis.  The learner's fast path computes the same quantities on the stacked database.
# ---------------------------------------------------------------------------------------------


def gaussian_log_density(samples: ArrayLike, mean: ArrayLike, std: ArrayLike) -> NDArray:
    """``log p(w | rho)`` of a diagonal Gaussian, without the constant ``-dim/2 log(2 pi)``.

    Parameters
    ----------
    samples : array (N, dim)
    mean, std : arrays (dim,)

    Returns
    -------
    array (N,)
    """
    w = np.asarray(samples, dtype=float)
    mu = np.asarray(mean, dtype=float)
    s = np.asarray(std, dtype=float)
    eps = (w - mu) / s
    return -np.sum(np.log(s)) - 0.5 * np.sum(eps * eps, axis=-1)


def importance_weights(
    samples: ArrayLike,
    mean: ArrayLike,
    std: ArrayLike,
    behaviour_mean: ArrayLike,
    behaviour_std: ArrayLike,
) -> NDArray:
    """Importance weights ``v(w') = p(w' | rho) / p(w' | rho')`` (eq. 4), computed in log space.

    Parameters
    ----------
    samples : array (N, dim)
        ``w'_n`` drawn from ``p(w | rho')``.
    mean, std : arrays (dim,)
        The current ``rho``.
    behaviour_mean, behaviour_std : arrays (dim,)
        ``rho'`` that generated the samples.

    Returns
    -------
    array (N,)
        Not self-normalised; their expectation under ``rho'`` is one.
    """
    log_v = gaussian_log_density(samples, mean, std) - gaussian_log_density(
        samples, behaviour_mean, behaviour_std
    )
    return np.exp(log_v)


def balance_heuristic_weights(
    samples: ArrayLike,
    mean: ArrayLike,
    std: ArrayLike,
    set_means: ArrayLike,
    set_stds: ArrayLike,
    counts: ArrayLike,
) -> NDArray:
    """Multiple-importance-sampling weights with the balance heuristic (Veach and Guibas 1995).

    ``v(w) = p(w | rho) / q(w)`` with the mixture ``q(w) = sum_j (N_j / T) p(w | rho_j)`` of
    the ``J`` behaviour distributions that drew the ``T = sum_j N_j`` samples (in any order:
    each sample is weighted against the whole mixture, not its own set).  ``(1/T) sum_n v(w_n)
    f(w_n)`` is then an unbiased estimate of ``E_rho[f]`` (Jie and Abbeel 2010; Metelli et al.
    2020, JMLR, Sec. 4).

    Parameters
    ----------
    samples : array (T, dim)
    mean, std : arrays (dim,)
        The target ``rho``.
    set_means, set_stds : arrays (J, dim)
        ``rho_j`` of the behaviour distributions.
    counts : array (J,)
        ``N_j``, the number of samples each contributed.

    Returns
    -------
    array (T,)
    """
    w = np.asarray(samples, dtype=float)
    mus = np.asarray(set_means, dtype=float)
    sds = np.asarray(set_stds, dtype=float)
    n = np.asarray(counts, dtype=float)
    log_mix = np.stack(
        [np.log(n[j] / n.sum()) + gaussian_log_density(w, mus[j], sds[j]) for j in range(len(n))],
        axis=1,
    )
    top = np.max(log_mix, axis=1)
    log_q = top + np.log(np.sum(np.exp(log_mix - top[:, None]), axis=1))
    return np.exp(gaussian_log_density(w, mean, std) - log_q)


def pgpe_gradient(
    samples: ArrayLike,
    returns: ArrayLike,
    mean: ArrayLike,
    std: ArrayLike,
    *,
    behaviour_mean: ArrayLike | None = None,
    behaviour_std: ArrayLike | None = None,
    baseline: float = 0.0,
) -> tuple[NDArray, NDArray]:
    """Raw (IW-)PGPE estimate of ``grad_rho J(rho)`` (Table 1, 1.3 and 2), plain gradient.

    ``(1/N) sum_n v(w_n) (R_n - b) grad_rho log p(w_n | rho)`` with
    ``grad_mu log p = (w - mu) / s^2`` and ``grad_s log p = ((w - mu)^2 - s^2) / s^3``.
    Without ``behaviour_mean``/``behaviour_std`` the samples are taken to come from ``rho``
    itself (``v = 1``, standard PGPE).  No normalisation, no limits: the textbook estimator.

    Returns
    -------
    (grad_mean, grad_std) : arrays (dim,)
    """
    w = np.asarray(samples, dtype=float)
    r = np.asarray(returns, dtype=float) - baseline
    mu = np.asarray(mean, dtype=float)
    s = np.asarray(std, dtype=float)
    if behaviour_mean is None and behaviour_std is None:
        v = np.ones(w.shape[0])
    else:
        bm = mu if behaviour_mean is None else behaviour_mean
        bs = s if behaviour_std is None else behaviour_std
        v = importance_weights(w, mu, s, bm, bs)
    d = w - mu
    coef = (v * r)[:, None]
    grad_mean = np.mean(coef * d / s**2, axis=0)
    grad_std = np.mean(coef * (d * d - s * s) / s**3, axis=0)
    return grad_mean, grad_std


def optimal_baseline(
    returns: ArrayLike, coefficients: ArrayLike, grad_sq_norms: ArrayLike
) -> float:
    """The variance-minimising baseline of (IW-)PGPE (Zhao et al. 2011, 2013).

    For an estimator ``sum_n c_n (R_n - b) g_n``: ``b* = sum_n c_n^2 ||g_n||^2 R_n /
    sum_n c_n^2 ||g_n||^2``.
    """
    R = np.asarray(returns, dtype=float)
    k = np.asarray(coefficients, dtype=float) ** 2 * np.asarray(grad_sq_norms, dtype=float)
    return float(np.sum(k * R) / np.sum(k))


def kl_divergence(mean: ArrayLike, std: ArrayLike, mean0: ArrayLike, std0: ArrayLike) -> float:
    """``KL(p(w | mean, std) || p(w | mean0, std0))`` of two diagonal Gaussians, in nats."""
    mu, s = np.asarray(mean, dtype=float), np.asarray(std, dtype=float)
    mu0, s0 = np.asarray(mean0, dtype=float), np.asarray(std0, dtype=float)
    ratio = s / s0
    dm = (mu - mu0) / s0
    return float(np.sum(-np.log(ratio) + 0.5 * (ratio * ratio + dm * dm) - 0.5))


def effective_sample_size(c: NDArray) -> float:
    s2 = float(np.sum(c * c))
    return float(np.sum(c)) ** 2 / s2 if s2 > 0 else 0.0


def weighted_std(R: NDArray, log_weight: NDArray) -> float:
    """Weighted standard deviation of the returns, floored at ``1e-12 max|R|``."""
    p = np.exp(log_weight - np.max(log_weight))
    p /= np.sum(p)
    centre = np.sum(p * R)
    var = float(np.sum(p * (R - centre) ** 2))
    floor = max(1e-12 * float(np.max(np.abs(R))), np.finfo(float).tiny)
    return max(math.sqrt(var), floor)


def log_weighted_mean(values: NDArray, log_weight: NDArray) -> float:
    """``sum exp(l) x / sum exp(l)`` computed without under- or overflow."""
    p = np.exp(log_weight - np.max(log_weight))
    return float(np.sum(p * values) / np.sum(p))
