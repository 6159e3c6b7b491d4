"""Recursive importance-weighted PGPE (R-IW-PGPE), Sugimoto et al. 2016.

The search distribution over the policy parameters ``w`` (dimension ``dim``) is a diagonal
Gaussian ``p(w | rho)`` with hyperparameter ``rho = (mean, std)``.  One iteration:

* Phase 1 -- ``ask()`` draws ``N`` (``trials``) parameter vectors ``w_n ~ p(w | rho)``; the
  caller runs one trial with each and measures its return ``R(h_n)`` (eq. 1).
* Phase 2 -- ``tell(returns)`` stores ``D_i = (rho_i, {w_n}, {R_n})`` in a database that keeps
  the latest ``L + 1`` data sets (``L`` = ``reuse``).
* Phase 3 -- ``rho`` is updated ``S + 1`` times (``S`` = ``recursions``) with the operator
  ``H`` (eq. 5-7), each time recomputing the importance weights (eq. 4) of all stored
  samples under the current ``rho_s``.

Data layout of the stacked database used inside ``tell`` (``T = sum_i N_i`` rows)::

    rows  0 .. N_0-1        D_{i-L}   (oldest)     E  = (W - mean_0) / std_0      (T, dim)
    ...                                            P2 = [E | E**2]  (float32)     (T, 2 dim)
    rows  T-N_i .. T-1      D_i       (newest)

where ``(mean_0, std_0)`` is ``rho`` at the start of the tell.  Expanding the Gaussian
exponent, ``sum_d (w_d - mu_d)^2 / s_d^2 = P2 @ [-2 m / t^2, 1 / t^2] + sum_d m^2 / t^2`` with
``m = (mu - mean_0) / std_0`` and ``t = std / std_0``, and the gradient sums are
``c^T P2`` for the per-sample coefficients ``c``; so each application of ``H`` costs two
matrix-vector products over a contiguous array instead of elementwise work over
``T x dim`` values.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "RIWPGPE",
    "BaselineKind",
    "Dataset",
    "UpdateInfo",
    "gaussian_log_density",
    "importance_weights",
    "pgpe_gradient",
]

BaselineKind = Literal["optimal", "mean", "none"]
_BASELINES: tuple[str, ...] = ("optimal", "mean", "none")

#: Importance weights are exponentiated from ``min(log v, _MAX_LOG_WEIGHT)``; a purely
#: numerical guard (e^50 ~ 5e21, safe in the float32 products) for ``max_weight=inf``.
_MAX_LOG_WEIGHT = 50.0


#: dtype of the stacked powers ``[E | E^2]`` that the matrix-vector products of ``H`` read
#: (halves memory traffic; E is standardised by ``rho`` at the start of the tell, so the
#: samples that carry weight have ``|E| = O(1)`` and single precision loses nothing that
#: matters); every other quantity is float64.
_STACK_DTYPE = np.float32


# ---------------------------------------------------------------------------------------------
# Reference (elementwise) estimators: Table 1 and eq. 4, for tests and analysis.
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
        Effective sample size ``(sum v)^2 / sum v^2`` of each data set's importance weights at
        the first and at the last application (oldest data set first).
    mean_weight_first, mean_weight_last : arrays (n_datasets,)
        Mean importance weight of each data set (1 for on-policy data, -> 0 when ``rho``
        moved away from it).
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


# ---------------------------------------------------------------------------------------------
# Validation helpers
# ---------------------------------------------------------------------------------------------


def _describe(x: object) -> str:
    if isinstance(x, np.ndarray):
        return f"array of shape {x.shape} and dtype {x.dtype}"
    return repr(x)


def _int_param(name: str, value: object, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise ValueError(f"{name}: expected an integer >= {minimum}, got {value!r}")
    return int(value)


def _float_param(name: str, value: object, *, lower: float, inclusive: bool = False) -> float:
    try:
        f = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a number > {lower}, got {value!r}") from None
    ok = f >= lower if inclusive else f > lower
    if math.isnan(f) or not ok:
        rel = ">=" if inclusive else ">"
        raise ValueError(f"{name}: expected a number {rel} {lower}, got {value!r}")
    return f


def _vector(name: str, value: ArrayLike, dim: int | None = None) -> NDArray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a 1-D array of numbers, got {value!r}") from None
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"{name}: expected a non-empty 1-D array, got {_describe(arr)}")
    if dim is not None and arr.shape != (dim,):
        raise ValueError(f"{name}: expected shape ({dim},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite values, got {arr.tolist()}")
    return arr


# ---------------------------------------------------------------------------------------------
# The learner
# ---------------------------------------------------------------------------------------------


class RIWPGPE:
    """Recursive importance-weighted PGPE (Sugimoto et al. 2016, eq. 4-7, Table 1).

    ``reuse=0, recursions=0`` is standard PGPE (Sehnke et al. 2010), ``recursions=0`` is
    IW-PGPE (Zhao et al. 2013) and ``reuse=L, recursions=S`` the proposed R-IW-PGPE; all three
    run the same code.

    Parameters
    ----------
    mean, std : array_like (dim,)
        Initial ``rho = (mu, sigma)``; ``std > 0``.
    trials : int
        ``N``, samples per iteration (>= 1; even with ``symmetric``).
    reuse : int
        ``L``: the database keeps the latest ``L + 1`` data sets.
    recursions : int
        ``S``: recursive updates after the first, as in the paper's Fig. 5 (``S = 0`` is one
        update per iteration, IW-PGPE); ``H`` is applied ``S + 1`` times per ``tell``.
    learning_rate : float
        ``epsilon`` in ``rho <- rho + epsilon Delta rho``.
    seed : int or None
        Root of the sampling generators: iteration ``k`` uses ``default_rng([seed, k])``.
        ``None`` draws one from the OS; it is kept in ``seed`` so that runs can be resumed.
    baseline : {"optimal", "mean", "none"}
        ``"optimal"`` (default): the variance-minimising baseline of IW-PGPE (Zhao et al. 2011,
        2013), ``b* = sum_n a_n^2 v_n^2 ||g_n||^2 R_n / sum_n a_n^2 v_n^2 ||g_n||^2``, over all
        stored samples, with ``a_n = 1 / (n_datasets N_i)`` the sample's coefficient in ``H``
        and ``||g_n||^2 = sum_d eps^2 + (eps^2 - 1)^2`` the squared norm of the direction
        actually used (see *Gradient form*).  ``"mean"``: the importance-weighted mean return
        ``sum a v R / sum a v`` (the batch mean for PGPE).  ``"none"``: ``b = 0``.
    symmetric : bool
        Symmetric sampling (Sehnke et al. 2010): ``ask`` returns ``mean + sigma eps_k`` in its
        first ``N/2`` rows and ``mean - sigma eps_k`` in the last ``N/2``.  Each sample is still
        marginally ``~ p(w | rho)``, so the same (importance-weighted) estimator is used.
    std_min : float, array_like (dim,) or None
        Lower bound on ``sigma`` after every update; ``None``: ``1e-3`` times the initial std.
    max_mean_step : float
        Per application of ``H``: ``|Delta mu_d| <= max_mean_step * sigma_d``.
    max_std_factor : float
        Per application of ``H``: ``sigma_d`` changes by at most this factor either way.
    max_weight : float
        Truncation of the importance weights, ``v <- min(v, max_weight)``; ``inf`` gives the
        raw eq. 4 weights.
    max_mean_shift, max_std_shift : float
        Trust region of one ``tell`` (all ``S + 1`` applications together) around ``rho_0``,
        the value at the start of the tell: ``|mu_d - mu_0d| <= max_mean_shift sigma_0d`` and
        ``sigma_0d / max_std_shift <= sigma_d <= max_std_shift sigma_0d``.

    Notes
    -----
    Decisions on what the paper leaves open:

    *Gradient form.*  The sigma-scaled ("PGPE-natural") form of Sehnke et al. 2010:
    ``Delta mu = sigma^2 grad_mu J`` and ``Delta sigma = sigma^2 grad_sigma J``, i.e. in units
    of ``sigma``, ``Delta mu / sigma = H_mu = sum_n a_n v_n r_n eps_n`` and ``Delta sigma /
    sigma = H_sigma = sum_n a_n v_n r_n (eps_n^2 - 1)`` with ``eps = (w - mu) / sigma``; the
    update is ``rho <- rho + epsilon Delta rho``.  Invariant to the scale of each parameter,
    so one learning rate fits every dimension.

    *Return normalisation and baseline.*  ``r_n = (R_n - b) / scale``, computed once per tell
    at ``rho_0`` (first application of ``H``) and fixed for the recursions: ``scale`` is the
    importance-weighted standard deviation of the stored returns (on-policy data have weight
    1), floored at ``1e-12 max|R|``; ``b`` as chosen by ``baseline``.  Both are weighted
    averages of the returns, so the learner is invariant to ``R -> a R + c`` (``a > 0``): the
    same defaults learn with returns in the hundreds, all negative, or tiny.  (Recomputing
    ``b`` and ``scale`` at every recursion was tried first: the scale collapses when one
    weight dominates and the recursion then takes maximal steps in random directions.)

    *Averaging in H.*  eq. 6 divides by ``L + 1``; while the database is not yet full (and
    for data sets left empty by invalid trials) we divide by the number of non-empty stored
    data sets, and each data set's estimate by its own number of valid samples ``N_i``.

    *Weights.*  Eq. 4 per data set, ``v = p(w | rho_s) / p(w | rho_i)``, not self-normalised,
    recomputed (in log space) at each application: when ``rho_s`` moves away from all data,
    the weights and with them the step vanish and the recursion (eq. 7) stops moving.
    Weights of samples whose ``rho_i`` equals ``rho_s`` bitwise are exactly 1.  By default
    they are truncated at 1 (``max_weight``; truncated importance sampling, Ionides 2008, as
    in Retrace/V-trace): in 240 dimensions the raw weights of a few samples grow by orders
    of magnitude as ``rho`` moves toward them and the recursion then collapses onto single
    samples (measured: on ``R = -||w - a||^2`` with dim 240 the raw weights make learning
    diverge, truncated ones converge within 10 iterations).

    *Limits.*  ``max_mean_step`` and ``max_std_factor`` bound each application,
    ``max_mean_shift`` and ``max_std_shift`` a whole tell, ``std_min`` sigma from below.  The
    per-tell trust region keeps ``S = 100`` recursions on ``N = 10`` samples from shrinking
    sigma to ``std_min`` before the mean has converged (overfitting one batch); with
    ``S = 0`` it is simply a second per-update limit.

    *Known bias.*  Many recursions on the same few samples favour concentrating ``rho`` on
    the best of them: the surrogate ``sum v R`` grows as ``sigma`` shrinks around a sample
    with a high return, and that sample's weight does not vanish (with raw weights it grows
    without bound).  Measured on a linear reward in 20 dimensions (true ``dJ/dsigma = 0``),
    30 iterations: mean ``log sigma`` -0.63 with L=30, S=20 (defaults otherwise), -2.6 with
    ``max_weight=inf``, 0.00 for PGPE.  The trust region limits this to a factor
    ``max_std_shift`` per iteration.

    *Numerics.*  The stacked ``[E | E^2]`` is float32 (``_STACK_DTYPE``); everything else
    is float64.  ``tell`` uses no random numbers, so replaying recorded iterations
    reproduces ``rho`` bit-for-bit on the same machine and NumPy build.
    """

    def __init__(
        self,
        mean: ArrayLike,
        std: ArrayLike,
        *,
        trials: int = 10,
        reuse: int = 100,
        recursions: int = 100,
        learning_rate: float = 0.05,
        seed: int | None = None,
        baseline: BaselineKind = "optimal",
        symmetric: bool = False,
        std_min: float | ArrayLike | None = None,
        max_mean_step: float = 0.2,
        max_std_factor: float = 1.2,
        max_weight: float = 1.0,
        max_mean_shift: float = 1.0,
        max_std_shift: float = 1.1,
    ) -> None:
        self._mean = _vector("mean", mean)
        dim = self._mean.size
        self._std = _vector("std", std, dim)
        if np.any(self._std <= 0):
            raise ValueError(f"std: expected values > 0, got {self._std.tolist()}")
        self.trials = _int_param("trials", trials, 1)
        self.reuse = _int_param("reuse", reuse, 0)
        self.recursions = _int_param("recursions", recursions, 0)
        self.learning_rate = _float_param("learning_rate", learning_rate, lower=0.0)
        if not math.isfinite(self.learning_rate):
            raise ValueError(f"learning_rate: expected a finite number > 0, got {learning_rate!r}")
        if seed is None:
            seed = int(np.random.SeedSequence().entropy)  # type: ignore[arg-type]
        self.seed = _int_param("seed", seed, 0)
        if baseline not in _BASELINES:
            raise ValueError(f"baseline: expected one of {_BASELINES}, got {baseline!r}")
        self.baseline: BaselineKind = baseline
        if not isinstance(symmetric, bool | np.bool_):
            raise ValueError(f"symmetric: expected a bool, got {symmetric!r}")
        self.symmetric = bool(symmetric)
        if self.symmetric and self.trials % 2:
            raise ValueError(
                f"trials: expected an even number with symmetric sampling, got {self.trials}"
            )
        if std_min is None:
            self.std_min = 1e-3 * self._std
        else:
            sm = np.broadcast_to(np.asarray(std_min, dtype=float), (dim,)).copy()
            if sm.ndim != 1 or np.any(~np.isfinite(sm)) or np.any(sm <= 0):
                raise ValueError(f"std_min: expected finite values > 0, got {std_min!r}")
            self.std_min = sm
        self.max_mean_step = _float_param("max_mean_step", max_mean_step, lower=0.0)
        self.max_std_factor = _float_param("max_std_factor", max_std_factor, lower=1.0)
        self._std = np.maximum(self._std, self.std_min)
        self.max_weight = _float_param("max_weight", max_weight, lower=0.0)
        self.max_mean_shift = _float_param("max_mean_shift", max_mean_shift, lower=0.0)
        self.max_std_shift = _float_param("max_std_shift", max_std_shift, lower=1.0)
        self.iteration = 0
        self._database: deque[Dataset] = deque(maxlen=self.reuse + 1)
        self._pending: NDArray | None = None
        self.last_update: UpdateInfo | None = None

    # -- state -------------------------------------------------------------------------------

    @property
    def dim(self) -> int:
        """Number of policy parameters."""
        return int(self._mean.size)

    @property
    def mean(self) -> NDArray:
        """Current ``mu`` (a copy)."""
        return self._mean.copy()

    @property
    def std(self) -> NDArray:
        """Current ``sigma`` (a copy)."""
        return self._std.copy()

    @property
    def datasets(self) -> tuple[Dataset, ...]:
        """The stored data sets ``{D}_{i-L}^{i}``, oldest first."""
        return tuple(self._database)

    # -- Phase 1 -----------------------------------------------------------------------------

    def ask(self) -> NDArray:
        """Draw the ``N`` parameter vectors of the current iteration (Phase 1).

        The generator is ``default_rng([seed, iteration])``, so repeated calls within one
        iteration, and a run rebuilt from its records, return the same samples.

        Returns
        -------
        array (trials, dim)
        """
        if self._pending is None:
            rng = np.random.default_rng([self.seed, self.iteration])
            if self.symmetric:
                half = rng.standard_normal((self.trials // 2, self.dim))
                eps = np.concatenate([half, -half])
            else:
                eps = rng.standard_normal((self.trials, self.dim))
            self._pending = self._mean + self._std * eps
        return self._pending.copy()

    # -- Phase 2 and 3 -----------------------------------------------------------------------

    def tell(self, returns: ArrayLike, *, valid: ArrayLike | None = None) -> UpdateInfo:
        """Store the returns of the samples from ``ask()`` and update ``rho`` (Phases 2, 3).

        Parameters
        ----------
        returns : array_like (trials,)
            ``R(h_n)`` of each sample, in the order of ``ask()``.
        valid : array_like of bool (trials,), optional
            Trials to keep; invalid ones are dropped (their returns may be NaN).

        Returns
        -------
        UpdateInfo
            Also kept as ``last_update``.

        Raises
        ------
        ValueError
            Before ``ask()``, on wrong shapes, or on a non-finite return of a valid trial; the
            database is then unchanged.
        """
        if self._pending is None:
            raise ValueError(
                f"returns: expected a call of ask() for iteration {self.iteration} first, "
                "got tell() without ask()"
            )
        r = np.asarray(returns, dtype=float)
        if r.shape != (self.trials,):
            raise ValueError(f"returns: expected shape ({self.trials},), got {r.shape}")
        if valid is None:
            mask = np.ones(self.trials, dtype=bool)
        else:
            mask = np.asarray(valid)
            if mask.shape != (self.trials,) or mask.dtype != np.bool_:
                raise ValueError(
                    f"valid: expected a boolean array of shape ({self.trials},), "
                    f"got {_describe(mask)}"
                )
        bad = mask & ~np.isfinite(r)
        if np.any(bad):
            raise ValueError(
                f"returns: expected finite values for valid trials, got {r[bad].tolist()} "
                f"at indices {np.flatnonzero(bad).tolist()}"
            )
        samples = self._pending[mask]
        data = Dataset(
            iteration=self.iteration,
            mean=self._mean.copy(),
            std=self._std.copy(),
            samples=samples,
            returns=r[mask].copy(),
            log_density=gaussian_log_density(samples, self._mean, self._std),
        )
        self._database.append(data)
        info = self._update()
        self.last_update = info
        self.iteration += 1
        self._pending = None
        return info

    def replay(
        self, samples: ArrayLike, returns: ArrayLike, *, valid: ArrayLike | None = None
    ) -> UpdateInfo:
        """Tell a recorded iteration after checking its samples are what ``ask()`` draws.

        Raises
        ------
        ValueError
            If ``samples`` differ (shape or any bit) from ``ask()`` at this iteration.
        """
        expected = self.ask()
        got = np.asarray(samples, dtype=float)
        if got.shape != expected.shape:
            raise ValueError(
                f"samples: expected shape {expected.shape} (ask() at iteration "
                f"{self.iteration}), got {got.shape}"
            )
        if not np.array_equal(got, expected):
            n_diff = int(np.sum(np.any(got != expected, axis=1)))
            raise ValueError(
                f"samples: expected the samples ask() draws at iteration {self.iteration} "
                f"(seed {self.seed}), got {n_diff} of {got.shape[0]} rows different"
            )
        return self.tell(returns, valid=valid)

    @classmethod
    def resume(
        cls,
        mean: ArrayLike,
        std: ArrayLike,
        records: Iterable[Sequence[ArrayLike | None]],
        **options: object,
    ) -> RIWPGPE:
        """Rebuild a learner from its recorded iterations, bit-for-bit.

        Parameters
        ----------
        mean, std, options
            The constructor arguments of the recorded run (``seed`` included).
        records
            Per iteration, in order: ``(samples, returns)`` or ``(samples, returns, valid)``.
        """
        learner = cls(mean, std, **options)  # type: ignore[arg-type]
        for k, rec in enumerate(records):
            if len(rec) not in (2, 3):
                raise ValueError(
                    f"records: expected (samples, returns[, valid]) per iteration, "
                    f"got {len(rec)} items at iteration {k}"
                )
            valid = rec[2] if len(rec) == 3 else None
            learner.replay(rec[0], rec[1], valid=valid)  # type: ignore[arg-type]
        return learner

    # -- Phase 3 internals -------------------------------------------------------------------

    def _update(self) -> UpdateInfo:
        """Apply ``H`` up to ``S + 1`` times to the stacked database (eq. 5-7)."""
        sets = [d for d in self._database if d.returns.size > 0]
        n_sets = len(sets)
        dim = self.dim
        S = self.recursions
        if n_sets == 0:
            e = np.zeros(0)
            return UpdateInfo(self.iteration, 0, 0, 0, 0, 0.0, 1.0, e, e, e, e, e, e)

        counts = np.array([d.returns.size for d in sets])
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        W = np.concatenate([d.samples for d in sets])
        R = np.concatenate([d.returns for d in sets])
        log_q = np.concatenate([d.log_density for d in sets])
        log_a = np.repeat(-np.log(n_sets * counts.astype(float)), counts)
        a = np.exp(log_a)
        set_means = np.stack([d.mean for d in sets])
        set_stds = np.stack([d.std for d in sets])
        T = W.shape[0]

        # P2 = [E | E^2] (T, 2 dim) and its transpose, E = (W - mu_0) / sigma_0.  The products
        # use einsum (single-threaded, no BLAS): multi-threaded BLAS on a shared machine is
        # both slower for these sizes and subject to large stalls.
        mu0, s0 = self._mean, self._std
        inv_s0 = 1.0 / s0
        E = (W - mu0) * inv_s0
        E2 = E * E
        P2 = np.empty((T, 2 * dim), dtype=_STACK_DTYPE)
        P2[:, :dim] = E
        P2[:, dim:] = E2
        P2T = np.ascontiguousarray(P2.T)

        log_v_max = min(_MAX_LOG_WEIGHT, math.log(self.max_weight))
        mu, s = mu0, s0
        lr = self.learning_rate
        lo_mu, hi_mu = -self.max_mean_step, self.max_mean_step
        lo_s, hi_s = 1.0 / self.max_std_factor, self.max_std_factor
        std_min = self.std_min
        s_lo, s_hi = s0 / self.max_std_shift, s0 * self.max_std_shift
        mu_lo, mu_hi = mu0 - self.max_mean_shift * s0, mu0 + self.max_mean_shift * s0
        mean_norms = np.zeros(S + 1)
        std_norms = np.zeros(S + 1)
        coef = np.empty(2 * dim, dtype=_STACK_DTYPE)
        r = np.zeros(T)
        baseline = scale = 0.0
        ess_first = mw_first = log_v = v = np.zeros(0)
        n_app = 0
        for app in range(S + 1):
            m = (mu - mu0) * inv_s0
            t = s * inv_s0
            inv_t2 = 1.0 / (t * t)
            # log v_n (eq. 4): q_n = sum_d eps_nd^2, eps = (w - mu) / sigma = (E - m) / t
            m_t2 = m * inv_t2
            coef[:dim] = -2.0 * m_t2
            coef[dim:] = inv_t2
            q = np.einsum("ji,j->i", P2T, coef).astype(float)
            log_v = (-np.sum(np.log(s)) - 0.5 * np.dot(m, m_t2)) - 0.5 * q - log_q
            for j in np.flatnonzero(set_means[:, 0] == mu[0]):
                if np.array_equal(set_means[j], mu) and np.array_equal(set_stds[j], s):
                    log_v[starts[j] : starts[j] + counts[j]] = 0.0
            np.minimum(log_v, log_v_max, out=log_v)
            v = np.exp(log_v)

            if app == 0:
                # Normalised returns r_n = (R_n - b) / scale, fixed for this tell.
                scale = _weighted_std(R, log_v + log_a)
                if self.baseline == "optimal":
                    # ||g_n||^2 = sum_d eps^2 + (eps^2 - 1)^2 in units of sigma (m=0, t=1)
                    g2 = np.sum(E2 * E2, axis=1) - np.sum(E2, axis=1) + dim
                    g2 = np.maximum(g2, 0.75 * dim)
                    baseline = _log_weighted_mean(R, 2.0 * (log_v + log_a) + np.log(g2))
                elif self.baseline == "mean":
                    baseline = _log_weighted_mean(R, log_v + log_a)
                r = a * ((R - baseline) / scale)
                ess_first, mw_first = _ess(log_v, v, starts, counts)

            c = r * v
            csum = float(np.sum(c))
            cP = np.einsum("i,ij->j", c.astype(_STACK_DTYPE), P2).astype(float)
            cE, cE2 = cP[:dim], cP[dim:]
            # H in units of sigma: sum_n a_n v_n r_n eps_n, sum_n a_n v_n r_n (eps_n^2 - 1)
            g_mu = (cE - csum * m) / t
            g_s = (cE2 - 2.0 * m * cE + m * m * csum) * inv_t2 - csum
            step_mu = np.minimum(np.maximum(lr * g_mu, lo_mu), hi_mu) * s
            factor = np.minimum(np.maximum(1.0 + lr * g_s, lo_s), hi_s)
            new_s = np.maximum(np.minimum(np.maximum(s * factor, s_lo), s_hi), std_min)
            new_mu = np.minimum(np.maximum(mu + step_mu, mu_lo), mu_hi)

            d_mu = new_mu - mu
            d_s = new_s - s
            mean_norms[app] = math.sqrt(np.dot(d_mu, d_mu))
            std_norms[app] = math.sqrt(np.dot(d_s, d_s))
            n_app = app + 1
            mu, s = new_mu, new_s
            if mean_norms[app] == 0.0 and std_norms[app] == 0.0:
                break  # rho did not move: every further recursion would be identical
        ess_last, mw_last = _ess(log_v, v, starts, counts)
        self._mean, self._std = mu, s
        return UpdateInfo(
            iteration=self.iteration,
            n_datasets=n_sets,
            n_samples=T,
            applications=n_app,
            recursions=n_app - 1,
            baseline=float(baseline),
            return_scale=float(scale),
            mean_step_norms=mean_norms[:n_app],
            std_step_norms=std_norms[:n_app],
            ess_first=ess_first,
            ess_last=ess_last,
            mean_weight_first=mw_first,
            mean_weight_last=mw_last,
        )


def _weighted_std(R: NDArray, log_weight: NDArray) -> float:
    """Weighted standard deviation of the returns, floored at ``1e-12 max|R|``."""
    p = np.exp(log_weight - np.max(log_weight))
    p /= np.sum(p)
    centre = np.sum(p * R)
    var = float(np.sum(p * (R - centre) ** 2))
    floor = max(1e-12 * float(np.max(np.abs(R))), np.finfo(float).tiny)
    return max(math.sqrt(var), floor)


def _log_weighted_mean(values: NDArray, log_weight: NDArray) -> float:
    """``sum exp(l) x / sum exp(l)`` computed without under- or overflow."""
    p = np.exp(log_weight - np.max(log_weight))
    return float(np.sum(p * values) / np.sum(p))


def _ess(log_v: NDArray, v: NDArray, starts: NDArray, counts: NDArray) -> tuple[NDArray, NDArray]:
    """Per data set: effective sample size ``(sum v)^2 / sum v^2`` and mean weight."""
    mx = np.maximum.reduceat(log_v, starts)
    u = np.exp(log_v - np.repeat(mx, counts))
    s1 = np.add.reduceat(u, starts)
    s2 = np.add.reduceat(u * u, starts)
    ess = s1 * s1 / s2
    mean_w = np.add.reduceat(v, starts) / counts
    return ess, mean_w
