"""The URDF generated from the MJCF: its forward kinematics (computed here from the URDF's
own origins, axes and rpy) puts every robot link where MuJoCo puts the body, for random
joint angles drawn from seeds the generator never sees; limits and names match the model."""

from __future__ import annotations

import math
from xml.etree import ElementTree as ET

import mujoco
import numpy as np
import pytest
from robot_sim_bridge.urdf import urdf_from_model

from robot_sim_bridge import sim


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    a = axis / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def _rpy(r: float, p: float, y: float) -> np.ndarray:
    rx = _rot(np.array([1.0, 0, 0]), r)
    ry = _rot(np.array([0, 1.0, 0]), p)
    rz = _rot(np.array([0, 0, 1.0]), y)
    return rz @ ry @ rx


def _fk(root: ET.Element, q: dict[str, float]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """World pose (position, rotation) of every link (the root, ``world``, at the origin)."""
    joints = root.findall("joint")
    children = {j.find("child").get("link") for j in joints}
    roots = [lk.get("name") for lk in root.findall("link") if lk.get("name") not in children]
    assert roots == ["world"], roots
    pose = {"world": (np.zeros(3), np.eye(3))}
    while len(pose) < len(root.findall("link")):
        for j in joints:
            parent, child = j.find("parent").get("link"), j.find("child").get("link")
            if parent not in pose or child in pose:
                continue
            o = j.find("origin")
            xyz = np.array([float(v) for v in o.get("xyz").split()])
            R0 = _rpy(*[float(v) for v in o.get("rpy").split()])
            p, R = pose[parent]
            Rj = R @ R0
            if j.get("type") == "revolute":
                axis = np.array([float(v) for v in j.find("axis").get("xyz").split()])
                Rj = Rj @ _rot(axis, q[j.get("name")])
            pose[child] = (p + R @ xyz, Rj)
    return pose


@pytest.mark.parametrize("scene", ["cartpole", "basketball"])
def test_urdf_forward_kinematics_matches_mujoco(scene: str) -> None:
    model = sim.load_model(sim.model_path(scene))
    root = ET.fromstring(urdf_from_model(model))
    revolute = [j for j in root.findall("joint") if j.get("type") == "revolute"]
    assert [j.get("name") for j in revolute] == list(sim.JOINT_NAMES)
    for j in revolute:
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j.get("name"))
        lim = j.find("limit")
        assert float(lim.get("lower")) == pytest.approx(model.jnt_range[jid, 0])
        assert float(lim.get("upper")) == pytest.approx(model.jnt_range[jid, 1])
        assert float(lim.get("effort")) > 0
    data = mujoco.MjData(model)
    for seed in (9001, 9002, 9003):
        rng = np.random.default_rng(seed)
        q = {}
        for name in sim.JOINT_NAMES:
            jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
            lo, hi = model.jnt_range[jid]
            q[name] = float(rng.uniform(lo, hi))
            data.qpos[model.jnt_qposadr[jid]] = q[name]
        mujoco.mj_kinematics(model, data)
        pose = _fk(root, q)
        for body in range(1, model.nbody):
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, body)
            if name not in pose:
                assert name == "ball"  # a free body is not part of the robot
                continue
            p, R = pose[name]
            # the link frame sits at the body's last joint anchor (zero in these models)
            anchor = model.jnt_pos[model.body_jntadr[body] + model.body_jntnum[body] - 1]
            assert np.allclose(p - R @ anchor, data.xpos[body], atol=1e-9), (seed, name)
            assert np.allclose(R, data.xmat[body].reshape(3, 3), atol=1e-9), (seed, name)


@pytest.mark.parametrize("scene", ["cartpole", "basketball"])
def test_the_frames_of_the_messages_are_links_where_mujoco_puts_them(scene: str) -> None:
    """Issue 22, item 5: messages are stamped in world, psmove and stereo_left_optical,
    none of which was in the URDF, so robot_state_publisher gave TF none of them and RViz
    or Foxglove could not place the camera, the PS Move or the ball. They are links now:
    psmove at the gyro's site (the frame MuJoCo measures the angular velocity in), the
    optical frame at the camera in ROS's convention (the tracker's own calibration)."""
    from robot_sim_bridge.cameras import from_mujoco
    from robot_sim_bridge.robot_model import GYRO_SENSOR

    model = sim.load_model(sim.model_path(scene))
    root = ET.fromstring(urdf_from_model(model))
    data = mujoco.MjData(model)
    rng = np.random.default_rng(9200)
    q = {}
    for name in sim.JOINT_NAMES:
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        q[name] = float(rng.uniform(*model.jnt_range[jid]))
        data.qpos[model.jnt_qposadr[jid]] = q[name]
    mujoco.mj_forward(model, data)
    pose = _fk(root, q)
    assert np.allclose(pose["base_link"][0], 0.0) and np.allclose(pose["base_link"][1], np.eye(3))
    site = model.sensor_objid[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, GYRO_SENSOR)]
    p, R = pose["psmove"]
    assert np.allclose(p, data.site_xpos[site], atol=1e-9)
    assert np.allclose(R, data.site_xmat[site].reshape(3, 3), atol=1e-9)
    cams = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, c) for c in range(model.ncam)]
    assert ("stereo_left" in cams) == (scene == "basketball")
    for cam in cams:
        want = from_mujoco(model, data, cam, 64, 48)
        p, R = pose[f"{cam}_optical"]
        # (to the URDF's 9 significant digits: its rpy of a right angle is off by 3e-9)
        assert np.allclose(p, want.p_world_cam, atol=1e-8), cam
        assert np.allclose(R, want.R_world_cam, atol=1e-8), cam


def test_rpy_of_random_rotations_reproduces_them() -> None:
    from robot_sim_bridge.urdf import _rpy as rpy_of

    rng = np.random.default_rng(9100)
    for _ in range(200):
        quat = rng.standard_normal(4)
        quat /= np.linalg.norm(quat)
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, quat)
        assert np.allclose(_rpy(*rpy_of(quat)), mat.reshape(3, 3), atol=1e-9)


def test_the_urdf_states_the_speed_sim_node_enforces() -> None:
    """One source of truth for the joint speed limit (issue 22, item 2): the URDF said 10 rad/s
    where sim_node refuses only above its ros.max_velocity, 20; now every joint's velocity
    limit is sim_node's default, and the URDF sim_node publishes gives its actual value."""
    pytest.importorskip("rclpy")
    from robot_sim_bridge.sim_node import ROS_PARAMETERS

    default = {key: value for key, value, _, _ in ROS_PARAMETERS}["max_velocity"]
    model = sim.load_model(sim.model_path("cartpole"))
    for given, expected in ((None, default), (7.5, 7.5)):
        root = ET.fromstring(urdf_from_model(model, velocity_limit=given))
        limits = {float(j.find("limit").get("velocity")) for j in root.findall("joint")
                  if j.get("type") == "revolute"}  # fmt: skip
        assert limits == {float(expected)}, (given, limits)
