"""Policies (rpgpe_learner.learning.policies): Table 2 basis functions, eq. 2, 3, 8."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rpgpe_learner.learning.policies import FeedbackPolicy, FeedforwardPolicy


def _random_states(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.column_stack(
        [rng.uniform(-math.pi, math.pi, n), rng.normal(0, 6, n), rng.normal(0, 1, n)]
    )


def test_cartpole_grid_shapes() -> None:
    pol = FeedbackPolicy.cartpole()
    assert pol.n_basis == 12 and pol.state_dim == 3 and pol.n_outputs == 5
    assert pol.dim == 240 and pol.n_features == 48
    psi = sorted(set(pol.centers[:, 0].round(12)))
    np.testing.assert_allclose(psi, [0, math.pi / 4, math.pi / 2, 3 * math.pi / 4])
    np.testing.assert_allclose(sorted(set(pol.centers[:, 1])), [-2 * math.pi, 0, 2 * math.pi])
    assert np.all(pol.centers[:, 2] == 0)
    z = _random_states(np.random.default_rng(0), 7)
    assert pol.features(z).shape == (7, 48)
    assert pol(np.zeros((7, 240)), z).shape == (7, 5)


def test_feedback_basis_sums_to_one_and_is_finite_far_away() -> None:
    pol = FeedbackPolicy.cartpole()
    z = _random_states(np.random.default_rng(1), 50)
    z[:5, 1] = [1e3, -1e4, 1e6, 1e200, -1e300]  # far from every centre
    phi = pol.basis(z)
    assert np.all(np.isfinite(phi)) and np.all(phi >= 0)
    np.testing.assert_allclose(phi.sum(axis=1), 1.0, rtol=0, atol=1e-12)
    params = np.random.default_rng(2).standard_normal((50, 240))
    u = pol(params, z[:50])
    assert np.all(np.isfinite(u[:3]))
    # far out along psidot the nearest psidot row of centres takes over
    assert np.all(phi[0, pol.centers[:, 1] < 4] < 1e-12)


def test_feedback_policy_equals_locally_linear_formula() -> None:
    """u_j = sum_m phi_m(z) (a_jm . (z - c_m) + b_jm), written out with loops."""
    rng = np.random.default_rng(3)
    centers = rng.normal(size=(4, 2))
    widths = np.array([0.7, 1.3])
    pol = FeedbackPolicy(centers, widths, 2)
    z = rng.normal(size=(5, 2))
    params = rng.normal(size=(5, pol.dim))
    u = pol(params, z)
    for b in range(5):
        g = np.array([math.exp(-0.5 * np.sum(((z[b] - c) / widths) ** 2)) for c in centers])
        phi = g / g.sum()
        W = params[b].reshape(2, 4, 3)
        for j in range(2):
            expected = sum(
                phi[m] * (W[j, m, :2] @ (z[b] - centers[m]) + W[j, m, 2]) for m in range(4)
            )
            assert u[b, j] == pytest.approx(expected, rel=1e-12, abs=1e-12)
    # features are what the policy is linear in
    f = pol.features(z)
    np.testing.assert_allclose(u, np.einsum("bjf,bf->bj", params.reshape(5, 2, -1), f))


def test_feedback_batch_equals_loop_bitwise() -> None:
    pol = FeedbackPolicy.cartpole()
    rng = np.random.default_rng(4)
    z = _random_states(rng, 10)
    params = rng.standard_normal((10, 240))
    batch = pol(params, z)
    loop = np.concatenate([pol(params[i : i + 1], z[i : i + 1]) for i in range(10)])
    assert np.array_equal(batch, loop)
    fb = pol.features(z)
    fl = np.concatenate([pol.features(z[i : i + 1]) for i in range(10)])
    assert np.array_equal(fb, fl)


def test_psi_is_periodic() -> None:
    """Across psi = +-pi the basis is continuous; the output jumps only by the tiny weight
    of the basis function whose antipode is there (centre psi = 0)."""
    pol = FeedbackPolicy.cartpole()
    params = np.random.default_rng(5).standard_normal((2, 240))
    eps = 1e-9
    for psidot in (-5.0, 0.0, 1.0, 7.0):
        z = np.array([[math.pi - eps, psidot, 0.3], [-math.pi + eps, psidot, 0.3]])
        phi = pol.basis(z)
        np.testing.assert_allclose(phi[0], phi[1], atol=1e-8)
        assert np.max(phi[0][pol.centers[:, 0] == 0.0]) < 1e-3
        u = pol(params[[0, 0]], z)
        np.testing.assert_allclose(u[0], u[1], atol=2 * math.pi * 1e-3 * 4)
    # without wrapping the basis would jump from the 3pi/4 row to the 0 row
    plain = FeedbackPolicy(pol.centers, pol.widths, 5)
    z = np.array([[math.pi - eps, 0.0, 0.0], [-math.pi + eps, 0.0, 0.0]])
    assert np.max(np.abs(plain.basis(z)[0] - plain.basis(z)[1])) > 0.3


def test_feedforward_basis_and_batch() -> None:
    pol = FeedforwardPolicy(8, 0.5, 7)
    assert pol.dim == 56
    np.testing.assert_allclose(pol.centers, np.linspace(0, 0.5, 8))
    t = np.linspace(-1, 2, 31)
    phi = pol.features(t)
    assert phi.shape == (31, 8) and np.all(np.isfinite(phi))
    np.testing.assert_allclose(phi.sum(axis=1), 1.0, atol=1e-12)
    # the basis peaks at its own centre (Table 2's exp[+...] is a typo)
    assert np.array_equal(np.argmax(pol.features(pol.centers), axis=1), np.arange(8))
    params = np.random.default_rng(6).standard_normal((4, 56))
    u = pol(params, 0.1)
    assert u.shape == (4, 7)
    loop = np.concatenate([pol(params[i : i + 1], 0.1) for i in range(4)])
    assert np.array_equal(u, loop)
    tt = np.array([0.0, 0.1, 0.2, 0.3])
    ub = pol(params, tt)
    assert np.array_equal(ub, np.concatenate([pol(params[i : i + 1], tt[i]) for i in range(4)]))
    expected = params.reshape(4, 7, 8) @ pol.features(0.1)[0]
    np.testing.assert_allclose(u, expected, rtol=1e-12)
    assert np.all(np.isfinite(pol(params, 1e200)))


@pytest.mark.parametrize(
    ("make", "name"),
    [
        (lambda: FeedbackPolicy(np.zeros(3), [1.0], 1), "centers"),
        (lambda: FeedbackPolicy(np.zeros((2, 2)), [1.0], 1), "widths"),
        (lambda: FeedbackPolicy(np.zeros((2, 2)), [1.0, 0.0], 1), "widths"),
        (lambda: FeedbackPolicy(np.zeros((2, 2)), [1.0, 1.0], 0), "n_outputs"),
        (lambda: FeedbackPolicy(np.zeros((2, 2)), [1.0, 1.0], 1, periodic=[True]), "periodic"),
        (lambda: FeedbackPolicy.cartpole()(np.zeros((2, 239)), np.zeros((2, 3))), "params"),
        (lambda: FeedbackPolicy.cartpole()(np.zeros((2, 240)), np.zeros((2, 2))), "z"),
        (lambda: FeedbackPolicy.cartpole()(np.zeros((3, 240)), np.zeros((2, 3))), "params"),
        (lambda: FeedbackPolicy.cartpole().features(np.full((1, 3), np.nan)), "z"),
        (lambda: FeedforwardPolicy(0, 1.0, 1), "n_basis"),
        (lambda: FeedforwardPolicy(3, -1.0, 1), "duration"),
        (lambda: FeedforwardPolicy(3, 1.0, 1, width=0.0), "width"),
        (lambda: FeedforwardPolicy(3, 1.0, 2)(np.zeros((2, 5)), 0.0), "params"),
        (lambda: FeedforwardPolicy(3, 1.0, 2)(np.zeros((2, 6)), np.zeros(3)), "t"),
    ],
)
def test_bad_inputs_name_the_argument(make: object, name: str) -> None:
    with pytest.raises(ValueError, match=rf"^{name}: expected .*, got "):
        make()  # type: ignore[operator]
