"""learner_node's connection to the running system (:class:`RosLink`): its subscriptions,
publishers and service clients, the liveliness of the nodes it depends on, the e-stop, the
drop counters, the check of every input message and of who publishes it, and the raw
recording of a trial's messages. The trials themselves run in
:mod:`rpgpe_learner.ros.backends`; the protocol is docs/ros_protocol.md."""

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

from rpgpe_learner.experience.trial_record import TRIAL_TOPIC, TrialRecord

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


class IncompatibleQos(RuntimeError):
    """A publisher on a topic of the run offers a QoS the learner's subscription cannot
    match (a best-effort driver where the learner requests reliable, say): no message of it
    would ever arrive, so the run stops at once, naming the topic and the policy, instead
    of retrying stalled trials (issue 22)."""


#: learner_node's exit code when a bag could not be written (or the disk is nearly full)
EXIT_RECORDING = 4
#: learner_node's exit code when foreign publishers on the run's topics stopped the run
EXIT_FOREIGN = 5
#: learner_node's exit code when a node of the run lost its liveliness (hung)
EXIT_HUNG = 6
#: learner_node's exit code when a trial stayed invalid after its retries
#: (``runtime.loop.IterationIncomplete``)
EXIT_INCOMPLETE = 7
#: learner_node's exit code when ``--resume`` refused the run directory
#: (``runtime.resume.ResumeError``: what was expected and what was found)
EXIT_RESUME = 8
#: learner_node's exit code when a publisher offers a QoS the run cannot match
EXIT_QOS = 9
#: s: liveliness lease of the nodes' ``~/heartbeat`` (sim_node, bridge_node, tracker_node
#: offer it and publish every quarter of it from their own executor; docs/ros_protocol.md):
#: the learner's default. Fast DDS reports a node not alive after the lease the learner
#: *requests* (learner_node's ``ros.heartbeat_lease``, at least the offered one, or the
#: two do not match and nothing is watched); tools/lease_probe.py: offered 1, requested 3 -> 2.9 s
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


#: trial records kept for late subscribers of /rpgpe/trials
TRIAL_HISTORY = 100
#: latched topics that are published once and recorded at the start of every episode
STATIC_TOPICS = ("/stereo/left/pose",)
#: how often an invalid trial is run again before it is given up (kept out of the database)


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


#: the states a reset publishes stamped 0 (a second one in a trial: a reset from outside)
RESET_STATE_TOPICS = frozenset({"/joint_states", "/cartpole/joint_states"})
#: the sensor streams a hardware driver may publish best effort (``ros.sensor_reliability``)
SENSOR_TOPICS = frozenset(
    {
        "/psmove/imu",
        "/stereo/left/image_raw",
        "/stereo/right/image_raw",
        "/stereo/left/camera_info",
        "/stereo/right/camera_info",
    }
)


class RosLink:
    """The learner's endpoints on one node, and waiting on them with an executor.

    ``record`` lists the topics recorded into the episode bags (raw subscriptions);
    ``decode`` maps a topic to the message class whose decoded messages a backend needs,
    kept by stamp in :attr:`inbox`. ``handlers`` get the decoded message as it arrives.
    ``sensor_reliability`` ``best_effort``: the sensor streams (:data:`SENSOR_TOPICS`) are
    subscribed to best effort, which matches a sensor driver's best-effort publisher (a
    reliable subscription does not) and a reliable one alike.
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
        sensor_reliability: str = "reliable",
        heartbeat_lease: float = HEARTBEAT_LEASE,
    ) -> None:
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.serialization import deserialize_message
        from rpgpe_common.node import sensor_qos, subscribe_with_info
        from std_msgs.msg import Bool, Float64MultiArray, UInt32
        from std_srvs.srv import Trigger

        from rpgpe_learner.ros.player import message_class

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
        #: per topic, the stamps accepted in this trial (a second message with one is refused)
        self.stamps: dict[str, set[int]] = {}
        #: per topic, the publication sequence number of the last message accepted: one
        #: publisher numbers its messages 1, 2, 3, ... for as long as it lives, so a number
        #: not above the last is another publisher's (issue 23, item 1: a foreign publisher
        #: that lives 20 ms is over before the graph shows it)
        self.sequence: dict[str, int] = {}
        qos = QoSProfile(depth=qos_depth, reliability=ReliabilityPolicy.RELIABLE)
        sensor = sensor_qos(qos_depth, sensor_reliability, "ros.sensor_reliability")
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
        from rclpy.event_handler import SubscriptionEventCallbacks

        #: topic -> why: a publisher offers a QoS this subscription cannot match
        self.incompatible: dict[str, str] = {}
        for topic in dict.fromkeys([*record, *decode]):
            if topic == TRIAL_TOPIC or topic in STATIC_TOPICS:
                continue
            cls = decode.get(topic) or message_class(record[topic])
            requested = sensor if topic in SENSOR_TOPICS else qos
            self.subscriptions[topic] = subscribe_with_info(
                node,
                cls,
                topic,
                self._on_raw(topic, cls if topic in decode else None),
                requested,
                raw=True,
                event_callbacks=SubscriptionEventCallbacks(
                    incompatible_qos=functools.partial(self._on_incompatible, topic, requested)
                ),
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
            liveliness_lease_duration=Duration(seconds=heartbeat_lease),
        )
        #: s: a watched node is reported hung once it has not asserted its liveliness for
        #: this long (``ros.heartbeat_lease``)
        self.heartbeat_lease = float(heartbeat_lease)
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

    def _on_incompatible(self, topic: str, requested: Any, info: Any) -> None:
        """A publisher on ``topic`` offers a QoS that ``requested`` cannot match."""
        kind = getattr(info, "last_policy_kind", None)
        policy = getattr(kind, "name", str(kind)).removeprefix("RMW_QOS_POLICY_")
        wanted = {
            "RELIABILITY": f"reliability {requested.reliability.name.lower()}",
            "DURABILITY": f"durability {requested.durability.name.lower()}",
        }.get(policy, f"the learner's {policy.lower()}")
        self.incompatible[topic] = (
            f"{topic}: a publisher ({self._publisher_names(topic)}) offers a QoS this "
            f"learner's subscription cannot match (policy {policy}; the learner requests "
            f"{wanted}): none of its messages would arrive; make the driver offer it"
            + (" or set ros.sensor_reliability best_effort" if topic in SENSOR_TOPICS else "")
            + " (docs/hardware.md)"
        )

    def check_qos(self) -> None:
        """Raise :class:`IncompatibleQos` once a publisher with an unmatchable QoS was seen."""
        if self.incompatible:
            why = [self.incompatible[t] for t in sorted(self.incompatible)]
            raise IncompatibleQos("; ".join(why))

    def check_alive(self) -> None:
        """Raise :class:`NodeHung` while a watched node's heartbeat lease has expired."""
        if self.hung:
            names = ", ".join(sorted(self.hung))
            raise NodeHung(
                f"{names}: no heartbeat within its {self.heartbeat_lease:g} s liveliness lease "
                "(its callbacks hang, or it is stopped; learner_node's ros.heartbeat_lease "
                "sets it); the run stops after its last completed trial"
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
                count = len(infos)
                infos = self._named(topic, infos)
                names = ", ".join(sorted(_node_label(i) for i in infos)) or "none"
                if len(infos) < count:  # one left while its name was awaited
                    found.append(
                        f"{topic} had {count} publishers, of which {count - len(infos)} left "
                        f"before discovery named it (now: {names})"
                    )
                else:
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

    def _check_sender(self, topic: str, info: dict[str, Any]) -> str | None:
        """None if the message comes from the publisher whose messages this topic has
        carried so far, else why not (:attr:`sequence`). Where the middleware does not
        number messages (``publication_sequence_number`` None), only the graph check
        (:meth:`check_publishers`) protects the topic."""
        seq = info.get("publication_sequence_number") if isinstance(info, dict) else None
        if seq is None:
            return None
        last = self.sequence.get(topic)
        if last is not None and seq <= last:
            return (
                f"from a second publisher: its publication sequence number {seq} is not "
                f"after {last}, the last of the publisher this topic has carried; publishers "
                f"now: {self._publisher_names(topic)}"
            )
        self.sequence[topic] = int(seq)
        return None

    def _publisher_names(self, topic: str) -> str:
        """The publishers of ``topic`` in the graph now, for a refusal's message."""
        try:
            infos = self.node.get_publishers_info_by_topic(topic)
        except Exception:  # the graph is only for the message: never fail on it
            return "unknown"
        names = sorted(_node_label(i) for i in infos)
        return ", ".join(names) if names else "none"

    def _on_raw(self, topic: str, cls: Any) -> Callable[[bytes, dict[str, Any]], None]:
        recorded = topic in self.topics
        box = self.inbox.get(topic)
        handler_key = topic

        seen = self.stamps.setdefault(topic, set())

        def reject(why: str) -> None:
            self.rejected.append((topic, why))
            self.rejected_total += 1

        def on_message(data: bytes, info: dict[str, Any]) -> None:
            self.received += 1
            why = self._check_sender(topic, info)
            if why is not None:
                return reject(why)
            if len(data) < MIN_STAMPED_CDR:
                return reject(f"expected a CDR message with a stamp, got {len(data)} bytes")
            t_ns = cdr_stamp_ns(data)
            if not self.accept_stale and t_ns != 0:
                return  # a straggler of the previous trial
            if t_ns in seen:
                if t_ns == 0 and topic in RESET_STATE_TOPICS:
                    return reject(
                        "a second reset state (stamped 0) in this trial: the robot or the "
                        "cart-pole was reset during the trial, not by this learner (a sim/reset "
                        "or cartpole/reset call from outside the run)"
                    )
                return reject(
                    f"a second message stamped {t_ns / NS:.6f} s in this trial (expected one "
                    "per stamp: a copy from another publisher, or a replayed message)"
                )
            seen.add(t_ns)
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
            self.check_qos()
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
        for stamps in self.stamps.values():
            stamps.clear()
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
