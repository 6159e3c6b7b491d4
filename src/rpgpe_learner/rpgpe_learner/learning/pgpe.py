"""Recursive importance-weighted PGPE (R-IW-PGPE), Sugimoto et al. 2016, with two estimators.

The search distribution over the policy parameters ``w`` (dimension ``dim``) is a diagonal
Gaussian ``p(w | rho)`` with hyperparameter ``rho = (mean, std)``.  One iteration:

* Phase 1 -- ``ask()`` draws ``N`` (``trials``) parameter vectors ``w_n ~ p(w | rho)``; the
  caller runs one trial with each and measures its return ``R(h_n)`` (eq. 1).
* Phase 2 -- ``tell(returns)`` stores ``D_i = (rho_i, {w_n}, {R_n})`` in a database that keeps
  the latest ``L + 1`` data sets (``L`` = ``reuse``).
* Phase 3 -- ``rho`` is updated ``S + 1`` times (``S`` = ``recursions``) with the operator
  ``H`` (eq. 5-7), each time recomputing the importance weights of all stored samples under
  the current ``rho_s``.

Both estimators write ``H`` as a weighted sum over every stored sample ``n``::

    H(rho_s) = sum_n c_n(rho_s) r_n grad log p(w_n | rho_s),    r_n = (R_n - b) / scale

and differ only in the coefficients ``c_n`` and in how a step is taken:

=================  ==========================================  ==================================
                   ``variant="paper"`` (eq. 4-7 as written)     ``variant="mis"`` (default)
=================  ==========================================  ==================================
``c_n``            ``v_n / ((number of sets) N_i)`` with eq. 4  balance heuristic over the stored
                   ``v_n = p(w_n|rho_s) / p(w_n|rho_i)`` of     sets, ``p(w_n|rho_s) / sum_j N_j
                   the sample's own set, untruncated            p(w_n|rho_j)``, truncated at
                                                                ``max_weight / N``
gradient           Table 1: ``grad_mu = (w-mu)/s^2``,           sigma-scaled (Sehnke et al.
                   ``grad_s = ((w-mu)^2 - s^2)/s^3``            2010): ``s^2`` times Table 1's
step control       none (sigma floored at ``std_min``)          per tell, every sigma_d within a
                                                                factor ``max_std_shift`` of its
                                                                value at the start of the tell
=================  ==========================================  ==================================

The database and its stacked layout are in :mod:`rpgpe_learner.learning.database`; the
elementwise reference estimators in :mod:`rpgpe_learner.learning.estimators`.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Sequence
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from threadpoolctl import threadpool_limits

from rpgpe_learner.learning.database import Dataset, StackedDatabase, UpdateInfo
from rpgpe_learner.learning.estimators import (
    effective_sample_size,
    gaussian_log_density,
    kl_divergence,
    log_weighted_mean,
    weighted_std,
)

BaselineKind = Literal["optimal", "mean", "none"]
_BASELINES: tuple[str, ...] = ("optimal", "mean", "none")
Variant = Literal["paper", "mis"]
VARIANTS: tuple[str, ...] = ("paper", "mis")

#: Coefficients are exponentiated from ``min(log c, _MAX_LOG_WEIGHT)``: a numerical guard
#: (e^50 ~ 5e21, safe in the float32 products) for the untruncated weights of ``"paper"``.
_MAX_LOG_WEIGHT = 50.0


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
    run the same code, with either estimator (``variant``; see the module docstring).

    Parameters
    ----------
    mean, std : array_like (dim,)
        Initial ``rho = (mu, sigma)``; ``std > 0``.
    variant : {"mis", "paper"}
        ``"paper"``: eq. 4-7 as written, for the reproduction.  ``"mis"`` (default): the
        balance-heuristic estimator with truncated weights and a per-tell bound on sigma, what
        the ablation of ``docs/results.md`` measured to work best (*Notes*).
    trials : int
        ``N``, samples per iteration (>= 1; even with ``symmetric``).
    reuse : int
        ``L``: the database keeps the latest ``L + 1`` data sets.
    recursions : int
        ``S``: recursive updates after the first, as in the paper's Fig. 5 (``S = 0`` is one
        update per iteration, IW-PGPE); ``H`` is applied ``S + 1`` times per ``tell``.
    learning_rate : float
        ``epsilon`` in ``rho_{s+1} = rho_s + epsilon H(rho_s)``.
    seed : int or None
        Root of the sampling generators: iteration ``k`` uses ``default_rng([seed, k])``.
        ``None`` draws one from the OS; it is kept in ``seed`` so that runs can be resumed.
    baseline : {"optimal", "mean", "none"}
        ``"optimal"`` (default): :func:`optimal_baseline` over all stored samples with their
        coefficients ``c_n`` and the squared norms of the gradient directions actually used,
        at ``rho_0``.  ``"mean"``: the weighted mean return ``sum c R / sum c``.  ``"none"``:
        ``b = 0``.
    symmetric : bool
        Symmetric sampling (Sehnke et al. 2010): ``ask`` returns ``mean + sigma eps_k`` in its
        first ``N/2`` rows and ``mean - sigma eps_k`` in the last ``N/2``.  Each sample is still
        marginally ``~ p(w | rho)``, so the same (importance-weighted) estimator is used.
    std_min : float, array_like (dim,) or None
        Lower bound on ``sigma`` after every application; ``None``: ``1e-3`` times the
        initial std.  (Both variants: sigma must stay positive for ``p(w | rho)`` to exist.)
    max_weight : float
        ``"mis"`` only: ``c_n <= max_weight / N``, i.e. no sample weighs more than
        ``max_weight`` on-policy samples; ``inf``: the raw balance heuristic.
    max_std_shift : float
        ``"mis"`` only: per tell, ``sigma_0d / max_std_shift <= sigma_d <= max_std_shift
        sigma_0d`` around ``rho_0``, the value at the start of the tell; ``inf``: no bound.
    max_mean_kl : float
        ``"mis"`` only: per tell, the mean part of ``KL(rho || rho_0)``, ``||(mu - mu_0) /
        sigma_0||^2 / 2``, is kept below this many nats (radial projection of every
        application); ``inf`` (default): no bound.
    bound_penalty : float
        ``"mis"`` only, ``lambda`` of the data-driven stop of the recursion (P-POIS's bound,
        Metelli et al. 2018, on the recursion's path): an application is kept only while it
        raises ``B(rho) = sum_n w_n r_n / sum_n w_n - lambda / sqrt(ESS(rho))``, with the
        untruncated balance-heuristic weights ``w_n`` of all stored samples under ``rho``,
        their ``ESS = (sum w)^2 / sum w^2`` and the normalised returns ``r_n``; the first
        application that would lower it ends the tell, unapplied.  More stored data that
        ``rho`` still covers keeps the ESS up and lets the recursion go further.  ``0``
        (default): off, all ``S + 1`` applications.
    hold_kl : float
        ``"mis"`` only: the bound on the mean part of ``KL(rho || rho_0)`` (as
        ``max_mean_kl``) of a tell told ``hold=True``, where it is the smaller: the caller
        holds the mean close once the mean policy succeeds (``learning.learners``: after a
        successful evaluation of the mean policy), so that the learner refines a successful
        policy instead of stepping away from it; ``inf`` (default): no such bound.

    Notes
    -----
    *Why two variants.*  The paper's equations leave the step size to ``epsilon`` alone.
    Measured on this project's tasks (``rpgpe reproduce ablation``, docs/results.md): eq. 6
    divides the current batch's gradient by the number of stored sets although the older
    sets' weights vanish, so IW-PGPE takes up to ``L + 1`` times smaller steps than PGPE;
    the untruncated weights of eq. 4 let single samples dominate ``H`` after a few
    recursions; Table 1's gradient scales the steps by ``1 / sigma``.  ``"mis"`` replaces
    the per-set weights with the balance heuristic over all ``L + 1`` behaviour
    distributions (no dilution: on-policy samples keep the weight they have in PGPE, older
    samples add what their density under ``rho_s`` earns them), truncates each coefficient
    at the on-policy value (Ionides 2008), takes sigma-scaled steps (one learning rate for
    every parameter scale) and bounds sigma per tell.  The ablation keeps each of these only
    where removing it hurt; per-application step clips and a bound on the mean were never
    active and were removed.

    *Return normalisation and baseline.*  ``r_n = (R_n - b) / scale``, computed once per tell
    at ``rho_0`` and fixed for the recursions: ``scale`` is the coefficient-weighted standard
    deviation of the stored returns, floored at ``1e-12 max|R|``; ``b`` as chosen by
    ``baseline``.  Both are weighted averages of the returns, so the learner is invariant to
    ``R -> a R + c`` (``a > 0``).  The paper does not say how its ``epsilon = 0.05`` relates
    to returns in the hundreds; without a scale, eq. 7 with Table 1's gradient moves the mean
    by many sigma in the first step, so ``"paper"`` normalises too.

    *Averaging in H* (``"paper"``).  Eq. 6 divides by ``L + 1``; while the database is not
    yet full (and for data sets left empty by invalid trials) we divide by the number of
    non-empty stored data sets, and each data set's estimate by its own number of valid
    samples ``N_i`` (Table 1's ``1/N'``).  Weights of samples whose ``rho_i`` equals
    ``rho_s`` bitwise are exactly 1, as the paper states for the current iteration.

    *Recursions.*  Weights are recomputed (in log space) at each application; when
    ``rho_s`` moves away from all data, the coefficients and with them the step vanish and
    eq. 7 stops moving.  A recursion whose step is exactly zero ends the tell.

    *Known bias.*  Many recursions on the same samples favour concentrating ``rho`` on the
    best of them (the surrogate ``sum c R`` grows as sigma shrinks around a sample with a
    high return): with the per-tell bound, sigma shrinks by at most ``max_std_shift`` per
    iteration; without it (``"paper"``) it can collapse within one tell.

    *Numerics.*  The stacked ``[E | E^2]`` is float32 (``_STACK_DTYPE``); everything else
    is float64.  ``tell`` uses no random numbers, so replaying recorded iterations
    reproduces ``rho`` bit-for-bit on the same machine and NumPy build.
    """

    def __init__(
        self,
        mean: ArrayLike,
        std: ArrayLike,
        *,
        variant: Variant = "mis",
        trials: int = 10,
        reuse: int = 100,
        recursions: int = 100,
        learning_rate: float = 0.05,
        seed: int | None = None,
        baseline: BaselineKind = "optimal",
        symmetric: bool = False,
        std_min: float | ArrayLike | None = None,
        max_weight: float = 1.0,
        max_std_shift: float = 1.1,
        max_mean_kl: float = math.inf,
        bound_penalty: float = 0.0,
        hold_kl: float = math.inf,
    ) -> None:
        self._mean = _vector("mean", mean)
        dim = self._mean.size
        self._std = _vector("std", std, dim)
        if np.any(self._std <= 0):
            raise ValueError(f"std: expected values > 0, got {self._std.tolist()}")
        if variant not in VARIANTS:
            raise ValueError(f"variant: expected one of {VARIANTS}, got {variant!r}")
        self.variant: Variant = variant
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
        self._std = np.maximum(self._std, self.std_min)
        self.max_weight = _float_param("max_weight", max_weight, lower=0.0)
        self.max_std_shift = _float_param("max_std_shift", max_std_shift, lower=1.0)
        self.max_mean_kl = _float_param("max_mean_kl", max_mean_kl, lower=0.0)
        self.hold_kl = _float_param("hold_kl", hold_kl, lower=0.0)
        self._kl_bound = self.max_mean_kl  # of the tell in progress (hold_kl when held)
        self.bound_penalty = _float_param("bound_penalty", bound_penalty, lower=0.0, inclusive=True)
        if not math.isfinite(self.bound_penalty):
            raise ValueError(f"bound_penalty: expected a finite number >= 0, got {bound_penalty!r}")
        if self.bound_penalty > 0 and variant != "mis":
            raise ValueError(
                f"bound_penalty: expected 0 with variant {variant!r} (the bound is the "
                f'"mis" estimator\'s), got {bound_penalty!r}'
            )
        self.iteration = 0
        self._database: deque[Dataset] = deque(maxlen=self.reuse + 1)
        #: the stored sets' iterations and the (T, J) log p(w_n | rho_j) of their samples
        #: under their rho (the balance heuristic's behaviour densities, kept across tells)
        self._log_behaviour: tuple[list[int], NDArray | None] = ([], None)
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

    def tell(
        self, returns: ArrayLike, *, valid: ArrayLike | None = None, hold: bool = False
    ) -> UpdateInfo:
        """Store the returns of the samples from ``ask()`` and update ``rho`` (Phases 2, 3).

        Parameters
        ----------
        returns : array_like (trials,)
            ``R(h_n)`` of each sample, in the order of ``ask()``.
        valid : array_like of bool (trials,), optional
            Trials to keep; invalid ones are dropped (their returns may be NaN).
        hold : bool
            Bound this tell's mean step by ``hold_kl`` too (see the class docstring).

        Returns
        -------
        UpdateInfo
            Also kept as ``last_update``.

        Raises
        ------
        ValueError
            Before ``ask()``, on wrong shapes, or on a non-finite return of a valid trial; the
            database is then unchanged.
        FloatingPointError
            When the update diverged (``"paper"`` with too large a learning rate); rho and
            the database are then unchanged.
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
        try:
            # one BLAS thread: the products are small, and threads on a shared machine are
            # slower for them and stall
            self._kl_bound = min(self.max_mean_kl, self.hold_kl) if hold else self.max_mean_kl
            with threadpool_limits(limits=1, user_api="blas"):
                info = self._update()
        except FloatingPointError:
            self._database.pop()  # the database and rho stay as they were before this tell
            raise
        self.last_update = info
        self.iteration += 1
        self._pending = None
        return info

    def replay(
        self,
        samples: ArrayLike,
        returns: ArrayLike,
        *,
        valid: ArrayLike | None = None,
        hold: bool = False,
    ) -> UpdateInfo:
        """Tell a recorded iteration (``hold`` as it was told) after checking its samples are
        what ``ask()`` draws.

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
        return self.tell(returns, valid=valid, hold=hold)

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

    # -- Phase 3: the named steps ------------------------------------------------------------

    def _log_coefficients(self, st: StackedDatabase, mu: NDArray, s: NDArray) -> NDArray:
        """``log c_n(rho_s)``: eq. 4 over eq. 6's averages, or the truncated balance heuristic."""
        log_c = st.log_density(mu, s) - st.log_q + st.log_a
        if self.variant == "paper":
            for j in np.flatnonzero(st.set_means[:, 0] == mu[0]):  # eq. 4 is exactly 1 there
                if np.array_equal(st.set_means[j], mu) and np.array_equal(st.set_stds[j], s):
                    sl = slice(st.starts[j], st.starts[j] + st.counts[j])
                    log_c[sl] = st.log_a[sl]
            np.minimum(log_c, _MAX_LOG_WEIGHT, out=log_c)
        else:
            np.minimum(log_c, math.log(self.max_weight / self.trials), out=log_c)
        return log_c

    def _normalised_returns(
        self, st: StackedDatabase, log_c0: NDArray
    ) -> tuple[NDArray, float, float]:
        """``r_n = (R_n - b) / scale`` with ``b`` and ``scale`` from the coefficients at rho_0."""
        R = st.R
        scale = weighted_std(R, log_c0)
        if self.baseline == "optimal":
            # squared norm of the direction used, at rho_0 (eps = E): in units of sigma for
            # "mis"; Table 1's gradient for "paper" (the same up to 1 / sigma_d^2)
            g2_terms = st.E2 + (st.E2 - 1.0) ** 2
            if self.variant == "paper":
                g2 = g2_terms @ (st.inv_s0 * st.inv_s0)
            else:
                g2 = np.sum(g2_terms, axis=1)
            baseline = log_weighted_mean(R, 2.0 * log_c0 + np.log(np.maximum(g2, 1e-300)))
        elif self.baseline == "mean":
            baseline = log_weighted_mean(R, log_c0)
        else:
            baseline = 0.0
        return (R - baseline) / scale, float(baseline), float(scale)

    def _operator_h(
        self, st: StackedDatabase, mu: NDArray, s: NDArray, cr: NDArray
    ) -> tuple[NDArray, NDArray]:
        """eq. 6 in units of sigma: ``(sum_n c r eps_n, sum_n c r (eps_n^2 - 1))`` at ``rho_s``."""
        m = (mu - st.mu0) * st.inv_s0
        t = s * st.inv_s0
        sE, sE2, csum = st.sums(cr)
        # eps = (E - m) / t:  sum c r eps = (sE - csum m) / t,
        # sum c r (eps^2 - 1) = (sE2 - 2 m sE + m^2 csum) / t^2 - csum
        h_mu = (sE - csum * m) / t
        h_s = (sE2 - 2.0 * m * sE + m * m * csum) / (t * t) - csum
        return h_mu, h_s

    def _step(
        self, mu: NDArray, s: NDArray, h_mu: NDArray, h_s: NDArray, mu0: NDArray, s0: NDArray
    ) -> tuple[NDArray, NDArray]:
        """``rho_{s+1} = rho_s + epsilon H(rho_s)`` (eq. 7) with the variant's gradient form and
        step control."""
        lr = self.learning_rate
        if self.variant == "paper":
            # Table 1: grad_mu log p = eps / sigma, grad_sigma log p = (eps^2 - 1) / sigma
            new_mu = mu + lr * h_mu / s
            new_s = np.maximum(s + lr * h_s / s, self.std_min)
            return new_mu, new_s
        # sigma-scaled: Delta mu = epsilon sigma H_mu, Delta sigma = epsilon sigma H_sigma
        new_mu = mu + lr * h_mu * s
        new_s = s * (1.0 + lr * h_s)
        k = self.max_std_shift
        new_s = np.maximum(np.minimum(np.maximum(new_s, s0 / k), s0 * k), self.std_min)
        if self._kl_bound < math.inf:
            dm = (new_mu - mu0) / s0
            kl_mean = 0.5 * float(np.dot(dm, dm))
            if kl_mean > self._kl_bound:
                new_mu = mu0 + (new_mu - mu0) * math.sqrt(self._kl_bound / kl_mean)
        return new_mu, new_s

    def _bound(self, st: StackedDatabase, mu: NDArray, s: NDArray, r: NDArray) -> float:
        """``B(rho)``: self-normalised estimate of the normalised return minus the penalty
        ``bound_penalty / sqrt(ESS)`` (see ``bound_penalty``); ``-inf`` where no sample has
        weight."""
        if not (np.all(np.isfinite(mu)) and np.all(np.isfinite(s))):
            return -math.inf
        log_w = st.log_density(mu, s) - st.log_q
        w = np.exp(log_w - np.max(log_w))
        ess = effective_sample_size(w)
        if not ess > 0:
            return -math.inf
        return float(np.dot(w, r) / np.sum(w)) - self.bound_penalty / math.sqrt(ess)

    def _behaviour_matrix(self, sets: Sequence[Dataset]) -> NDArray | None:
        """(T, J) ``log p(w_n | rho_j)`` of every stored sample under every stored rho_j, for
        the balance heuristic (None for ``"paper"``).  Kept across tells: the database is
        first-in first-out, so a tell drops the rows and columns of the sets that left and
        computes only those of the newest set (``J + 1`` sets x ``N`` samples and ``T``
        samples x 1 set, instead of ``T J``)."""
        if self.variant == "paper":
            return None
        order = [d.iteration for d in sets]
        cached_order, M = self._log_behaviour
        k = next((k for k in range(len(cached_order) + 1)
                  if cached_order[k:] == order[: len(cached_order) - k]), None)  # fmt: skip
        if k is None or M is None:  # nothing usable: compute the whole matrix
            k, cached_order, M = 0, [], np.zeros((0, 0))
        old = sets[: len(cached_order) - k]
        new = sets[len(cached_order) - k :]
        rows_dropped = int(M.shape[0] - sum(d.returns.size for d in old))
        M = M[rows_dropped:, k:]
        if new:
            W_old = np.concatenate([d.samples for d in old]) if old else np.zeros((0, self.dim))
            cols = [gaussian_log_density(W_old, d.mean, d.std) for d in new]  # (T_old,) each
            M = np.concatenate([M, np.stack(cols, axis=1)], axis=1) if cols else M
            rows = [np.stack([self._pair(di, dj) for dj in sets], axis=1) for di in new]
            M = np.concatenate([M, *rows], axis=0)
        self._log_behaviour = (order, M)
        return M

    @staticmethod
    def _pair(di: Dataset, dj: Dataset) -> NDArray:
        """``log p(samples of di | rho of dj)`` (the stored denominator of eq. 4 for dj = di)."""
        return di.log_density if dj is di else gaussian_log_density(di.samples, dj.mean, dj.std)

    def _update(self) -> UpdateInfo:
        """Phase 3: apply H up to ``S + 1`` times to the stacked database (eq. 5-7)."""
        sets = [d for d in self._database if d.returns.size > 0]
        if not sets:
            e = np.zeros(0)
            return UpdateInfo(
                self.iteration, 0, 0, 0, 0, 0.0, 1.0, e, e, e, e, e, e, e, e, 0.0, 0.0, 0.0
            )
        mu0, s0 = self._mean, self._std
        st = StackedDatabase(sets, mu0, s0, self.variant, self._behaviour_matrix(sets))
        S = self.recursions
        mean_norms = np.zeros(S + 1)
        std_norms = np.zeros(S + 1)
        mu, s = mu0, s0
        r = np.zeros(0)
        baseline = scale = 0.0
        first: tuple[NDArray, NDArray, NDArray] | None = None
        c = c0 = np.zeros(0)
        n_app = 0
        # weight relative to an on-policy sample: eq. 4's v = c / a ("paper"), N c ("mis")
        log_v_offset = -st.log_a if self.variant == "paper" else math.log(self.trials)
        log_c = np.zeros(0)
        for app in range(S + 1):
            if not (np.all(np.isfinite(mu)) and np.all(np.isfinite(s))):
                break  # diverged: refused below
            log_c = self._log_coefficients(st, mu, s)
            c = np.exp(log_c)
            if app == 0:
                r, baseline, scale = self._normalised_returns(st, log_c)
                first, c0 = st.per_set(c, np.exp(log_c + log_v_offset)), c
            h_mu, h_s = self._operator_h(st, mu, s, c * r)
            new_mu, new_s = self._step(mu, s, h_mu, h_s, mu0, s0)
            if self.bound_penalty > 0:
                if app == 0:
                    bound = self._bound(st, mu, s, r)
                new_bound = self._bound(st, new_mu, new_s, r)
                if not new_bound > bound:
                    break  # the step would lower the bound: the data do not support it
                bound = new_bound
            d_mu, d_s = new_mu - mu, new_s - s
            mean_norms[app] = math.sqrt(float(np.dot(d_mu, d_mu)))
            std_norms[app] = math.sqrt(float(np.dot(d_s, d_s)))
            n_app = app + 1
            mu, s = new_mu, new_s
            if mean_norms[app] == 0.0 and std_norms[app] == 0.0:
                break  # rho did not move: every further recursion would be identical
        assert first is not None
        if not (np.all(np.isfinite(mu)) and np.all(np.isfinite(s))):
            raise FloatingPointError(
                f"tell: expected a finite rho after iteration {self.iteration}'s update, got "
                f"a diverging one; the learning rate {self.learning_rate} is too large for the "
                f"{self.variant!r} estimator on this task"
            )
        last = st.per_set(c, np.exp(log_c + log_v_offset))
        self._mean, self._std = mu, s
        ess_f, mw_f, sum_f = first
        ess_l, mw_l, sum_l = last
        return UpdateInfo(
            iteration=self.iteration,
            n_datasets=len(sets),
            n_samples=int(st.R.size),
            applications=n_app,
            recursions=n_app - 1,
            baseline=baseline,
            return_scale=scale,
            mean_step_norms=mean_norms[:n_app],
            std_step_norms=std_norms[:n_app],
            ess_first=ess_f,
            ess_last=ess_l,
            mean_weight_first=mw_f,
            mean_weight_last=mw_l,
            weight_share_first=sum_f / max(float(np.sum(sum_f)), np.finfo(float).tiny),
            weight_share_last=sum_l / max(float(np.sum(sum_l)), np.finfo(float).tiny),
            ess_total_first=effective_sample_size(c0),
            ess_total_last=effective_sample_size(c),
            kl=kl_divergence(mu, s, mu0, s0),
        )
