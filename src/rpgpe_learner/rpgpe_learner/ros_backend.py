"""The ROS side of ``learner_node``: a :class:`~rpgpe_learner.runner.TrialBackend` over topics.

One trial at a time (a batch of one), through the same episode code as the in-process
runner (``tasks.CartPoleEpisode`` with B = 1, ``tasks.plan_basketball``), so that for one
seed both transports compute the same returns. The protocol is docs/ros_protocol.md:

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
measured ``joint_states`` of the throw (same formula as ``runner.BasketballInProcess``).

Watchdog: no awaited message within ``step_timeout`` seconds, or a change of any drop
counter (``sim/dropped``, ``cartpole/dropped``, ``ball/dropped``) during the trial, makes
the trial invalid (``valid = False``, return NaN): it does not enter the database.

Recording: every message of a trial arrives on ``raw=True`` subscriptions (CDR bytes, bag
time = the message's header stamp, as in the in-process bags) and is written, after the
trial, into one episode bag at ``recording.episode_path`` with the trial record; the
record is also published on ``/rpgpe/trials``.
"""

from __future__ import annotations

import functools
import math
import struct
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rpgpe_learner import recording as rec
from rpgpe_learner.episodes import BASKETBALL_TOPICS, CARTPOLE_TOPICS
from rpgpe_learner.runner import Explorer, TrialBatch
from rpgpe_learner.tasks import (
    BasketballTask,
    CartPoleEpisode,
    CartPoleTask,
    basketball_terminal_reward,
    control_cost,
    plan_basketball,
)
from rpgpe_learner.trial_record import TRIAL_TOPIC, TrialRecord

FloatArray = NDArray[np.float64]
NS = 1_000_000_000
DROP_TOPICS = ("/sim/dropped", "/cartpole/dropped", "/ball/dropped")
MODES = ("lockstep", "realtime")


class TrialStalled(Exception):
    """An awaited message did not come within the watchdog timeout."""


class NodeHung(RuntimeError):
    """A node of the run stopped asserting its liveliness (its ``~/heartbeat`` missed the
    lease): its callbacks hang or it is stopped. The run stops after its last completed
    trial; ``--resume`` continues."""


class ForeignPublishers(RuntimeError):
    """A topic of the run has a publisher that is not the run's own node: the run refuses to
    start, or stops after its last completed trial (``--resume`` continues once they are
    gone)."""


#: learner_node's exit code when a bag could not be written (or the disk is nearly full)
EXIT_RECORDING = 4
#: learner_node's exit code when foreign publishers on the run's topics stopped the run
EXIT_FOREIGN = 5
#: learner_node's exit code when a node of the run lost its liveliness (hung)
EXIT_HUNG = 6
#: learner_node's exit code when a trial stayed invalid after its retries
#: (``runner.IterationIncomplete``)
EXIT_INCOMPLETE = 7
#: s: liveliness lease of the nodes' ``~/heartbeat`` (sim_node, bridge_node, tracker_node
#: publish every quarter of it from their own executor; docs/ros_protocol.md)
HEARTBEAT_LEASE = 1.0
#: the latched e-stop state of the robot (sim_node; a hardware driver publishes or remaps it)
ESTOP_STATE_TOPIC = "/sim/estopped"
#: what the ROS graph reports as a node's name before its discovery information arrives
UNKNOWN_NODE_NAME = "_NODE_NAME_UNKNOWN_"
#: s: how long a foreign-publisher report waits for the publishers' node names
NAME_RESOLVE_TIMEOUT = 2.0


#: learner_node marks itself alive in ``RUN_DIR/logs/<PULSE_FILE>`` (its mtime) at most every
#: PULSE_PERIOD seconds while it waits on ROS; ``rpgpe learn --transport ros`` watches its age
PULSE_FILE = "learner_node.alive"
PULSE_PERIOD = 0.5


class PulsingExecutor:
    """An executor whose ``spin_once`` also marks the learner alive (touches ``path``, at
    most every :data:`PULSE_PERIOD` s). Everything the learner waits on (messages, services,
    the e-stop) goes through ``spin_once``, so a learner stuck anywhere else, alive and
    not stopped (a deadlock), stops the pulse, and its supervisor can tell (the other
    nodes' hangs are seen through their heartbeats' liveliness). Other attributes are the
    wrapped executor's."""

    def __init__(self, executor: Any, path: Path) -> None:
        self._executor = executor
        self._path = Path(path)
        self._next = 0.0

    def spin_once(self, timeout_sec: float | None = None) -> None:
        now = time.monotonic()
        if now >= self._next:
            self._next = now + PULSE_PERIOD
            try:
                self._path.touch()
            except OSError:  # a full disk or a removed folder is reported where it matters
                pass
        self._executor.spin_once(timeout_sec=timeout_sec)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._executor, name)


def _node_label(info: Any) -> str:
    """``/namespace/name`` of a publisher's node, or a plain phrase while it is unnamed."""
    if info.node_name == UNKNOWN_NODE_NAME:
        return "a node not yet named by discovery"
    return f"{info.node_namespace.rstrip('/')}/{info.node_name}"


def cdr_stamp_ns(data: bytes | memoryview) -> int:
    """The leading ``builtin_interfaces/Time`` of a CDR message (header stamp or Clock), ns.

    Every recorded type starts with one (Header first, or the Clock's time).
    """
    little = data[1] == 1
    sec, nsec = struct.unpack_from("<iI" if little else ">iI", data, 4)
    return int(sec) * NS + int(nsec)


#: the smallest CDR message with a leading stamp: encapsulation (4) + sec + nanosec
MIN_STAMPED_CDR = 12


def check_message(topic: str, msg: Any) -> str | None:
    """None if a decoded message the learner uses is usable, else what is wrong with it.

    ``joint_states``: as many positions as names, 0 or as many velocities and efforts, all
    finite; ``cartpole/joint_states`` also exactly the joints ``[cart, pole]``;
    ``ball/crossing``: each coordinate finite or NaN (NaN: the tracker saw no crossing).
    """
    if topic in ("/joint_states", "/cartpole/joint_states"):
        n = len(msg.name)
        p, v, e = list(msg.position), list(msg.velocity), list(msg.effort)
        if topic == "/cartpole/joint_states" and list(msg.name) != ["cart", "pole"]:
            return f"expected the joints ['cart', 'pole'], got {list(msg.name)[:4]}"
        if len(p) != n or len(v) not in (0, n) or len(e) not in (0, n):
            return (
                f"expected {n} positions and 0 or {n} velocities and efforts, got "
                f"{len(p)}, {len(v)} and {len(e)}"
            )
        if topic == "/cartpole/joint_states" and len(v) != n:
            return f"expected {n} velocities, got {len(v)}"
        if not all(math.isfinite(x) for x in (*p, *v, *e)):
            return "expected finite positions, velocities and efforts, got NaN or inf"
        return None
    if topic == "/ball/crossing":
        xyz = (msg.point.x, msg.point.y, msg.point.z)
        if any(math.isinf(x) for x in xyz):
            return f"expected finite coordinates (or NaN: no crossing), got {xyz}"
    return None


def set_stamp(stamp: Any, t_ns: int) -> None:
    stamp.sec, stamp.nanosec = divmod(int(t_ns), NS)


def to_ns(stamp: Any) -> int:
    return int(stamp.sec) * NS + int(stamp.nanosec)


def joint_limits(scene: str) -> tuple[FloatArray, FloatArray]:
    """(q_min, q_max) of the 15 joints from the robot model (no simulation is built)."""
    from robot_sim_bridge import sim

    model = sim.load_model(sim.model_path(scene))
    return model.jnt_range[: sim.NJ, 0].copy(), model.jnt_range[: sim.NJ, 1].copy()


class RosLink:
    """The learner's endpoints on one node, and waiting on them with an executor.

    ``record`` lists the topics recorded into the episode bags (raw subscriptions);
    ``decode`` maps a topic to the message class whose decoded messages a backend needs,
    kept by stamp in :attr:`inbox`. ``handlers`` get the decoded message as it arrives.
    """

    def __init__(
        self,
        node: Any,
        executor: Any,
        *,
        record: dict[str, str],
        decode: dict[str, Any],
        qos_depth: int = 10,
        step_timeout: float = 5.0,
        service_timeout: float = 10.0,
        heartbeats: Sequence[str] = (),
    ) -> None:
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.serialization import deserialize_message
        from std_msgs.msg import Bool, Float64MultiArray, UInt32
        from std_srvs.srv import Trigger

        from rpgpe_learner.player import message_class

        self.node, self.ex = node, executor
        self.step_timeout = float(step_timeout)
        self.service_timeout = float(service_timeout)
        self._deserialize = deserialize_message
        self._trigger = Trigger
        self.topics = dict(record)
        self.inbox: dict[str, dict[int, Any]] = {t: {} for t in decode}
        self.handlers: dict[str, Callable[[Any], None]] = {}
        self.buffer: list[tuple[str, int, bytes]] | None = None
        self.accept_stale = True  # False between a reset request and its answer
        self.drops: dict[str, int] = {}
        self.received = 0  # messages so far (the watchdog's sign of life)
        #: messages refused by :func:`check_message` in this trial (topic, why), and in all
        self.rejected: list[tuple[str, str]] = []
        self.rejected_total = 0
        qos = QoSProfile(depth=qos_depth, reliability=ReliabilityPolicy.RELIABLE)
        self.subscriptions: dict[str, Any] = {}
        self.matched = False
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        #: latched topics published once (the camera pose): their last message opens every
        #: episode bag, stamped 0, so that a replay gives a late tracker what it needs
        self.static: dict[str, bytes] = {}
        self._static_waited = False
        #: every subscription of the run, for :meth:`check_publishers`
        self.checked: list[Any] = []
        for topic in [t for t in record if t in STATIC_TOPICS]:
            sub = node.create_subscription(
                message_class(record[topic]),
                topic,
                lambda data, t=topic: self.static.__setitem__(t, bytes(data)),
                latched,
                raw=True,
            )
            self.checked.append(sub)
        for topic in dict.fromkeys([*record, *decode]):
            if topic == TRIAL_TOPIC or topic in STATIC_TOPICS:
                continue
            cls = decode.get(topic) or message_class(record[topic])
            self.subscriptions[topic] = node.create_subscription(
                cls, topic, self._on_raw(topic, cls if topic in decode else None), qos, raw=True
            )
        self.checked += self.subscriptions.values()
        for topic in DROP_TOPICS:
            self.checked.append(
                node.create_subscription(
                    UInt32,
                    topic,
                    lambda m, t=topic: self.drops.__setitem__(t, int(m.data)),
                    latched,
                )
            )
        self.estopped = False
        self.paused_trial = False
        #: where the pause is reported (the backend sets its log)
        self.log: Callable[[str], None] | None = None
        self.checked.append(
            node.create_subscription(Bool, ESTOP_STATE_TOPIC, self._on_estop, latched)
        )
        # liveliness of the run's nodes: each heartbeat's lease expiring marks its node hung
        # (MANUAL_BY_TOPIC: asserted by the node's own executor, not by DDS's threads)
        from rclpy.duration import Duration
        from rclpy.event_handler import SubscriptionEventCallbacks
        from rclpy.qos import LivelinessPolicy
        from std_msgs.msg import Empty

        hb_qos = QoSProfile(
            depth=1,
            liveliness=LivelinessPolicy.MANUAL_BY_TOPIC,
            liveliness_lease_duration=Duration(seconds=HEARTBEAT_LEASE),
        )
        #: nodes whose heartbeat lease expired (and has not come back), name -> when
        self.hung: dict[str, float] = {}
        for name in heartbeats:
            self.checked.append(
                node.create_subscription(
                    Empty,
                    f"/{name}/heartbeat",
                    lambda _m: None,
                    hb_qos,
                    event_callbacks=SubscriptionEventCallbacks(
                        liveliness=functools.partial(self._on_liveliness, name)
                    ),
                )
            )
        # the trial records stay available to late joiners (a recorder, a dashboard): the
        # last TRIAL_HISTORY of them, transient local
        history = QoSProfile(depth=TRIAL_HISTORY, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.pub_trials = node.create_publisher(Float64MultiArray, TRIAL_TOPIC, history)
        self._clients: dict[str, Any] = {}
        self.last_answer = ""

    def _on_estop(self, msg: Any) -> None:
        self.estopped = bool(msg.data)

    def _on_liveliness(self, name: str, info: Any) -> None:
        if info.not_alive_count_change > 0:
            self.hung.setdefault(name, time.monotonic())
        elif info.alive_count_change > 0:
            self.hung.pop(name, None)

    def check_alive(self) -> None:
        """Raise :class:`NodeHung` while a watched node's heartbeat lease has expired."""
        if self.hung:
            names = ", ".join(sorted(self.hung))
            raise NodeHung(
                f"{names}: no heartbeat within its {HEARTBEAT_LEASE:g} s liveliness lease "
                "(its callbacks hang, or it is stopped); the run stops after its last "
                "completed trial"
            )

    def check_estop(self) -> None:
        """While the robot reports its e-stop engaged: pause (the robot holds; nothing is
        sent) until it is released, then end the trial it interrupted as invalid
        (:class:`TrialStalled`; :meth:`take_paused` says it was a pause, so the trial runs
        again from a reset without using up one of its tries)."""
        if not self.estopped:
            return
        say = self.log or (lambda _m: None)
        say(
            f"e-stop engaged ({ESTOP_STATE_TOPIC} true): the robot holds, learning paused; "
            "release it with rpgpe estop --release"
        )
        t0 = time.monotonic()
        while self.estopped:
            self.ex.spin_once(timeout_sec=0.05)
            self.check_alive()  # a node that dies or hangs meanwhile still stops the run
        say(
            f"e-stop released after {time.monotonic() - t0:.1f} s: the interrupted trial runs again"
        )
        self.paused_trial = True
        raise TrialStalled("the e-stop was engaged during the trial")

    def take_paused(self) -> bool:
        """Whether the last trial was ended by an e-stop pause (and forget it)."""
        paused, self.paused_trial = self.paused_trial, False
        return paused

    def check_publishers(self, publishers: Sequence[Any] = ()) -> None:
        """Raise :class:`ForeignPublishers` unless every topic of the run has at most one
        publisher: the run's own node (the robot or its simulator, the device node, this
        learner on the topics in ``publishers`` and on the trial records).

        A second publisher on a state topic would mix its messages into the trials (rclpy
        tells a subscriber nothing about a message's sender, so they cannot be told apart);
        one on a command topic could move the robot.  Resolved names are checked, so
        remapped topics (the hardware profile) count under the names actually used.  A
        publisher is seen once discovery has reached this node.
        """
        found = []
        topics = [e.topic_name for e in (*self.checked, self.pub_trials, *publishers)]
        for topic in dict.fromkeys(topics):
            infos = self.node.get_publishers_info_by_topic(topic)
            if len(infos) > 1:
                infos = self._named(topic, infos)
                names = ", ".join(sorted(_node_label(i) for i in infos))
                found.append(f"{topic} has {len(infos)} publishers ({names})")
        if found:
            raise ForeignPublishers(
                "expected one publisher per topic of the run (its own nodes), got "
                + "; ".join(found)
                + " (another run or a stray node on this ROS_DOMAIN_ID: stop it, or use "
                "another domain)"
            )

    def _named(self, topic: str, infos: list[Any]) -> list[Any]:
        """``infos`` again once every publisher's node is named: DDS discovers an endpoint
        before the node information that names it (ROS's discovery-info topic), and the graph
        says ``_NODE_NAME_UNKNOWN_`` meanwhile; waits up to :data:`NAME_RESOLVE_TIMEOUT`."""
        deadline = time.monotonic() + NAME_RESOLVE_TIMEOUT
        while any(i.node_name == UNKNOWN_NODE_NAME for i in infos) and (
            time.monotonic() < deadline
        ):
            time.sleep(0.05)  # the graph cache is updated by the middleware's own thread
            infos = self.node.get_publishers_info_by_topic(topic)
        return infos

    def _on_raw(self, topic: str, cls: Any) -> Callable[[bytes], None]:
        recorded = topic in self.topics
        box = self.inbox.get(topic)
        handler_key = topic

        def reject(why: str) -> None:
            self.rejected.append((topic, why))
            self.rejected_total += 1

        def on_message(data: bytes) -> None:
            self.received += 1
            if len(data) < MIN_STAMPED_CDR:
                return reject(f"expected a CDR message with a stamp, got {len(data)} bytes")
            t_ns = cdr_stamp_ns(data)
            if not self.accept_stale and t_ns != 0:
                return  # a straggler of the previous trial
            msg = None
            if cls is not None:
                try:
                    msg = self._deserialize(data, cls)
                except Exception as exc:  # rclpy raises its own types for bad CDR
                    return reject(f"cannot decode {cls.__name__}: {exc}")
                why = check_message(topic, msg)
                if why is not None:
                    return reject(why)
            if recorded and self.buffer is not None:
                self.buffer.append((topic, t_ns, data))
            if msg is not None:
                if box is not None:
                    box[t_ns] = msg
                handler = self.handlers.get(handler_key)
                if handler is not None:
                    handler(msg)

        return on_message

    # ------------------------------------------------------------------ waiting
    def spin_until(self, cond: Callable[[], bool], timeout: float | None = None) -> bool:
        """Process callbacks until ``cond()``; False if no message came for ``timeout`` s
        (default ``step_timeout``) while waiting."""
        limit = self.step_timeout if timeout is None else timeout
        seen = self.received
        deadline = time.monotonic() + limit
        spin = self.ex.spin_once
        while not cond():
            if self.rejected:  # a bad input: this trial is invalid (and run again)
                topic, why = self.rejected[0]
                raise TrialStalled(f"{topic}: input rejected: {why}")
            self.check_estop()
            self.check_alive()
            now = time.monotonic()
            if self.received != seen:  # progress: the watchdog restarts
                seen, deadline = self.received, now + limit
            elif now > deadline:
                return False
            spin(timeout_sec=min(0.05, max(deadline - now, 0.0)))
        return True

    def flush(self, seconds: float = 0.0) -> None:
        """Process what is pending (and what arrives within ``seconds``)."""
        end = time.monotonic() + seconds
        while True:
            self.ex.spin_once(timeout_sec=0.0)
            if time.monotonic() >= end:
                break
            time.sleep(0.001)

    def wait_matched(self, publishers: list[Any], timeout: float = 15.0) -> list[str]:
        """Once: wait until every subscription has a publisher and every publisher in
        ``publishers`` a subscriber (discovery), so that no message of the first trial is
        missed. Returns the topics still unmatched after ``timeout`` s."""
        if self.matched:
            return []
        deadline = time.monotonic() + timeout

        def unmatched() -> list[str]:
            subs = [t for t, s in self.subscriptions.items() if s.get_publisher_count() == 0]
            return subs + [p.topic_name for p in publishers if p.get_subscription_count() == 0]

        while (missing := unmatched()) and time.monotonic() < deadline:
            self.ex.spin_once(timeout_sec=0.05)
        self.matched = True
        return missing

    def quiet(self, gap: float, limit: float = 2.0) -> None:
        """Process callbacks until none came for ``gap`` s (at most ``limit`` s): the last
        messages of a lockstep trial (a frame's second image, the last Imu) are then in."""
        end = time.monotonic() + limit
        seen, last = self.received, time.monotonic()
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=gap / 4)
            now = time.monotonic()
            if self.received != seen:
                seen, last = self.received, now
            elif now - last >= gap:
                return

    def call(self, service: str) -> bool:
        """Call a std_srvs/Trigger service; True if it answered with success (its message is
        kept in :attr:`last_answer`)."""
        cli = self._clients.get(service)
        if cli is None:
            cli = self._clients[service] = self.node.create_client(self._trigger, service)
        deadline = time.monotonic() + self.service_timeout
        while not cli.service_is_ready():
            if time.monotonic() > deadline:
                raise TrialStalled(f"{service}: no service within {self.service_timeout} s")
            self.ex.spin_once(timeout_sec=0.05)
            self.check_estop()
            self.check_alive()
        fut = cli.call_async(self._trigger.Request())
        while not fut.done():
            if time.monotonic() > deadline:
                raise TrialStalled(f"{service}: no answer within {self.service_timeout} s")
            self.ex.spin_once(timeout_sec=0.05)
            self.check_estop()
            self.check_alive()
        res = fut.result()
        self.last_answer = "" if res is None else str(res.message)
        return bool(res is not None and res.success)

    def reset(self, services: list[str]) -> None:
        """Call the reset services in order; stragglers of the last trial are ignored."""
        self.rejected = []  # a new trial: what was refused in the last one stays counted
        self.accept_stale = False
        try:
            for s in services:
                if not self.call(s):
                    why = f" ({self.last_answer})" if self.last_answer else ""
                    raise TrialStalled(f"{s}: the reset failed{why}")
        finally:
            self.accept_stale = True

    def drop_counts(self) -> dict[str, int]:
        return dict(self.drops)

    # ------------------------------------------------------------------ recording
    def start_recording(self) -> None:
        if not self._static_waited:  # once: latched samples arrive after discovery
            self._static_waited = True
            wanted = [t for t in self.topics if t in STATIC_TOPICS]
            deadline = time.monotonic() + 3.0  # a hard limit: a driver may publish none
            while any(t not in self.static for t in wanted) and time.monotonic() < deadline:
                self.ex.spin_once(timeout_sec=0.05)
        self.buffer = [(topic, 0, data) for topic, data in self.static.items()]

    def stop_recording(self) -> list[tuple[str, int, bytes]]:
        out, self.buffer = self.buffer or [], None
        return out

    def publish_record(self, record: TrialRecord) -> None:
        self.pub_trials.publish(record.to_ros_msg())


#: trial records kept for late subscribers of /rpgpe/trials
TRIAL_HISTORY = 100
#: latched topics that are published once and recorded at the start of every episode
STATIC_TOPICS = ("/stereo/left/pose",)
#: how often an invalid trial is run again before it is given up (kept out of the database)
TRIAL_RETRIES = 2


class _OverRos:
    """What both tasks share: trial indices, rho of the iteration, records and bags."""

    records_episodes = True  # runner.run_loop: this backend writes its own episode bags
    #: set by ``runner.evaluate_mean_policy``: the trial evaluates the mean policy, so it
    #: publishes no trial record and writes no episode bag (the database never sees it)
    evaluating = False
    #: set by ``runner.run_loop``: where each episode bag lies on the run's clock
    episode_clock = rec.EpisodeClock()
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

    def _retry_note(self, iteration: int, row: int, why: str | None, attempt: int) -> None:
        self.retried += 1
        if self.log is not None:
            self.log(
                f"trial {self._trial_id(row)} of iteration {iteration} invalid: {why}; "
                f"running it again with the same parameters (try {attempt + 1} of "
                f"{self.attempts})"
            )

    def begin_iteration(
        self, iteration: int, mean: FloatArray, std: FloatArray, trials: NDArray[np.int_]
    ) -> None:
        """Called by ``runner.run_loop`` before ``run``: row j of ``params`` is trial
        ``trials[j]`` and was drawn from rho = (mean, std)."""
        self._iteration, self._rho = int(iteration), (mean.copy(), std.copy())
        self._trial_ids = [int(i) for i in trials]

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
        path = rec.episode_path(self.run_dir, self._iteration, trial)
        start = self.episode_clock.start_ns(self._iteration, trial)
        with rec.EpisodeWriter(path, topics=self.topics, start_ns=start) as bag:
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
        if self.record:
            link.start_recording()
        why: str | None = None
        try:
            js_box.clear()
            cp_box.clear()
            self.latest_js = None
            self._wait_matched([self.pub_cmd])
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
            ("/joint_commands", t, rec.joint_trajectory(t, joints, q, u, 0)) for t, q, u in commands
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
                if self.record:
                    link.start_recording()
                try:
                    js_box.clear()
                    self.crossing = self.done = None
                    self._wait_matched([self.pub_cmd])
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
                                rec.joint_trajectory(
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
