"""MuJoCo simulation of CB-i's upper body with the joint PD controller of Sugimoto et al. 2016.

No rclpy here: this module is used by the ROS node (one robot) and by the in-process runner
(a batch of robots, :class:`CBiSimBatch`).

* 15 joints (:data:`JOINT_NAMES`, docs/CONVENTIONS.md), one 2 ms control step per
  :meth:`CBiSimBatch.step`, physics substeps of ``model.opt.timestep`` (1 ms, implicitfast).
* PD of Table 2, ``tau = -K_P (q - q_des) - K_D (qd - qd_des)``, saturated at the torque
  limits. It runs inside MuJoCo: each joint has one ``general`` actuator with
  ``force = ctrl - kp q - kd qd`` and ``ctrl = kp q_des + kd qd_des`` (set here once per
  control step); MuJoCo evaluates the feedback at every physics substep, clamps it to the
  actuator ``forcerange`` and integrates the damping term implicitly (stable at stiff gains).
* Every step is ``mj_step2`` followed by ``mj_step1``, so after :meth:`step` all
  position/velocity-dependent quantities (kinematics, the PS Move gyro) describe the current
  state; :meth:`torques` is the torque applied during the last physics substep.
* Basketball scene: the ball rests in the cupped right hand by contact only. Reset restores a
  stored, pre-settled MuJoCo integration state, so it is exact and cheap.

Everything is deterministic: a batch gives bit-identical results to a loop of single robots.

The model's constants and loading are in :mod:`robot_sim_bridge.robot_model`, the stereo
pair's rendering in :mod:`robot_sim_bridge.rendering`, the basketball arm motions in
:mod:`robot_sim_bridge.trajectories`; their names are importable from here too
(``from robot_sim_bridge import sim``, then ``sim.JOINT_NAMES``, ``sim.StereoRig``, ...).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from robot_sim_bridge.rendering import RenderingUnavailable, StereoRig
from robot_sim_bridge.robot_model import (
    BALL_BODY,
    BASKETBALL_JOINTS,
    CARTPOLE_JOINTS,
    CONFIG_FILE,
    CONTROL_PERIOD,
    CUP_SEAT_SITE,
    GYRO_SENSOR,
    HOME_POSTURE,
    JOINT_NAMES,
    MODELS_DIR,
    NJ,
    PACKAGE_DIR,
    PSMOVE_PITCH_AXIS,
    SCENES,
    VELOCITY_LIMITS,
    FloatArray,
    ModelFileError,
    joint_indices,
    load_model,
    load_params,
    model_path,
)
from robot_sim_bridge.trajectories import (
    BASKETBALL_DURATION,
    nominal_basketball_trajectory,
    smooth_step,
    throw_trajectory,
)

__all__ = [
    "BASKETBALL_DURATION",
    "BASKETBALL_JOINTS",
    "CARTPOLE_JOINTS",
    "CONFIG_FILE",
    "CONTROL_PERIOD",
    "HOME_POSTURE",
    "JOINT_NAMES",
    "MODELS_DIR",
    "NJ",
    "PACKAGE_DIR",
    "PSMOVE_PITCH_AXIS",
    "SCENES",
    "VELOCITY_LIMITS",
    "CBiSim",
    "CBiSimBatch",
    "CommandReport",
    "ModelFileError",
    "RenderingUnavailable",
    "StereoRig",
    "joint_indices",
    "load_model",
    "load_params",
    "model_path",
    "nominal_basketball_trajectory",
    "smooth_step",
    "throw_trajectory",
]

_STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION


@dataclass(frozen=True)
class CommandReport:
    """What :meth:`CBiSimBatch.command` did with one robot's targets.

    ``accepted`` is False when the targets contained NaN/inf: they were rejected and the robot
    holds its current posture (targets = current positions, zero velocities). ``clamped``
    lists the joints whose position target was outside the joint range and was clamped to it
    (their velocity target is then zeroed if it pointed further out).
    """

    accepted: bool
    clamped: tuple[str, ...]
    message: str

    @property
    def ok(self) -> bool:
        """True when the targets were taken as given (accepted and nothing clamped)."""
        return self.accepted and not self.clamped


def _as_gains(value: Sequence[float] | None, default: FloatArray, name: str) -> FloatArray:
    if value is None:
        return default.copy()
    g = np.asarray(value, dtype=float).reshape(-1)
    if g.shape != (NJ,) or not np.all(np.isfinite(g)) or np.any(g <= 0):
        raise ValueError(
            f"{name}: expected {NJ} positive finite gains, got {list(np.ravel(value))}"
        )
    return g


class CBiSimBatch:
    """N independent CB-i robots: N ``MjData`` of one ``MjModel``, array-valued interface.

    All arrays have a leading robot axis of length ``n``. Results are bit-identical to ``n``
    separate :class:`CBiSim` runs given the same inputs.

    Keyword arguments (same names as config/sim_node.yaml):
        scene: ``"cartpole"`` or ``"basketball"``.
        model_file: MJCF path; empty = the scene's default file.
        kp, kd: 15 PD gains (Nm/rad, Nm s/rad) in JOINT_NAMES order; None = the model's.
        settle_time: seconds the home posture is held at construction to let the arm sag under
            gravity and the ball come to rest; that state is stored and is what reset restores.
        camera_width, camera_height, camera_rate_hz: defaults for :meth:`stereo_rig`.
    """

    def __init__(
        self,
        n: int = 1,
        *,
        scene: str = "cartpole",
        model_file: str | Path = "",
        kp: Sequence[float] | None = None,
        kd: Sequence[float] | None = None,
        settle_time: float = 1.0,
        camera_width: int = 320,
        camera_height: int = 240,
        camera_rate_hz: float = 60.0,
    ) -> None:
        if int(n) != n or n < 1:
            raise ValueError(f"n: expected a positive number of robots, got {n}")
        if not (settle_time >= 0.0 and np.isfinite(settle_time)):
            raise ValueError(f"settle_time: expected a finite time >= 0 s, got {settle_time}")
        self.n = int(n)
        self.scene = scene
        self.path = model_path(scene, model_file)
        self.model = load_model(self.path)
        m = self.model
        self.kp = _as_gains(kp, -m.actuator_biasprm[:NJ, 1].copy(), "kp")
        self.kd = _as_gains(kd, -m.actuator_biasprm[:NJ, 2].copy(), "kd")
        m.actuator_biasprm[:NJ, 1] = -self.kp
        m.actuator_biasprm[:NJ, 2] = -self.kd
        self.substeps = round(CONTROL_PERIOD / m.opt.timestep)
        self.q_min = m.jnt_range[:NJ, 0].copy()
        self.q_max = m.jnt_range[:NJ, 1].copy()
        self.torque_limits = m.actuator_forcerange[:NJ, 1].copy()
        self.camera_width = int(camera_width)
        self.camera_height = int(camera_height)
        self.camera_rate_hz = float(camera_rate_hz)
        self._gyro_adr = int(
            m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, GYRO_SENSOR)]
        )
        ball = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, BALL_BODY)
        self.has_ball = ball >= 0
        if self.has_ball:
            jnt = int(m.body_jntadr[ball])
            if jnt < 0 or m.jnt_type[jnt] != mujoco.mjtJoint.mjJNT_FREE:
                raise ModelFileError(
                    f"model_file: expected the ball to have a free joint in {self.path}"
                )
            self._ball_qadr = int(m.jnt_qposadr[jnt])
            self._ball_vadr = int(m.jnt_dofadr[jnt])
        self._datas = [mujoco.MjData(m) for _ in range(self.n)]
        # views into each MjData (stable: MuJoCo never reallocates them); cheaper than
        # creating them at every access
        self._ctrl_v = [d.ctrl[:NJ] for d in self._datas]
        self._qpos_v = [d.qpos[:NJ] for d in self._datas]
        self._qvel_v = [d.qvel[:NJ] for d in self._datas]
        self._tau_v = [d.actuator_force[:NJ] for d in self._datas]
        a = self._gyro_adr
        self._gyro_v = [d.sensordata[a : a + 3] for d in self._datas]
        if self.has_ball:
            qa, va = self._ball_qadr, self._ball_vadr
            self._ballp_v = [d.qpos[qa : qa + 3] for d in self._datas]
            self._ballv_v = [d.qvel[va : va + 3] for d in self._datas]
        self._home_state, self._home_ctrl = self._settle(settle_time)
        self._q_des = np.zeros((self.n, NJ))
        self._qd_des = np.zeros((self.n, NJ))
        self._ctrl = np.zeros((self.n, NJ))
        self._ctrl_rows = list(self._ctrl)  # row views, reused by step()
        self._ok_reports = tuple(CommandReport(True, (), "ok") for _ in range(self.n))
        self._noise_std: FloatArray | None = None
        self._noise_rngs: list[np.random.Generator] = []
        self._selector_cache: dict[
            tuple[str, ...] | None,
            tuple[slice | NDArray[np.intp], FloatArray, FloatArray, FloatArray],
        ] = {}
        self.reset()

    # ------------------------------------------------------------------ set-up and reset
    def _settle(self, settle_time: float) -> tuple[FloatArray, FloatArray]:
        """Hold the home posture for ``settle_time`` (ball placed in the cup); return the state."""
        m, d = self.model, mujoco.MjData(self.model)
        d.qpos[:NJ] = HOME_POSTURE
        if self.has_ball:
            mujoco.mj_kinematics(m, d)
            seat = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, CUP_SEAT_SITE)
            if seat < 0:
                raise ModelFileError(
                    f"model_file: expected a site {CUP_SEAT_SITE!r} in {self.path}"
                )
            a = self._ball_qadr
            d.qpos[a : a + 3] = d.site_xpos[seat] + np.array([0.0, 0.0, 0.002])
            d.qpos[a + 3 : a + 7] = [1.0, 0.0, 0.0, 0.0]
        ctrl = self.kp * HOME_POSTURE  # qd_des = 0
        d.ctrl[:NJ] = ctrl
        mujoco.mj_step1(m, d)
        for _ in range(round(settle_time / m.opt.timestep)):
            mujoco.mj_step2(m, d)
            mujoco.mj_step1(m, d)
        d.time = 0.0
        mujoco.mj_step1(m, d)
        state = np.zeros(mujoco.mj_stateSize(m, _STATE_SPEC))
        mujoco.mj_getState(m, d, state, _STATE_SPEC)
        return state, ctrl

    def reset(self, robots: Sequence[int] | None = None) -> None:
        """Restore the stored home state (time 0, targets = home, zero desired velocity)."""
        ids = range(self.n) if robots is None else robots
        for i in ids:
            d = self._datas[i]
            mujoco.mj_setState(self.model, d, self._home_state, _STATE_SPEC)
            mujoco.mj_step1(self.model, d)
            self._q_des[i] = HOME_POSTURE
            self._qd_des[i] = 0.0
        self._update_ctrl()

    def displace(self, joints: Sequence[str], offsets: ArrayLike) -> None:
        """Start from a displaced posture: after :meth:`reset`, move ``joints`` (k names) of
        each robot by ``offsets`` (n, k) rad, and their PD targets with them (clipped to the
        joint ranges), so that the robot holds the displaced posture. Zero offsets leave the
        state as it was, bit for bit. For perturbed initial states (``rpgpe evaluate
        --perturb``)."""
        idx = joint_indices(tuple(joints))
        off = np.asarray(offsets, dtype=float)
        if off.shape != (self.n, len(idx)) or not np.all(np.isfinite(off)):
            raise ValueError(
                f"offsets: expected finite values of shape {(self.n, len(idx))}, got {off.shape}"
            )
        lo, hi = self.q_min[idx], self.q_max[idx]
        for i, d in enumerate(self._datas):
            d.qpos[idx] = np.clip(d.qpos[idx] + off[i], lo, hi)
            mujoco.mj_step1(self.model, d)
            self._q_des[i, idx] = np.clip(self._q_des[i, idx] + off[i], lo, hi)
        self._update_ctrl()

    # ------------------------------------------------------------------ control
    def command(
        self,
        q_des: ArrayLike,
        qd_des: ArrayLike | None = None,
        joints: Sequence[str] | None = None,
    ) -> tuple[CommandReport, ...]:
        """Set desired positions ``(n, k)`` and velocities ``(n, k)`` of ``joints`` (k names,
        default all 15); other joints keep their targets. Returns one report per robot."""
        sel, lo, hi, zeros = self._selector(joints)
        q = np.asarray(q_des, dtype=float)
        if q.shape != zeros.shape:
            raise ValueError(f"q_des: expected shape {zeros.shape}, got {q.shape}")
        if qd_des is None:
            qd = zeros
        else:
            qd = np.asarray(qd_des, dtype=float)
            if qd.shape != zeros.shape:
                raise ValueError(f"qd_des: expected shape {zeros.shape}, got {qd.shape}")
        # fast path: (q - lo)(hi - q) >= 0 inside the range; NaN/inf make it NaN or -inf
        if ((q - lo) * (hi - q)).min() >= 0.0 and math.isfinite(qd.sum()):
            self._q_des[:, sel] = q
            self._qd_des[:, sel] = qd
            self._update_ctrl()
            return self._ok_reports
        below, above = q < lo, q > hi
        q, qd = q.copy(), qd.copy()
        names_all = np.asarray(JOINT_NAMES)[sel]
        reports = []
        for i in range(self.n):
            bad = ~(np.isfinite(q[i]) & np.isfinite(qd[i]))
            if bad.any():
                self._q_des[i] = self._qpos_v[i]
                self._qd_des[i] = 0.0
                msg = f"rejected non-finite targets for {names_all[bad].tolist()}; holding posture"
                reports.append(CommandReport(False, (), msg))
                continue
            clamped = below[i] | above[i]
            if clamped.any():
                q[i] = np.clip(q[i], lo, hi)
                out = (below[i] & (qd[i] < 0)) | (above[i] & (qd[i] > 0))
                qd[i] = np.where(out, 0.0, qd[i])
            self._q_des[i, sel] = q[i]
            self._qd_des[i, sel] = qd[i]
            names = tuple(names_all[clamped].tolist())
            msg = f"clamped to the joint range: {list(names)}" if names else "ok"
            reports.append(CommandReport(True, names, msg))
        self._update_ctrl()
        return tuple(reports)

    def _selector(
        self, joints: Sequence[str] | None
    ) -> tuple[slice | NDArray[np.intp], FloatArray, FloatArray, FloatArray]:
        """(columns, q_min, q_max, zeros (n, k)) for ``joints``, cached per tuple of names."""
        key = None if joints is None else tuple(joints)
        hit = self._selector_cache.get(key)
        if hit is None:
            idx = joint_indices(key)
            sel: slice | NDArray[np.intp] = idx
            if np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
                sel = slice(int(idx[0]), int(idx[0]) + len(idx))  # basic indexing is faster
            hit = (sel, self.q_min[idx], self.q_max[idx], np.zeros((self.n, len(idx))))
            hit[3].flags.writeable = False
            self._selector_cache[key] = hit
        return hit

    def _update_ctrl(self) -> None:
        # ctrl = kp q_des + kd qd_des, so that the actuator force is Table 2's PD
        np.multiply(self.kp, self._q_des, out=self._ctrl)
        self._ctrl += self.kd * self._qd_des

    def set_torque_noise(self, fraction: float, seeds: Sequence[int] | None = None) -> None:
        """Execution noise, off by default: from the next :meth:`step` on, every joint gets
        a torque disturbance ``N(0, (fraction * torque limit)^2)``, drawn afresh each control
        step and held over its physics substeps, from one generator per robot
        (``default_rng(seeds[i])``), so runs stay reproducible.  ``fraction = 0`` turns it off.

        The simulated robot is otherwise exact; this stands in for the "uncertainty of the
        real system" behind the spread of the paper's Fig. 11.
        """
        if not (math.isfinite(fraction) and fraction >= 0.0):
            raise ValueError(f"fraction: expected a finite number >= 0, got {fraction!r}")
        if fraction == 0.0:
            self._noise_std, self._noise_rngs = None, []
            for d in self._datas:
                d.qfrc_applied[:NJ] = 0.0
            return
        ids = list(range(self.n)) if seeds is None else [int(x) for x in seeds]
        if len(ids) != self.n:
            raise ValueError(f"seeds: expected {self.n} seeds (one per robot), got {len(ids)}")
        self._noise_std = fraction * self.torque_limits
        self._noise_rngs = [np.random.default_rng(x) for x in ids]

    def step(self, nsteps: int = 1) -> None:
        """Advance all robots by ``nsteps`` control steps of 2 ms with the current targets."""
        m, k = self.model, nsteps * self.substeps
        step1, step2 = mujoco.mj_step1, mujoco.mj_step2
        if self._noise_std is not None:
            for _ in range(nsteps):
                for d, cv, row, rng in zip(
                    self._datas, self._ctrl_v, self._ctrl_rows, self._noise_rngs, strict=True
                ):
                    cv[:] = row
                    d.qfrc_applied[:NJ] = rng.normal(0.0, self._noise_std)
                    for _ in range(self.substeps):
                        step2(m, d)
                        step1(m, d)
            return
        if k == 1:  # the common case, kept free of Python overhead
            for cv, row, d in zip(self._ctrl_v, self._ctrl_rows, self._datas, strict=True):
                cv[:] = row
                step2(m, d)
                step1(m, d)
            return
        for cv, row, d in zip(self._ctrl_v, self._ctrl_rows, self._datas, strict=True):
            cv[:] = row
            for _ in range(k):
                step2(m, d)
                step1(m, d)

    # ------------------------------------------------------------------ state
    @property
    def time(self) -> FloatArray:
        """Simulated time of each robot (s), shape (n,)."""
        return np.array([d.time for d in self._datas])

    def targets(self) -> tuple[FloatArray, FloatArray]:
        """The current ``(q_des, qd_des)``, each (n, 15)."""
        return self._q_des.copy(), self._qd_des.copy()

    def qpos(self) -> FloatArray:
        """Joint positions (rad), (n, 15)."""
        return np.array(self._qpos_v)

    def qvel(self) -> FloatArray:
        """Joint velocities (rad/s), (n, 15)."""
        return np.array(self._qvel_v)

    def torques(self) -> FloatArray:
        """PD torques applied during the last physics substep (Nm, saturated), (n, 15)."""
        return np.array(self._tau_v)

    def psmove_angular_velocity(self) -> FloatArray:
        """PS Move gyro (rad/s) in the controller frame (x long axis, y pitch axis), (n, 3)."""
        return np.array(self._gyro_v)

    def _need_ball(self) -> None:
        if not self.has_ball:
            raise ValueError(
                f"scene: expected a scene with a ball for ball accessors, got {self.scene!r}"
            )

    def ball_position(self) -> FloatArray:
        """Ground-truth ball centre in the world (m), (n, 3). Tests/diagnostics only."""
        self._need_ball()
        return np.array(self._ballp_v)

    def ball_velocity(self) -> FloatArray:
        """Ground-truth linear velocity of the ball centre in the world (m/s), (n, 3)."""
        self._need_ball()
        return np.array(self._ballv_v)

    def data(self, i: int = 0) -> mujoco.MjData:
        """The ``MjData`` of robot ``i`` (for rendering; treat as read-only)."""
        return self._datas[i]

    def stereo_rig(self, **overrides: Any) -> StereoRig:
        """A :class:`StereoRig` for this model with this simulator's camera parameters."""
        kw: dict[str, Any] = {
            "camera_width": self.camera_width,
            "camera_height": self.camera_height,
            "camera_rate_hz": self.camera_rate_hz,
        }
        kw.update(overrides)
        return StereoRig(self.model, **kw)


class CBiSim:
    """One CB-i robot: the single-robot view of :class:`CBiSimBatch` (1-D arrays).

    Takes the same keyword arguments as :class:`CBiSimBatch` (without ``n``).
    """

    def __init__(self, **kwargs: Any) -> None:
        self.batch = CBiSimBatch(1, **kwargs)
        self.model = self.batch.model
        self.path = self.batch.path

    @property
    def kp(self) -> FloatArray:
        """Position gains (Nm/rad), (15,)."""
        return self.batch.kp

    @property
    def kd(self) -> FloatArray:
        """Velocity gains (Nm s/rad), (15,)."""
        return self.batch.kd

    @property
    def data(self) -> mujoco.MjData:
        """The robot's ``MjData`` (treat as read-only)."""
        return self.batch.data(0)

    @property
    def time(self) -> float:
        """Simulated time (s)."""
        return float(self.batch.data(0).time)

    def reset(self) -> None:
        """Restore the stored home state."""
        self.batch.reset()

    def command(
        self, q_des: ArrayLike, qd_des: ArrayLike | None = None, joints: Sequence[str] | None = None
    ) -> CommandReport:
        """Set desired positions/velocities ``(k,)`` of ``joints`` (default all 15)."""
        q = np.asarray(q_des, dtype=float)[None]
        qd = None if qd_des is None else np.asarray(qd_des, dtype=float)[None]
        return self.batch.command(q, qd, joints)[0]

    def step(self, nsteps: int = 1) -> None:
        """Advance ``nsteps`` control steps of 2 ms."""
        self.batch.step(nsteps)

    def targets(self) -> tuple[FloatArray, FloatArray]:
        """The current ``(q_des, qd_des)``, each (15,)."""
        q, qd = self.batch.targets()
        return q[0], qd[0]

    def qpos(self) -> FloatArray:
        """Joint positions (rad), (15,)."""
        return self.batch.qpos()[0]

    def qvel(self) -> FloatArray:
        """Joint velocities (rad/s), (15,)."""
        return self.batch.qvel()[0]

    def torques(self) -> FloatArray:
        """PD torques of the last physics substep (Nm), (15,)."""
        return self.batch.torques()[0]

    def psmove_angular_velocity(self) -> FloatArray:
        """PS Move gyro (rad/s) in the controller frame, (3,); pitch = index 1."""
        return self.batch.psmove_angular_velocity()[0]

    def ball_position(self) -> FloatArray:
        """Ground-truth ball centre (m), (3,)."""
        return self.batch.ball_position()[0]

    def ball_velocity(self) -> FloatArray:
        """Ground-truth ball velocity (m/s), (3,)."""
        return self.batch.ball_velocity()[0]

    def stereo_rig(self, **overrides: Any) -> StereoRig:
        """A :class:`StereoRig` for this robot's model."""
        return self.batch.stereo_rig(**overrides)
