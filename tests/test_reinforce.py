"""REINFORCE (rpgpe_learner.learning.reinforce): gradient against a closed form, learning,
inputs."""

from __future__ import annotations

import numpy as np
import pytest
from rpgpe_learner.learning.policies import FeedforwardPolicy
from rpgpe_learner.learning.reinforce import Reinforce, reinforce_gradient


def test_gradient_matches_closed_form_on_a_gaussian_bandit() -> None:
    """One step, u = w f + sigma xi, R = -(u - u*)^2: grad J = -2 (w f - u*) f."""
    f = np.array([[0.5, 1.0, -0.3]])
    w = np.array([0.2, -0.1, 0.4])
    u_star, sigma = 1.0, 0.5
    truth = -2.0 * (w @ f[0] - u_star) * f[0]
    estimates = []
    for seed in range(300):
        learner = Reinforce(w, n_outputs=1, action_std=sigma, trials=200, seed=seed)
        learner.begin()
        u = learner.act(np.repeat(f, 200, axis=0))
        R = -((u[:, 0] - u_star) ** 2)
        estimates.append(reinforce_gradient(learner.eligibilities, R)[0])
    est = np.array(estimates)
    se = est.std(axis=0, ddof=1) / np.sqrt(len(est))
    assert np.all(np.abs(est.mean(axis=0) - truth) < 4 * se)
    assert np.all(se < 0.1 * np.abs(truth))


def test_eligibility_is_sum_of_score_functions() -> None:
    learner = Reinforce(np.ones(6), n_outputs=2, action_std=0.3, trials=4, seed=0)
    rng = np.random.default_rng(1)
    learner.begin()
    total = np.zeros((4, 2, 3))
    for _ in range(5):
        f = rng.normal(size=(4, 3))
        mu = learner.mean_action(f)
        u = learner.act(f)
        total += ((u - mu) / 0.3**2)[:, :, None] * f[:, None, :]
    np.testing.assert_allclose(learner.eligibilities, total, rtol=1e-10, atol=1e-12)


POLICY = FeedforwardPolicy(5, 1.0, 1)


def _point_mass(learner: Reinforce) -> np.ndarray:
    dt = 0.05
    x = np.zeros(learner.trials)
    v = np.zeros_like(x)
    learner.begin()
    for k in range(20):
        u = learner.act(POLICY.features(k * dt, batch=learner.trials))[:, 0]
        v = v + dt * u
        x = x + dt * v
    return -((x - 1.0) ** 2) - 0.1 * v * v


def _deterministic_return(w: np.ndarray) -> float:
    dt = 0.05
    x = v = 0.0
    for k in range(20):
        u = float(POLICY(w.reshape(1, -1), k * dt)[0, 0])
        v += dt * u
        x += dt * v
    return -((x - 1.0) ** 2) - 0.1 * v * v


def test_reinforce_improves_a_simple_task() -> None:
    learner = Reinforce(np.zeros(5), n_outputs=1, action_std=1.0, learning_rate=0.05, seed=3)
    start = _deterministic_return(learner.params)
    for _ in range(150):
        learner.tell(_point_mass(learner))
    end = _deterministic_return(learner.params)
    assert start == pytest.approx(-1.0)
    assert end > start + 0.3


def test_same_seed_same_noise() -> None:
    a = Reinforce(np.zeros(5), n_outputs=1, action_std=1.0, seed=8)
    b = Reinforce(np.zeros(5), n_outputs=1, action_std=1.0, seed=8)
    for _ in range(3):
        a.tell(_point_mass(a))
        b.tell(_point_mass(b))
    assert np.array_equal(a.params, b.params) and a.iteration == 3


@pytest.mark.parametrize(
    ("make", "name"),
    [
        (lambda: Reinforce(np.zeros(5), n_outputs=2, action_std=1.0), "mean_params"),
        (lambda: Reinforce(np.zeros(4), n_outputs=0, action_std=1.0), "n_outputs"),
        (lambda: Reinforce(np.zeros(4), n_outputs=1, action_std=0.0), "action_std"),
        (lambda: Reinforce(np.zeros(4), n_outputs=1, action_std=1.0, trials=0), "trials"),
        (
            lambda: Reinforce(np.zeros(4), n_outputs=1, action_std=1.0, learning_rate=-1),
            "learning_rate",
        ),
        (lambda: Reinforce(np.zeros(4), n_outputs=1, action_std=1.0, baseline="x"), "baseline"),  # type: ignore[arg-type]
    ],
)
def test_bad_constructor_inputs(make: object, name: str) -> None:
    with pytest.raises(ValueError, match=rf"^{name}: expected .*, got "):
        make()  # type: ignore[operator]


def test_bad_call_inputs() -> None:
    learner = Reinforce(np.zeros(4), n_outputs=1, action_std=1.0, trials=3, seed=0)
    with pytest.raises(ValueError, match=r"^act: expected begin\(\)"):
        learner.act(np.zeros((3, 4)))
    with pytest.raises(ValueError, match=r"^returns: expected begin\(\)"):
        learner.tell(np.zeros(3))
    learner.begin()
    with pytest.raises(ValueError, match=r"^features: expected shape \(3, 4\)"):
        learner.act(np.zeros((2, 4)))
    learner.act(np.ones((3, 4)))
    with pytest.raises(ValueError, match=r"^returns: expected finite"):
        learner.tell(np.array([0.0, np.nan, 1.0]))
    with pytest.raises(ValueError, match=r"^returns: expected shape \(3,\)"):
        learner.tell(np.zeros(4))
