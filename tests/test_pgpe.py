"""R-IW-PGPE (rpgpe_learner.pgpe): estimators against closed forms, recursion, robustness."""

from __future__ import annotations

import numpy as np
import pytest
from rpgpe_learner.pgpe import (
    RIWPGPE,
    gaussian_log_density,
    importance_weights,
    pgpe_gradient,
)
from rpgpe_learner.policies import FeedforwardPolicy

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


def test_current_dataset_weights_are_exactly_one() -> None:
    opt = RIWPGPE(np.zeros(4), np.ones(4), reuse=3, recursions=0, seed=1)
    for _ in range(3):
        info = opt.tell(quad_return(opt.ask(), np.ones(4)))
        assert info.mean_weight_first[-1] == 1.0
        assert info.ess_first[-1] == 10.0
        # older data sets were drawn from another rho
        assert np.all(info.mean_weight_first[:-1] != 1.0)


def test_fast_operator_h_matches_reference_estimator() -> None:
    """One application of H on a stacked database equals eq. 6 built from pgpe_gradient."""
    dim, lr = 6, 0.05
    a = np.linspace(-1, 1, dim)
    opt = RIWPGPE(
        np.zeros(dim),
        np.ones(dim),
        reuse=3,
        recursions=0,
        seed=3,
        baseline="none",
        max_mean_step=np.inf,
        max_std_factor=np.inf,
        max_mean_shift=np.inf,
        max_std_shift=np.inf,
        max_weight=np.inf,
        learning_rate=lr,
    )
    for _ in range(3):
        opt.tell(quad_return(opt.ask(), a, 0.0) + 5.0)
    mu, s = opt.mean, opt.std
    info = opt.tell(quad_return(opt.ask(), a, 0.0) + 5.0)
    grads = [
        pgpe_gradient(
            d.samples,
            d.returns / info.return_scale,
            mu,
            s,
            behaviour_mean=d.mean,
            behaviour_std=d.std,
        )
        for d in opt.datasets
    ]
    g_mu = np.mean([g[0] for g in grads], axis=0)
    g_s = np.mean([g[1] for g in grads], axis=0)
    np.testing.assert_allclose(opt.mean - mu, lr * s**2 * g_mu, rtol=1e-4, atol=1e-9)
    np.testing.assert_allclose(opt.std - s, lr * s**2 * g_s, rtol=1e-4, atol=1e-9)


def test_plain_pgpe_is_l0_s0_sigma_scaled_update() -> None:
    """L = 0, S = 0: Delta mu = eps sigma mean(r eps), r = (R - mean R) / std R."""
    dim, lr = 5, 0.05
    opt = RIWPGPE(np.zeros(dim), np.ones(dim), reuse=0, recursions=0, seed=7, baseline="mean")
    w = opt.ask()
    R = quad_return(w, np.ones(dim))
    opt.tell(R)
    r = (R - R.mean()) / R.std()
    eps = w  # mean 0, std 1
    expected_mu = np.clip(lr * np.mean(r[:, None] * eps, axis=0), -0.2, 0.2)
    expected_s = np.clip(1 + lr * np.mean(r[:, None] * (eps**2 - 1), axis=0), 1 / 1.1, 1.1)
    np.testing.assert_allclose(opt.mean, expected_mu, rtol=1e-5, atol=1e-12)
    np.testing.assert_allclose(opt.std, expected_s, rtol=1e-5)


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


def test_distant_data_get_vanishing_weight() -> None:
    # a steep linear reward drives rho many sigmas away from the first data sets
    dim = 20
    opt = RIWPGPE(np.zeros(dim), np.ones(dim), reuse=30, recursions=20, seed=2)
    info = None
    for _ in range(30):
        w = opt.ask()
        info = opt.tell(w.sum(axis=1))
    assert info is not None
    assert np.linalg.norm(opt.mean / opt.std) > 10.0  # > 10 sigmas from the first data
    assert info.mean_weight_first[0] < 1e-20
    assert info.mean_weight_first[-1] == 1.0


def _one_tell(recursions: int, **kw: object) -> tuple[RIWPGPE, float]:
    dim = 8
    opt = RIWPGPE(np.zeros(dim), np.ones(dim), reuse=0, recursions=recursions, seed=5, **kw)  # type: ignore[arg-type]
    opt.tell(opt.ask() @ np.ones(dim))
    return opt, float(np.linalg.norm(opt.mean))


def test_recursions_move_further_than_one_update() -> None:
    d = [_one_tell(S)[1] for S in (0, 1, 5, 20)]
    assert d[0] < d[1] < d[2] < d[3]
    assert d[3] > 5 * d[0]


def test_recursion_stops_moving_once_weights_collapse() -> None:
    """A first step that leaves every sample far behind: the weights, and every later step,
    vanish (no trust region, so the weights are the only brake)."""
    opt, _ = _one_tell(
        50,
        learning_rate=20.0,
        max_mean_step=30.0,
        max_mean_shift=np.inf,
        max_std_shift=np.inf,
    )
    info = opt.last_update
    assert info is not None
    steps = info.mean_step_norms
    assert steps[0] > 5.0  # several sigmas in one application
    assert np.all(steps[1:] < 1e-6 * steps[0])
    assert info.mean_weight_last[-1] < 1e-6
    assert info.ess_first[-1] == 10.0


def test_trust_region_bounds_one_tell() -> None:
    opt, _ = _one_tell(100)
    assert np.all(np.abs(opt.mean) <= 1.0 + 1e-12)  # max_mean_shift = 1 sigma_0
    assert np.all(opt.std >= 1 / 1.1 - 1e-12) and np.all(opt.std <= 1.1 + 1e-12)


# ---------------------------------------------------------------------------------------------
# Learning on a small control task (linear point mass, feedforward policy)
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
    level: float, max_iterations: int, *, scale: float = 1.0, shift: float = 0.0, **kw: object
) -> int | None:
    opt = RIWPGPE(np.zeros(POLICY.dim), np.ones(POLICY.dim), **kw)  # type: ignore[arg-type]
    for k in range(max_iterations):
        opt.tell(scale * point_mass_return(opt.ask()) + shift)
        if point_mass_return(opt.mean[None])[0] > level:
            return k + 1
    return None


LEVEL = -0.3  # the initial mean scores -1


def test_riw_pgpe_learns_in_fewer_trials_than_pgpe() -> None:
    for seed in range(3):
        n_riw = iterations_to_reach(LEVEL, 40, seed=seed)
        n_pgpe = iterations_to_reach(LEVEL, 40, seed=seed, reuse=0, recursions=0)
        assert n_riw is not None and n_riw <= 10
        assert n_pgpe is None or n_pgpe > 2 * n_riw


@pytest.mark.parametrize(
    ("scale", "shift"), [(1.0, 0.0), (100.0, -1e4), (1e-6, 0.0), (1e-6, 5.0), (300.0, 0.0)]
)
def test_same_defaults_learn_across_reward_scales(scale: float, shift: float) -> None:
    n = iterations_to_reach(LEVEL, 15, scale=scale, shift=shift, seed=0)
    assert n is not None and n <= 10


def test_affine_reward_transform_barely_changes_rho() -> None:
    runs = []
    for scale, shift in [(1.0, 0.0), (100.0, -1e4)]:
        opt = RIWPGPE(np.zeros(POLICY.dim), np.ones(POLICY.dim), seed=4, reuse=5, recursions=5)
        for _ in range(3):
            opt.tell(scale * point_mass_return(opt.ask()) + shift)
        runs.append(opt.mean)
    np.testing.assert_allclose(runs[0], runs[1], rtol=1e-4, atol=1e-6)


def test_high_dimensional_learning_is_stable() -> None:
    """dim 240, N = 10, L = 100, S = 100, learning rate 0.05: converges, never explodes."""
    dim = 240
    a = np.random.default_rng(0).standard_normal(dim)
    opt = RIWPGPE(np.zeros(dim), np.ones(dim), seed=0)
    j0 = -np.sum(a**2) - dim
    for _ in range(20):
        w = opt.ask()
        opt.tell(-np.sum((w - a) ** 2, axis=1))
        assert np.all(np.isfinite(opt.mean)) and np.all(opt.std > 0)
    j = -np.sum((opt.mean - a) ** 2) - np.sum(opt.std**2)
    assert j > 0.05 * j0  # J improved from j0 by more than 95 %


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
        (dict(mean=np.zeros(3), std=np.ones(3), max_std_factor=1.0), "max_std_factor"),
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
