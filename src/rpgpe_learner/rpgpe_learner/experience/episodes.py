"""In-process transport -> episode bags: the same topics and types the ROS nodes publish.

One bag per trial under ``run_dir/episodes`` (``store.episode_path``), written from the
per-step arrays a batched in-process run logged (``CartPoleInProcess.last_log``,
``BasketballInProcess.last_log``), followed by the trial record on ``/rpgpe/trials``.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rpgpe_learner.experience import mcap_writer as mw
from rpgpe_learner.experience import messages, store, writer
from rpgpe_learner.experience.trial_record import TrialRecord

FloatArray = NDArray[np.float64]

CARTPOLE_TOPICS = {
    t: messages.TOPIC_TYPES[t]
    for t in ("/clock", "/joint_states", "/joint_commands", "/psmove/imu", "/cartpole/joint_states")
}
BASKETBALL_TOPICS = {
    t: messages.TOPIC_TYPES[t]
    for t in (
        "/clock",
        "/joint_states",
        "/joint_commands",
        "/stereo/left/image_raw",
        "/stereo/left/camera_info",
        "/stereo/right/image_raw",
        "/stereo/right/camera_info",
        "/stereo/left/pose",
        "/ball/position",
        "/ball/crossing",
        "/sim/trial_done",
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
    clock: store.EpisodeClock | None = None,
) -> list[Path]:
    """Write one bag per trial of this iteration; returns their paths.

    ``trials`` (default all) are the trial indices that ran; row ``j`` of the backend's log
    belongs to trial ``trials[j]``. ``clock``: the run's (default: every episode from 0).
    """
    clock = clock or store.EpisodeClock()
    records = trial_records(iteration, params, mean, std, batch)
    ran = list(range(params.shape[0])) if trials is None else [int(i) for i in trials]
    paths = []
    for row, i in enumerate(ran):
        path = store.episode_path(run_dir, iteration, i)
        start = clock.start_ns(iteration, i)
        if task_name == "cartpole":
            _write_cartpole(path, backend, row, records[i], start)
        else:
            _write_basketball(path, backend, row, records[i], start)
        paths.append(path)
    return paths


#: stamp marker of the layout templates (sec fits an int32)
_T_MARK = 1_234_567_890_987_654_321


def _marker(n: int, field: int) -> FloatArray:
    """``n`` doubles whose bytes occur nowhere else in a template (one set per field)."""
    return np.asarray(
        (np.arange(1, n + 1) + 1000.0 * field) * 1.2345678901234567e-200, dtype=np.float64
    )


def _cdr(msg: Any) -> bytes:
    return bytes(messages.TYPESTORE.serialize_cdr(msg, msg.__msgtype__))


@lru_cache(maxsize=8)
def cartpole_layouts(joints: tuple[str, ...], task_joints: tuple[str, ...]) -> dict[str, Any]:
    """:class:`~rpgpe_learner.experience.mcap_writer.FixedLayout` of each per-step cart-pole
    topic."""
    ts = mw.stamps(np.array([_T_MARK]))[0].tobytes()
    n, m = len(joints), len(task_joints)
    P, V, E = (_marker(n, k) for k in range(3))
    Q, QD = _marker(m, 3), _marker(m, 4)
    CP, CV, CE = (_marker(2, k) for k in range(5, 8))
    W = _marker(3, 8)
    js = messages.joint_state(_T_MARK, joints, P, V, E)
    traj = messages.joint_trajectory(_T_MARK, task_joints, Q, QD, 0)
    cart = messages.joint_state(_T_MARK, CARTPOLE_JOINT_NAMES, CP, CV, CE)
    return {
        "/clock": mw.FixedLayout(_cdr(messages.clock(_T_MARK)), {"stamp": ts}),
        "/joint_states": mw.FixedLayout(
            _cdr(js), {"stamp": ts, "p": P.tobytes(), "v": V.tobytes(), "e": E.tobytes()}
        ),
        "/joint_commands": mw.FixedLayout(
            _cdr(traj), {"stamp": ts, "p": Q.tobytes(), "v": QD.tobytes()}
        ),
        "/psmove/imu": mw.FixedLayout(
            _cdr(messages.imu(_T_MARK, W)), {"stamp": ts, "w": W.tobytes()}
        ),
        "/cartpole/joint_states": mw.FixedLayout(
            _cdr(cart), {"stamp": ts, "p": CP.tobytes(), "v": CV.tobytes(), "e": CE.tobytes()}
        ),
    }


def _write_cartpole(path: Path, backend: Any, i: int, record: TrialRecord, start: int) -> None:
    """One cart-pole episode: the per-step topics as whole blocks (the same messages, stamps
    and order as one ``write`` per message, see ``tests/test_recording.py``)."""
    from robot_sim_bridge.sim import JOINT_NAMES

    log = backend.last_log
    task = backend.task
    dt = task.dt
    joints = list(JOINT_NAMES)
    steps = task.steps
    lay = cartpole_layouts(tuple(joints), tuple(task.joints))
    t_k = np.rint(np.arange(steps) * dt * 1e9).astype(np.int64)  # == _ns(k * dt)
    t_next = np.rint(np.arange(1, steps + 1) * dt * 1e9).astype(np.int64)
    st = mw.stamps(t_next)
    c = log["cartpole"][:, i]
    force = np.zeros((steps, 2))
    force[:, 0] = log["force"][:, i]
    with writer.EpisodeWriter(path, topics=CARTPOLE_TOPICS, start_ns=start) as bag:
        q0, qd0, c0 = log["initial_q"][i], log["initial_qd"][i], log["initial_cartpole"][i]
        bag.write("/clock", 0, messages.clock(0))
        bag.write(
            "/joint_states", 0, messages.joint_state(0, joints, q0, qd0, np.zeros(len(joints)))
        )
        bag.write(
            "/cartpole/joint_states",
            0,
            messages.joint_state(0, CARTPOLE_JOINT_NAMES, c0[[0, 2]], c0[[1, 3]], [0.0, 0.0]),
        )
        # blocks in the order one step wrote them: ties at t_{k+1} keep clock, joint states,
        # imu, cart-pole, then the next step's command
        bag.write_rows("/clock", t_next, lay["/clock"].rows(steps, stamp=st))
        bag.write_rows(
            "/joint_states",
            t_next,
            lay["/joint_states"].rows(
                steps,
                stamp=st,
                p=_f64(log["q"][:, i]),
                v=_f64(log["qd"][:, i]),
                e=_f64(log["tau"][:, i]),
            ),
        )
        bag.write_rows(
            "/psmove/imu",
            t_next,
            lay["/psmove/imu"].rows(steps, stamp=st, w=_f64(log["gyro"][:, i])),
        )
        bag.write_rows(
            "/cartpole/joint_states",
            t_next,
            lay["/cartpole/joint_states"].rows(
                steps, stamp=st, p=_f64(c[:, [0, 2]]), v=_f64(c[:, [1, 3]]), e=force
            ),
        )
        bag.write_rows(
            "/joint_commands",
            t_k,
            lay["/joint_commands"].rows(
                steps,
                stamp=mw.stamps(t_k),
                p=_f64(log["q_des"][:, i]),
                v=_f64(log["qd_des"][:, i]),
            ),
        )
        bag.write_trial_record(_ns(steps * dt), record)


def _f64(a: Any) -> FloatArray:
    return np.ascontiguousarray(a, dtype=np.float64)


def _write_basketball(path: Path, backend: Any, i: int, record: TrialRecord, start: int) -> None:
    from robot_sim_bridge.cameras import rotation_to_quaternion

    log = backend.last_log
    task = backend.task
    plan = log["plan"]
    calib = backend.calibration
    P_l, P_r = calib.projection_matrices()
    T = calib.T_world_left()
    with writer.EpisodeWriter(path, topics=BASKETBALL_TOPICS, start_ns=start) as bag:
        # the left camera's pose (latched by sim_node; the tracker needs it on replay)
        bag.write(
            "/stereo/left/pose",
            0,
            messages.pose_stamped(0, T[:3, 3], rotation_to_quaternion(T[:3, :3])),
        )
        tfs = [_ns(t + task.dt) for t in plan.times]
        bag.write(
            "/joint_commands",
            0,
            messages.joint_trajectory(0, task.joints, plan.positions[i], plan.velocities[i], tfs),
        )
        # the arm's measured joint angles at every control step of the throw (the
        # in-process run logs positions of the task's joints only)
        q = log["q"][i]
        for k in range(q.shape[0]):
            t_k = _ns(k * task.dt)
            bag.write("/joint_states", t_k, messages.joint_state(t_k, task.joints, q[k]))
        t_end = 0
        for t, left, right, xyz in log["frames"][i]:
            tn = _ns(t)
            t_end = tn
            bag.write("/clock", tn, messages.clock(tn))
            for side, img, P in (("left", left, P_l), ("right", right, P_r)):
                frame = f"stereo_{side}_optical"
                bag.write(
                    f"/stereo/{side}/image_raw", tn, messages.image_rgb8(tn, img, frame_id=frame)
                )
                bag.write(
                    f"/stereo/{side}/camera_info",
                    tn,
                    messages.camera_info(
                        tn, calib.left.K, P, calib.left.width, calib.left.height, frame_id=frame
                    ),
                )
            if xyz is not None:
                bag.write("/ball/position", tn, messages.point_stamped(tn, xyz))
        c = log["crossings"][i]
        if np.all(np.isfinite(c)):
            tc = _ns(float(c[2]))
            bag.write(
                "/ball/crossing", tc, messages.point_stamped(tc, [c[0], c[1], task.plane_height])
            )
        # the end of the flight, as sim_node announces it (what a replayed tracker_node
        # extrapolates its crossing on)
        t_done = _ns(float(log["end_time"][i]))
        bag.write("/sim/trial_done", t_done, messages.header(t_done, str(log["end_reason"][i])))
        bag.write_trial_record(max(t_end, t_done), record)
