"""``rpgpe estop [--release]``: engage or release the robot's emergency stop over ROS.

Publishes ``std_msgs/Bool`` on ``/estop`` (reliable, transient local) and waits until the
robot reports the requested state on its latched ``/sim/estopped`` (sim_node; a hardware
driver publishes or remaps it). While engaged, sim_node holds its posture and refuses every
command, and a running learner pauses; on the release it runs the interrupted trial again
and goes on.
Stopping is open to any node on the domain, as an e-stop should be. Releasing is a
deliberate call of the robot's ``sim/estop`` service (std_srvs/SetBool false; a hardware
driver offers or remaps it): sim_node refuses ``/estop`` false, which any stray script may
publish (issue 23, item 4), and logs it. Any node may still make that call: without
DDS-Security nothing tells callers apart (docs/security.md), so on a real robot the
hardware e-stop stays the one that counts.
"""

from __future__ import annotations

import time
from typing import Any

#: seconds to wait for the robot to confirm
CONFIRM_TIMEOUT = 10.0


class EstopNotConfirmed(RuntimeError):
    """No robot confirmed the requested e-stop state in time."""


def set_estop(engage: bool, *, domain_id: int | None, timeout: float = CONFIRM_TIMEOUT) -> float:
    """Request the e-stop state; return the seconds until the robot confirmed it.

    Raises:
        EstopNotConfirmed: no ``/sim/estopped`` with the requested state within ``timeout``.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Bool

    from rpgpe_learner.ros.link import ESTOP_STATE_TOPIC

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    latched = QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
    )
    node = rclpy.create_node("rpgpe_estop", context=context)
    state: list[bool] = []
    try:

        def on_state(msg: Any) -> None:
            state.append(bool(msg.data))

        node.create_subscription(Bool, ESTOP_STATE_TOPIC, on_state, latched)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        t0 = time.monotonic()
        if engage:
            node.create_publisher(Bool, "/estop", latched).publish(Bool(data=True))
        else:
            _release(node, executor, t0 + timeout, domain_id)
        while not (state and state[-1] == engage):
            if time.monotonic() - t0 > timeout:
                seen = "nothing" if not state else f"{ESTOP_STATE_TOPIC} {state[-1]}"
                raise EstopNotConfirmed(
                    f"estop: expected {ESTOP_STATE_TOPIC} {engage} within {timeout:g} s "
                    f"(domain {domain_id}), got {seen}; is the robot (sim_node) running on "
                    "this ROS_DOMAIN_ID?"
                )
            executor.spin_once(timeout_sec=0.05)
        return time.monotonic() - t0
    finally:
        node.destroy_node()
        context.try_shutdown()


def _release(node: Any, executor: Any, deadline: float, domain_id: int | None) -> None:
    """Call ``/sim/estop`` with false (the only release sim_node accepts)."""
    from std_srvs.srv import SetBool

    cli = node.create_client(SetBool, "/sim/estop")
    while not cli.service_is_ready():
        if time.monotonic() > deadline:
            raise EstopNotConfirmed(
                f"estop --release: expected the robot's /sim/estop service (domain "
                f"{domain_id}), got none; is the robot (sim_node) running on this "
                "ROS_DOMAIN_ID?"
            )
        executor.spin_once(timeout_sec=0.05)
    fut = cli.call_async(SetBool.Request(data=False))
    while not fut.done():
        if time.monotonic() > deadline:
            raise EstopNotConfirmed("estop --release: /sim/estop did not answer in time")
        executor.spin_once(timeout_sec=0.05)
