"""Hung nodes: each node publishes ~/heartbeat from its own executor with MANUAL_BY_TOPIC
liveliness, so a node whose callbacks stop (a deadlock, a long block; its DDS threads still
running) loses its liveliness at the learner within the lease, and the learner stops."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest

rclpy = pytest.importorskip("rclpy")

from rpgpe_learner.ros.link import HEARTBEAT_LEASE, NodeHung, RosLink  # noqa: E402


class Spinner(threading.Thread):
    """Spins a node's executor until paused: a paused node's callbacks (its timer) hang."""

    def __init__(self, executor: Any) -> None:
        super().__init__(daemon=True)
        self.ex, self.running, self.done = executor, threading.Event(), threading.Event()
        self.running.set()

    def run(self) -> None:
        while not self.done.is_set():
            if self.running.is_set():
                self.ex.spin_once(timeout_sec=0.02)
            else:
                time.sleep(0.01)


@pytest.fixture
def system(request: pytest.FixtureRequest) -> Iterator[tuple[RosLink, Spinner, Any]]:
    from psmove_bridge.bridge_node import BridgeNode
    from rclpy.executors import SingleThreadedExecutor

    ctx_l, ctx_n = rclpy.Context(), rclpy.Context()
    rclpy.init(context=ctx_l, domain_id=83)  # 83: this file's (test_ros_learning.new_domain)
    rclpy.init(context=ctx_n, domain_id=83)
    learner = rclpy.create_node("learner_node", context=ctx_l)
    ex_l = SingleThreadedExecutor(context=ctx_l)
    ex_l.add_node(learner)
    lease = getattr(request, "param", HEARTBEAT_LEASE)  # learner_node's ros.heartbeat_lease
    link = RosLink(
        learner, ex_l, record={}, decode={}, heartbeats=["bridge_node"], heartbeat_lease=lease
    )
    bridge = BridgeNode(context=ctx_n)
    ex_n = SingleThreadedExecutor(context=ctx_n)
    ex_n.add_node(bridge)
    spinner = Spinner(ex_n)
    spinner.start()
    yield link, spinner, ex_l
    spinner.done.set()
    spinner.join(2)
    for ctx in (ctx_l, ctx_n):
        ctx.try_shutdown()


def _spin(ex: Any, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.02)


def test_a_node_whose_callbacks_stop_is_reported_hung_within_the_lease(
    system: tuple[RosLink, Spinner, Any],
) -> None:
    link, spinner, ex = system
    _spin(ex, 2.0)  # discovery and a few heartbeats
    link.check_alive()  # alive: nothing raised
    spinner.running.clear()  # bridge_node's executor stops: its DDS threads do not
    stopped = time.monotonic()
    while not link.hung and time.monotonic() - stopped < 10:
        ex.spin_once(timeout_sec=0.02)
    took = time.monotonic() - stopped
    assert "bridge_node" in link.hung
    assert HEARTBEAT_LEASE * 0.5 < took < HEARTBEAT_LEASE + 1.5  # the lease, not a watchdog
    with pytest.raises(NodeHung, match=r"bridge_node: no heartbeat within its 1 s liveliness"):
        link.check_alive()
    with pytest.raises(NodeHung):  # every wait of the learner checks it
        link.spin_until(lambda: False, timeout=5.0)
    spinner.running.set()  # it recovers: alive again
    _spin(ex, 1.5)
    assert not link.hung
    link.check_alive()


@pytest.mark.parametrize("system", [3.0], indirect=True)
def test_a_longer_lease_lets_a_node_pause_for_longer(system: tuple[RosLink, Spinner, Any]) -> None:
    """Issue 23, item 5: a 1.5 s pause of a node ended the run (1 s lease, fixed). With
    learner_node's ros.heartbeat_lease 3 s (the nodes still offer 1 s) the pause passes, and
    a node that stays stopped is reported after about 3 s, the message naming the lease."""
    link, spinner, ex = system
    _spin(ex, 2.0)
    link.check_alive()
    spinner.running.clear()  # a 1.5 s pause: reported at the default lease (test above)
    _spin(ex, 1.5)
    spinner.running.set()
    _spin(ex, 1.0)
    assert not link.hung
    link.check_alive()
    spinner.running.clear()  # stopped for good
    stopped = time.monotonic()
    while not link.hung and time.monotonic() - stopped < 10:
        ex.spin_once(timeout_sec=0.02)
    took = time.monotonic() - stopped
    assert "bridge_node" in link.hung
    assert 3.0 * 0.5 < took < 3.0 + 1.5, took
    with pytest.raises(NodeHung, match=r"bridge_node: no heartbeat within its 3 s liveliness"):
        link.check_alive()


def test_the_nodes_and_the_learner_agree_on_the_lease() -> None:
    from rpgpe_common.node import HEARTBEAT_LEASE as NODES  # sim, bridge and tracker nodes

    # a subscriber's lease shorter than its publisher's would make them incompatible
    assert NODES == HEARTBEAT_LEASE
    from rpgpe_learner.ros.learner_node import BOUNDS, PARAMETERS

    # learner_node's ros.heartbeat_lease: by default the nodes' lease, never below it
    assert dict(PARAMETERS)["ros.heartbeat_lease"] == NODES
    assert BOUNDS["ros.heartbeat_lease"][0] == NODES
