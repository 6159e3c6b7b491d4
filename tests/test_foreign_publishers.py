"""The learner refuses foreign publishers on the run's topics (issue 9): rclpy tells a
subscriber nothing about a message's sender, so a second publisher on a state topic would mix
its messages into the trials, and one on a command topic could move the robot."""

from __future__ import annotations

import time

import pytest

rclpy = pytest.importorskip("rclpy")

from rpgpe_learner.experience.trial_record import TRIAL_TOPIC  # noqa: E402
from rpgpe_learner.ros.link import ForeignPublishers, RosLink  # noqa: E402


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
