"""The learner refuses foreign publishers on the run's topics (issue 9): rclpy tells a
subscriber nothing about a message's sender, so a second publisher on a state topic would mix
its messages into the trials, and one on a command topic could move the robot."""

from __future__ import annotations

import time
from typing import Any

import pytest

rclpy = pytest.importorskip("rclpy")

from rpgpe_learner.experience.episodes import CARTPOLE_TOPICS  # noqa: E402
from rpgpe_learner.experience.trial_record import TRIAL_TOPIC  # noqa: E402
from rpgpe_learner.ros.link import ForeignPublishers, RosLink, TrialStalled  # noqa: E402


def _until(cond, timeout: float = 10.0) -> bool:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


@pytest.fixture
def context():  # type: ignore[no-untyped-def]
    ctx = rclpy.Context()
    # a domain of its own (other test files' nodes must not count as foreign here; see
    # test_ros_learning.new_domain for the split of 0..101)
    rclpy.init(context=ctx, domain_id=84)
    yield ctx
    ctx.try_shutdown()


def test_a_second_publisher_on_a_state_or_command_topic_is_refused_and_named(context) -> None:  # type: ignore[no-untyped-def]
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from trajectory_msgs.msg import JointTrajectory

    learner = rclpy.create_node("learner_node", context=context)
    ex = SingleThreadedExecutor(context=context)
    ex.add_node(learner)
    link = RosLink(learner, ex, record={}, decode={"/cartpole/joint_states": JointState})
    cmd = learner.create_publisher(JointTrajectory, "/joint_commands", 1)
    device = rclpy.create_node("bridge_node", context=context)
    device.create_publisher(JointState, "/cartpole/joint_states", 10)
    assert _until(lambda: link.subscriptions["/cartpole/joint_states"].get_publisher_count() == 1)
    link.check_publishers([cmd])  # the run's own nodes: one publisher per topic

    stray = rclpy.create_node("stray_node", namespace="/lab", context=context)
    stray.create_publisher(JointState, "/cartpole/joint_states", 10)
    assert _until(lambda: link.subscriptions["/cartpole/joint_states"].get_publisher_count() == 2)
    with pytest.raises(ForeignPublishers) as err:
        link.check_publishers([cmd])
    msg = str(err.value)
    assert "/cartpole/joint_states has 2 publishers (/bridge_node, /lab/stray_node)" in msg
    assert "/joint_commands" not in msg
    stray.destroy_node()
    assert _until(lambda: link.subscriptions["/cartpole/joint_states"].get_publisher_count() == 1)
    link.check_publishers([cmd])  # gone again: accepted

    # a second commander, and a node forging trial records under the learner's own name
    commander = rclpy.create_node("teleop", context=context)
    commander.create_publisher(JointTrajectory, "/joint_commands", 1)
    forger = rclpy.create_node("learner_node", context=context)
    forger.create_publisher(Float64MultiArray, TRIAL_TOPIC, 1)
    assert _until(lambda: len(learner.get_publishers_info_by_topic(TRIAL_TOPIC)) == 2)
    assert _until(lambda: len(learner.get_publishers_info_by_topic("/joint_commands")) == 2)
    with pytest.raises(ForeignPublishers) as err:
        link.check_publishers([cmd])
    msg = str(err.value)
    assert "/joint_commands has 2 publishers (/learner_node, /teleop)" in msg
    assert f"{TRIAL_TOPIC} has 2 publishers (/learner_node, /learner_node)" in msg
    for n in (commander, forger, device, learner):
        n.destroy_node()


def test_a_publisher_discovered_before_its_node_name_is_reported_by_name(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """DDS discovers an endpoint before the node information that names it; meanwhile the
    graph says _NODE_NAME_UNKNOWN_ (seen once in CI).  The report waits for the name, and
    says so plainly when it never comes."""
    from types import SimpleNamespace

    from rpgpe_learner.ros import link as ros_link

    def info(name: str) -> SimpleNamespace:
        ns = "_NODE_NAMESPACE_UNKNOWN_" if name == ros_link.UNKNOWN_NODE_NAME else "/"
        return SimpleNamespace(node_name=name, node_namespace=ns)

    class Graph:
        def __init__(self, unnamed_queries: int) -> None:
            self.unnamed_queries, self.queries = unnamed_queries, 0

        def get_publishers_info_by_topic(self, topic: str) -> list[SimpleNamespace]:
            self.queries += 1
            late = ros_link.UNKNOWN_NODE_NAME if self.queries <= self.unnamed_queries else "stray"
            return [info("bridge_node"), info(late)]

    def link_on(graph: Graph) -> RosLink:
        link = RosLink.__new__(RosLink)
        link.node = graph
        link.checked = [SimpleNamespace(topic_name="/cartpole/joint_states")]
        link.pub_trials = SimpleNamespace(topic_name=TRIAL_TOPIC)
        return link

    graph = Graph(unnamed_queries=3)
    with pytest.raises(ForeignPublishers) as err:
        link_on(graph).check_publishers()
    assert "/cartpole/joint_states has 2 publishers (/bridge_node, /stray)" in str(err.value)

    monkeypatch.setattr(ros_link, "NAME_RESOLVE_TIMEOUT", 0.2)
    graph = Graph(unnamed_queries=10**9)
    started = time.monotonic()
    with pytest.raises(ForeignPublishers) as err:
        link_on(graph).check_publishers()
    assert time.monotonic() - started < 2.0
    assert "2 publishers (/bridge_node, a node not yet named by discovery)" in str(err.value)


def _stamped(cls: Any, t_ns: int) -> Any:
    """A finite message of ``cls`` stamped ``t_ns`` (what a forger of the topic sends)."""
    msg = cls()
    sec, nanosec = divmod(t_ns, 1_000_000_000)
    stamp = msg.clock if hasattr(msg, "clock") else msg.header.stamp
    stamp.sec, stamp.nanosec = sec, nanosec
    if hasattr(msg, "name"):
        msg.name = ["cart", "pole"]
        msg.position, msg.velocity = [0.1, 3.0], [0.0, 0.0]
    return msg


def _input_topics() -> list[tuple[str, Any]]:
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Imu, JointState

    return [
        ("/joint_states", JointState),
        ("/cartpole/joint_states", JointState),
        ("/psmove/imu", Imu),
        ("/clock", Clock),
    ]


@pytest.mark.parametrize(
    ("topic", "executor"),
    [(t, "events") for t in ("/joint_states", "/cartpole/joint_states", "/psmove/imu", "/clock")]
    + [("/cartpole/joint_states", "single_threaded")],
)
def test_a_publisher_that_lives_milliseconds_is_refused_by_sequence_number(  # type: ignore[no-untyped-def]
    context, topic: str, executor: str
) -> None:
    """Issue 23, item 1: a publisher that lives ~20 ms and sends 5 finite messages during a
    trial is gone before the graph shows it, and its messages were taken as the robot's
    (the returns changed, exit 0, no line). Each is now refused, counted and named by its
    publication sequence number (a second publisher numbers from 1 again), whatever its
    stamp; the run's own publisher goes on being accepted; a second message with a stamp
    already seen in the trial is refused too."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor  # what learner_node runs on

    cls = dict(_input_topics())[topic]
    from rpgpe_learner.ros.player import message_class

    assert message_class(CARTPOLE_TOPICS[topic]) is cls
    learner = rclpy.create_node("learner_node", context=context)
    ex = (EventsExecutor if executor == "events" else SingleThreadedExecutor)(context=context)
    ex.add_node(learner)
    decode = {topic: cls} if topic.endswith("joint_states") else {}
    record = {} if decode else {topic: CARTPOLE_TOPICS[topic]}
    link = RosLink(learner, ex, record=record, decode=decode, qos_depth=100)
    link.start_recording()
    device = rclpy.create_node("device_node", context=context)
    pub = device.create_publisher(cls, topic, 100)
    assert _until(lambda: pub.get_subscription_count() == 1)
    ms = 1_000_000
    for k in range(1, 21):  # the run's own stream: 20 steps of 2 ms
        pub.publish(_stamped(cls, 2 * k * ms))
    assert link.spin_until(lambda: link.received == 20, timeout=10.0)
    assert link.rejected == []

    stray = rclpy.create_node("stray", context=context)
    forger = stray.create_publisher(cls, topic, 100)
    assert _until(lambda: forger.get_subscription_count() == 1)
    for k in range(5):  # new stamps (41, 43, ... ms): no stamp check could tell
        forger.publish(_stamped(cls, (41 + 2 * k) * ms))
    stray.destroy_node()
    for k in range(21, 26):  # and the run's stream goes on
        pub.publish(_stamped(cls, 2 * k * ms))
    assert _until(lambda: (ex.spin_once(timeout_sec=0.05), link.received)[1] == 30)
    assert link.rejected_total == 5, link.rejected
    for where, why in link.rejected:
        assert where == topic
        assert "from a second publisher: its publication sequence number" in why
        assert "not after 20" in why or "not after 25" in why
    if decode:
        assert sorted(link.inbox[topic]) == [2 * k * ms for k in range(1, 26)]
    else:
        assert sorted(t for _, t, _ in link.buffer or []) == [2 * k * ms for k in range(1, 26)]
    # the trial ends invalid (and runs again): the refusal is named
    with pytest.raises(TrialStalled, match=f"{topic}: input rejected: from a second publisher"):
        link.spin_until(lambda: False, timeout=0.5)

    # a copy of a stamp the trial has already seen, from the run's own publisher; a second
    # state stamped 0 is a reset during the trial (issue 23, item 4: a foreign sim/reset
    # mid-trial stalled the trial 5 s and was never named)
    link.reset([])
    pub.publish(_stamped(cls, 0))
    pub.publish(_stamped(cls, 0))
    assert _until(lambda: (ex.spin_once(timeout_sec=0.05), link.received)[1] == 32)
    if topic.endswith("joint_states"):
        assert link.rejected == [
            (
                topic,
                "a second reset state (stamped 0) in this trial: the robot or the cart-pole "
                "was reset during the trial, not by this learner (a sim/reset or cartpole/reset "
                "call from outside the run)",
            )
        ]
    else:
        assert [w for _, w in link.rejected] == [
            "a second message stamped 0.000000 s in this trial (expected one per stamp: a "
            "copy from another publisher, or a replayed message)"
        ]
    link.reset([])
    pub.publish(_stamped(cls, 2 * 30 * ms))
    pub.publish(_stamped(cls, 2 * 30 * ms))
    assert _until(lambda: (ex.spin_once(timeout_sec=0.05), link.received)[1] == 34)
    assert link.rejected == [
        (
            topic,
            "a second message stamped 0.060000 s in this trial (expected one per stamp: "
            "a copy from another publisher, or a replayed message)",
        )
    ]
    ex.shutdown()
    for n in (device, learner):
        n.destroy_node()


def test_a_sequence_number_not_above_the_last_is_another_publishers() -> None:
    """The rule itself: 1, 2, 3 accepted; a repeated number or a lower one refused (and
    naming the graph's publishers); the last accepted number stays the reference; without
    numbers (a middleware that gives none) nothing is refused here."""
    from types import SimpleNamespace

    link = RosLink.__new__(RosLink)
    link.sequence = {}
    link.node = SimpleNamespace(
        get_publishers_info_by_topic=lambda _t: [
            SimpleNamespace(node_name="bridge_node", node_namespace="/")
        ]
    )

    def check(seq: int | None) -> str | None:
        return link._check_sender("/t", {"publication_sequence_number": seq})

    assert [check(s) for s in (1, 2, 3)] == [None, None, None]
    why = check(3)
    assert why is not None and "its publication sequence number 3 is not after 3" in why
    assert "publishers now: /bridge_node" in why
    assert check(1) is not None and link.sequence["/t"] == 3
    assert check(4) is None and check(None) is None and link.sequence["/t"] == 4
