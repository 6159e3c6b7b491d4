"""Tests of the simulated CB-i (robot_sim_bridge.sim): PD, limits, errors, determinism, sensors."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported

from pathlib import Path

import mujoco
import numpy as np
import pytest
from robot_sim_bridge.sim import (
    BASKETBALL_JOINTS,
    CARTPOLE_JOINTS,
    CONTROL_PERIOD,
    HOME_POSTURE,
    JOINT_NAMES,
    PSMOVE_PITCH_AXIS,
    CBiSim,
    CBiSimBatch,
    ModelFileError,
    load_params,
    throw_trajectory,
)
from test_basketball_feasibility import THROW

from robot_sim_bridge import cameras

J = JOINT_NAMES.index
G = np.array([0.0, 0.0, -9.81])


@pytest.fixture(scope="module")
def cart() -> CBiSim:
    return CBiSim(scene="cartpole")


@pytest.fixture(scope="module")
def ball_sim() -> CBiSim:
    return CBiSim(scene="basketball")


def test_joint_names_and_home(cart: CBiSim) -> None:
    assert len(JOINT_NAMES) == 15
    assert [cart.model.joint(i).name for i in range(15)] == list(JOINT_NAMES)
    assert CARTPOLE_JOINTS == (
        "torso_yaw",
        "l_shoulder_pitch",
        "l_shoulder_roll",
        "l_shoulder_yaw",
        "l_elbow",
    )
    assert BASKETBALL_JOINTS == tuple(n for n in JOINT_NAMES if n.startswith("r_"))
    cart.reset()
    # the stored home state is the settled home posture: at rest, only the gravity sag
    assert np.max(np.abs(cart.qpos() - HOME_POSTURE)) < 0.03
    assert np.max(np.abs(cart.qvel())) < 1e-6
    assert cart.time == 0.0


def test_pd_step_response(cart: CBiSim) -> None:
    """0.3 rad elbow step: 90 % within 100 ms, < 5 % overshoot, steady state = gravity sag."""
    cart.reset()
    j = J("l_elbow")
    q0 = cart.qpos()[j]
    target = HOME_POSTURE[j] + 0.3
    cart.command([target], [0.0], joints=["l_elbow"])
    traj = []
    for _ in range(250):  # 0.5 s
        cart.step()
        traj.append(cart.qpos()[j])
    q = np.array(traj)
    step = target - q0
    t90 = np.argmax((q - q0) >= 0.9 * step) * CONTROL_PERIOD
    assert 0.0 < t90 <= 0.1
    assert np.max(q) - target < 0.05 * step
    assert abs(q[-1] - target) < 0.02
    # at rest the PD torque balances gravity: kp (q_des - q) = bias force (coriolis ~ 0)
    d = cart.data
    mujoco.mj_forward(cart.model, d)
    assert np.max(np.abs(cart.qvel())) < 1e-3
    tau_pd = cart.kp * (cart.targets()[0] - cart.qpos()) - cart.kd * cart.qvel()
    np.testing.assert_allclose(tau_pd, d.qfrc_bias[:15], atol=0.05)


def test_pd_ramp_tracking(cart: CBiSim) -> None:
    """Ramps at 0.5 rad/s with velocity feed-forward: error < 0.02 rad after 0.1 s."""
    cart.reset()
    idx = [J(n) for n in CARTPOLE_JOINTS]
    rate = np.array([0.5, 0.5, -0.5, 0.5, 0.5])
    q0 = HOME_POSTURE[idx]
    errs = []
    for k in range(300):  # 0.6 s
        t = k * CONTROL_PERIOD
        rep = cart.command(q0 + rate * t, rate, joints=CARTPOLE_JOINTS)
        assert rep.ok
        cart.step()
        if t > 0.1:
            errs.append(cart.qpos()[idx] - (q0 + rate * (t + CONTROL_PERIOD)))
    err = np.abs(np.array(errs))
    assert err.max() < 0.02, err.max(axis=0)
    # velocity tracked too
    np.testing.assert_allclose(cart.qvel()[idx], rate, atol=0.05)


def test_torque_saturation(cart: CBiSim) -> None:
    """A 2 rad shoulder step saturates at 100 Nm; applied torque = clipped Table-2 PD."""
    cart.reset()
    q_des = HOME_POSTURE.copy()
    q_des[J("l_shoulder_pitch")] += 2.0
    cart.command(q_des, np.zeros(15))
    limits = cart.batch.torque_limits
    saturated = 0
    for _ in range(100):
        q, qd = cart.qpos(), cart.qvel()
        cart.step()
        tau = cart.torques()
        expect = np.clip(cart.kp * (q_des - q) - cart.kd * qd, -limits, limits)
        np.testing.assert_allclose(tau, expect, rtol=1e-9, atol=1e-9)
        assert np.all(np.abs(tau) <= limits + 1e-12)
        saturated += abs(tau[J("l_shoulder_pitch")]) == limits[J("l_shoulder_pitch")]
    assert saturated >= 10


def test_clamped_targets_are_reported(cart: CBiSim) -> None:
    cart.reset()
    names = ["l_elbow", "r_wrist_roll", "torso_yaw"]
    rep = cart.command([-0.5, 1.0, 0.1], [-1.0, 0.5, 0.0], joints=names)
    assert rep.accepted and not rep.ok
    assert rep.clamped == ("l_elbow", "r_wrist_roll")
    q_des, qd_des = cart.targets()
    lo, hi = cart.model.jnt_range[:15].T
    assert q_des[J("l_elbow")] == lo[J("l_elbow")]
    assert q_des[J("r_wrist_roll")] == hi[J("r_wrist_roll")]
    assert q_des[J("torso_yaw")] == 0.1
    # velocity targets that point further out of the range are zeroed
    assert qd_des[J("l_elbow")] == 0.0 and qd_des[J("r_wrist_roll")] == 0.0
    # untouched joints keep their targets
    assert q_des[J("l_shoulder_pitch")] == HOME_POSTURE[J("l_shoulder_pitch")]
    assert cart.command(HOME_POSTURE).ok


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_targets_rejected_and_posture_held(cart: CBiSim, bad: float) -> None:
    cart.reset()
    idx = [J(n) for n in CARTPOLE_JOINTS]
    for k in range(50):  # get the arm moving
        rate = np.full(5, 1.0)
        cart.command(HOME_POSTURE[idx] + rate * k * CONTROL_PERIOD, rate, joints=CARTPOLE_JOINTS)
        cart.step()
    before_q = cart.targets()[0].copy()
    q_now = cart.qpos()
    assert np.max(np.abs(cart.qvel()[idx])) > 0.5
    rep = cart.command([0.1, bad, 0.2, 0.0, 1.0], None, joints=CARTPOLE_JOINTS)
    assert not rep.accepted and "l_shoulder_pitch" in rep.message
    q_des, qd_des = cart.targets()
    np.testing.assert_array_equal(q_des, q_now)
    np.testing.assert_array_equal(qd_des, np.zeros(15))
    assert not np.array_equal(q_des, before_q)
    rep = cart.command(HOME_POSTURE[idx], [0.0, 0.0, bad, 0.0, 0.0], joints=CARTPOLE_JOINTS)
    assert not rep.accepted  # a bad velocity is rejected too
    for _ in range(250):
        cart.step()
    assert np.all(np.isfinite(cart.qpos()))
    assert np.max(np.abs(cart.qpos() - q_now)) < 0.06  # held (overshoot + gravity sag)
    assert np.max(np.abs(cart.qvel())) < 0.05


def test_missing_and_malformed_model_files(tmp_path: Path) -> None:
    missing = tmp_path / "nope.xml"
    with pytest.raises(ModelFileError, match=r"nope\.xml.*not found"):
        CBiSim(model_file=missing)
    broken = tmp_path / "broken.xml"
    broken.write_text("<mujoco><worldbody><body></worldbody></mujoco>")
    with pytest.raises(ModelFileError, match=r"broken\.xml.*(XML|Error)"):
        CBiSim(model_file=broken)
    incomplete = tmp_path / "incomplete.xml"
    incomplete.write_text(
        '<mujoco><worldbody><body><joint name="torso_yaw"/><geom size="0.1"/>'
        "</body></worldbody></mujoco>"
    )
    with pytest.raises(ModelFileError, match=r"incomplete\.xml.*missing.*l_shoulder_pitch"):
        CBiSim(model_file=incomplete)
    with pytest.raises(ValueError, match="scene"):
        CBiSim(scene="tennis")
    assert isinstance(ModelFileError("x"), ValueError)


def _throw_run(sim: CBiSim | CBiSimBatch, steps: int) -> list[np.ndarray]:
    out = []
    for k in range(steps):
        q, qd = throw_trajectory(k * CONTROL_PERIOD, *THROW)
        if isinstance(sim, CBiSim):
            sim.command(q, qd, BASKETBALL_JOINTS)
        else:
            sim.command(q[None], qd[None], BASKETBALL_JOINTS)
        sim.step()
        out.append(
            np.concatenate(
                [np.ravel(sim.qpos()), np.ravel(sim.qvel()), np.ravel(sim.ball_position())]
            )
        )
    return out


def test_reset_is_exact(ball_sim: CBiSim) -> None:
    ball_sim.reset()
    first = _throw_run(ball_sim, 120)
    ball_sim.reset()
    assert ball_sim.time == 0.0
    second = _throw_run(ball_sim, 120)
    assert np.array_equal(np.array(first), np.array(second))
    fresh = CBiSim(scene="basketball")
    assert np.array_equal(np.array(_throw_run(fresh, 120)), np.array(first))
    # the ball rests in the cup at home
    ball_sim.reset()
    assert np.linalg.norm(ball_sim.ball_velocity()) < 1e-5
    seat = ball_sim.data.site_xpos[ball_sim.model.site("r_cup_seat").id]
    assert np.linalg.norm(ball_sim.ball_position() - seat) < 0.02


def test_batch_is_bit_identical_to_loop() -> None:
    n, steps = 3, 150
    rng = np.random.default_rng(1)
    batch = CBiSimBatch(n, scene="basketball")
    singles = [CBiSim(scene="basketball") for _ in range(n)]
    lo, hi = batch.q_min, batch.q_max
    rec_b, rec_s = [], []
    for k in range(steps):
        q = HOME_POSTURE + rng.normal(0.0, 0.3, (n, 15))
        qd = rng.normal(0.0, 1.0, (n, 15))
        if k == 40:
            q[1, 3] = np.nan  # one robot rejects, others go on
        q[2] = np.clip(q[2], lo - 0.5, hi + 0.5)  # and some clamping
        reps = batch.command(q, qd)
        for i, s in enumerate(singles):
            assert s.command(q[i], qd[i]) == reps[i]
            s.step()
        batch.step()
        rec_b.append(
            np.concatenate(
                [
                    batch.qpos(),
                    batch.qvel(),
                    batch.torques(),
                    batch.psmove_angular_velocity(),
                    batch.ball_position(),
                    batch.ball_velocity(),
                ],
                axis=1,
            )
        )
        rec_s.append(
            np.stack(
                [
                    np.concatenate(
                        [
                            s.qpos(),
                            s.qvel(),
                            s.torques(),
                            s.psmove_angular_velocity(),
                            s.ball_position(),
                            s.ball_velocity(),
                        ]
                    )
                    for s in singles
                ]
            )
        )
    a, b = np.array(rec_b), np.array(rec_s)
    assert np.array_equal(a, b)
    assert not np.array_equal(a[:, 0], a[:, 1])  # the robots did differ
    batch.reset([1])
    singles[1].reset()
    assert np.array_equal(batch.qpos()[1], singles[1].qpos())
    assert not np.array_equal(batch.qpos()[0], singles[1].qpos())


def test_ball_free_flight_is_a_parabola(ball_sim: CBiSim) -> None:
    """After the throw the ball flies free: MuJoCo (no drag) matches the closed forms."""
    ball_sim.reset()
    _throw_run(ball_sim, 250)  # the arm motion ends at 0.5 s; the ball is in the air
    assert ball_sim.data.ncon == 0
    p0, v0 = ball_sim.ball_position(), ball_sim.ball_velocity()
    dt = CONTROL_PERIOD
    for n in range(1, 151):
        ball_sim.step()
        t = n * dt
        assert ball_sim.data.ncon == 0
        # semi-implicit Euler (v += g dt; x += v dt) is exact to rounding
        discrete = p0 + v0 * t + G * dt * dt * n * (n + 1) / 2
        np.testing.assert_allclose(ball_sim.ball_position(), discrete, rtol=0, atol=1e-9)
        np.testing.assert_allclose(ball_sim.ball_velocity(), v0 + G * t, rtol=0, atol=1e-9)
        # and the continuous parabola within its O(dt) bound g dt t / 2
        exact = p0 + v0 * t + 0.5 * G * t * t
        assert np.linalg.norm(ball_sim.ball_position() - exact) <= 9.81 * dt * t / 2 + 1e-9


def test_psmove_gyro_frame(cart: CBiSim) -> None:
    """Kinematic: zero posture, elbow at 2 rad/s -> gyro (0, -2, 0) (pitch axis = world -x)."""
    m, d = cart.model, cart.data
    cart.reset()
    d.qpos[:15] = 0.0
    d.qvel[:15] = 0.0
    d.qvel[J("l_elbow")] = 2.0
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(cart.psmove_angular_velocity(), [0.0, -2.0, 0.0], atol=1e-12)
    d.qvel[:15] = 0.0
    d.qvel[J("torso_yaw")] = 1.5
    mujoco.mj_forward(m, d)
    # zero posture: long axis x = world +y (thumb forward), y = world -x, z = world +z
    np.testing.assert_allclose(cart.psmove_angular_velocity(), [0.0, 0.0, 1.5], atol=1e-12)
    cart.reset()


def test_psmove_gyro_during_tracking(cart: CBiSim) -> None:
    """Home posture, elbow driven at 1 rad/s by the PD: pitch rate = -1 rad/s."""
    cart.reset()
    j = J("l_elbow")
    q0 = HOME_POSTURE[j]
    for k in range(150):
        cart.command([q0 + 1.0 * k * CONTROL_PERIOD], [1.0], joints=["l_elbow"])
        cart.step()
    w = cart.psmove_angular_velocity()
    # expected from the joint velocities of the chain, in the controller frame
    m, d = cart.model, cart.data
    R = d.site_xmat[m.site("psmove_imu").id].reshape(3, 3)
    chain = [J(n) for n in JOINT_NAMES[:8]]
    w_world = sum(d.xaxis[i] * d.qvel[i] for i in chain)
    np.testing.assert_allclose(w, R.T @ w_world, atol=1e-9)
    assert abs(w[PSMOVE_PITCH_AXIS] - (-1.0)) < 0.05
    assert np.linalg.norm(np.delete(w, PSMOVE_PITCH_AXIS)) < 0.1


def test_stereo_render_and_calibration(ball_sim: CBiSim) -> None:
    ball_sim.reset()
    rig = ball_sim.stereo_rig()
    try:
        calib = rig.calibration()
        cameras.check_rectified(calib)
        assert 0.2 <= calib.baseline <= 0.4
        _, P_r = calib.projection_matrices()
        assert P_r[0, 3] == pytest.approx(-calib.left.K[0, 0] * calib.baseline)

        def orange(img: np.ndarray, uv: np.ndarray) -> bool:
            u, v = np.round(uv).astype(int)
            r, g, b = img[v - 2 : v + 3, u - 2 : u + 3].reshape(-1, 3).mean(axis=0)
            return bool(r > 150 and 0.25 * r < g < 0.75 * r and b < 60)

        for steps in (0, 200, 300):  # at home, leaving the hand, in flight
            if steps:
                ball_sim.reset()
                _throw_run(ball_sim, steps)
            left, right = rig.render(ball_sim.data)
            assert left.shape == right.shape == (240, 320, 3) and left.dtype == np.uint8
            p = ball_sim.ball_position()
            for img, cam in ((left, calib.left), (right, calib.right)):
                uv = cam.project(p)
                assert 5 < uv[0] < 315 and 5 < uv[1] < 235
                assert orange(img, uv), (steps, uv)
                assert not orange(img, np.array([3.0, 3.0]))
            assert calib.left.project(p)[0] - calib.right.project(p)[0] > 10  # disparity
        # frames only at k / rate
        ball_sim.reset()
        rig.reset()
        frames = 0
        for _ in range(50):  # 0.1 s
            if rig.render_if_due(ball_sim.data) is not None:
                frames += 1
            ball_sim.step()
        assert frames == 6  # t = 0, 1/60, ..., 5/60
    finally:
        rig.close()


def test_the_static_geom_cache_renders_the_full_image(ball_sim: CBiSim) -> None:
    """StereoRig draws the world's geoms once (with their depth) and each frame only the
    moving ones: on a scoring throw, from the ball in the hand to its fall through the goal,
    every frame matches the full render but for exact depth ties where a moving geom
    touches a static one (the torso on the pelvis: GL's tie-break depends on draw order)."""
    ball_sim.reset()
    cached = ball_sim.stereo_rig()
    full = ball_sim.stereo_rig(cache_static=False)
    try:
        assert cached.caches_static and not full.caches_static
        worst_pixels, worst_level, frames = 0, 0, 0
        for k in range(700):
            q, qd = throw_trajectory(k * CONTROL_PERIOD, *THROW)
            ball_sim.command(q, qd, BASKETBALL_JOINTS)
            ball_sim.step()
            if k % 10:
                continue
            for a, b in zip(cached.render(ball_sim.data), full.render(ball_sim.data), strict=True):
                diff = np.abs(a.astype(int) - b.astype(int))
                worst_pixels = max(worst_pixels, int(np.count_nonzero(diff.max(axis=-1))))
                worst_level = max(worst_level, int(diff.max()))
                frames += 1
        assert ball_sim.ball_position()[2] < 1.0  # the throw came down through the plane
        assert frames == 140
        assert worst_pixels <= 10 and worst_level <= 3, (worst_pixels, worst_level)
    finally:
        cached.close()
        full.close()


def test_a_scene_with_shadows_is_rendered_whole() -> None:
    """A shadow or a reflection makes a static geom's colour depend on the moving ones."""
    sim = CBiSimBatch(1, scene="basketball")
    sim.model.light_castshadow[0] = 1
    rig = sim.stereo_rig()
    try:
        assert not rig.caches_static
    finally:
        rig.close()


def test_params_file_matches_constructor_and_model() -> None:
    params = load_params()
    sim = CBiSim(**params)  # every key is a keyword argument
    m = mujoco.MjModel.from_xml_path(str(sim.path))
    np.testing.assert_array_equal(np.asarray(params["kp"]), -m.actuator_biasprm[:15, 1])
    np.testing.assert_array_equal(np.asarray(params["kd"]), -m.actuator_biasprm[:15, 2])
    with pytest.raises(ValueError, match="kp"):
        CBiSim(kp=[1.0] * 14)
