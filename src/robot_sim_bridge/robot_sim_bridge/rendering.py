"""Off-screen rendering of the basketball scene's rectified stereo pair (:class:`StereoRig`).

No rclpy here; the pinhole models and calibration of the pair are :mod:`robot_sim_bridge.cameras`.
"""

from __future__ import annotations

import copy
import os

import mujoco
import numpy as np
from numpy.typing import NDArray

from robot_sim_bridge import cameras


class RenderingUnavailable(RuntimeError):
    """No OpenGL backend could create an off-screen renderer (what to install is in the
    message)."""


class StereoRig:
    """The rectified stereo pair of the basketball scene, rendered off-screen.

    The GL context is created once (the first frame of a context is expensive).
    :meth:`render` always renders; :meth:`render_if_due` renders only at camera frame times
    ``k / camera_rate_hz``.

    What never moves is rendered once: the geoms welded to the world (floor, stand, goal)
    are drawn with their depth into a background per camera, and each frame draws only the
    moving geoms (robot, ball) and keeps, per pixel, whichever is nearer. Without shadows,
    reflections, transparency or lights on moving bodies a fragment's colour does not depend
    on the other geoms, so this is the image a full render gives (``tests/test_sim.py``
    compares them on a shot); a scene with any of these (:attr:`caches_static` False), or
    ``cache_static=False``, is rendered whole every frame.
    """

    #: geom groups of the rendering model's copy: the moving geoms, the static ones, and
    #: those no camera shows (MuJoCo's default shows groups 0-2)
    _MOVING, _STATIC, _HIDDEN = 0, 3, 5

    def __init__(
        self,
        model: mujoco.MjModel,
        *,
        camera_width: int = 320,
        camera_height: int = 240,
        camera_rate_hz: float = 60.0,
        left: str = "stereo_left",
        right: str = "stereo_right",
        cache_static: bool = True,
    ) -> None:
        if camera_width <= 0 or camera_height <= 0:
            raise ValueError(
                "camera_width, camera_height: expected positive sizes, "
                f"got {camera_width}x{camera_height}"
            )
        if not (camera_rate_hz > 0 and np.isfinite(camera_rate_hz)):
            raise ValueError(f"camera_rate_hz: expected a positive rate, got {camera_rate_hz}")
        for cam in (left, right):
            if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, cam) < 0:
                raise ValueError(f"camera: expected a camera {cam!r} in the model, got none")
        self.model = model
        self.width, self.height = int(camera_width), int(camera_height)
        self.rate_hz = float(camera_rate_hz)
        self.left, self.right = left, right
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        self.caches_static = bool(cache_static) and _static_layers_separate(model)
        # a copy for rendering only, its geoms regrouped into moving / static / hidden
        self._render_model = copy.copy(model)
        visible = model.geom_group < 3
        welded = model.body_weldid[model.geom_bodyid] == 0
        groups = np.where(visible, self._MOVING, self._HIDDEN)
        if self.caches_static:
            groups[visible & welded] = self._STATIC
        self._render_model.geom_group[:] = groups
        self._opt_all, self._opt_moving, self._opt_static = (
            _geom_option({self._MOVING, self._STATIC}),
            _geom_option({self._MOVING}),
            _geom_option({self._STATIC}),
        )
        try:
            self._gl = mujoco.GLContext(self.width, self.height)
            self._gl.make_current()
            self._con = mujoco.MjrContext(
                self._render_model, mujoco.mjtFontScale.mjFONTSCALE_150.value
            )
        except Exception as exc:  # mujoco.FatalError, or the GL library's own errors
            backend = os.environ.get("MUJOCO_GL", "(unset)")
            raise RenderingUnavailable(
                f"stereo cameras: expected an OpenGL backend for off-screen rendering, got "
                f"none with MUJOCO_GL={backend} ({exc}). On a headless Debian machine install "
                "libegl1 and libgl1-mesa-dri (Mesa's EGL) and use MUJOCO_GL=egl; with a "
                "display, MUJOCO_GL=glfw"
            ) from exc
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._con)
        self._con.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZERONEAR  # nearer: smaller
        self._scene = mujoco.MjvScene(self._render_model, maxgeom=max(1000, 2 * model.ngeom))
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        self._cams: dict[str, mujoco.MjvCamera] = {}
        for name in (left, right):
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
            cam.fixedcamid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
            self._cams[name] = cam
        #: per camera: the static geoms' (rgb, depth), bottom row first as GL reads them
        self._background: dict[str, tuple[NDArray[np.uint8], NDArray[np.float32]]] = {}
        self._rgb = np.empty((self.height, self.width, 3), dtype=np.uint8)
        self._depth = np.empty((self.height, self.width), dtype=np.float32)
        self._next_frame = 0

    def _draw(
        self, data: mujoco.MjData, camera: str, option: mujoco.MjvOption, skybox: bool
    ) -> None:
        """Render ``camera``'s view of the geoms ``option`` shows into ``_rgb``/``_depth``
        (bottom row first)."""
        mujoco.mjv_updateScene(
            self._render_model,
            data,
            option,
            None,
            self._cams[camera],
            mujoco.mjtCatBit.mjCAT_ALL.value,
            self._scene,
        )
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = int(skybox)
        mujoco.mjr_render(self._rect, self._scene, self._con)
        mujoco.mjr_readPixels(self._rgb, self._depth, self._rect, self._con)

    def _image(self, data: mujoco.MjData, camera: str) -> NDArray[np.uint8]:
        self._gl.make_current()
        if not self.caches_static:
            self._draw(data, camera, self._opt_all, skybox=True)
            return np.flipud(self._rgb).copy()
        if camera not in self._background:
            self._draw(data, camera, self._opt_static, skybox=True)
            self._background[camera] = (self._rgb.copy(), self._depth.copy())
        bg_rgb, bg_depth = self._background[camera]
        self._draw(data, camera, self._opt_moving, skybox=False)
        # MuJoCo draws with GL_LEQUAL in geom order, the world's geoms first: a moving
        # fragment wins a tie, where it was drawn at all (the cleared depth is 1)
        drawn = np.flatnonzero((self._depth <= bg_depth) & (self._depth < 1.0))
        out = bg_rgb.copy()
        out.reshape(-1, 3)[drawn] = self._rgb.reshape(-1, 3)[drawn]
        return np.flipud(out).copy()

    def render(self, data: mujoco.MjData) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
        """``(left, right)`` RGB images, each ``(height, width, 3)`` uint8."""
        return self._image(data, self.left), self._image(data, self.right)

    def frame_due(self, time: float) -> bool:
        """True when a camera frame is due at simulated ``time`` (frames at k / rate)."""
        return time >= self._next_frame / self.rate_hz - 1e-9

    def render_if_due(
        self, data: mujoco.MjData
    ) -> tuple[NDArray[np.uint8], NDArray[np.uint8]] | None:
        """Render if a frame is due at ``data.time`` (then advance to the next frame time)."""
        if not self.frame_due(data.time):
            return None
        self._next_frame = int(np.floor(data.time * self.rate_hz + 1e-9)) + 1
        return self.render(data)

    def reset(self) -> None:
        """Start the frame clock again at time 0."""
        self._next_frame = 0

    def calibration(self, data: mujoco.MjData | None = None) -> cameras.StereoCalibration:
        """The pair's pinhole models (ROS conventions); the cameras are fixed in the world."""
        if data is None:
            data = mujoco.MjData(self.model)
            mujoco.mj_kinematics(self.model, data)
            mujoco.mj_camlight(self.model, data)
        calib = cameras.StereoCalibration(
            cameras.from_mujoco(self.model, data, self.left, self.width, self.height),
            cameras.from_mujoco(self.model, data, self.right, self.width, self.height),
        )
        cameras.check_rectified(calib)
        return calib

    def close(self) -> None:
        """Free the rendering context."""
        self._con.free()
        self._gl.free()


def _geom_option(groups: set[int]) -> mujoco.MjvOption:
    opt = mujoco.MjvOption()
    for g in range(len(opt.geomgroup)):
        opt.geomgroup[g] = int(g in groups)
    return opt


def _static_layers_separate(model: mujoco.MjModel) -> bool:
    """True when no geom's colour depends on another geom or on the robot's motion: no
    shadows, no reflective materials, no transparent geoms, every light fixed in the world."""
    visible = model.geom_group < 3
    alpha = model.geom_rgba[:, 3].copy()
    has_mat = model.geom_matid >= 0
    alpha[has_mat] = np.minimum(alpha[has_mat], model.mat_rgba[model.geom_matid[has_mat], 3])
    return bool(
        not np.any(model.light_castshadow)
        and not np.any(model.mat_reflectance > 0)
        and np.all(alpha[visible] >= 1.0)
        and np.all(model.body_weldid[model.light_bodyid] == 0)
    )
