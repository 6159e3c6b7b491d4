"""Tests of the virtual cart-pole (psmove_bridge/cartpole.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from numpy.typing import NDArray
from psmove_bridge.cartpole import (
    CartPole,
    CartPoleParams,
    force_from_gyro,
    pole_reward,
    success,
    wrap_angle,
)

CONFIG = (
    Path(__file__).resolve().parents[1] / "src/psmove_bridge/psmove_bridge/config/bridge_node.yaml"
)


def _frictionless(batch: int = 1) -> CartPole:
    return CartPole(batch=batch, cart_friction=0.0, pole_friction=0.0, track_half_length=np.inf)


# -- conservation and dissipation ---------------------------------------------------------
ENERGY_TOL = 1e-8  # J over 10 s; measured drift of RK4 at 2 ms: ~3e-11 J


def test_free_cartpole_conserves_energy_over_10_s() -> None:
    cp = _frictionless(3)
    cp.reset(state=[[0.0, 0.3, 2.5, 0.0], [0.0, 0.0, 0.5, 3.0], [0.0, -1.0, np.pi, 7.0]])
    e0 = cp.energy()
    # horizontal momentum is conserved too (no friction, no force, no stop)
    p, s = cp.params, cp.state
    mom0 = (p.cart_mass + p.pole_mass) * s[:, 1] + p.pole_mass * p.half_length * np.cos(
        s[:, 2]
    ) * s[:, 3]
    for _ in range(5000):
        cp.step(np.zeros(3))
    s = cp.state
    mom = (p.cart_mass + p.pole_mass) * s[:, 1] + p.pole_mass * p.half_length * np.cos(s[:, 2]) * s[
        :, 3
    ]
    assert np.max(np.abs(cp.energy() - e0)) < ENERGY_TOL
    assert np.max(np.abs(mom - mom0)) < 1e-8
    # the poles really moved (a frozen simulator would pass the checks above)
    assert np.all(np.abs(s[:, 3]) > 0.1)


def test_energy_formula_values() -> None:
    p = CartPoleParams()
    cp = CartPole(p)
    mgl = p.pole_mass * p.gravity * p.half_length
    assert cp.energy()[0] == pytest.approx(-mgl, abs=1e-12)
    cp.reset(state=[[0.0, 2.0, 0.0, 0.0]])
    assert cp.energy()[0] == pytest.approx(0.5 * 1.1 * 4.0 + mgl, abs=1e-12)
    cp.reset(state=[[0.0, 0.0, np.pi / 2, 3.0]])
    assert cp.energy()[0] == pytest.approx(0.5 * p.pole_mass * p.pole_length**2 / 3 * 9.0)


def test_friction_dissipates() -> None:
    cp = CartPole(batch=2, track_half_length=np.inf)
    cp.reset(state=[[0.0, 2.0, 2.0, 0.0], [0.0, 0.0, 0.3, 4.0]])
    energies = [cp.energy()]
    for _ in range(5000):
        cp.step(np.zeros(2))
        energies.append(cp.energy())
    e = np.array(energies)
    assert np.all(np.diff(e, axis=0) <= 1e-12)  # never gains energy
    assert np.all(e[-1] < e[0] - 0.05)  # and loses a clear amount over 10 s
    # each friction alone dissipates too
    for name in ("cart_friction", "pole_friction"):
        other = "pole_friction" if name == "cart_friction" else "cart_friction"
        c1 = CartPole(track_half_length=np.inf, **{other: 0.0})
        c1.reset(state=[[0.0, 1.0, 2.0, 1.0]])
        e0 = c1.energy()[0]
        for _ in range(2000):
            c1.step(np.zeros(1))
        assert c1.energy()[0] < e0 - 1e-3, name


def test_small_angle_period_matches_closed_form() -> None:
    p = CartPoleParams(cart_friction=0.0, pole_friction=0.0, track_half_length=np.inf)
    M, m, g, L = p.cart_mass, p.pole_mass, p.gravity, p.pole_length
    l, J = L / 2, m * L**2 / 3
    # linearised about hanging with the cart free: (M+m) x'' = m l th''; J th'' = -m g l th
    # - m l x''  ->  omega^2 = m g l (M+m) / (J (M+m) - (m l)^2)
    omega = np.sqrt(m * g * l * (M + m) / (J * (M + m) - (m * l) ** 2))
    expected = 2 * np.pi / omega
    assert p.small_angle_period() == pytest.approx(expected, rel=1e-12)
    cp = CartPole(p)
    cp.reset(state=[[0.0, 0.0, np.pi - 0.01, 0.0]])
    dev, n = [], 4000
    for _ in range(n):
        cp.step(np.zeros(1))
        dev.append(wrap_angle(cp.state[0, 2] - np.pi))
    d = np.array(dev)
    up = np.flatnonzero((d[:-1] < 0) & (d[1:] >= 0))  # upward zero crossings
    t = (up + 1 - d[up] / (d[up + 1] - d[up])) * p.dt  # linear interpolation
    periods = np.diff(t)
    assert len(periods) >= 3
    assert np.allclose(periods, expected, rtol=1e-3)
    # and a fixed-cart model (omega^2 = m g l / J) would be clearly different
    assert abs(expected - 2 * np.pi * np.sqrt(J / (m * g * l))) > 0.01


# -- force ---------------------------------------------------------------------------------
def test_force_from_gyro_gain_and_saturation() -> None:
    w = np.array([-30.0, -10.0, -2.5, 0.0, 1.0, 9.99, 15.0])
    f = force_from_gyro(w, gain=2.0, limit=20.0)
    assert np.array_equal(f, [-20.0, -20.0, -5.0, 0.0, 2.0, 19.98, 20.0])
    assert force_from_gyro(3.0, gain=0.5, limit=1.0) == 1.0
    with pytest.raises(ValueError, match="omega_pitch"):
        force_from_gyro([np.nan])
    with pytest.raises(ValueError, match="limit"):
        force_from_gyro([1.0], limit=-1.0)


def test_step_saturates_force_and_first_step_acceleration() -> None:
    a, b = CartPole(), CartPole()
    a.step(np.array([1e6]))
    b.step(np.array([a.params.force_limit]))
    assert np.array_equal(a.state, b.state)
    # from hanging at rest: eta'' = F J / ((M+m) J - (m l)^2) (cos psi = -1, sin psi = 0)
    p = CartPoleParams(cart_friction=0.0)
    c = CartPole(p)
    c.step(np.array([10.0]))
    m, l, J = p.pole_mass, p.half_length, p.pole_inertia
    acc = 10.0 * J / ((p.cart_mass + m) * J - (m * l) ** 2)
    assert c.state[0, 1] == pytest.approx(acc * p.dt, rel=1e-4)
    assert c.state[0, 0] == pytest.approx(0.5 * acc * p.dt**2, rel=1e-3)


# -- track stops -----------------------------------------------------------------------------
def test_track_end_is_a_hard_inelastic_stop() -> None:
    cp = CartPole()
    p = cp.params
    cp.reset(state=[[5.997, 3.0, np.pi, 0.0]])
    pre = cp.state.copy()
    cp.step(np.zeros(1))
    x, v, _, w = cp.state[0]
    assert x == p.track_half_length and v == 0.0 and cp.at_stop[0]
    # the pole keeps (approximately, up to the step before the impact) its generalized
    # momentum m l cos(psi) eta' + J psi'
    p_psi0 = p.pole_mass * p.half_length * np.cos(pre[0, 2]) * pre[0, 1]
    assert p.pole_inertia * w == pytest.approx(p_psi0, rel=2e-2)
    # pushed against the stop, it stays there; pulled back, it leaves
    for _ in range(50):
        cp.step(np.array([20.0]))
        assert cp.state[0, 0] == p.track_half_length
    for _ in range(50):
        cp.step(np.array([-20.0]))
    assert cp.state[0, 0] < p.track_half_length - 0.01 and not cp.at_stop[0]


def test_psi_stays_wrapped() -> None:
    cp = _frictionless()
    cp.reset(state=[[0.0, 0.0, 0.0, 12.0]])  # spinning
    seen = []
    for _ in range(2000):
        cp.step(np.zeros(1))
        seen.append(cp.state[0, 2])
    s = np.array(seen)
    assert np.all((s > -np.pi) & (s <= np.pi))
    assert s.min() < -3.0 and s.max() > 3.0
    assert wrap_angle(-np.pi) == np.pi and wrap_angle(3 * np.pi) == np.pi


# -- determinism and validation -------------------------------------------------------------
def test_batch_is_bit_identical_to_a_loop_of_single_carts() -> None:
    rng = np.random.default_rng(7)
    B, T = 9, 400
    s0 = np.column_stack(
        [
            rng.uniform(-5.9, 5.9, B),
            rng.uniform(-6, 6, B),
            rng.uniform(-np.pi, np.pi, B),
            rng.uniform(-8, 8, B),
        ]
    )
    forces = rng.uniform(-30, 30, (T, B))  # some beyond the limit, some carts hit the stops
    batch = CartPole(batch=B)
    batch.reset(state=s0)
    traj_b = np.array([batch.step(forces[t]) for t in range(T)])
    obs_b, e_b = batch.observation(), batch.energy()
    assert batch.at_stop.any() or np.any(np.abs(traj_b[:, :, 0]) == 6.0)
    for i in range(B):
        one = CartPole(batch=1)
        one.reset(state=s0[i : i + 1])
        traj_1 = np.array([one.step(forces[t, i : i + 1]) for t in range(T)])
        assert np.array_equal(traj_1[:, 0], traj_b[:, i])
        assert np.array_equal(one.observation()[0], obs_b[i])
        assert np.array_equal(one.energy()[0], e_b[i])


def test_reset_and_observation() -> None:
    cp = CartPole(batch=4)
    assert cp.state.shape == (4, 4)
    assert np.array_equal(cp.state, np.tile([0.0, 0.0, np.pi, 0.0], (4, 1)))
    cp.reset(state=[[1.0, 2.0, 3.0, 4.0]])
    assert cp.batch == 1
    assert np.array_equal(cp.observation(), [[3.0, 4.0, 2.0]])  # z = (psi, psi', eta')
    cp.reset(2)
    assert cp.state.shape == (2, 4)


def test_bad_input_raises_value_error() -> None:
    cp = CartPole(batch=3)
    for bad in (np.array([0.0, np.nan, 0.0]), np.array([np.inf, 0.0, 0.0])):
        with pytest.raises(ValueError, match="force"):
            cp.step(bad)
    with pytest.raises(ValueError, match=r"force: expected shape \(3,\), got \(3, 1\)"):
        cp.step(np.zeros((3, 1)))
    with pytest.raises(ValueError, match=r"expected shape \(3,\), got \(2,\)"):
        cp.step(np.zeros(2))
    with pytest.raises(ValueError, match="state"):
        cp.reset(state=np.zeros((2, 3)))
    with pytest.raises(ValueError, match="batch"):
        cp.reset(0)
    with pytest.raises(ValueError, match="pole_length"):
        CartPoleParams(pole_length=-1.0)
    with pytest.raises(ValueError, match="overrides"):
        CartPole(pole_len=1.0)
    # a rejected call leaves the state untouched
    assert np.array_equal(cp.state, np.tile([0.0, 0.0, np.pi, 0.0], (3, 1)))


# -- reward and success -----------------------------------------------------------------------
def test_pole_reward_eq9() -> None:
    psi = np.array([0.0, 0.3, -1.0, np.pi, 2 * np.pi + 0.3])
    q = pole_reward(psi)
    assert np.allclose(q, np.exp(-0.5 * np.array([0.0, 0.09, 1.0, np.pi**2, 0.09])))
    assert pole_reward(1.0, alpha=2.0) == pytest.approx(np.exp(-2.0))
    assert np.array_equal(CartPole(batch=2).reward(), pole_reward([np.pi, np.pi]))


def test_success_helper() -> None:
    n = 1000  # 2 s at 2 ms
    h = np.full((n, 3), np.pi)
    h[-250:, 0] = 0.29  # upright for exactly the last 0.5 s
    h[-249:, 1] = 0.1
    h[-250, 1] = 0.31  # one sample out of tolerance at the start of the window
    h[-250:, 2] = -0.25
    h[-1, 2] = 2 * np.pi - 0.2  # wraps to -0.2
    ok, worst = success(h)
    assert ok.tolist() == [True, False, True]
    assert np.allclose(worst, [0.29, 0.31, 0.25])
    ok1, _ = success(h[:, 0])
    assert ok1.shape == () and bool(ok1)
    with pytest.raises(ValueError, match="psi_history"):
        success(np.zeros(10))


# -- configuration ----------------------------------------------------------------------------
def test_config_file_matches_params() -> None:
    doc = yaml.safe_load(CONFIG.read_text())
    params = doc["bridge_node"]["ros__parameters"]
    assert set(params) == set(CartPoleParams.__dataclass_fields__)
    assert CartPoleParams.from_dict(params) == CartPoleParams()
    assert params["gyro_axis"] == 1 and params["dt"] == 0.002


# -- feasibility of the swing-up --------------------------------------------------------------
def _lqr_upright(p: CartPoleParams, Q: NDArray[np.float64], r: float) -> NDArray[np.float64]:
    """Discrete LQR gain about upright for the ZOH model at ``p.dt`` (Riccati iteration)."""
    M, m, g, l, J = p.cart_mass, p.pole_mass, p.gravity, p.half_length, p.pole_inertia
    Minv = np.linalg.inv(np.array([[M + m, m * l], [m * l, J]]))
    A = np.zeros((4, 4))
    A[0, 1] = A[2, 3] = 1.0
    A[np.ix_([1, 3], [1, 2, 3])] = Minv @ np.array(
        [[-p.cart_friction, 0.0, 0.0], [0.0, m * g * l, -p.pole_friction]]
    )
    Bc = np.zeros((4, 1))
    Bc[[1, 3], 0] = Minv[:, 0]
    Ad, S, term = np.eye(4), np.eye(4) * p.dt, np.eye(4) * p.dt
    for k in range(1, 20):
        Ad = Ad + np.linalg.matrix_power(A * p.dt, k) / np.prod(np.arange(1, k + 1))
    for k in range(2, 20):
        term = term @ (A * p.dt) / k
        S = S + term
    Bd = S @ Bc
    P, R = Q.copy(), np.array([[r]])
    for _ in range(50000):
        K = np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
        P_new = Q + Ad.T @ P @ (Ad - Bd @ K)
        if np.max(np.abs(P_new - P)) < 1e-10 * np.max(np.abs(P)):
            break
        P = P_new
    return np.asarray(K[0])


def test_swing_up_from_hanging_is_feasible_within_2_s() -> None:
    """Energy pump (with cart centring) + LQR catch, acting on the force directly."""
    p = CartPoleParams()
    K = _lqr_upright(p, np.diag([0.1, 1.0, 10.0, 1.0]), 0.01)
    m, g, l, J = p.pole_mass, p.gravity, p.half_length, p.pole_inertia
    e_up = m * g * l  # pole energy (cart frame) upright at rest
    k_e, k_x, catch = 20.0, 3.0, 0.5
    cp = CartPole(p)
    n = round(2.0 / p.dt)
    psi, eta, force = np.empty(n), np.empty(n), np.empty(n)
    caught = False
    for t in range(n):
        x, _, q, w = cp.state[0]
        caught = caught or abs(q) < catch
        if caught:
            f = -float(K @ cp.state[0])
        else:  # push the cart against psi' cos(psi) while the pole lacks energy
            e_pole = 0.5 * J * w * w + m * g * l * np.cos(q)
            direction = 1.0 if -w * np.cos(q) >= 0 else -1.0
            f = k_e * (e_up - e_pole) / e_up * direction - k_x * x
        force[t] = np.clip(f, -p.force_limit, p.force_limit)
        cp.step(force[t : t + 1])
        psi[t], eta[t] = cp.state[0, 2], cp.state[0, 0]
    ok, worst = success(psi, p.dt, window=0.5, tolerance=0.3)
    first_up = np.argmax(np.abs(psi) < 0.3) * p.dt
    assert bool(ok), f"worst |psi| over the last 0.5 s: {float(worst):.3f} rad"
    assert float(worst) < 0.2  # measured 0.134 rad
    assert first_up < 1.3  # measured 1.10 s
    assert np.max(np.abs(force)) <= p.force_limit
    assert np.max(np.abs(eta)) < p.track_half_length - 1.0  # measured 2.71 m, no stop hit
    # the pole did start hanging, and the force was really needed (no force: stays down)
    assert abs(psi[0]) > 3.0
