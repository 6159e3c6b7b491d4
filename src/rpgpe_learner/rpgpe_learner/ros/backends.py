"""The ROS side of ``learner_node``: a
:class:`~rpgpe_learner.runtime.backends.TrialBackend` over topics.

One trial at a time (a batch of one), through the same episode code as the in-process
runtime (``learning.tasks.CartPoleEpisode`` with B = 1, ``learning.tasks.plan_basketball``),
so that for one seed both transports compute the same returns. The protocol is docs/ros_protocol.md:

cart-pole, lockstep (simulation)::

    sim/reset, cartpole/reset (std_srvs/Trigger) -> joint_states, cartpole/joint_states @ 0
    k = 0 .. K-1: have joint_states and cartpole/joint_states @ t_k
                  -> CartPoleEpisode.step -> joint_commands (one point) @ t_k

cart-pole, real time (hardware profile): the robot driver and the PS Move driver run on
their own clocks; every ``cartpole/joint_states`` (one 2 ms cart-pole step, driven by the
PS Move Imu) is one step k, taken with the newest ``joint_states``; commands are stamped
with the wall clock.

basketball: sim/reset, ball/reset -> the whole planned trajectory in one JointTrajectory ->
wait for ``ball/crossing`` (and ``sim/trial_done`` in simulation); the control cost uses the
measured ``joint_states`` of the throw (same formula as ``runtime.backends.BasketballInProcess``).

Watchdog: no awaited message within ``step_timeout`` seconds, or a change of any drop
counter (``sim/dropped``, ``cartpole/dropped``, ``ball/dropped``) during the trial, makes
the trial invalid (``valid = False``, return NaN): it does not enter the database.

Recording: every message of a trial arrives on ``raw=True`` subscriptions (CDR bytes, bag
time = the message's header stamp, as in the in-process bags) and is written, after the
trial, into one episode bag at ``experience.store.episode_path`` with the trial record; the
record is also published on ``/rpgpe/trials``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rpgpe_learner.experience import messages as experience_messages
from rpgpe_learner.experience import store, writer
from rpgpe_learner.experience.episodes import BASKETBALL_TOPICS, CARTPOLE_TOPICS
from rpgpe_learner.experience.trial_record import TrialRecord
from rpgpe_learner.learning.tasks import (
    BasketballTask,
    CartPoleEpisode,
    CartPoleTask,
    basketball_terminal_reward,
    control_cost,
    plan_basketball,
)
from rpgpe_learner.learning.trials import Explorer, TrialBatch
from rpgpe_learner.ros.link import HEARTBEAT_LEASE, MODES, NS, RosLink, TrialStalled

FloatArray = NDArray[np.float64]


def set_stamp(stamp: Any, t_ns: int) -> None:
    stamp.sec, stamp.nanosec = divmod(int(t_ns), NS)


def to_ns(stamp: Any) -> int:
    return int(stamp.sec) * NS + int(stamp.nanosec)


def homing_command(q: FloatArray, speed: float) -> tuple[Any, float]:
    """The homing trajectory from the posture ``q`` (every joint, ``JOINT_NAMES`` order) and
    its duration (s): one point, the home posture (``robot_model.HOME_POSTURE``), due when
    the joint furthest from home gets there at ``speed`` rad/s (at least 10 ms), no
    velocities (a driver moves each joint at its segment's constant speed); header stamp 0,
    so it starts at its reception."""
    from robot_sim_bridge.robot_model import HOME_POSTURE, JOINT_NAMES
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    duration = max(float(np.max(np.abs(HOME_POSTURE - np.asarray(q)))) / speed, 0.01)
    point = JointTrajectoryPoint(positions=HOME_POSTURE.tolist())
    point.time_from_start.sec, point.time_from_start.nanosec = divmod(round(duration * NS), NS)
    return JointTrajectory(joint_names=list(JOINT_NAMES), points=[point]), duration


def joint_limits(scene: str) -> tuple[FloatArray, FloatArray]:
    """(q_min, q_max) of the 15 joints from the robot model (no simulation is built)."""
    from robot_sim_bridge import sim

    model = sim.load_model(sim.model_path(scene))
    return model.jnt_range[: sim.NJ, 0].copy(), model.jnt_range[: sim.NJ, 1].copy()


TRIAL_RETRIES = 2


class _OverRos:
    """What both tasks share: trial indices, rho of the iteration, records and bags."""

    records_episodes = True  # runtime.loop.run_loop: this backend writes its own episode bags
    #: set by ``runtime.loop.evaluate_mean_policy``: the trial evaluates the mean policy, so it
    #: publishes no trial record and writes no episode bag (the database never sees it)
    evaluating = False
    #: set by ``runtime.loop.run_loop``: where each episode bag lies on the run's clock
    episode_clock = store.EpisodeClock()
    topics: dict[str, str]
    pub_cmd: Any  # the command publisher of the task

    def __init__(self, link: RosLink, run_dir: Path, *, record: bool, mode: str, log: Any):
        if mode not in MODES:
            raise ValueError(f"mode: expected one of {MODES}, got {mode!r}")
        self.link, self.run_dir, self.record, self.mode = link, Path(run_dir), record, mode
        self.log = log
        link.log = log
        self._iteration = 0
        self._rho: tuple[FloatArray, FloatArray] | None = None
        self._trial_ids: list[int] = []
        self.last_invalid: list[tuple[int, str]] = []
        #: tries per trial: an invalid trial (a stalled or lost message, a drop) is run again
        #: with the same parameters from a fresh reset, so that an iteration keeps its N
        #: valid trials; the simulator is deterministic, so a retried trial's return is the
        #: one it would have had
        self.attempts = 1 + TRIAL_RETRIES
        self.retried = 0
        #: homing before each trial (``home``): learner_node's ros.home_speed (rad/s; 0: off,
        #: the simulator's sim/reset restores the home posture), ros.home_settle (s) and
        #: ros.home_tolerance (rad)
        self.home_speed = 0.0
        self.home_settle = 0.5
        self.home_tolerance = 0.05

    def _retry_note(self, iteration: int, row: int, why: str | None, attempt: int) -> None:
        self.retried += 1
        if self.log is not None and self.evaluating:  # not a trial: the mean policy's run
            self.log(
                f"the mean policy's evaluation of iteration {iteration} invalid: {why}; "
                f"running it again (try {attempt + 1} of {self.attempts})"
            )
        elif self.log is not None:
            self.log(
                f"trial {self._trial_id(row)} of iteration {iteration} invalid: {why}; "
                f"running it again with the same parameters (try {attempt + 1} of "
                f"{self.attempts})"
            )

    def begin_iteration(
        self, iteration: int, mean: FloatArray, std: FloatArray, trials: NDArray[np.int_]
    ) -> None:
        """Called by ``runtime.loop.run_loop`` before ``run``: row j of ``params`` is trial
        ``trials[j]`` and was drawn from rho = (mean, std)."""
        self._iteration, self._rho = int(iteration), (mean.copy(), std.copy())
        self._trial_ids = [int(i) for i in trials]

    def home(self) -> None:
        """Hardware (``ros.home_speed`` > 0): bring the robot to its home posture before a
        trial, with what every driver executes anyway (the contract, docs/hardware.md): one
        trajectory of one point, the home posture of every joint
        (``robot_model.HOME_POSTURE``), due after ``max |home - q| / home_speed`` s (so no
        joint moves faster than ``home_speed``), then ``home_settle`` s of holding; the
        trial is invalid (and run again) if a joint is then further than
        ``home_tolerance`` rad from home. Messages meanwhile are not recorded."""
        if self.home_speed <= 0.0:
            return
        from robot_sim_bridge.robot_model import HOME_POSTURE, JOINT_NAMES

        link = self.link
        link.rejected = []  # a new trial: what was refused in the last one stays counted
        box = link.inbox["/joint_states"]
        box.clear()
        if not link.spin_until(lambda: bool(box)):
            raise TrialStalled(f"homing: no joint_states within {link.step_timeout} s")
        msg, duration = homing_command(self._posture(box[max(box)], JOINT_NAMES), self.home_speed)
        self.pub_cmd.publish(msg)
        end = time.monotonic() + duration + self.home_settle
        if not link.spin_until(lambda: time.monotonic() >= end):
            raise TrialStalled(f"homing: no joint_states within {link.step_timeout} s")
        q = self._posture(box[max(box)], JOINT_NAMES)
        box.clear()
        off = np.abs(q - HOME_POSTURE)
        worst = int(np.argmax(off))
        if off[worst] > self.home_tolerance:
            raise TrialStalled(
                f"homing: expected every joint within ros.home_tolerance = "
                f"{self.home_tolerance:g} rad of home {duration + self.home_settle:.2f} s "
                f"after the homing trajectory, got {JOINT_NAMES[worst]} {off[worst]:.3f} rad "
                "away"
            )

    @staticmethod
    def _posture(msg: Any, joints: Any) -> FloatArray:
        """The positions of ``joints`` in a JointState, by name."""
        names = list(msg.name)
        try:
            return np.array([msg.position[names.index(j)] for j in joints], dtype=float)
        except ValueError:
            raise TrialStalled(
                f"joint_states: expected the joints {list(joints)}, got {names}"
            ) from None

    def _wait_matched(self, publishers: list[Any]) -> None:
        """Before a trial: discovery done once, and no foreign publisher on the run's topics
        (:meth:`RosLink.check_publishers`)."""
        missing = self.link.wait_matched(publishers)
        if missing and self.log is not None:
            self.log(f"no peer yet on {missing}; starting anyway")
        self.link.check_publishers(publishers)

    def _trial_id(self, row: int) -> int:
        return self._trial_ids[row] if row < len(self._trial_ids) else row

    def _finish(
        self,
        row: int,
        w: FloatArray,
        ret: float,
        valid: bool,
        success: bool,
        components: dict[str, float],
        messages: list[tuple[str, int, Any]],
        t_end: int,
        extras: dict[str, FloatArray] | None = None,
    ) -> None:
        """Publish the trial record and write the episode bag."""
        if self.evaluating:
            return
        trial = self._trial_id(row)
        mean, std = self._rho if self._rho is not None else (np.zeros_like(w), np.zeros_like(w))
        comps = np.array([components[c] for c in sorted(components)], dtype=float)
        record = TrialRecord(
            iteration=self._iteration,
            trial=trial,
            valid=valid,
            ret=ret if valid else math.nan,
            mean=mean,
            std=std,
            w=w,
            extras={
                "return_components": comps,
                "success": np.array([float(success)]),
                **(extras or {}),
            },
        )
        self.link.publish_record(record)
        if not self.record:
            return
        path = store.episode_path(self.run_dir, self._iteration, trial)
        start = self.episode_clock.start_ns(self._iteration, trial)
        with writer.EpisodeWriter(path, topics=self.topics, start_ns=start) as bag:
            for topic, t_ns, data in messages:
                bag.write(topic, t_ns, data)
            bag.write_trial_record(max(t_end, 0), record)

    def _check_drops(self, before: dict[str, int]) -> str | None:
        self.link.flush()
        # a foreign publisher that joined during the trial: its messages may be in it
        self.link.check_publishers([self.pub_cmd])
        after = self.link.drop_counts()
        changed = {t: after[t] - before.get(t, 0) for t in after if after[t] != before.get(t, 0)}
        if changed:
            return f"drops during the trial: {changed}"
        if self.link.rejected:  # refused after the last awaited message
            topic, why = self.link.rejected[0]
            return f"{topic}: input rejected: {why}"
        return None


class CartPoleOverRos(_OverRos):
    """Cart-pole trials over ROS, one at a time (see the module docstring)."""

    def __init__(
        self,
        task: CartPoleTask,
        node: Any,
        executor: Any,
        run_dir: Path,
        *,
        record: bool = True,
        mode: str = "lockstep",
        reset_sim: bool = True,
        step_timeout: float = 5.0,
        sensor_reliability: str = "reliable",
        heartbeat_lease: float = HEARTBEAT_LEASE,
        log: Any = None,
    ) -> None:
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

        self.topics = dict(CARTPOLE_TOPICS)
        recorded = self.topics if record else {}
        if mode == "realtime" and not reset_sim:  # hardware: no /clock from a simulator
            recorded = {t: v for t, v in recorded.items() if t != "/clock"}
            self.topics = {t: v for t, v in self.topics.items() if t != "/clock"}
        link = RosLink(
            node,
            executor,
            record={t: v for t, v in recorded.items() if t != "/joint_commands"},
            decode={"/joint_states": JointState, "/cartpole/joint_states": JointState},
            step_timeout=step_timeout,
            heartbeats=(["sim_node"] if reset_sim else []) + ["bridge_node"],
            sensor_reliability=sensor_reliability,
            heartbeat_lease=heartbeat_lease,
        )
        super().__init__(link, run_dir, record=record, mode=mode, log=log)
        self.task = task
        self.reset_sim = reset_sim
        self.q_min, self.q_max = joint_limits("cartpole")
        from robot_sim_bridge.sim import JOINT_NAMES

        self.joint_idx = [JOINT_NAMES.index(j) for j in task.joints]
        self.pub_cmd = node.create_publisher(JointTrajectory, "/joint_commands", 1)
        self.cmd = JointTrajectory(joint_names=list(task.joints))
        self.point = JointTrajectoryPoint()
        self.cmd.points = [self.point]
        self._name_idx: dict[tuple[str, ...], list[int]] = {}
        self.latest_js: Any = None
        link.handlers["/joint_states"] = self._on_js

    def _on_js(self, msg: Any) -> None:
        self.latest_js = msg

    def _q(self, msg: Any) -> FloatArray:
        """The task's joints of a JointState, in the task's order."""
        key = tuple(msg.name)
        idx = self._name_idx.get(key)
        if idx is None:
            try:
                idx = [key.index(j) for j in self.task.joints]
            except ValueError:
                raise TrialStalled(
                    f"joint_states: expected the joints {list(self.task.joints)}, got {list(key)}"
                ) from None
            self._name_idx[key] = idx
        return np.array(msg.position)[idx]

    @staticmethod
    def _z(msg: Any) -> FloatArray:
        """z = (psi, psi_dot, eta_dot) from cartpole/joint_states ([cart, pole])."""
        return np.array([[msg.position[1], msg.velocity[1], msg.velocity[0]]])

    def run(
        self, iteration: int, params: FloatArray, explorer: Explorer | None = None
    ) -> TrialBatch:
        b = params.shape[0]
        returns = np.full(b, np.nan)
        valid = np.zeros(b, dtype=bool)
        success = np.zeros(b, dtype=bool)
        comps = {"pole": np.full(b, np.nan), "tracking": np.full(b, np.nan)}
        psi_window = np.full(b, np.nan)
        self.last_invalid = []
        for i in range(b):
            attempt = 0
            while attempt < self.attempts:
                attempt += 1
                ep, why, messages = self._trial(params[i : i + 1], explorer)
                ok = why is None
                if not ok and self.link.take_paused():  # an e-stop pause: not a failed try
                    attempt -= 1
                    continue
                if ok or attempt == self.attempts:
                    break
                self._retry_note(iteration, i, why, attempt)
            if ok:
                returns[i] = ep.returns[0]
                success[i] = bool(ep.success()[0])
                for c, v in ep.components().items():
                    comps[c][i] = v[0]
                psi_window[i] = ep.max_abs_psi_window[0]
            else:
                self.last_invalid.append((self._trial_id(i), str(why)))
                if self.log is not None:
                    self.log(f"trial {self._trial_id(i)} of iteration {iteration} invalid: {why}")
            valid[i] = ok
            components = {c: float(v[i]) for c, v in comps.items()}
            t_end = round(ep.k * self.task.dt * NS) if self.mode == "lockstep" else 0
            if messages:
                t_end = max(t_end, max(t for _, t, _ in messages))
            self._finish(
                i,
                params[i],
                float(returns[i]),
                ok,
                bool(success[i]),
                components,
                sorted(messages, key=lambda m: m[1]),
                t_end,
            )
        return TrialBatch(
            returns=returns,
            valid=valid,
            success=success,
            components=comps,
            extras={"max_abs_psi_last_window": psi_window},
            robot_time=b * self.task.duration,
        )

    def _trial(
        self, w: FloatArray, explorer: Explorer | None
    ) -> tuple[CartPoleEpisode, str | None, list[tuple[str, int, Any]]]:
        link = self.link
        js_box, cp_box = link.inbox["/joint_states"], link.inbox["/cartpole/joint_states"]
        dt_ns = round(self.task.dt * NS)
        commands: list[tuple[int, FloatArray, FloatArray]] = []
        ep: CartPoleEpisode | None = None
        why: str | None = None
        try:
            self._wait_matched([self.pub_cmd])
            self.home()
            if self.record:
                link.start_recording()
            js_box.clear()
            cp_box.clear()
            self.latest_js = None
            services = ["/sim/reset", "/cartpole/reset"] if self.reset_sim else ["/cartpole/reset"]
            link.reset(services)
            if self.mode == "lockstep":
                if not link.spin_until(lambda: 0 in js_box and 0 in cp_box):
                    raise TrialStalled("no joint_states / cartpole/joint_states stamped 0")
                js, cp = js_box.pop(0), cp_box.pop(0)
            else:
                if not link.spin_until(lambda: self.latest_js is not None and 0 in cp_box):
                    raise TrialStalled("no joint_states / cartpole reset state")
                js, cp = self.latest_js, cp_box.pop(0)
            link.flush()
            drops_before = link.drop_counts()
            ep = CartPoleEpisode(
                self.task,
                w,
                self._q(js)[None],
                self.q_min[self.joint_idx],
                self.q_max[self.joint_idx],
            )
            if explorer is not None:
                ep.explorer = explorer
            cmd, point, pub = self.cmd, self.point, self.pub_cmd
            record = self.record
            for k in range(self.task.steps):
                q_des, u = ep.step(self._q(js)[None], self._z(cp))
                t_k = k * dt_ns if self.mode == "lockstep" else time.time_ns()
                set_stamp(cmd.header.stamp, t_k)
                point.positions = q_des[0].tolist()
                point.velocities = u[0].tolist()
                pub.publish(cmd)
                if record:  # the bag message is built after the trial (off the loop)
                    commands.append((t_k, q_des[0].copy(), u[0].copy()))
                if self.mode == "lockstep":
                    t_next = t_k + dt_ns
                    if not link.spin_until(_both_have(js_box, cp_box, t_next)):
                        raise TrialStalled(
                            f"step {k}: no joint_states / cartpole/joint_states stamped "
                            f"{t_next / NS:.3f} s within {link.step_timeout} s"
                        )
                    js, cp = js_box.pop(t_next), cp_box.pop(t_next)
                else:  # real time: the newest cart-pole step, with the newest joint_states
                    if not link.spin_until(lambda: bool(cp_box)):
                        raise TrialStalled(
                            f"step {k}: no cartpole/joint_states within {link.step_timeout} s"
                        )
                    cp = cp_box[max(cp_box)]
                    cp_box.clear()
                    js = self.latest_js
                    js_box.clear()
            if self.mode == "lockstep" and record:
                link.quiet(0.02)
            why = self._check_drops(drops_before)
        except TrialStalled as exc:
            why = str(exc)
        messages = link.stop_recording()
        joints = self.task.joints
        messages += [  # rclpy's CDR of a JointTrajectory has 8 trailing bytes rosbags refuses
            ("/joint_commands", t, experience_messages.joint_trajectory(t, joints, q, u, 0))
            for t, q, u in commands
        ]
        if ep is None:
            lo, hi = self.q_min[self.joint_idx], self.q_max[self.joint_idx]
            ep = CartPoleEpisode(self.task, w, np.zeros((1, len(self.task.joints))), lo, hi)
        return ep, why, messages


def _both_have(a: dict[int, Any], b: dict[int, Any], t: int) -> Callable[[], bool]:
    return lambda: t in a and t in b


class BasketballOverRos(_OverRos):
    """Basketball shots over ROS, one at a time (see the module docstring)."""

    def __init__(
        self,
        task: BasketballTask,
        node: Any,
        executor: Any,
        run_dir: Path,
        *,
        record: bool = True,
        mode: str = "lockstep",
        reset_sim: bool = True,
        step_timeout: float = 10.0,
        sensor_reliability: str = "reliable",
        heartbeat_lease: float = HEARTBEAT_LEASE,
        log: Any = None,
    ) -> None:
        from geometry_msgs.msg import PointStamped
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Header
        from trajectory_msgs.msg import JointTrajectory

        from robot_sim_bridge import sim

        self.topics = dict(BASKETBALL_TOPICS)
        if not reset_sim:  # no simulator: no /clock, and the driver announces no flight end
            self.topics.pop("/clock")
            self.topics.pop("/sim/trial_done")
        recorded = {t: v for t, v in self.topics.items() if t != "/joint_commands"}
        decode: dict[str, Any] = {"/joint_states": JointState, "/ball/crossing": PointStamped}
        if reset_sim:
            decode["/sim/trial_done"] = Header
        link = RosLink(
            node,
            executor,
            record=recorded if record else {},
            decode=decode,
            qos_depth=2000,
            step_timeout=step_timeout,
            heartbeats=(["sim_node"] if reset_sim else []) + ["tracker_node"],
            sensor_reliability=sensor_reliability,
            heartbeat_lease=heartbeat_lease,
        )
        super().__init__(link, run_dir, record=record, mode=mode, log=log)
        self.task = task
        self.reset_sim = reset_sim
        self.q_min, self.q_max = joint_limits("basketball")
        self.joint_idx = [sim.JOINT_NAMES.index(j) for j in task.joints]
        nominal = [sim.nominal_basketball_trajectory(i * task.dt) for i in range(task.steps)]
        self.nominal_velocity = np.array([qd for _, qd in nominal])
        self.pub_cmd = node.create_publisher(JointTrajectory, "/joint_commands", 1)
        self.crossing: Any = None
        self.done: Any = None
        link.handlers["/ball/crossing"] = lambda m: setattr(self, "crossing", m)
        link.handlers["/sim/trial_done"] = lambda m: setattr(self, "done", m)

    def run(
        self, iteration: int, params: FloatArray, explorer: Explorer | None = None
    ) -> TrialBatch:
        from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

        task = self.task
        b = params.shape[0]
        link = self.link
        js_box = link.inbox["/joint_states"]
        idx = self.joint_idx
        lo, hi = self.q_min[idx], self.q_max[idx]
        k_steps, dt_ns = task.steps, round(task.dt * NS)
        returns = np.full(b, np.nan)
        valid = np.zeros(b, dtype=bool)
        success = np.zeros(b, dtype=bool)
        terminal, cost = np.full(b, np.nan), np.full(b, np.nan)
        px, py, dist = np.full(b, np.nan), np.full(b, np.nan), np.full(b, np.inf)
        robot_time = 0.0
        self.last_invalid = []
        for i in range(b):
            attempt = 0
            while attempt < self.attempts:
                attempt += 1
                why: str | None = None
                messages: list[tuple[str, int, Any]] = []
                t_end = 0
                try:
                    self._wait_matched([self.pub_cmd])
                    self.home()
                    if self.record:
                        link.start_recording()
                    js_box.clear()
                    self.crossing = self.done = None
                    # the tracker first: sim/reset already publishes the frame at t = 0
                    services = ["/ball/reset", "/sim/reset"] if self.reset_sim else ["/ball/reset"]
                    link.reset(services)
                    if not link.spin_until(lambda: bool(js_box)):
                        raise TrialStalled("no joint_states after the reset")
                    t0 = 0 if 0 in js_box else max(js_box)
                    names = list(js_box[t0].name)
                    sel = [names.index(j) for j in task.joints]
                    q0 = np.array(js_box[t0].position)[sel]
                    link.flush()
                    drops_before = link.drop_counts()
                    plan = plan_basketball(
                        task, params[i : i + 1], q0, self.nominal_velocity, lo, hi, explorer
                    )
                    msg = JointTrajectory(joint_names=list(task.joints))
                    set_stamp(msg.header.stamp, t0 if self.mode == "lockstep" else time.time_ns())
                    for k in range(k_steps):
                        pt = JointTrajectoryPoint(
                            positions=plan.positions[0, k].tolist(),
                            velocities=plan.velocities[0, k].tolist(),
                        )
                        set_stamp(pt.time_from_start, k * dt_ns)
                        msg.points.append(pt)
                    self.pub_cmd.publish(msg)
                    if self.record:
                        t_cmd = to_ns(msg.header.stamp)
                        tfs = [k * dt_ns for k in range(k_steps)]
                        messages.append(
                            (
                                "/joint_commands",
                                t_cmd,
                                experience_messages.joint_trajectory(
                                    t_cmd, task.joints, plan.positions[0], plan.velocities[0], tfs
                                ),
                            )
                        )

                    def finished() -> bool:
                        return self.crossing is not None and (
                            self.done is not None or not self.reset_sim
                        )

                    if not link.spin_until(finished):
                        raise TrialStalled(
                            f"no ball/crossing{' or sim/trial_done' if self.reset_sim else ''} "
                            f"(no message for {link.step_timeout} s)"
                        )
                    if self.mode == "lockstep":
                        link.quiet(0.1)
                    # measured joints at t_k = t0 + k dt (lockstep: every step is there)
                    stamps = sorted(t for t in js_box if t >= t0)
                    if self.mode == "lockstep":
                        missing = [k for k in range(k_steps) if t0 + k * dt_ns not in js_box]
                        if missing:
                            raise TrialStalled(f"joint_states of steps {missing[:5]}... missing")
                        chosen = [t0 + k * dt_ns for k in range(k_steps)]
                    else:
                        chosen = (stamps + [stamps[-1]] * k_steps)[:k_steps]
                    q_meas = np.array([np.array(js_box[t].position)[sel] for t in chosen])[None]
                    q_target = np.concatenate([q0[None], plan.positions[0, :-1]])[None]
                    cost[i] = control_cost(q_meas, q_target, beta=task.beta, gamma=task.gamma)[0]
                    c = self.crossing
                    px[i], py[i] = c.point.x, c.point.y
                    terminal[i] = 0.0
                    if math.isfinite(px[i]) and math.isfinite(py[i]):
                        terminal[i] = basketball_terminal_reward(
                            px[i : i + 1],
                            py[i : i + 1],
                            alpha0=task.alpha0,
                            alpha1=task.alpha1,
                            goal_y=task.goal_y,
                        )[0]
                        dist[i] = math.hypot(px[i], py[i] - task.goal_y)
                    returns[i] = terminal[i] - cost[i]
                    end = self.done.stamp if self.done is not None else c.header.stamp
                    t_end = to_ns(end)
                    robot_time += (t_end - t0) / NS
                    why = self._check_drops(drops_before)
                except TrialStalled as exc:
                    why = str(exc)
                messages += link.stop_recording()
                ok = why is None
                if not ok and link.take_paused():  # an e-stop pause: not a failed try
                    attempt -= 1
                    continue
                if ok or attempt == self.attempts:
                    break
                self._retry_note(iteration, i, why, attempt)
            valid[i] = ok
            success[i] = ok and bool(dist[i] < task.ring_radius)
            if not ok:
                self.last_invalid.append((self._trial_id(i), str(why)))
                if self.log is not None:
                    self.log(f"trial {self._trial_id(i)} of iteration {iteration} invalid: {why}")
            if messages:
                t_end = max(t_end, max(t for _, t, _ in messages))
            crossing = np.array([px[i], py[i]]) if ok else np.array([math.nan, math.nan])
            self._finish(
                i,
                params[i],
                float(returns[i]),
                ok,
                bool(success[i]),
                {"terminal": float(terminal[i]), "control_cost": float(cost[i])},
                sorted(messages, key=lambda m: m[1]),
                t_end,
                extras={"crossing": crossing},
            )
        return TrialBatch(
            returns=returns,
            valid=valid,
            success=success,
            components={"terminal": terminal, "control_cost": cost},
            extras={"crossing_x": px, "crossing_y": py, "distance": dist},
            robot_time=robot_time,
        )
