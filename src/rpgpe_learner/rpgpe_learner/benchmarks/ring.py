"""The floor under the lockstep loop: three rclpy processes in a ring, doing nothing else.

A lockstep cart-pole step has three DDS hops on its critical path: learner_node's command
to sim_node, sim_node's ``psmove/imu`` to bridge_node, bridge_node's
``cartpole/joint_states`` back to the learner. This benchmark times exactly that ring with
no physics, no policy and no checks: this process publishes a ``JointState`` stamped k, a
relay process republishes it on the next topic, a second relay on the third, and the next
message leaves when the stamp k comes back. The same message type, QoS (reliable, depth 1),
executor (``EventsExecutor``) and transport confinement as the system's nodes. What a cycle
costs here, no node of the system can undercut; the real-time factor it allows is
``2 ms / cycle``.

Run as ``python -m rpgpe_learner.benchmarks.ring relay IN OUT`` it is one relay.
"""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
import time
from typing import Any

import numpy as np

#: messages around the ring (after ``WARMUP``); a lockstep trial is 1000 steps
CYCLES = 5000
WARMUP = 500
TOPICS = ("bench_ring/a", "bench_ring/b", "bench_ring/c")


def _message(k: int) -> Any:
    from sensor_msgs.msg import JointState

    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * 2_000_000, 1_000_000_000)
    msg.name = [f"j{i}" for i in range(15)]  # what joint_states carries
    msg.position = [0.0] * 15
    msg.velocity = [0.0] * 15
    return msg


def relay(topic_in: str, topic_out: str) -> None:
    """Republish every message of ``topic_in`` on ``topic_out`` until the process is ended."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = rclpy.create_node(f"bench_ring_{topic_out.rsplit('/', 1)[-1]}")
    pub = node.create_publisher(JointState, topic_out, QoSProfile(depth=1))
    node.create_subscription(JointState, topic_in, pub.publish, QoSProfile(depth=1))
    ex = EventsExecutor()
    ex.add_node(node)
    try:  # (EventsExecutor.spin() of these wheels does not deliver: spin_once does)
        while rclpy.ok():
            ex.spin_once(timeout_sec=0.5)
    except (KeyboardInterrupt, ExternalShutdownException):  # SIGINT / SIGTERM
        pass
    finally:
        rclpy.try_shutdown()


def ring(
    domain_id: int, cycles: int = CYCLES, warmup: int = WARMUP, relays_out: list[Any] | None = None
) -> np.ndarray:
    """Seconds per cycle of ``cycles`` messages around the three-process ring (after
    ``warmup`` more); ``relays_out`` (tests) receives the relay processes."""
    from rpgpe_learner.ros.workspace import FASTDDS_PROFILE_VARS, LOCALHOST_PROFILE

    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    for var in FASTDDS_PROFILE_VARS:  # confined like the system's simulated runs
        env.setdefault(var, os.environ.get(var) or str(LOCALHOST_PROFILE))
    # this process's own rclpy context reads them at init; put back afterwards, so that
    # nothing started later from this process (a hardware run, a test) inherits them
    names = ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", *FASTDDS_PROFILE_VARS)
    saved = {k: os.environ.get(k) for k in names}
    os.environ.update({k: env[k] for k in names})
    try:
        return _ring(domain_id, env, cycles, warmup, relays_out)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _ring(
    domain_id: int, env: dict[str, str], cycles: int, warmup: int, relays_out: list[Any] | None
) -> np.ndarray:
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState

    relays = [
        subprocess.Popen(
            [sys.executable, "-m", "rpgpe_learner.benchmarks.ring", "relay", a, b],
            env=env,
            stdout=subprocess.DEVNULL,
        )
        for a, b in itertools.pairwise(TOPICS)
    ]
    if relays_out is not None:
        relays_out.extend(relays)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    try:
        node = rclpy.create_node("bench_ring_head", context=ctx)
        pub = node.create_publisher(JointState, TOPICS[0], QoSProfile(depth=1))
        back: list[int] = []

        def arrived(m: Any) -> None:
            back.append(m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec)

        node.create_subscription(JointState, TOPICS[-1], arrived, QoSProfile(depth=1))
        ex = EventsExecutor(context=ctx)
        ex.add_node(node)
        # the ring is up once a message goes round (discovery takes a few seconds)
        deadline = time.monotonic() + 60.0
        while not back:
            if time.monotonic() > deadline:
                raise RuntimeError("bench ring: expected the relays to answer within 60 s, none")
            pub.publish(_message(0))
            ex.spin_once(timeout_sec=0.2)
        times = np.empty(warmup + cycles)
        for k in range(1, warmup + cycles + 1):
            t0 = time.perf_counter()
            msg = _message(k)
            want = k * 2_000_000
            pub.publish(msg)
            while not back or back[-1] != want:
                ex.spin_once(timeout_sec=1.0)
            times[k - 1] = time.perf_counter() - t0
        node.destroy_node()
        return times[warmup:]
    finally:
        rclpy.try_shutdown(context=ctx)
        for p in relays:
            p.terminate()
        for p in relays:
            p.wait(timeout=10)


def bench_ring(domain_id: int) -> float:
    """Print the ring's cycle time; returns the real-time factor it allows (median)."""
    per = ring(domain_id) * 1e3
    p50, p90, p99 = (float(x) for x in np.percentile(per, [50, 90, 99]))
    print("bench ros: the lockstep loop's floor: 3 rclpy processes in a ring, no work")
    print(
        f"  {per.size} cycles: median {p50:.3f} ms, p90 {p90:.3f} ms, p99 {p99:.3f} ms per "
        f"cycle; at most {2.0 / p50:.2f}x real time for a 2 ms step with three hops"
    )
    return 2.0 / p50


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "relay":
        relay(sys.argv[2], sys.argv[3])
    else:
        raise SystemExit("usage: python -m rpgpe_learner.benchmarks.ring relay TOPIC_IN TOPIC_OUT")
