"""Pinhole models of MuJoCo cameras in the conventions of ROS ``sensor_msgs/CameraInfo``.

A MuJoCo camera looks along its local -z axis with +y up. ROS optical frames look along
+z with +x right and +y down, so ``R_optical = R_mujoco @ diag(1, -1, -1)``.

For a calibrated, rectified stereo pair ROS publishes (REP 104 / CameraInfo docs):

* left:  ``P_l = K [I | 0]``
* right: ``P_r = K [I | t]`` with ``t = (-f_x * B, 0, 0)`` where ``B`` is the baseline,

both expressed in the *left* camera's optical frame. The pose of the left optical frame in
the world is calibration data that a tracker needs separately (here: ``T_world_left``).

No rclpy here: this module is shared by the simulator and the ball tracker.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

_MJ_TO_OPTICAL = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics and world pose of one camera (optical frame: x right, y down, z forward)."""

    width: int
    height: int
    K: FloatArray  # (3, 3)
    R_world_cam: FloatArray  # (3, 3): columns are the optical axes expressed in the world
    p_world_cam: FloatArray  # (3,): optical centre in the world

    def world_to_camera(self, points: FloatArray) -> FloatArray:
        """Map world points ``(..., 3)`` into this camera's optical frame."""
        return (np.asarray(points, dtype=float) - self.p_world_cam) @ self.R_world_cam

    def project(self, points: FloatArray) -> FloatArray:
        """Pixel coordinates ``(..., 2)`` of world points ``(..., 3)`` (no distortion)."""
        pc = self.world_to_camera(points)
        uvw = pc @ self.K.T
        return uvw[..., :2] / uvw[..., 2:3]

    def projection_world(self) -> FloatArray:
        """The 3x4 matrix that projects homogeneous *world* points to pixels."""
        Rt = np.hstack([self.R_world_cam.T, (-self.R_world_cam.T @ self.p_world_cam)[:, None]])
        return self.K @ Rt


def intrinsics(fovy_deg: float, width: int, height: int) -> FloatArray:
    """K of a MuJoCo camera: square pixels, principal point at the image centre.

    MuJoCo renders pixel centres at half-integer positions with the optical axis through
    the image centre, so ``c = (W/2, H/2)`` in the convention where pixel ``(0, 0)``'s
    centre is at ``(0.5, 0.5)``; we use the OpenCV/ROS convention (pixel centre at integer
    coordinates), hence ``c = ((W - 1)/2, (H - 1)/2)``.
    """
    if not (0.0 < fovy_deg < 180.0):
        raise ValueError(f"fovy_deg: expected a field of view in (0, 180) degrees, got {fovy_deg}")
    if width <= 0 or height <= 0:
        raise ValueError(f"width, height: expected positive sizes, got {width}x{height}")
    f = 0.5 * height / np.tan(np.deg2rad(fovy_deg) / 2.0)
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def from_mujoco(model: Any, data: Any, camera: str, width: int, height: int) -> PinholeCamera:
    """Build the pinhole model of MuJoCo camera ``camera`` from ``model``/``data``.

    ``data`` must have had ``mj_forward`` (or a step) so that ``cam_xpos``/``cam_xmat`` are set.
    """
    import mujoco

    cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    if cam_id < 0:
        raise ValueError(f"camera: expected the name of a camera in the model, got {camera!r}")
    fovy = float(model.cam_fovy[cam_id])
    R_mj = np.asarray(data.cam_xmat[cam_id], dtype=np.float64).reshape(3, 3)
    p = np.array(data.cam_xpos[cam_id], dtype=np.float64)
    return PinholeCamera(width, height, intrinsics(fovy, width, height), R_mj @ _MJ_TO_OPTICAL, p)


@dataclass(frozen=True)
class StereoCalibration:
    """A rectified stereo pair in ROS conventions plus the left camera's world pose."""

    left: PinholeCamera
    right: PinholeCamera

    @property
    def baseline(self) -> float:
        return float(np.linalg.norm(self.right.p_world_cam - self.left.p_world_cam))

    def projection_matrices(self) -> tuple[FloatArray, FloatArray]:
        """``(P_left, P_right)`` as a ROS stereo driver publishes them (left optical frame).

        Valid for a rectified pair: same K, same orientation, right camera displaced along
        the left camera's +x axis. :func:`check_rectified` verifies that.
        """
        check_rectified(self)
        K = self.left.K
        P_l = np.hstack([K, np.zeros((3, 1))])
        t = np.array([[-K[0, 0] * self.baseline], [0.0], [0.0]])
        P_r = np.hstack([K, t])
        return P_l, P_r

    def T_world_left(self) -> FloatArray:
        """4x4 pose of the left optical frame in the world."""
        T = np.eye(4)
        T[:3, :3] = self.left.R_world_cam
        T[:3, 3] = self.left.p_world_cam
        return T


def rotation_to_quaternion(R: FloatArray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix (Shepperd's method, w >= 0), as in
    ``geometry_msgs/Quaternion``."""
    w = math.sqrt(max(0.0, 1.0 + R[0, 0] + R[1, 1] + R[2, 2])) / 2.0
    x = math.copysign(
        math.sqrt(max(0.0, 1.0 + R[0, 0] - R[1, 1] - R[2, 2])) / 2.0, R[2, 1] - R[1, 2]
    )
    y = math.copysign(
        math.sqrt(max(0.0, 1.0 - R[0, 0] + R[1, 1] - R[2, 2])) / 2.0, R[0, 2] - R[2, 0]
    )
    z = math.copysign(
        math.sqrt(max(0.0, 1.0 - R[0, 0] - R[1, 1] + R[2, 2])) / 2.0, R[1, 0] - R[0, 1]
    )
    return x, y, z, w


def check_rectified(rig: StereoCalibration, tol: float = 1e-6) -> None:
    """Raise ``ValueError`` unless the pair is rectified (see ``projection_matrices``)."""
    l, r = rig.left, rig.right
    if not np.allclose(l.K, r.K, atol=tol):
        raise ValueError("stereo rig: expected equal intrinsics for both cameras")
    if not np.allclose(l.R_world_cam, r.R_world_cam, atol=tol):
        raise ValueError("stereo rig: expected parallel cameras (same orientation)")
    offset = l.world_to_camera(r.p_world_cam)
    if abs(offset[1]) > tol or abs(offset[2]) > tol or offset[0] <= 0:
        raise ValueError(
            "stereo rig: expected the right camera on the left camera's +x axis, "
            f"got offset {offset.tolist()} in the left optical frame"
        )
