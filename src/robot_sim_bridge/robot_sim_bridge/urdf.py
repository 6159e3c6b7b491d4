"""A URDF robot description generated from the MJCF model, so the MuJoCo model stays the one
source of the robot's geometry (no rclpy; sim_node publishes it on ``/robot_description``).

    python -m robot_sim_bridge.urdf [--scene cartpole|basketball] > cbi.urdf

What is converted (``tests/test_sim.py`` checks the forward kinematics against MuJoCo):

* every body of the robot (bodies with a free joint, e.g. the ball, and what hangs below them
  are left out) becomes a link; a body with several hinge joints (the shoulders and wrists)
  becomes a chain of links ``<body>__<joint>`` joined by those joints in MuJoCo's order, the
  last one named after the body;
* each hinge becomes a ``revolute`` joint with the MJCF's anchor, axis and range, the
  actuator's torque limit as ``effort`` and ``velocity`` the speed sim_node enforces
  (``ros.max_velocity``, default ``robot_model.MAX_VELOCITY``); the root
  link ``base_link`` is MuJoCo's world frame;
* geoms become ``visual`` elements (sphere, box, cylinder; a capsule as a cylinder with a
  sphere at each end) in their MJCF colours; planes (the floor) are left out;
* the frames the messages are stamped in are links too, so that robot_state_publisher
  gives TF every one of them: ``world`` (the root; ``base_link`` on it, both MuJoCo's world
  frame), ``psmove`` (the PS Move gyro's site on the left hand: ``psmove/imu``) and
  ``<camera>_optical`` for each camera (``stereo_left_optical``: the images and
  camera_info; the ROS optical convention, z forward, y down).
"""

from __future__ import annotations

import argparse
import math
import sys
from xml.etree import ElementTree as ET

import mujoco
import numpy as np


def _name(model: mujoco.MjModel, kind: mujoco.mjtObj, i: int) -> str:
    return mujoco.mj_id2name(model, kind, i) or f"{kind.name.lower()}{i}"


def _rpy(quat: np.ndarray) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw (R = Rz(yaw) Ry(pitch) Rx(roll)) of a MuJoCo quaternion (w x y z)."""
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, dtype=float))
    R = mat.reshape(3, 3)
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    if abs(R[2, 0]) < 1.0 - 1e-12:
        roll = math.atan2(R[2, 1], R[2, 2])
        yaw = math.atan2(R[1, 0], R[0, 0])
    else:  # gimbal lock: put everything into yaw
        roll, yaw = 0.0, math.atan2(-R[0, 1], R[1, 1])
    return roll, pitch, yaw


def _origin(parent: ET.Element, xyz: np.ndarray, quat: np.ndarray | None = None) -> None:
    rpy = _rpy(quat) if quat is not None else (0.0, 0.0, 0.0)
    ET.SubElement(
        parent,
        "origin",
        xyz=" ".join(f"{v:.9g}" for v in xyz),
        rpy=" ".join(f"{v:.9g}" for v in rpy),
    )


def _visuals(model: mujoco.MjModel, link: ET.Element, body: int, offset: np.ndarray) -> None:
    """The body's geoms as visuals of ``link``, whose frame sits at ``offset`` (body frame)."""
    for g in range(model.body_geomadr[body], model.body_geomadr[body] + model.body_geomnum[body]):
        kind = mujoco.mjtGeom(model.geom_type[g])
        size = model.geom_size[g]
        pos, quat = model.geom_pos[g] - offset, model.geom_quat[g]
        shapes: list[tuple[str, dict[str, str], np.ndarray]] = []
        if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
            shapes.append(("sphere", {"radius": f"{size[0]:.9g}"}, pos))
        elif kind == mujoco.mjtGeom.mjGEOM_BOX:
            dims = " ".join(f"{2 * v:.9g}" for v in size[:3])
            shapes.append(("box", {"size": dims}, pos))
        elif kind in (mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_CAPSULE):
            cyl = {"radius": f"{size[0]:.9g}", "length": f"{2 * size[1]:.9g}"}
            shapes.append(("cylinder", cyl, pos))
            if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
                mat = np.zeros(9)
                mujoco.mju_quat2Mat(mat, quat)
                axis = mat.reshape(3, 3)[:, 2] * size[1]
                for end in (pos + axis, pos - axis):
                    shapes.append(("sphere", {"radius": f"{size[0]:.9g}"}, end))
        else:
            continue  # planes, meshes, height fields: not part of the robot's description
        rgba = " ".join(f"{v:.3g}" for v in model.geom_rgba[g])
        for shape, attrs, where in shapes:
            visual = ET.SubElement(link, "visual")
            _origin(visual, where, quat)
            ET.SubElement(ET.SubElement(visual, "geometry"), shape, attrs)
            material = ET.SubElement(
                visual, "material", name=f"{_name(model, mujoco.mjtObj.mjOBJ_GEOM, g)}_{shape}"
            )
            ET.SubElement(material, "color", rgba=rgba)


def urdf_from_model(
    model: mujoco.MjModel, name: str = "cbi", velocity_limit: float | None = None
) -> str:
    """The URDF (an XML string) of the robot in ``model``; every joint's ``velocity`` limit
    is ``velocity_limit`` (default: sim_node's, ``robot_model.MAX_VELOCITY``)."""
    from robot_sim_bridge.robot_model import MAX_VELOCITY

    vmax = MAX_VELOCITY if velocity_limit is None else float(velocity_limit)
    robot = ET.Element("robot", name=name)
    # the root: the frame the world-frame messages are stamped in (the camera's pose, the
    # ball), MuJoCo's world frame, which base_link is too
    ET.SubElement(robot, "link", name="world")
    ET.SubElement(robot, "link", name="base_link")
    root = ET.SubElement(robot, "joint", name="world_to_base_link", type="fixed")
    _origin(root, np.zeros(3))
    ET.SubElement(root, "parent", link="world")
    ET.SubElement(root, "child", link="base_link")
    link_of = {0: "base_link"}  # MuJoCo body -> the URDF link carrying its frame
    anchor_of = {0: np.zeros(3)}  # the link frame's origin in the body frame
    torque = {}
    for a in range(model.nu):
        if model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT:
            lo, hi = model.actuator_forcerange[a]
            torque[int(model.actuator_trnid[a, 0])] = max(abs(lo), abs(hi))
    skipped: set[int] = set()
    for body in range(1, model.nbody):
        parent = int(model.body_parentid[body])
        joints = range(model.body_jntadr[body], model.body_jntadr[body] + model.body_jntnum[body])
        free = any(model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE for j in joints)
        if parent in skipped or free:
            skipped.add(body)
            continue
        bname = _name(model, mujoco.mjtObj.mjOBJ_BODY, body)
        # the body frame relative to the parent's link frame
        pos = model.body_pos[body] - anchor_of[parent]
        quat = model.body_quat[body]
        prev_link, prev_anchor = link_of[parent], None
        hinges = [j for j in joints if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
        for n, j in enumerate(hinges):
            jname = _name(model, mujoco.mjtObj.mjOBJ_JOINT, j)
            child = bname if n == len(hinges) - 1 else f"{bname}__{jname}"
            ET.SubElement(robot, "link", name=child)
            joint = ET.SubElement(robot, "joint", name=jname, type="revolute")
            if prev_anchor is None:  # from the parent's frame to the first anchor
                _origin(joint, pos + _rotate(quat, model.jnt_pos[j]), quat)
            else:  # joints of one body share its frame: only the anchors differ
                _origin(joint, model.jnt_pos[j] - prev_anchor)
            ET.SubElement(joint, "parent", link=prev_link)
            ET.SubElement(joint, "child", link=child)
            ET.SubElement(joint, "axis", xyz=" ".join(f"{v:.9g}" for v in model.jnt_axis[j]))
            lo, hi = model.jnt_range[j] if model.jnt_limited[j] else (-math.pi, math.pi)
            ET.SubElement(
                joint, "limit", lower=f"{lo:.9g}", upper=f"{hi:.9g}",
                effort=f"{torque.get(j, 0.0):.9g}", velocity=f"{vmax:g}",
            )  # fmt: skip
            prev_link, prev_anchor = child, model.jnt_pos[j].copy()
        if prev_anchor is None:  # no hinge: a fixed joint
            ET.SubElement(robot, "link", name=bname)
            joint = ET.SubElement(robot, "joint", name=f"{bname}_fixed", type="fixed")
            _origin(joint, pos, quat)
            ET.SubElement(joint, "parent", link=prev_link)
            ET.SubElement(joint, "child", link=bname)
            prev_anchor = np.zeros(3)
        link_of[body], anchor_of[body] = bname, prev_anchor
        link = robot.find(f"link[@name='{bname}']")
        assert link is not None
        _visuals(model, link, body, prev_anchor)
    _sensor_frames(model, robot, link_of, anchor_of)
    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"


#: MuJoCo quaternion (w x y z) of Rx(pi) = diag(1, -1, -1): a MuJoCo camera frame (looking
#: along -z, y up) to the ROS optical frame (z forward, x right, y down)
_MJ_TO_OPTICAL_QUAT = np.array([0.0, 1.0, 0.0, 0.0])


def _fixed_link(
    robot: ET.Element, name: str, parent: str, xyz: np.ndarray, quat: np.ndarray
) -> None:
    ET.SubElement(robot, "link", name=name)
    joint = ET.SubElement(robot, "joint", name=f"{name}_fixed", type="fixed")
    _origin(joint, xyz, quat)
    ET.SubElement(joint, "parent", link=parent)
    ET.SubElement(joint, "child", link=name)


def _sensor_frames(
    model: mujoco.MjModel,
    robot: ET.Element,
    link_of: dict[int, str],
    anchor_of: dict[int, np.ndarray],
) -> None:
    """The frames the sensor messages are stamped in, as fixed links (issue 22, item 5), so
    that robot_state_publisher gives them to TF: ``psmove`` (the PS Move gyro's site, the
    ``psmove/imu`` frame) on the hand and ``<camera>_optical`` (``stereo_left_optical``:
    the images, camera_info) on whatever body carries each camera."""
    from robot_sim_bridge.robot_model import GYRO_SENSOR

    gyro = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, GYRO_SENSOR)
    if gyro >= 0 and model.sensor_objtype[gyro] == mujoco.mjtObj.mjOBJ_SITE:
        site = int(model.sensor_objid[gyro])
        body = int(model.site_bodyid[site])
        if body in link_of:
            pos = model.site_pos[site] - anchor_of[body]
            _fixed_link(robot, "psmove", link_of[body], pos, model.site_quat[site])
    for cam in range(model.ncam):
        body = int(model.cam_bodyid[cam])
        if body not in link_of:
            continue
        quat = np.zeros(4)
        mujoco.mju_mulQuat(quat, model.cam_quat[cam], _MJ_TO_OPTICAL_QUAT)
        name = f"{_name(model, mujoco.mjtObj.mjOBJ_CAMERA, cam)}_optical"
        _fixed_link(robot, name, link_of[body], model.cam_pos[cam] - anchor_of[body], quat)


def _rotate(quat: np.ndarray, v: np.ndarray) -> np.ndarray:
    out = np.zeros(3)
    mujoco.mju_rotVecQuat(out, np.asarray(v, dtype=float), np.asarray(quat, dtype=float))
    return out


def main(argv: list[str] | None = None) -> int:
    from robot_sim_bridge import sim

    ap = argparse.ArgumentParser(prog="python -m robot_sim_bridge.urdf", description=__doc__)
    ap.add_argument("--scene", choices=sorted(sim.SCENES), default="cartpole")
    args = ap.parse_args(argv)
    sys.stdout.write(urdf_from_model(sim.load_model(sim.model_path(args.scene))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
