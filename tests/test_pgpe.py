"""R-IW-PGPE (rpgpe_learner.learning.pgpe): estimators against closed forms, recursion,
robustness."""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable

import numpy as np
import pytest
from rpgpe_learner.learning.database import Dataset, StackedDatabase
from rpgpe_learner.learning.estimators import (
    balance_heuristic_weights,
    gaussian_log_density,
    importance_weights,
    kl_divergence,
    optimal_baseline,
    pgpe_gradient,
)
from rpgpe_learner.learning.pgpe import RIWPGPE
from rpgpe_learner.learning.policies import FeedforwardPolicy

# ---------------------------------------------------------------------------------------------
# A problem with a closed-form gradient: R(w) = -||w - a||^2 + c, w ~ N(mu, diag(s^2))
#   J(mu, s) = -||mu - a||^2 - sum s^2 + c,  dJ/dmu = -2 (mu - a),  dJ/ds = -2 s
# ---------------------------------------------------------------------------------------------

A = np.array([0.5, -1.0, 2.0])
C = 3.0


def quad_return(w: np.ndarray, a: np.ndarray = A, c: float = C) -> np.ndarray:
    return -np.sum((w - a) ** 2, axis=-1) + c


def true_gradient(mu: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return -2.0 * (mu - A), -2.0 * s


def _check_unbiased(estimates: np.ndarray, truth: np.ndarray, k: float = 4.0) -> None:
    """Mean over seeds within k standard errors of the truth, in every component."""
    mean = estimates.mean(axis=0)
    se = estimates.std(axis=0, ddof=1) / np.sqrt(estimates.shape[0])
    assert np.all(np.abs(mean - truth) < k * se + 1e-12), (mean, truth, se)
    # and the test has power: the standard error is small against the signal
    assert np.all(se < 0.1 * np.abs(truth) + 0.05)


@pytest.mark.parametrize("baseline", [0.0, 2.5])
def test_pgpe_estimator_matches_closed_form_gradient(baseline: float) -> None:
    mu = np.array([0.0, 0.3, 1.0])
    s = np.array([0.5, 1.0, 0.8])
    g_mu, g_s = [], []
    for seed in range(400):
        w = mu + s * np.random.default_rng(seed).standard_normal((100, 3))
        gm, gs = pgpe_gradient(w, quad_return(w), mu, s, baseline=baseline)
        g_mu.append(gm)
        g_s.append(gs)
    t_mu, t_s = true_gradient(mu, s)
    _check_unbiased(np.array(g_mu), t_mu)
    _check_unbiased(np.array(g_s), t_s)


def test_iw_pgpe_estimator_with_data_from_other_rho_matches_closed_form() -> None:
    mu = np.array([0.0, 0.3, 1.0])
    s = np.array([0.5, 1.0, 0.8])
    mu_b = mu + np.array([0.2, -0.3, 0.1])  # behaviour rho' (wider, shifted)
    s_b = s * 1.3
    g_mu, g_s = [], []
    for seed in range(400):
        w = mu_b + s_b * np.random.default_rng(seed).standard_normal((100, 3))
        gm, gs = pgpe_gradient(w, quad_return(w), mu, s, behaviour_mean=mu_b, behaviour_std=s_b)
        g_mu.append(gm)
        g_s.append(gs)
    t_mu, t_s = true_gradient(mu, s)
    _check_unbiased(np.array(g_mu), t_mu)
    _check_unbiased(np.array(g_s), t_s)


def test_importance_weights_log_space_and_exact_one() -> None:
    rng = np.random.default_rng(0)
    mu, s = rng.standard_normal(300), np.exp(rng.standard_normal(300))
    w = mu + s * rng.standard_normal((10, 300))
    v_same = importance_weights(w, mu, s, mu, s)
    assert np.all(v_same == 1.0)
    # 300 dimensions with tiny sigmas: the densities overflow in linear space, weights don't
    tiny = 1e-3 * s
    w_t = mu + tiny * rng.standard_normal((10, 300))
    with np.errstate(over="ignore"):
        assert np.all(np.isinf(np.exp(gaussian_log_density(w_t, mu, tiny))))
    v_t = importance_weights(w_t, mu + 0.01 * tiny, tiny, mu, tiny)
    assert np.all(np.isfinite(v_t)) and np.all(v_t > 0)
    v = importance_weights(w, mu + 0.05 * s, s, mu, s)
    assert np.all(np.isfinite(v)) and np.all(v > 0)
    # distant rho: weights vanish
    v_far = importance_weights(w, mu + 20.0 * s, s, mu, s)
    assert np.all(v_far < 1e-300)


def test_balance_heuristic_weights_are_unbiased_over_the_mixture() -> None:
    """Samples from three behaviour distributions, weighted against their mixture, estimate
    E_rho[R] for a fourth rho (the closed form of the quadratic)."""
    rng_rho = np.random.default_rng(4242)  # the distributions: not a seed the estimate uses
    means = rng_rho.normal(0.0, 0.3, (3, 3))
    stds = np.exp(rng_rho.normal(0.0, 0.1, (3, 3)))
    counts = np.array([4, 10, 6])
    mu, s = np.array([0.1, -0.2, 0.05]), np.array([0.9, 1.1, 1.0])
    truth = -np.sum((mu - A) ** 2) - np.sum(s**2) + C
    est = []
    for seed in range(400):
        rng = np.random.default_rng(seed)
        w = np.concatenate(
            [
                m + sd * rng.standard_normal((n, 3))
                for m, sd, n in zip(means, stds, counts, strict=True)
            ]
        )
        v = balance_heuristic_weights(w, mu, s, means, stds, counts)
        est.append(np.mean(v * quad_return(w)))
    _check_unbiased(np.array(est)[:, None], np.array([truth]))


def test_kl_divergence_closed_form() -> None:
    mu0, s0 = np.array([0.0, 1.0]), np.array([1.0, 2.0])
    assert kl_divergence(mu0, s0, mu0, s0) == 0.0
    # mean shift of 1 sigma in one dimension: 1/2 nat; a std ratio r: -log r + (r^2 - 1) / 2
    assert kl_divergence(mu0 + np.array([1.0, 0.0]), s0, mu0, s0) == pytest.approx(0.5)
    r = 1.3
    assert kl_divergence(mu0, s0 * [1.0, r], mu0, s0) == pytest.approx(-np.log(r) + (r * r - 1) / 2)


def test_optimal_baseline_minimises_the_weighted_second_moment() -> None:
    """b* = sum c^2 g2 R / sum c^2 g2 minimises sum c^2 g2 (R - b)^2, the part of the
    estimator's variance that the baseline controls (Zhao et al. 2013)."""
    rng = np.random.default_rng(77)
    R, c, g2 = rng.normal(5.0, 2.0, 30), rng.uniform(0.0, 1.0, 30), rng.uniform(1.0, 9.0, 30)
    b = optimal_baseline(R, c, g2)

    def second_moment(x: float) -> float:
        return float(np.sum(c * c * g2 * (R - x) ** 2))

    for delta in (1e-3, 0.1, 1.0):
        assert second_moment(b) < second_moment(b + delta)
        assert second_moment(b) < second_moment(b - delta)
    assert b != pytest.approx(float(np.mean(R)))  # not the plain mean (the weights matter)


def test_current_dataset_weights_are_exactly_one() -> None:
    opt = RIWPGPE(np.zeros(4), np.ones(4), variant="paper", reuse=3, recursions=0, seed=1)
    for _ in range(3):
        info = opt.tell(quad_return(opt.ask(), np.ones(4)))
        assert info.mean_weight_first[-1] == 1.0
        assert info.ess_first[-1] == 10.0
        # older data sets were drawn from another rho
        assert np.all(info.mean_weight_first[:-1] != 1.0)


# ---------------------------------------------------------------------------------------------
# The fast path against a plain float64 reference (a loop over data sets and samples), at
# every recursion; and deliberately broken versions of the fast path, each caught
# ---------------------------------------------------------------------------------------------


def _log_p(w: np.ndarray, mu: np.ndarray, s: np.ndarray) -> float:
    return float(np.sum(-np.log(s) - 0.5 * ((w - mu) / s) ** 2))


def _reference_coefficients(
    sets: list[Dataset], mu: np.ndarray, s: np.ndarray, opt: RIWPGPE
) -> np.ndarray:
    """c_n(rho) of every stored sample, one sample at a time."""
    out = []
    for d in sets:
        for w in d.samples:
            lp = _log_p(w, mu, s)
            if opt.variant == "paper":  # eq. 4 over eq. 6's averages
                same = np.array_equal(d.mean, mu) and np.array_equal(d.std, s)
                v = 1.0 if same else math.exp(lp - _log_p(w, d.mean, d.std))
                out.append(v / (len(sets) * d.returns.size))
            else:  # balance heuristic over all stored behaviour distributions, truncated
                logs = [math.log(e.returns.size) + _log_p(w, e.mean, e.std) for e in sets]
                top = max(logs)
                log_q = top + math.log(sum(math.exp(x - top) for x in logs))
                out.append(min(math.exp(lp - log_q), opt.max_weight / opt.trials))
    return np.array(out)


def _reference_bound(
    sets: list[Dataset], mu: np.ndarray, s: np.ndarray, r: np.ndarray, opt: RIWPGPE
) -> float:
    """B(rho) of ``bound_penalty``: untruncated balance-heuristic weights, self-normalised
    mean of r, minus lambda / sqrt(ESS), one sample at a time."""
    w = []
    for d in sets:
        for x in d.samples:
            logs = [math.log(e.returns.size) + _log_p(x, e.mean, e.std) for e in sets]
            w.append(math.exp(_log_p(x, mu, s)) / sum(math.exp(v) for v in logs))
    wa = np.array(w)
    ess = wa.sum() ** 2 / np.sum(wa * wa)
    return float(np.sum(wa * r) / wa.sum()) - opt.bound_penalty / math.sqrt(ess)


def _reference_tell(sets: list[Dataset], mu0: np.ndarray, s0: np.ndarray, opt: RIWPGPE) -> tuple:
    """One tell (eq. 5-7) of ``opt``'s variant and options, in plain float64 loops."""
    R = np.concatenate([d.returns for d in sets])
    W = np.concatenate([d.samples for d in sets])
    mu, s = mu0.copy(), s0.copy()
    r = b = None
    for app in range(opt.recursions + 1):
        c = _reference_coefficients(sets, mu, s, opt)
        if app == 0:
            p = c / c.sum()
            centre = float(np.sum(p * R))
            scale = math.sqrt(float(np.sum(p * (R - centre) ** 2)))
            if opt.baseline == "optimal":
                eps = (W - mu0) / s0
                terms = eps**2 + (eps**2 - 1.0) ** 2
                g2 = terms @ (1.0 / s0**2) if opt.variant == "paper" else terms.sum(axis=1)
                b = float(np.sum(c**2 * g2 * R) / np.sum(c**2 * g2))
            elif opt.baseline == "mean":
                b = centre
            else:
                b = 0.0
            r = (R - b) / scale
        h_mu, h_s = np.zeros_like(mu), np.zeros_like(s)
        for n in range(R.size):
            eps = (W[n] - mu) / s
            h_mu += c[n] * r[n] * eps
            h_s += c[n] * r[n] * (eps * eps - 1.0)
        lr = opt.learning_rate
        if opt.variant == "paper":  # Table 1's gradient
            new_mu = mu + lr * h_mu / s
            new_s = np.maximum(s + lr * h_s / s, opt.std_min)
        else:  # sigma-scaled, sigma bounded per tell
            new_mu = mu + lr * h_mu * s
            k = opt.max_std_shift
            new_s = np.maximum(np.clip(s * (1.0 + lr * h_s), s0 / k, s0 * k), opt.std_min)
            kl_mean = 0.5 * float(np.sum(((new_mu - mu0) / s0) ** 2))
            if kl_mean > opt.max_mean_kl:
                new_mu = mu0 + (new_mu - mu0) * math.sqrt(opt.max_mean_kl / kl_mean)
        if opt.bound_penalty > 0 and not (
            _reference_bound(sets, new_mu, new_s, r, opt) > _reference_bound(sets, mu, s, r, opt)
        ):
            break  # the step would lower the bound
        if np.array_equal(new_mu, mu) and np.array_equal(new_s, s):
            break
        mu, s = new_mu, new_s
    return mu, s, b


REFERENCE_CASES = [
    ("paper", "optimal", 0),
    ("paper", "optimal", 4),
    ("paper", "mean", 4),
    ("mis", "optimal", 0),
    ("mis", "optimal", 4),
    ("mis", "mean", 4),
    ("mis", "none", 4),
]


def _reference_mismatch(
    variant: str,
    baseline: str,
    recursions: int,
    applications: list[int] | None = None,
    **kw: object,
) -> float:
    """Largest relative difference between the learner's tells and the reference's, over
    three tells with 2-4 stored data sets (the fourth tell drops the oldest); each tell's
    applications of H are appended to ``applications``."""
    dim = 5
    a = np.random.default_rng(31337).normal(0.0, 0.5, dim)  # the target: no learner seed
    opt = RIWPGPE(
        np.zeros(dim),
        np.full(dim, 0.8),
        variant=variant,  # type: ignore[arg-type]
        reuse=2,
        recursions=recursions,
        learning_rate=0.03 if variant == "paper" else 0.05,
        baseline=baseline,  # type: ignore[arg-type]
        seed=8,
        **kw,  # type: ignore[arg-type]
    )
    worst = 0.0
    for k in range(4):
        mu0, s0 = opt.mean, opt.std
        info = opt.tell(quad_return(opt.ask(), a, 0.0) + 5.0)
        if applications is not None:
            applications.append(info.applications)
        if k == 0:
            continue
        mu, s, b = _reference_tell(list(opt.datasets), mu0, s0, opt)
        scale = np.abs(mu - mu0).max() + 1e-12
        worst = max(
            worst,
            float(np.max(np.abs(opt.mean - mu)) / scale),
            float(np.max(np.abs(opt.std - s) / s)),
            abs(info.baseline - b) / (abs(b) + 1e-12),
        )
    return worst


@pytest.mark.parametrize(("variant", "baseline", "recursions"), REFERENCE_CASES)
def test_fast_path_matches_float64_reference_at_every_recursion(
    variant: str, baseline: str, recursions: int
) -> None:
    assert _reference_mismatch(variant, baseline, recursions) < 1e-4


def test_fast_path_matches_reference_with_mean_kl_bound_and_raw_weights() -> None:
    assert _reference_mismatch("mis", "optimal", 4, max_mean_kl=0.05, max_weight=np.inf) < 1e-4


@pytest.mark.parametrize("penalty", [2.0, 8.0])
def test_fast_path_matches_reference_with_the_bound_stopping_the_recursion(penalty: float) -> None:
    """The recursion stopped by the bound (``bound_penalty``), against the reference; the
    stop must actually come before the last application in some tell, after the first."""
    apps: list[int] = []
    assert _reference_mismatch("mis", "optimal", 40, apps, bound_penalty=penalty) < 1e-4
    assert any(1 <= a < 41 for a in apps[1:]), apps


def test_the_bound_stops_where_the_self_normalised_estimate_stops_paying() -> None:
    """A larger penalty never lets a tell go further (same data, same path); without the
    penalty all S + 1 applications run."""
    dim = 6
    a = np.random.default_rng(4242).normal(0.0, 0.5, dim)
    runs = {}
    for lam in (0.0, 0.05, 0.5, 5.0):
        opt = RIWPGPE(np.zeros(dim), np.ones(dim), reuse=3, recursions=30, seed=12,
                      learning_rate=0.1, bound_penalty=lam)  # fmt: skip
        runs[lam] = [opt.tell(quad_return(opt.ask(), a, 0.0)).applications for _ in range(4)]
    assert runs[0.0] == [31] * 4
    assert runs[5.0][0] < runs[0.05][0] <= 31
    assert runs[5.0][0] <= runs[0.5][0] <= runs[0.05][0]


def _mutant_h_without_mean_shift(self, st, mu, s, cr):  # type: ignore[no-untyped-def]
    m, t = (mu - st.mu0) * st.inv_s0, s * st.inv_s0
    sE, sE2, csum = st.sums(cr)
    return sE / t, (sE2 - 2.0 * m * sE + m * m * csum) / (t * t) - csum  # dropped: - csum m


def _mutant_h_without_m2_term(self, st, mu, s, cr):  # type: ignore[no-untyped-def]
    m, t = (mu - st.mu0) * st.inv_s0, s * st.inv_s0
    sE, sE2, csum = st.sums(cr)
    return (sE - csum * m) / t, (sE2 - 2.0 * m * sE) / (t * t) - csum  # dropped: + m^2 csum


def _mutant_weights_ignore_std(self, mu, s):  # type: ignore[no-untyped-def]
    m = (mu - self.mu0) * self.inv_s0  # as if sigma had stayed sigma_0
    coef = np.concatenate([-2.0 * m, np.ones_like(m)]).astype(np.float32)
    return (-np.sum(np.log(self.s0)) - 0.5 * np.dot(m, m)) - 0.5 * (self.P @ coef).astype(float)


def _mutant_baseline(kind: str):  # type: ignore[no-untyped-def]
    original = RIWPGPE._normalised_returns

    def wrong(self, st, log_c0):  # type: ignore[no-untyped-def]
        _, b, scale = original(self, st, log_c0)
        if kind == "plain_mean":  # the unweighted mean return
            b = float(np.mean(st.R))
        else:  # weights c instead of c^2 (the mean baseline, gradient norms kept)
            g2 = np.sum(st.E2 + (st.E2 - 1.0) ** 2, axis=1)
            k = np.exp(log_c0) * g2
            b = float(np.sum(k * st.R) / np.sum(k))
        return (st.R - b) / scale, b, scale

    return wrong


MUTANTS = {
    "mean gradient without the csum*m term": ("_operator_h", _mutant_h_without_mean_shift),
    "std gradient without the m^2 csum term": ("_operator_h", _mutant_h_without_m2_term),
    "importance weights ignore sigma": ("log_density", _mutant_weights_ignore_std),
    "optimal baseline = plain mean": ("_normalised_returns", _mutant_baseline("plain_mean")),
    "optimal baseline with c, not c^2": ("_normalised_returns", _mutant_baseline("c")),
}


@pytest.mark.parametrize("name", sorted(MUTANTS))
def test_reference_comparison_catches_a_broken_fast_path(
    name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    attr, fn = MUTANTS[name]
    target = StackedDatabase if attr == "log_density" else RIWPGPE
    monkeypatch.setattr(target, attr, fn)
    worst = max(_reference_mismatch(v, b, S) for v, b, S in REFERENCE_CASES if b == "optimal")
    assert worst > 1e-3, f"the mutant '{name}' went unnoticed"


def test_plain_pgpe_is_l0_s0_sigma_scaled_update() -> None:
    """L = 0, S = 0 ("mis"): Delta mu = eps sigma mean(r eps), r = (R - mean R) / std R."""
    dim, lr = 5, 0.05
    opt = RIWPGPE(np.zeros(dim), np.ones(dim), reuse=0, recursions=0, seed=7, baseline="mean")
    w = opt.ask()
    R = quad_return(w, np.ones(dim))
    opt.tell(R)
    r = (R - R.mean()) / R.std()
    eps = w  # mean 0, std 1
    expected_mu = lr * np.mean(r[:, None] * eps, axis=0)
    expected_s = np.clip(1 + lr * np.mean(r[:, None] * (eps**2 - 1), axis=0), 1 / 1.1, 1.1)
    np.testing.assert_allclose(opt.mean, expected_mu, rtol=1e-5, atol=1e-12)
    np.testing.assert_allclose(opt.std, expected_s, rtol=1e-5)


def test_paper_variant_takes_table_1_steps() -> None:
    """L = 0, S = 0 ("paper"): rho <- rho + epsilon (1/N) sum r grad log p (Table 1)."""
    dim, lr = 4, 0.05
    s0 = np.array([0.5, 1.0, 2.0, 1.5])
    opt = RIWPGPE(np.zeros(dim), s0, variant="paper", reuse=0, recursions=0, seed=3,
                  baseline="none", learning_rate=lr)  # fmt: skip
    w = opt.ask()
    R = quad_return(w[:, :3]) + 0.1 * w[:, 3]
    opt.tell(R)
    r = R / R.std()
    g_mu, g_s = pgpe_gradient(w, r, np.zeros(dim), s0)
    np.testing.assert_allclose(opt.mean, lr * g_mu, rtol=1e-5, atol=1e-12)
    np.testing.assert_allclose(opt.std, s0 + lr * g_s, rtol=1e-5)


# ---------------------------------------------------------------------------------------------
# Database and recursion
# ---------------------------------------------------------------------------------------------


def test_database_keeps_latest_l_plus_one_datasets() -> None:
    opt = RIWPGPE(np.zeros(3), np.ones(3), reuse=3, recursions=0, seed=0)
    for k in range(10):
        opt.tell(quad_return(opt.ask()))
        assert len(opt.datasets) == min(k + 1, 4)
    assert [d.iteration for d in opt.datasets] == [6, 7, 8, 9]
    assert opt.last_update is not None and opt.last_update.n_datasets == 4


@pytest.mark.parametrize("variant", ["paper", "mis"])
def test_distant_data_get_vanishing_weight(variant: str) -> None:
    # a steep linear reward drives rho many sigmas away from the first data sets
    dim = 20
    opt = RIWPGPE(np.zeros(dim), np.ones(dim), variant=variant, reuse=30, recursions=20,  # type: ignore[arg-type]
                  seed=2, learning_rate=0.05 if variant == "mis" else 0.01)  # fmt: skip
    info = None
    for _ in range(30):
        w = opt.ask()
        info = opt.tell(w.sum(axis=1))
    assert info is not None
    assert np.linalg.norm(opt.mean / opt.std) > 10.0  # > 10 sigmas from the first data
    assert info.mean_weight_first[0] < 1e-20
    assert np.sum(info.weight_share_first[:10]) < 1e-12  # the ten oldest carry nothing
    assert np.sum(info.weight_share_first) == pytest.approx(1.0)
    if variant == "paper":
        assert info.mean_weight_first[-1] == 1.0


def test_mis_does_not_dilute_on_policy_samples_with_stale_sets() -> None:
    """With old data sets far away, the balance heuristic gives the current batch the weight it
    has in PGPE, so IW-PGPE's step equals PGPE's; eq. 6 divides it by the number of sets."""
    dim = 6
    steps = {}
    for variant in ("paper", "mis"):
        for L in (0, 5):
            opt = RIWPGPE(np.zeros(dim), np.ones(dim), variant=variant, reuse=L,  # type: ignore[arg-type]
                          recursions=0, seed=12, learning_rate=0.02)  # fmt: skip
            for k in range(6):
                opt.tell(opt.ask().sum(axis=1))
                opt._mean = np.full(dim, 50.0 * (k + 1))  # far from all earlier batches
                opt._std = np.ones(dim)
            mu = opt.mean
            opt.tell(opt.ask().sum(axis=1))
            steps[variant, L] = opt.mean - mu
    np.testing.assert_allclose(steps["mis", 5], steps["mis", 0], rtol=1e-6)
    np.testing.assert_allclose(steps["paper", 5], steps["paper", 0] / 6, rtol=1e-6)


@pytest.mark.parametrize("variant", ["paper", "mis"])
def test_recursions_move_further_than_one_update(variant: str) -> None:
    def distance(S: int) -> float:
        opt = RIWPGPE(np.zeros(8), np.ones(8), variant=variant, reuse=0, recursions=S, seed=5,  # type: ignore[arg-type]
                      learning_rate=0.02)  # fmt: skip
        opt.tell(opt.ask() @ np.ones(8))
        return float(np.linalg.norm(opt.mean))

    d = [distance(S) for S in (0, 1, 5, 20)]
    assert d[0] < d[1] < d[2] < d[3]
    assert d[3] > 5 * d[0]


def test_recursion_stops_moving_once_weights_collapse() -> None:
    """A first step that leaves every sample far behind: the weights, and every later step,
    vanish (eq. 4's weights are the only brake of the paper's recursion)."""
    opt = RIWPGPE(np.zeros(8), np.ones(8), variant="paper", reuse=0, recursions=50, seed=5,
                  learning_rate=20.0)  # fmt: skip
    opt.tell(opt.ask() @ np.ones(8))
    info = opt.last_update
    assert info is not None
    steps = info.mean_step_norms
    assert steps[0] > 5.0  # several sigmas in one application
    assert np.all(steps[1:] < 1e-6 * steps[0])
    assert info.mean_weight_last[-1] < 1e-6
    assert info.ess_first[-1] == 10.0


def test_sigma_bound_holds_over_a_whole_tell() -> None:
    opt = RIWPGPE(np.zeros(8), np.ones(8), reuse=0, recursions=100, seed=5, learning_rate=0.5)
    opt.tell(-np.sum(opt.ask() ** 2, axis=1))  # a return that pulls sigma towards zero
    assert np.all(opt.std >= 1 / 1.1 - 1e-12) and np.all(opt.std <= 1.1 + 1e-12)
    assert np.any(opt.std < 1 / 1.1 + 1e-9)  # the bound was active
    bounded = RIWPGPE(np.zeros(8), np.ones(8), reuse=0, recursions=100, seed=5, max_mean_kl=0.5)
    bounded.tell(bounded.ask() @ np.ones(8))
    assert 0.5 * np.sum(bounded.mean**2) == pytest.approx(0.5)
    assert bounded.last_update is not None and bounded.last_update.kl > 0.5 - 1e-9


def test_sigma_bound_holds_upwards_too() -> None:
    """A return that rewards spread pulls sigma up: every sigma_d stays within the factor
    ``max_std_shift`` above its value at the start of the tell, and the bound is reached."""
    opt = RIWPGPE(np.zeros(8), np.ones(8), reuse=0, recursions=100, seed=5, learning_rate=0.5)
    opt.tell(np.sum(opt.ask() ** 2, axis=1))
    assert np.all(opt.std <= 1.1 + 1e-12)
    assert np.max(opt.std) == pytest.approx(1.1)


def test_on_policy_weights_are_one_in_both_variants() -> None:
    """Relative to an on-policy sample, the current data set's mean weight at the first
    application is exactly 1 (eq. 4's v for "paper", N c_n for "mis") and its ESS is N."""
    for variant in ("paper", "mis"):
        opt = RIWPGPE(np.zeros(4), np.ones(4), variant=variant, reuse=0, recursions=3, seed=2)
        info = opt.tell(quad_return(opt.ask(), np.ones(4)))
        # (1 up to the float32 stacking of the fast path; without the N of "mis", 1/N)
        assert info.mean_weight_first[-1] == pytest.approx(1.0, rel=1e-6), variant
        assert info.ess_first[-1] == pytest.approx(10.0, rel=1e-6), variant


def test_paper_average_counts_the_valid_trials_of_each_set() -> None:
    """Eq. 6 averages each stored set over its own samples: N_i, the valid trials of set i,
    not the nominal N. With invalid trials in some sets, the fast path still matches the
    one-sample-at-a-time reference."""
    dim = 5
    a = np.random.default_rng(5151).normal(0.0, 0.5, dim)
    opt = RIWPGPE(
        np.zeros(dim), np.full(dim, 0.8), variant="paper", reuse=2, recursions=2,
        learning_rate=0.03, seed=11,
    )  # fmt: skip
    masks = [np.ones(10, bool), np.arange(10) < 6, np.arange(10) % 3 > 0, np.arange(10) < 9]
    worst = 0.0
    for k, valid in enumerate(masks):
        mu0, s0 = opt.mean, opt.std
        returns = quad_return(opt.ask(), a, 0.0) + 5.0
        returns[~valid] = np.nan
        opt.tell(returns, valid=valid)
        if k == 0:
            continue
        assert len({d.returns.size for d in opt.datasets}) > 1  # the sets differ in N_i
        mu, s, _ = _reference_tell(list(opt.datasets), mu0, s0, opt)
        scale = np.abs(mu - mu0).max() + 1e-12
        worst = max(worst, float(np.max(np.abs(opt.mean - mu)) / scale))
        worst = max(worst, float(np.max(np.abs(opt.std - s) / s)))
    assert worst < 1e-4


def _ess(c: np.ndarray) -> float:
    return float(c.sum() ** 2 / np.sum(c * c))


def test_first_and_last_application_diagnostics_come_from_their_applications() -> None:
    """``*_first`` are the coefficients at rho_0 (where the tell starts), ``*_last`` at the
    rho of the last application of H; checked against the reference coefficients, the last
    application's rho taken from a twin of the learner with one recursion fewer that is
    told the same data."""
    import copy

    dim = 5
    a = np.random.default_rng(6262).normal(0.0, 0.5, dim)
    opt = RIWPGPE(np.zeros(dim), np.full(dim, 0.8), reuse=3, recursions=2, learning_rate=0.3,
                  seed=21)  # fmt: skip
    for _ in range(2):
        opt.tell(quad_return(opt.ask(), a, 0.0) + 5.0)
    twin = copy.deepcopy(opt)
    twin.recursions = 1
    mu0, s0 = opt.mean, opt.std
    w = opt.ask()
    assert np.array_equal(w, twin.ask())
    info = opt.tell(quad_return(w, a, 0.0) + 5.0)
    twin.tell(quad_return(w, a, 0.0) + 5.0)
    sets = list(opt.datasets)
    assert info.applications == 3 and len(sets) == 3
    c0 = _reference_coefficients(sets, mu0, s0, opt)
    sizes = np.cumsum([0] + [d.returns.size for d in sets])
    share0 = np.array([c0[i:j].sum() for i, j in itertools.pairwise(sizes)])
    assert info.ess_total_first == pytest.approx(_ess(c0), rel=1e-4)
    np.testing.assert_allclose(info.weight_share_first, share0 / share0.sum(), rtol=1e-4)
    # the twin's rho after its two applications is where opt's third one was applied
    c_last = _reference_coefficients(sets, twin.mean, twin.std, opt)
    assert info.ess_total_last == pytest.approx(_ess(c_last), rel=1e-3)
    assert abs(info.ess_total_last - info.ess_total_first) > 0.5  # rho moved: they differ


# ---------------------------------------------------------------------------------------------
# Learning (test targets drawn from seeds the learners never use)
# ---------------------------------------------------------------------------------------------

POLICY = FeedforwardPolicy(5, 1.0, 1)


def point_mass_return(params: np.ndarray) -> np.ndarray:
    """Reach x = 1 at rest in 1 s: x'' = u, dt = 50 ms, u(t) = W_ff phi(t)."""
    dt = 0.05
    x = np.zeros(params.shape[0])
    v = np.zeros_like(x)
    cost = np.zeros_like(x)
    for k in range(20):
        u = POLICY(params, k * dt)[:, 0]
        v = v + dt * u
        x = x + dt * v
        cost += 1e-3 * u * u * dt
    return -((x - 1.0) ** 2) - 0.1 * v * v - cost


def iterations_to_reach(
    f: Callable[[np.ndarray], np.ndarray],
    dim: int,
    level: float,
    max_iterations: int,
    **kw: object,
) -> int | None:
    """Iterations until the mean policy's return exceeds ``level`` (None: not within)."""
    opt = RIWPGPE(np.zeros(dim), np.ones(dim), **kw)  # type: ignore[arg-type]
    for k in range(max_iterations):
        opt.tell(f(opt.ask()))
        if f(opt.mean[None])[0] > level:
            return k + 1
    return None


def _quadratic(dim: int, target_seed: int) -> Callable[[np.ndarray], np.ndarray]:
    a = np.random.default_rng(target_seed).standard_normal(dim)
    return lambda w: -np.sum((w - a) ** 2, axis=-1)


def _median_iterations(runs: list[int | None]) -> float:
    return float(np.median([np.inf if n is None else n for n in runs]))


def test_reuse_pays_where_each_iteration_has_few_trials() -> None:
    """N = 4 trials per iteration in 10 dimensions, S = 10: keeping the last 10 data sets
    (L = 10) reaches the level in at most 0.8 times the iterations of L = 0 (median over
    20 learner seeds; the quadratic's optimum comes from another seed)."""
    f = _quadratic(10, target_seed=555)
    runs = {
        L: [
            iterations_to_reach(f, 10, -0.5, 150, trials=4, reuse=L, recursions=10, seed=s)
            for s in range(200, 220)
        ]
        for L in (0, 10)
    }
    assert all(n is not None for n in runs[10])
    assert _median_iterations(runs[10]) <= 0.8 * _median_iterations(runs[0])


def test_riw_pgpe_beats_pgpe_at_the_papers_learning_rate() -> None:
    """The paper's comparison (the same epsilon for every method): R-IW-PGPE needs at most a
    third of PGPE's iterations, and PGPE does get there within the budget."""
    f = _quadratic(10, target_seed=556)
    riw = [iterations_to_reach(f, 10, -0.5, 300, seed=s) for s in range(300, 310)]
    pgpe = [iterations_to_reach(f, 10, -0.5, 300, seed=s, reuse=0, recursions=0)
            for s in range(300, 310)]  # fmt: skip
    assert all(n is not None for n in riw) and all(n is not None for n in pgpe)
    assert _median_iterations(riw) <= _median_iterations(pgpe) / 3


@pytest.mark.parametrize("variant", ["paper", "mis"])
def test_point_mass_is_learned_by_both_variants(variant: str) -> None:
    lr = 0.05 if variant == "mis" else 0.01
    runs = [
        iterations_to_reach(
            point_mass_return,
            POLICY.dim,
            -0.3,
            40,
            variant=variant,
            seed=s,
            learning_rate=lr,
            reuse=10,
            recursions=20,
        )
        for s in range(400, 405)
    ]
    assert all(n is not None and n <= 25 for n in runs), runs


@pytest.mark.parametrize(
    ("scale", "shift"), [(1.0, 0.0), (100.0, -1e4), (1e-6, 0.0), (1e-6, 5.0), (300.0, 0.0)]
)
def test_same_defaults_learn_across_reward_scales(scale: float, shift: float) -> None:
    n = iterations_to_reach(
        lambda w: scale * point_mass_return(w) + shift, POLICY.dim, scale * -0.3 + shift, 15,
        seed=0,
    )  # fmt: skip
    assert n is not None and n <= 10


def test_affine_reward_transform_barely_changes_rho() -> None:
    runs = []
    for scale, shift in [(1.0, 0.0), (100.0, -1e4)]:
        opt = RIWPGPE(np.zeros(POLICY.dim), np.ones(POLICY.dim), seed=4, reuse=5, recursions=5)
        for _ in range(3):
            opt.tell(scale * point_mass_return(opt.ask()) + shift)
        runs.append(opt.mean)
    np.testing.assert_allclose(runs[0], runs[1], rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize(("target_seed", "seed"), [(1001, 0), (1002, 1), (1003, 2)])
def test_high_dimensional_learning_is_stable(target_seed: int, seed: int) -> None:
    """dim 240, N = 10, L = 100, S = 100, learning rate 0.05: converges, never explodes."""
    dim = 240
    a = np.random.default_rng(target_seed).standard_normal(dim)
    opt = RIWPGPE(np.zeros(dim), np.ones(dim), seed=seed)
    j0 = -np.sum(a**2) - dim
    for _ in range(20):
        w = opt.ask()
        opt.tell(-np.sum((w - a) ** 2, axis=1))
        assert np.all(np.isfinite(opt.mean)) and np.all(opt.std > 0)
    j = -np.sum((opt.mean - a) ** 2) - np.sum(opt.std**2)
    assert j > 0.9 * j0  # J improved by more than 10 % (seeds 1001-1003: 25-34 %)


# ---------------------------------------------------------------------------------------------
# Sampling, resume, bad inputs
# ---------------------------------------------------------------------------------------------


def test_ask_is_deterministic_per_iteration_and_symmetric_pairs() -> None:
    opt = RIWPGPE(np.ones(3), 2 * np.ones(3), trials=6, seed=9, symmetric=True)
    w = opt.ask()
    assert np.array_equal(w, opt.ask())
    np.testing.assert_allclose(w[:3] + w[3:], 2.0, rtol=0, atol=1e-12)
    other = RIWPGPE(np.ones(3), 2 * np.ones(3), trials=6, seed=9, symmetric=True)
    assert np.array_equal(other.ask(), w)


def test_resume_reproduces_rho_bit_for_bit() -> None:
    kw = dict(reuse=4, recursions=6, seed=11)
    opt = RIWPGPE(np.zeros(POLICY.dim), np.ones(POLICY.dim), **kw)  # type: ignore[arg-type]
    records = []
    for k in range(7):
        w = opt.ask()
        R = point_mass_return(w)
        valid = np.ones(10, dtype=bool)
        if k == 3:
            valid[2] = False
            R[2] = np.nan
        opt.tell(R, valid=valid)
        records.append((w, R, valid))
    again = RIWPGPE.resume(np.zeros(POLICY.dim), np.ones(POLICY.dim), records, **kw)  # type: ignore[arg-type]
    assert np.array_equal(again.mean, opt.mean)
    assert np.array_equal(again.std, opt.std)
    assert again.iteration == opt.iteration == 7
    assert np.array_equal(again.ask(), opt.ask())


def test_replay_rejects_samples_that_ask_would_not_draw() -> None:
    opt = RIWPGPE(np.zeros(3), np.ones(3), seed=1)
    w = opt.ask()
    w[0, 0] += 1e-12
    with pytest.raises(ValueError, match="samples"):
        opt.replay(w, np.zeros(10))
    with pytest.raises(ValueError, match="samples"):
        opt.replay(w[:5], np.zeros(5))
    assert len(opt.datasets) == 0


def test_nan_return_never_enters_database() -> None:
    opt = RIWPGPE(np.zeros(3), np.ones(3), seed=1)
    w = opt.ask()
    R = quad_return(w)
    bad = R.copy()
    bad[4] = np.nan
    mean = opt.mean
    with pytest.raises(ValueError, match=r"returns: expected finite.*nan"):
        opt.tell(bad)
    assert len(opt.datasets) == 0 and np.array_equal(opt.mean, mean) and opt.iteration == 0
    valid = np.ones(10, dtype=bool)
    valid[4] = False
    opt.tell(bad, valid=valid)  # the invalid trial may hold NaN
    (d,) = opt.datasets
    assert d.returns.shape == (9,) and np.all(np.isfinite(d.returns))
    assert np.array_equal(d.samples, np.delete(w, 4, axis=0))
    assert np.all(np.isfinite(opt.mean))


def test_diverging_update_is_refused_and_leaves_rho_and_database_unchanged() -> None:
    opt = RIWPGPE(np.zeros(3), np.ones(3), variant="paper", seed=1, learning_rate=1e300)
    w = opt.ask()
    with (
        np.errstate(all="ignore"),
        pytest.raises(FloatingPointError, match=r"^tell: expected a finite rho.*learning rate"),
    ):
        opt.tell(quad_return(w) * 1e10)
    assert len(opt.datasets) == 0 and opt.iteration == 0
    assert np.array_equal(opt.mean, np.zeros(3)) and np.array_equal(opt.std, np.ones(3))
    assert np.array_equal(opt.ask(), w)


def test_all_trials_invalid_leaves_rho_unchanged() -> None:
    opt = RIWPGPE(np.zeros(3), np.ones(3), seed=1)
    opt.ask()
    info = opt.tell(np.full(10, np.nan), valid=np.zeros(10, dtype=bool))
    assert info.applications == 0 and np.array_equal(opt.mean, np.zeros(3))
    assert opt.iteration == 1


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        (dict(mean=np.zeros((2, 2)), std=np.ones(4)), "mean"),
        (dict(mean=np.zeros(3), std=np.ones(4)), "std"),
        (dict(mean=np.zeros(3), std=np.array([1.0, 0.0, 1.0])), "std"),
        (dict(mean=np.zeros(3), std=-np.ones(3)), "std"),
        (dict(mean=[0.0, np.nan], std=np.ones(2)), "mean"),
        (dict(mean=np.zeros(3), std=np.ones(3), trials=0), "trials"),
        (dict(mean=np.zeros(3), std=np.ones(3), reuse=-1), "reuse"),
        (dict(mean=np.zeros(3), std=np.ones(3), recursions=-1), "recursions"),
        (dict(mean=np.zeros(3), std=np.ones(3), learning_rate=0.0), "learning_rate"),
        (dict(mean=np.zeros(3), std=np.ones(3), trials=5, symmetric=True), "trials"),
        (dict(mean=np.zeros(3), std=np.ones(3), baseline="best"), "baseline"),
        (dict(mean=np.zeros(3), std=np.ones(3), std_min=0.0), "std_min"),
        (dict(mean=np.zeros(3), std=np.ones(3), max_std_shift=1.0), "max_std_shift"),
        (dict(mean=np.zeros(3), std=np.ones(3), max_mean_kl=0.0), "max_mean_kl"),
        (dict(mean=np.zeros(3), std=np.ones(3), bound_penalty=-1.0), "bound_penalty"),
        (dict(mean=np.zeros(3), std=np.ones(3), bound_penalty=np.inf), "bound_penalty"),
        (
            dict(mean=np.zeros(3), std=np.ones(3), variant="paper", bound_penalty=0.5),
            "bound_penalty",
        ),
        (dict(mean=np.zeros(3), std=np.ones(3), max_weight=-1.0), "max_weight"),
        (dict(mean=np.zeros(3), std=np.ones(3), variant="bare"), "variant"),
        (dict(mean=np.zeros(3), std=np.ones(3), seed=-1), "seed"),
    ],
)
def test_bad_constructor_arguments_name_the_argument(kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=rf"^{name}: expected .*, got "):
        RIWPGPE(**kwargs)


def test_bad_tell_inputs_name_the_argument() -> None:
    opt = RIWPGPE(np.zeros(3), np.ones(3), seed=1)
    with pytest.raises(ValueError, match=r"^returns: expected .*ask\(\).*, got tell"):
        opt.tell(np.zeros(10))
    opt.ask()
    with pytest.raises(ValueError, match=r"^returns: expected shape \(10,\), got \(9,\)"):
        opt.tell(np.zeros(9))
    with pytest.raises(ValueError, match=r"^valid: expected a boolean array"):
        opt.tell(np.zeros(10), valid=np.ones(10))
    assert len(opt.datasets) == 0
