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
"""

from __future__ import annotations

import copy
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from robot_sim_bridge import cameras

FloatArray = NDArray[np.float64]

PACKAGE_DIR = Path(__file__).resolve().parent
MODELS_DIR = PACKAGE_DIR / "models"
CONFIG_FILE = PACKAGE_DIR / "config" / "sim_node.yaml"

#: Scene name -> model file in :data:`MODELS_DIR`.
SCENES: dict[str, str] = {"cartpole": "cbi_cartpole.xml", "basketball": "cbi_basketball.xml"}

CONTROL_PERIOD = 0.002  # s, docs/CONVENTIONS.md

JOINT_NAMES: tuple[str, ...] = (
    "torso_yaw",
    "l_shoulder_pitch",
    "l_shoulder_roll",
    "l_shoulder_yaw",
    "l_elbow",
    "l_wrist_yaw",
    "l_wrist_pitch",
    "l_wrist_roll",
    "r_shoulder_pitch",
    "r_shoulder_roll",
    "r_shoulder_yaw",
    "r_elbow",
    "r_wrist_yaw",
    "r_wrist_pitch",
    "r_wrist_roll",
)
NJ = len(JOINT_NAMES)
CARTPOLE_JOINTS: tuple[str, ...] = JOINT_NAMES[:5]
BASKETBALL_JOINTS: tuple[str, ...] = JOINT_NAMES[8:]

#: Home posture (rad), in :data:`JOINT_NAMES` order. Left arm: PS Move upright in front of the
#: body. Right arm: cup level (tilted 11 deg back), its seat at about (0.12, 0.32, 1.06) m.
HOME_POSTURE: FloatArray = np.array(
    [0.0, 0.3, 0.1, 0.0, 1.3, 0.0, 0.0, 0.0, 0.18, -0.19, -0.12, 0.97, -1.33, 0.63, 0.0]
)

#: Joint speed limits (rad/s) used to judge trajectories (not enforced by the physics).
VELOCITY_LIMITS: FloatArray = np.array(
    [3.0, 8.0, 8.0, 8.0, 10.0, 12.0, 12.0, 12.0, 8.0, 8.0, 8.0, 10.0, 12.0, 12.0, 12.0]
)

#: Index of the pitch component in :meth:`CBiSimBatch.psmove_angular_velocity`. The PS Move
#: frame: x along the long axis towards the sphere, z out of the button face, y = z cross x;
#: pitch is the rotation about y. At the home posture y points along world -x, so elbow or
#: shoulder flexion of the left arm gives a negative pitch rate.
PSMOVE_PITCH_AXIS = 1

_GYRO_SENSOR = "psmove_gyro"
_BALL_BODY = "ball"
_CUP_SEAT_SITE = "r_cup_seat"
_STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION


class RenderingUnavailable(RuntimeError):
    """No OpenGL backend could create an off-screen renderer (what to install is in the
    message)."""


class ModelFileError(ValueError):
    """A model file is missing, unreadable, malformed or lacks what the simulator needs."""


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


def model_path(scene: str = "cartpole", model_file: str | Path = "") -> Path:
    """The model file to load: ``model_file`` if given (relative paths are looked up in
    :data:`MODELS_DIR` first), else the scene's default file."""
    if scene not in SCENES:
        raise ValueError(f"scene: expected one of {sorted(SCENES)}, got {scene!r}")
    if not str(model_file):
        return MODELS_DIR / SCENES[scene]
    p = Path(model_file)
    if not p.is_absolute() and not p.exists() and (MODELS_DIR / p).exists():
        return MODELS_DIR / p
    return p


def load_model(path: str | Path) -> mujoco.MjModel:
    """Compile an MJCF file and check it has the 15 joints/actuators and the PS Move gyro.

    Raises :class:`ModelFileError` naming the path and what was wrong.
    """
    p = Path(path)
    if not p.is_file():
        raise ModelFileError(
            f"model_file: expected an existing MJCF file, got {str(p)!r} (not found)"
        )
    try:
        model = mujoco.MjModel.from_xml_path(str(p))
    except Exception as exc:  # mujoco raises ValueError with the parser's message
        raise ModelFileError(
            f"model_file: expected a valid MJCF model, got {str(p)!r}: {exc}"
        ) from exc
    for kind, obj in (
        ("joint", mujoco.mjtObj.mjOBJ_JOINT),
        ("actuator", mujoco.mjtObj.mjOBJ_ACTUATOR),
    ):
        missing = [n for n in JOINT_NAMES if mujoco.mj_name2id(model, obj, n) < 0]
        if missing:
            raise ModelFileError(
                f"model_file: expected a {kind} for each of JOINT_NAMES in {str(p)!r}, "
                f"missing {missing}"
            )
    for i, name in enumerate(JOINT_NAMES):
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        aid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
        if (
            model.jnt_qposadr[jid] != i
            or model.jnt_dofadr[jid] != i
            or aid != i
            or model.actuator_trnid[i, 0] != jid
        ):
            raise ModelFileError(
                f"model_file: expected joint and actuator {name!r} at index {i} in {str(p)!r}"
                " (robot bodies first, joints and actuators in JOINT_NAMES order)"
            )
    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, _GYRO_SENSOR) < 0:
        raise ModelFileError(f"model_file: expected a gyro sensor {_GYRO_SENSOR!r} in {str(p)!r}")
    steps = CONTROL_PERIOD / model.opt.timestep
    if abs(steps - round(steps)) > 1e-9 or round(steps) < 1:
        raise ModelFileError(
            f"model_file: expected a timestep dividing {CONTROL_PERIOD} s, "
            f"got {model.opt.timestep} in {str(p)!r}"
        )
    return model


def load_params(path: str | Path = CONFIG_FILE, node: str = "sim_node") -> dict[str, Any]:
    """The ``ros__parameters`` of ``node`` in a ROS params file (default: config/sim_node.yaml)."""
    import yaml

    with open(path, encoding="utf-8") as f:
        doc = yaml.safe_load(f)
    try:
        params = doc[node]["ros__parameters"]
    except (KeyError, TypeError) as exc:
        raise ValueError(
            f"path: expected a params file with '{node}: ros__parameters:', got {str(path)!r}"
        ) from exc
    return dict(params)


def _as_gains(value: Sequence[float] | None, default: FloatArray, name: str) -> FloatArray:
    if value is None:
        return default.copy()
    g = np.asarray(value, dtype=float).reshape(-1)
    if g.shape != (NJ,) or not np.all(np.isfinite(g)) or np.any(g <= 0):
        raise ValueError(
            f"{name}: expected {NJ} positive finite gains, got {list(np.ravel(value))}"
        )
    return g


def joint_indices(joints: Sequence[str] | None) -> NDArray[np.intp]:
    """Indices into :data:`JOINT_NAMES` of ``joints`` (all 15 if None)."""
    if joints is None:
        return np.arange(NJ)
    idx = []
    for j in joints:
        if j not in JOINT_NAMES:
            raise ValueError(f"joints: expected names from JOINT_NAMES, got {j!r}")
        idx.append(JOINT_NAMES.index(j))
    if len(set(idx)) != len(idx):
        raise ValueError(f"joints: expected distinct names, got {list(joints)}")
    return np.asarray(idx, dtype=np.intp)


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
            m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, _GYRO_SENSOR)]
        )
        ball = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, _BALL_BODY)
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
            seat = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, _CUP_SEAT_SITE)
            if seat < 0:
                raise ModelFileError(
                    f"model_file: expected a site {_CUP_SEAT_SITE!r} in {self.path}"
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


# ---------------------------------------------------------------------- basketball motions
BASKETBALL_DURATION = 0.5  # s (250 control steps)
_R_HOME = HOME_POSTURE[8:]
_ELBOW = BASKETBALL_JOINTS.index("r_elbow")


def nominal_basketball_trajectory(t: float) -> tuple[FloatArray, FloatArray]:
    """The paper's "simple nominal trajectory ... that slowly extended" the elbow.

    ``(q_des, qd_des)`` for the 7 right-arm joints (BASKETBALL_JOINTS) at time ``t`` (s): the
    other joints stay at home, the elbow extends by 0.3 rad with a constant 0.6 rad/s over
    0.5 s (then holds). It does not throw the ball.
    """
    q = _R_HOME.copy()
    qd = np.zeros(7)
    rate = 0.6
    tc = min(max(t, 0.0), BASKETBALL_DURATION)
    q[_ELBOW] -= rate * tc
    if 0.0 <= t < BASKETBALL_DURATION:
        qd[_ELBOW] = -rate
    return q, qd


def smooth_step(s: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Minimum-jerk step ``10 s^3 - 15 s^4 + 6 s^5`` on [0, 1] and its derivative d/ds."""
    x = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
    inside = (np.asarray(s) > 0.0) & (np.asarray(s) < 1.0)
    y = x**3 * (10.0 - 15.0 * x + 6.0 * x**2)
    dy = np.where(inside, 30.0 * x**2 * (1.0 - x) ** 2, 0.0)
    return y, dy


def throw_trajectory(
    t: float, delta: ArrayLike, start: ArrayLike, duration: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Right-arm throw: joint j moves from home by ``delta[j]`` (rad) along a minimum-jerk
    step starting at ``start[j]`` and lasting ``duration[j]`` (s). Returns (q_des, qd_des) (7,)."""
    dl = np.asarray(delta, dtype=float)
    t0 = np.asarray(start, dtype=float)
    T = np.asarray(duration, dtype=float)
    y, dy = smooth_step((t - t0) / T)
    return _R_HOME + dl * y, dl * dy / T
