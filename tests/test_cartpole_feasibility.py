"""The whole chain can swing the pole up within 2 s: robot arm -> PS Move gyro -> cart force.

Not the learner: a designed controller. An energy pump with cart centring, then an LQR catch
(the force-level controller of test_cartpole.py), gives a desired cart force F*; the
desired PS Move pitch rate is F* / gyro_gain; resolved-rate control turns it into desired
velocities of the five task joints through the pitch row of the PS Move's angular Jacobian
(pseudo-inverse), plus a null-space pull towards the home posture so the arm stays inside its
joint ranges. The robot runs the same PD controller and the same per-step protocol
(tasks.CartPoleEpisode semantics) as in learning.
"""

from __future__ import annotations

import mujoco
import numpy as np
from psmove_bridge.cartpole import CartPole, CartPoleParams, force_from_gyro, success
from rpgpe_learner.learning.tasks import CARTPOLE_JOINTS, CartPoleTask, cartpole_step_reward
from test_cartpole import _lqr_upright

from robot_sim_bridge import sim as simmod


def _pitch_row(model: mujoco.MjModel, data: mujoco.MjData, dofs: np.ndarray) -> np.ndarray:
    """d(gyro pitch)/d(qdot) of the task joints at the current posture."""
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "psmove_imu")
    jacp = np.zeros((3, model.nv))
    jacr = np.zeros((3, model.nv))
    mujoco.mj_jacSite(model, data, jacp, jacr, site)
    R = data.site_xmat[site].reshape(3, 3)
    return (R.T @ jacr)[simmod.PSMOVE_PITCH_AXIS, dofs]


def test_robot_can_swing_up_the_virtual_cartpole_within_2_s() -> None:
    task = CartPoleTask()
    p = CartPoleParams()
    robot = simmod.CBiSimBatch(1, scene="cartpole")
    idx = simmod.joint_indices(CARTPOLE_JOINTS)
    dofs = np.array([robot.model.jnt_dofadr[i] for i in idx])
    pole = CartPole(p)
    K = _lqr_upright(p, np.diag([0.1, 1.0, 10.0, 1.0]), 0.01)
    m, g, l, J = p.pole_mass, p.gravity, p.half_length, p.pole_inertia
    e_up = m * g * l
    k_e, k_x, catch = 20.0, 3.0, 0.5
    home = simmod.HOME_POSTURE[idx]
    lo, hi = robot.q_min[idx], robot.q_max[idx]
    theta_des = robot.qpos()[0, idx].copy()
    n = task.steps
    psi = np.empty(n)
    force = np.empty(n)
    ret = 0.0
    caught = False
    for k in range(n):
        q = robot.qpos()[0, idx]
        x, _, ang, w = pole.state[0]
        r, _ = cartpole_step_reward(
            np.array([ang]), q[None], theta_des[None], alpha=task.alpha, beta=task.beta
        )
        ret += task.gamma**k * float(r[0])
        caught = caught or abs(ang) < catch
        if caught:
            f_star = -float(K @ pole.state[0])
        else:
            e_pole = 0.5 * J * w * w + m * g * l * np.cos(ang)
            direction = 1.0 if -w * np.cos(ang) >= 0 else -1.0
            f_star = k_e * (e_up - e_pole) / e_up * direction - k_x * x
        omega_star = np.clip(f_star, -p.force_limit, p.force_limit) / p.gyro_gain
        row = _pitch_row(robot.model, robot.data(0), dofs)
        pinv = row / float(row @ row)
        null = np.eye(len(idx)) - np.outer(pinv, row)
        u = pinv * omega_star + null @ (5.0 * (home - q))
        u = np.clip(u, -task.max_joint_velocity, task.max_joint_velocity)
        theta_des = np.clip(theta_des + task.dt * u, lo, hi)
        robot.command(theta_des[None], u[None], CARTPOLE_JOINTS)
        robot.step()
        gyro = robot.psmove_angular_velocity()[0]
        force[k] = force_from_gyro(gyro[p.gyro_axis], p.gyro_gain, p.force_limit)
        pole.step(force[k : k + 1])
        psi[k] = pole.state[0, 2]
    ok, worst = success(psi, p.dt, window=task.success_window, tolerance=task.success_angle)
    print(
        f"worst |psi| last 0.5 s {float(worst):.3f} rad, first up "
        f"{np.argmax(np.abs(psi) < 0.3) * p.dt:.2f} s, return {ret:.1f}"
    )
    assert abs(psi[0]) > 3.0  # it did start hanging
    assert bool(ok), f"worst |psi| over the last 0.5 s: {float(worst):.3f} rad"
    assert np.argmax(np.abs(psi) < task.success_angle) * p.dt < 1.3  # measured 1.14 s
    assert ret > 300.0  # measured 367.7 of at most sum(gamma^k) = 632
