"""The messages of the episode bags: the project's topics, their types and offered QoS, and
constructors that build rosbags typestore objects (``get_typestore(Stores.ROS2_JAZZY)``)
from arrays, so that the in-process runtime writes the same topics and types as the ROS
nodes publish. No rclpy here."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.typesys import Stores, get_typestore

from rpgpe_learner.experience.trial_record import TRIAL_MSGTYPE, TRIAL_TOPIC

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
"""The rosbags typestore of ROS 2 Jazzy (standard interfaces only)."""

TOPIC_TYPES: dict[str, str] = {
    "/clock": "rosgraph_msgs/msg/Clock",
    "/joint_states": "sensor_msgs/msg/JointState",
    "/joint_commands": "trajectory_msgs/msg/JointTrajectory",
    "/psmove/imu": "sensor_msgs/msg/Imu",
    "/cartpole/joint_states": "sensor_msgs/msg/JointState",
    "/stereo/left/image_raw": "sensor_msgs/msg/Image",
    "/stereo/left/camera_info": "sensor_msgs/msg/CameraInfo",
    "/stereo/right/image_raw": "sensor_msgs/msg/Image",
    "/stereo/right/camera_info": "sensor_msgs/msg/CameraInfo",
    "/stereo/left/pose": "geometry_msgs/msg/PoseStamped",
    "/ball/position": "geometry_msgs/msg/PointStamped",
    "/ball/crossing": "geometry_msgs/msg/PointStamped",
    "/sim/trial_done": "std_msgs/msg/Header",
    TRIAL_TOPIC: TRIAL_MSGTYPE,
}
"""The project's topics and their types (a writer may record any subset, or others)."""


def qos_profile(*, latched: bool = False, depth: int = 10) -> Qos:
    """The QoS a topic's publisher offers, as rosbag2 records it (``offered_qos_profiles``):
    reliable keep-last ``depth``, transient local where ``latched`` (late joiners get the
    last ``depth`` messages), volatile otherwise; no deadline, lifespan or lease."""
    never = QosTime(sec=0, nsec=0)
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=depth,
        reliability=QosReliability.RELIABLE,
        durability=QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
        deadline=never,
        lifespan=never,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=never,
        avoid_ros_namespace_conventions=False,
    )


#: what the project's publishers offer with their default parameters, as the bags record it
#: (``offered_qos_profiles``), so that a replay offering the recorded QoS is the live
#: system's: sim_node's per-step topics (``ros.qos_depth`` 1) and images (``ros.
#: image_qos_depth`` 200), learner_node's commands (depth 1), bridge_node's cart-pole
#: (``ros.qos_depth`` 1000), tracker_node's ball positions (200); latched: the camera pose,
#: the end of a trial (sim_node), the ball crossing (tracker_node), the trial records
#: (learner_node, the last 100 kept). Other parameters (config/hardware.yaml) are not
#: what the bags say. ``tests/test_nodes.py`` checks them against the running nodes.
TOPIC_QOS: dict[str, Qos] = {
    "/clock": qos_profile(depth=1),
    "/joint_states": qos_profile(depth=1),
    "/psmove/imu": qos_profile(depth=1),
    "/joint_commands": qos_profile(depth=1),
    "/cartpole/joint_states": qos_profile(depth=1000),
    **{
        f"/stereo/{side}/{what}": qos_profile(depth=200)
        for side in ("left", "right")
        for what in ("image_raw", "camera_info")
    },
    "/ball/position": qos_profile(depth=200),
    "/stereo/left/pose": qos_profile(latched=True, depth=1),
    "/ball/crossing": qos_profile(latched=True, depth=1),
    "/sim/trial_done": qos_profile(latched=True, depth=1),
    TRIAL_TOPIC: qos_profile(latched=True, depth=100),
}

DEFAULT_QOS = qos_profile()


def serialize_message(msgdef: Any, message: object) -> memoryview:
    """``Typestore.serialize_cdr`` (little endian) without its per-call type lookup."""
    size = 4 + msgdef.getsize_cdr(0, message, TYPESTORE)
    rawdata = memoryview(bytearray(size))
    rawdata[1] = 1  # CDR_LE encapsulation header: 00 01 00 00
    pos = msgdef.serialize_cdr_le(rawdata[4:], 0, message, TYPESTORE)
    if pos + 4 != size:
        raise ValueError(f"serialized {pos + 4} bytes, expected {size}")
    return rawdata


# ---------------------------------------------------------------------------------------
# Message constructors (rosbags typestore objects, the same types the nodes publish)

_T = TYPESTORE.types
_Time = _T["builtin_interfaces/msg/Time"]
_Duration = _T["builtin_interfaces/msg/Duration"]
_Header = _T["std_msgs/msg/Header"]
_JointState = _T["sensor_msgs/msg/JointState"]
_Imu = _T["sensor_msgs/msg/Imu"]
_Quaternion = _T["geometry_msgs/msg/Quaternion"]
_Vector3 = _T["geometry_msgs/msg/Vector3"]
_Point = _T["geometry_msgs/msg/Point"]
_PointStamped = _T["geometry_msgs/msg/PointStamped"]
_Pose = _T["geometry_msgs/msg/Pose"]
_PoseStamped = _T["geometry_msgs/msg/PoseStamped"]
_JointTrajectory = _T["trajectory_msgs/msg/JointTrajectory"]
_JointTrajectoryPoint = _T["trajectory_msgs/msg/JointTrajectoryPoint"]
_Clock = _T["rosgraph_msgs/msg/Clock"]
_Image = _T["sensor_msgs/msg/Image"]
_CameraInfo = _T["sensor_msgs/msg/CameraInfo"]
_RegionOfInterest = _T["sensor_msgs/msg/RegionOfInterest"]

_EMPTY = np.zeros(0, dtype=np.float64)
_EMPTY.setflags(write=False)
_UNKNOWN_COVARIANCE = np.array([-1.0] + [0.0] * 8)  # REP 145: "no estimate"
_ZERO_COVARIANCE = np.zeros(9)
_IDENTITY_3 = np.eye(3).ravel()
_PLUMB_BOB_ZERO = np.zeros(5)


def stamp(t_ns: int) -> Any:
    """``builtin_interfaces/msg/Time`` of integer nanoseconds ``t_ns`` (>= 0).

    Raises:
        ValueError: ``t_ns`` is negative.
    """
    if t_ns < 0:
        raise ValueError(f"t_ns: expected >= 0, got {t_ns}")
    sec, nanosec = divmod(int(t_ns), 1_000_000_000)
    return _Time(sec=sec, nanosec=nanosec)


def _header(t_ns: int, frame_id: str) -> Any:
    return _Header(stamp=stamp(t_ns), frame_id=frame_id)


def header(t_ns: int, frame_id: str) -> Any:
    """A ``std_msgs/Header`` (e.g. sim_node's ``sim/trial_done``: frame_id the reason)."""
    return _header(t_ns, frame_id)


def _f64(name: str, value: ArrayLike | None, size: int | None = None) -> np.ndarray:
    if value is None:
        return _EMPTY
    arr = np.asarray(value, dtype=np.float64).ravel()
    if size is not None and arr.shape[0] != size:
        raise ValueError(f"{name}: expected {size} values, got {arr.shape[0]}")
    return arr


def joint_state(
    t_ns: int,
    names: Sequence[str],
    positions: ArrayLike,
    velocities: ArrayLike | None = None,
    efforts: ArrayLike | None = None,
    *,
    frame_id: str = "",
) -> Any:
    """``sensor_msgs/msg/JointState`` (velocities/efforts empty when None).

    Raises:
        ValueError: an array's length differs from ``len(names)``.
    """
    n = len(names)
    return _JointState(
        header=_header(t_ns, frame_id),
        name=list(names),
        position=_f64("positions", positions, n),
        velocity=_f64("velocities", velocities, n),
        effort=_f64("efforts", efforts, n),
    )


def imu(
    t_ns: int,
    angular_velocity: ArrayLike,
    linear_acceleration: ArrayLike | None = None,
    orientation_xyzw: ArrayLike | None = None,
    *,
    frame_id: str = "psmove",
) -> Any:
    """``sensor_msgs/msg/Imu``; a missing estimate gets covariance[0] = -1 (REP 145).

    Raises:
        ValueError: a vector does not have 3 (orientation: 4) values.
    """
    wx, wy, wz = _f64("angular_velocity", angular_velocity, 3).tolist()
    if linear_acceleration is None:
        acc, acc_cov = _Vector3(x=0.0, y=0.0, z=0.0), _UNKNOWN_COVARIANCE
    else:
        ax, ay, az = _f64("linear_acceleration", linear_acceleration, 3).tolist()
        acc, acc_cov = _Vector3(x=ax, y=ay, z=az), _ZERO_COVARIANCE
    if orientation_xyzw is None:
        quat, quat_cov = _Quaternion(x=0.0, y=0.0, z=0.0, w=1.0), _UNKNOWN_COVARIANCE
    else:
        qx, qy, qz, qw = _f64("orientation_xyzw", orientation_xyzw, 4).tolist()
        quat, quat_cov = _Quaternion(x=qx, y=qy, z=qz, w=qw), _ZERO_COVARIANCE
    return _Imu(
        header=_header(t_ns, frame_id),
        orientation=quat,
        orientation_covariance=quat_cov,
        angular_velocity=_Vector3(x=wx, y=wy, z=wz),
        angular_velocity_covariance=_ZERO_COVARIANCE,
        linear_acceleration=acc,
        linear_acceleration_covariance=acc_cov,
    )


def joint_trajectory(
    t_ns: int,
    joint_names: Sequence[str],
    positions: ArrayLike,
    velocities: ArrayLike | None = None,
    time_from_start_ns: ArrayLike | int = 0,
    *,
    frame_id: str = "",
) -> Any:
    """``trajectory_msgs/msg/JointTrajectory`` with P points.

    Args:
        positions: shape (P, J) or (J,) for a single point.
        velocities: same shape as ``positions``, or None (empty).
        time_from_start_ns: P integers (or one for a single point).

    Raises:
        ValueError: shapes do not match ``len(joint_names)`` / P.
    """
    n = len(joint_names)
    q = np.asarray(positions, dtype=np.float64)
    q = q.reshape(1, -1) if q.ndim == 1 else q
    if q.ndim != 2 or q.shape[1] != n:
        raise ValueError(f"positions: expected shape (P, {n}) or ({n},), got {q.shape}")
    dq = None if velocities is None else np.asarray(velocities, dtype=np.float64).reshape(q.shape)
    tfs = np.asarray(time_from_start_ns, dtype=np.int64).reshape(-1)
    if tfs.shape[0] != q.shape[0]:
        raise ValueError(f"time_from_start_ns: expected {q.shape[0]} values, got {tfs.shape[0]}")
    points = []
    for k in range(q.shape[0]):
        sec, nanosec = divmod(int(tfs[k]), 1_000_000_000)
        points.append(
            _JointTrajectoryPoint(
                positions=q[k],
                velocities=_EMPTY if dq is None else dq[k],
                accelerations=_EMPTY,
                effort=_EMPTY,
                time_from_start=_Duration(sec=sec, nanosec=nanosec),
            )
        )
    return _JointTrajectory(
        header=_header(t_ns, frame_id), joint_names=list(joint_names), points=points
    )


def point_stamped(t_ns: int, xyz: ArrayLike, *, frame_id: str = "world") -> Any:
    """``geometry_msgs/msg/PointStamped``.

    Raises:
        ValueError: ``xyz`` does not have 3 values.
    """
    x, y, z = _f64("xyz", xyz, 3).tolist()
    return _PointStamped(header=_header(t_ns, frame_id), point=_Point(x=x, y=y, z=z))


def pose_stamped(
    t_ns: int, position: ArrayLike, quaternion_xyzw: ArrayLike, *, frame_id: str = "world"
) -> Any:
    """``geometry_msgs/msg/PoseStamped``.

    Raises:
        ValueError: ``position`` does not have 3 values or the quaternion 4.
    """
    x, y, z = _f64("position", position, 3).tolist()
    qx, qy, qz, qw = _f64("quaternion_xyzw", quaternion_xyzw, 4).tolist()
    return _PoseStamped(
        header=_header(t_ns, frame_id),
        pose=_Pose(position=_Point(x=x, y=y, z=z), orientation=_Quaternion(x=qx, y=qy, z=qz, w=qw)),
    )


def clock(t_ns: int) -> Any:
    """``rosgraph_msgs/msg/Clock``.

    Raises:
        ValueError: ``t_ns`` is negative.
    """
    return _Clock(clock=stamp(t_ns))


def image_rgb8(t_ns: int, pixels: ArrayLike, *, frame_id: str) -> Any:
    """``sensor_msgs/msg/Image``, encoding ``rgb8``, from an (H, W, 3) uint8 array.

    Raises:
        ValueError: ``pixels`` is not (H, W, 3) uint8.
    """
    img = np.asarray(pixels)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"pixels: expected (H, W, 3) uint8, got {img.shape} {img.dtype}")
    height, width = img.shape[:2]
    return _Image(
        header=_header(t_ns, frame_id),
        height=height,
        width=width,
        encoding="rgb8",
        is_bigendian=0,
        step=3 * width,
        data=np.ascontiguousarray(img).reshape(-1),
    )


def camera_info(
    t_ns: int,
    K: ArrayLike,
    P: ArrayLike,
    width: int,
    height: int,
    *,
    frame_id: str,
    R: ArrayLike | None = None,
    D: ArrayLike | None = None,
) -> Any:
    """``sensor_msgs/msg/CameraInfo`` (plumb_bob; R identity and D zero by default).

    Raises:
        ValueError: K is not 3x3, P not 3x4, R not 3x3 or D not 5 values.
    """
    return _CameraInfo(
        header=_header(t_ns, frame_id),
        height=int(height),
        width=int(width),
        distortion_model="plumb_bob",
        d=_PLUMB_BOB_ZERO if D is None else _f64("D", D, 5),
        k=_f64("K", K, 9),
        r=_IDENTITY_3 if R is None else _f64("R", R, 9),
        p=_f64("P", P, 12),
        binning_x=0,
        binning_y=0,
        roi=_RegionOfInterest(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )
