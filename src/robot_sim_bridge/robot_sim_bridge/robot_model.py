"""The CB-i model as the simulator sees it: joint layout, postures, scenes, loading an MJCF file.

No rclpy and no simulation state here: the names and numbers every user of the robot shares
(docs/CONVENTIONS.md, docs/robot_model.md), the model files of the scenes, the check that a
model file has what :class:`robot_sim_bridge.sim.CBiSimBatch` needs, and the node's params
file. :mod:`robot_sim_bridge.sim` re-exports all of it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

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

#: The joint speed (rad/s) sim_node refuses beyond in any command or trajectory (its
#: ``ros.max_velocity`` default) and the URDF states as every joint's ``velocity`` limit: one
#: figure for both, so that a driver written from the URDF enforces what the simulator does.
MAX_VELOCITY = 20.0

#: Joint speed limits (rad/s) used to judge trajectories (not enforced by the physics).
VELOCITY_LIMITS: FloatArray = np.array(
    [3.0, 8.0, 8.0, 8.0, 10.0, 12.0, 12.0, 12.0, 8.0, 8.0, 8.0, 10.0, 12.0, 12.0, 12.0]
)

#: Index of the pitch component in :meth:`CBiSimBatch.psmove_angular_velocity`. The PS Move
#: frame: x along the long axis towards the sphere, z out of the button face, y = z cross x;
#: pitch is the rotation about y. At the home posture y points along world -x, so elbow or
#: shoulder flexion of the left arm gives a negative pitch rate.
PSMOVE_PITCH_AXIS = 1


#: names of the model elements the simulator looks up
GYRO_SENSOR = "psmove_gyro"
BALL_BODY = "ball"
CUP_SEAT_SITE = "r_cup_seat"


class ModelFileError(ValueError):
    """A model file is missing, unreadable, malformed or lacks what the simulator needs."""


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
    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, GYRO_SENSOR) < 0:
        raise ModelFileError(f"model_file: expected a gyro sensor {GYRO_SENSOR!r} in {str(p)!r}")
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
