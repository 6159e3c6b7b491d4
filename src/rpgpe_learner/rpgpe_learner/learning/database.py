"""The database of R-IW-PGPE: the latest ``L + 1`` data sets ``D_i = (rho_i, {w_n}, {R_n})``
(:class:`Dataset`), stacked for one tell (:class:`StackedDatabase`), and what a tell
reports about it (:class:`UpdateInfo`).

Data layout of the stacked database used inside ``tell`` (``T = sum_i N_i`` rows)::

    rows  0 .. N_0-1        D_{i-L}   (oldest)     E = (W - mu_0) / sigma_0       (T, dim)
    ...                                            P = [E | E**2]  (float32)      (T, 2 dim)
    rows  T-N_i .. T-1      D_i       (newest)

where ``(mu_0, sigma_0)`` is ``rho`` at the start of the tell.  With ``m = (mu - mu_0) /
sigma_0`` and ``t = sigma / sigma_0``, ``sum_d ((w_d - mu_d) / sigma_d)^2 = P @ [-2 m / t^2,
1 / t^2] + sum_d m^2 / t^2``, and the sums of ``H`` are ``c^T P``: each application of ``H``
costs two matrix-vector products over one contiguous array.  The behaviour densities
``log p(w_n | rho_j)`` of the balance heuristic (all samples under all stored ``rho_j``) are
one matrix product of the same ``P`` per tell.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

#: dtype of the stacked powers ``[E | E^2]`` read by the per-application matrix-vector
#: products (halves memory traffic; the samples that carry weight have ``|E| = O(1)``).  The
#: behaviour densities, computed once per tell, use float64.
_STACK_DTYPE = np.float32
_FLOAT32_TINY = float(np.finfo(np.float32).tiny)


# ---------------------------------------------------------------------------------------------
# Data containers
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Dataset:
    """One stored data set ``D_i = (rho_i, {w_n}, {R(h_n)})`` (valid trials only).

    Attributes
    ----------
    iteration : int
        ``i``, the iteration that collected it.
    mean, std : arrays (dim,)
        ``rho_i`` that generated the samples.
    samples : array (N_i, dim)
    returns : array (N_i,)
    log_density : array (N_i,)
        ``log p(w_n | rho_i)`` (without ``-dim/2 log 2 pi``), the fixed denominator of eq. 4.
    """

    iteration: int
    mean: NDArray
    std: NDArray
    samples: NDArray
    returns: NDArray
    log_density: NDArray


@dataclass(frozen=True)
class UpdateInfo:
    """Diagnostics of one ``tell`` (Phase 3).

    Attributes
    ----------
    iteration : int
        The iteration whose returns were told.
    n_datasets, n_samples : int
        Data sets stored (``<= L + 1``) and valid samples in them.
    applications : int
        Applications of ``H`` performed: ``recursions + 1``, or 0 with an empty database.
    recursions : int
        Recursive updates performed after the first (``<= S``; fewer only when a step was
        exactly zero, after which further recursions could not move ``rho``).
    baseline : float
        Baseline ``b`` (in return units) subtracted during this tell.
    return_scale : float
        Scale that divided ``R - b`` during this tell.
    mean_step_norms, std_step_norms : arrays (applications,)
        ``||Delta mu||`` and ``||Delta sigma||`` of each application.
    ess_first, ess_last : arrays (n_datasets,)
        Effective sample size ``(sum c)^2 / sum c^2`` of each data set's coefficients at the
        first and at the last application (oldest data set first).
    mean_weight_first, mean_weight_last : arrays (n_datasets,)
        Mean importance weight of each data set, relative to an on-policy sample: eq. 4's
        ``v`` for ``"paper"`` (1 for the current data set at the first application),
        ``N c_n`` for ``"mis"``; -> 0 when ``rho`` moved away from the data set.
    weight_share_first, weight_share_last : arrays (n_datasets,)
        Share of the estimator's total weight ``sum_n c_n`` carried by each data set.
    ess_total_first, ess_total_last : float
        ``(sum c)^2 / sum c^2`` over the whole database.
    kl : float
        ``KL(rho_new || rho_0)`` in nats: how far the tell moved the search distribution.
    """

    iteration: int
    n_datasets: int
    n_samples: int
    applications: int
    recursions: int
    baseline: float
    return_scale: float
    mean_step_norms: NDArray
    std_step_norms: NDArray
    ess_first: NDArray
    ess_last: NDArray
    mean_weight_first: NDArray
    mean_weight_last: NDArray
    weight_share_first: NDArray
    weight_share_last: NDArray
    ess_total_first: float
    ess_total_last: float
    kl: float


# ---------------------------------------------------------------------------------------------
# The stacked database of one tell
# ---------------------------------------------------------------------------------------------


class StackedDatabase:
    """The stored data sets stacked for one tell, standardised by ``rho_0`` (module docstring).

    ``log_coefficients(mu, s)`` gives ``log c_n(rho)`` of every sample for the learner's
    variant, ``sums(c)`` the two sums of the operator H, ``sum_n c_n [E_n | E_n^2]``.
    """

    def __init__(
        self,
        sets: Sequence[Dataset],
        mu0: NDArray,
        s0: NDArray,
        variant: str,
        log_behaviour: NDArray | None = None,
    ):
        self.counts = np.array([d.returns.size for d in sets])
        self.starts = np.concatenate([[0], np.cumsum(self.counts)[:-1]])
        self.R = np.concatenate([d.returns for d in sets])
        self.dim = mu0.size
        self.mu0, self.s0 = mu0, s0
        self.inv_s0 = 1.0 / s0
        W = np.concatenate([d.samples for d in sets])
        E = (W - mu0) * self.inv_s0
        self.E2 = E * E
        self.P = np.concatenate([E, self.E2], axis=1).astype(_STACK_DTYPE)
        self.set_means = np.stack([d.mean for d in sets])
        self.set_stds = np.stack([d.std for d in sets])
        if variant == "paper":
            # eq. 4: each sample against its own rho_i; eq. 6: average over sets, each set
            # over its own samples
            self.log_q = np.concatenate([d.log_density for d in sets])
            self.log_a = np.repeat(-np.log(len(sets) * self.counts.astype(float)), self.counts)
        else:
            # balance heuristic: log sum_j N_j p(w_n | rho_j), from the (T, J) behaviour
            # log densities of every stored sample under every stored rho_j
            assert log_behaviour is not None
            log_mix = log_behaviour + np.log(self.counts.astype(float))[None, :]
            top = np.max(log_mix, axis=1)
            self.log_q = top + np.log(np.sum(np.exp(log_mix - top[:, None]), axis=1))
            self.log_a = np.zeros(self.R.size)

    def log_density(self, mu: NDArray, s: NDArray) -> NDArray:
        """``log p(w_n | rho)`` of every stored sample."""
        m = (mu - self.mu0) * self.inv_s0
        t = s * self.inv_s0
        inv_t2 = 1.0 / (t * t)
        coef = np.concatenate([-2.0 * m * inv_t2, inv_t2]).astype(_STACK_DTYPE)
        q = (self.P @ coef).astype(float)
        return (-np.sum(np.log(s)) - 0.5 * np.dot(m, m * inv_t2)) - 0.5 * q

    def sums(self, c: NDArray) -> tuple[NDArray, NDArray, float]:
        """``(sum_n c_n E_n, sum_n c_n E_n^2, sum_n c_n)``."""
        # coefficients below float32's normal range would enter the product as denormals
        # (several times slower, and below its precision anyway): they are set to zero
        cf = c.astype(_STACK_DTYPE)
        cf[np.abs(cf) < _FLOAT32_TINY] = 0.0
        cP = (cf @ self.P).astype(float)
        return cP[: self.dim], cP[self.dim :], float(np.sum(c))

    def per_set(self, c: NDArray, v: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """Per data set: ESS ``(sum v)^2 / sum v^2`` (= that of ``c``: ``c`` is ``v`` times a
        constant within a set), mean weight ``v``, and ``sum c``."""
        s1 = np.add.reduceat(v, self.starts)
        s2 = np.add.reduceat(v * v, self.starts)
        with np.errstate(invalid="ignore", divide="ignore"):
            ess = np.where(s2 > 0, s1 * s1 / np.where(s2 > 0, s2, 1.0), 0.0)
        return ess, s1 / self.counts, np.add.reduceat(c, self.starts)
