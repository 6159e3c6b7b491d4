"""In-process transport -> episode bags: the same topics and types the ROS nodes publish.

One bag per trial under ``run_dir/episodes`` (``recording.episode_path``), written from the
per-step arrays a batched in-process run logged (``CartPoleInProcess.last_log``,
``BasketballInProcess.last_log``), followed by the trial record on ``/rpgpe/trials``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rpgpe_learner import recording as rec
from rpgpe_learner.trial_record import TrialRecord

FloatArray = NDArray[np.float64]

CARTPOLE_TOPICS = {
    t: rec.TOPIC_TYPES[t]
    for t in ("/clock", "/joint_states", "/joint_commands", "/psmove/imu", "/cartpole/joint_states")
}
BASKETBALL_TOPICS = {
    t: rec.TOPIC_TYPES[t]
    for t in (
        "/clock",
        "/joint_states",
        "/joint_commands",
        "/stereo/left/image_raw",
        "/stereo/left/camera_info",
        "/stereo/right/image_raw",
        "/stereo/right/camera_info",
        "/ball/position",
        "/ball/crossing",
    )
}
CARTPOLE_JOINT_NAMES = ("cart", "pole")


def _ns(t: float) -> int:
    return round(t * 1e9)


def trial_records(
    iteration: int, params: FloatArray, mean: FloatArray, std: FloatArray, batch: Any
) -> list[TrialRecord]:
    """The trial records of one iteration (the learner publishes these on /rpgpe/trials)."""
    out = []
    comp_names = sorted(batch.components)
    for i in range(params.shape[0]):
        comps = np.array([batch.components[c][i] for c in comp_names], dtype=float)
        out.append(
            TrialRecord(
                iteration=iteration,
                trial=i,
                valid=bool(batch.valid[i]),
                ret=float(batch.returns[i]),
                mean=mean,
                std=std,
                w=params[i],
                extras={"return_components": comps, "success": np.array([float(batch.success[i])])},
            )
        )
    return out


def record_batch(
    run_dir: Path,
    iteration: int,
    task_name: str,
    backend: Any,
    params: FloatArray,
    mean: FloatArray,
    std: FloatArray,
    batch: Any,
    trials: Any = None,
) -> list[Path]:
    """Write one bag per trial of this iteration; returns their paths.

    ``trials`` (default all) are the trial indices that ran; row ``j`` of the backend's log
    belongs to trial ``trials[j]``.
    """
    records = trial_records(iteration, params, mean, std, batch)
    ran = list(range(params.shape[0])) if trials is None else [int(i) for i in trials]
    paths = []
    for row, i in enumerate(ran):
        path = rec.episode_path(run_dir, iteration, i)
        if task_name == "cartpole":
            _write_cartpole(path, backend, row, records[i])
        else:
            _write_basketball(path, backend, row, records[i])
        paths.append(path)
    return paths


def _write_cartpole(path: Path, backend: Any, i: int, record: TrialRecord) -> None:
    from robot_sim_bridge.sim import JOINT_NAMES

    log = backend.last_log
    task = backend.task
    dt = task.dt
    joints = list(JOINT_NAMES)
    with rec.EpisodeWriter(path, topics=CARTPOLE_TOPICS) as bag:
        q0, qd0, c0 = log["initial_q"][i], log["initial_qd"][i], log["initial_cartpole"][i]
        bag.write("/clock", 0, rec.clock(0))
        bag.write("/joint_states", 0, rec.joint_state(0, joints, q0, qd0, np.zeros(len(joints))))
        bag.write(
            "/cartpole/joint_states",
            0,
            rec.joint_state(0, CARTPOLE_JOINT_NAMES, c0[[0, 2]], c0[[1, 3]], [0.0, 0.0]),
        )
        for k in range(task.steps):
            t_k, t_next = _ns(k * dt), _ns((k + 1) * dt)
            bag.write(
                "/joint_commands",
                t_k,
                rec.joint_trajectory(t_k, task.joints, log["q_des"][k, i], log["qd_des"][k, i], 0),
            )
            bag.write("/clock", t_next, rec.clock(t_next))
            bag.write(
                "/joint_states",
                t_next,
                rec.joint_state(t_next, joints, log["q"][k, i], log["qd"][k, i], log["tau"][k, i]),
            )
            bag.write("/psmove/imu", t_next, rec.imu(t_next, log["gyro"][k, i]))
            c = log["cartpole"][k, i]
            bag.write(
                "/cartpole/joint_states",
                t_next,
                rec.joint_state(
                    t_next, CARTPOLE_JOINT_NAMES, c[[0, 2]], c[[1, 3]], [log["force"][k, i], 0.0]
                ),
            )
        bag.write_trial_record(_ns(task.steps * dt), record)


def _write_basketball(path: Path, backend: Any, i: int, record: TrialRecord) -> None:
    log = backend.last_log
    task = backend.task
    plan = log["plan"]
    calib = backend.calibration
    P_l, P_r = calib.projection_matrices()
    with rec.EpisodeWriter(path, topics=BASKETBALL_TOPICS) as bag:
        tfs = [_ns(t + task.dt) for t in plan.times]
        bag.write(
            "/joint_commands",
            0,
            rec.joint_trajectory(0, task.joints, plan.positions[i], plan.velocities[i], tfs),
        )
        t_end = 0
        for t, left, right, xyz in log["frames"][i]:
            tn = _ns(t)
            t_end = tn
            bag.write("/clock", tn, rec.clock(tn))
            for side, img, P in (("left", left, P_l), ("right", right, P_r)):
                frame = f"stereo_{side}_optical"
                bag.write(f"/stereo/{side}/image_raw", tn, rec.image_rgb8(tn, img, frame_id=frame))
                bag.write(
                    f"/stereo/{side}/camera_info",
                    tn,
                    rec.camera_info(
                        tn, calib.left.K, P, calib.left.width, calib.left.height, frame_id=frame
                    ),
                )
            if xyz is not None:
                bag.write("/ball/position", tn, rec.point_stamped(tn, xyz))
        c = log["crossings"][i]
        if np.all(np.isfinite(c)):
            tc = _ns(float(c[2]))
            bag.write("/ball/crossing", tc, rec.point_stamped(tc, [c[0], c[1], task.plane_height]))
        bag.write_trial_record(t_end, record)
