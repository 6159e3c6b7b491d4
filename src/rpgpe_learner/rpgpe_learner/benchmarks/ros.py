"""``rpgpe bench ros``: the ROS transport's speed (needs ``make build``).

1. Real-time factor of the lockstep loop: one cart-pole iteration (N = 10 trials of 2 s,
   10000 steps) over sim_node + bridge_node + learner_node, no recording. Target >= 3x
   (0.66 ms per step). Timed on the second of two iterations (the first includes discovery).
2. The loop's floor (``bench_ring``): the same three hops between three rclpy processes
   with no work in them.
3. Period jitter of real-time mode: sim_node with ``ros.mode: realtime`` (500 Hz wall timer);
   the intervals between arrivals of ``joint_states`` here, p50 and p99.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

RTF_TARGET = 3.0
JITTER_SAMPLES = 2500


def bench_lockstep(run_dir: Path, domain_id: int) -> float:
    from rpgpe_learner.ros.transport import learn_over_ros

    summary = learn_over_ros(
        task_name="cartpole",
        method="riwpgpe",
        iterations=2,
        seed=0,
        run_dir=run_dir,
        record=False,
        progress=None,
        domain_id=domain_id,
    )
    rows = summary["iterations"]
    wall = rows[1]["elapsed_s"] - rows[0]["elapsed_s"]
    robot = rows[1]["robot_time_s"]
    steps = round(robot / 0.002)
    rtf = robot / wall
    print("bench ros: lockstep cart-pole iteration over ROS (3 processes, no recording)")
    print(
        f"  {steps} steps, robot time {robot:.1f} s, wall {wall:.2f} s: {1e3 * wall / steps:.3f} "
        f"ms/step, real-time factor {rtf:.2f}x (target >= {RTF_TARGET:.0f}x: "
        f"{'MET' if rtf >= RTF_TARGET else 'NOT MET'})"
    )
    return rtf


def bench_realtime(run_dir: Path, domain_id: int) -> tuple[float, float]:
    import rclpy
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState

    from rpgpe_learner.ros.bringup import Bringup

    arrivals: list[float] = []
    with Bringup(run_dir, domain_id) as b:
        b.start("robot_sim_bridge", "sim_node", params={"ros.mode": "realtime"})
        b.wait_ready(timeout=60)
        ctx = rclpy.Context()
        rclpy.init(context=ctx, domain_id=domain_id)
        try:
            from rclpy.experimental import EventsExecutor

            node = rclpy.create_node("bench_jitter", context=ctx)
            node.create_subscription(
                JointState, "/joint_states", lambda m: arrivals.append(time.perf_counter()),
                QoSProfile(depth=10),
            )  # fmt: skip
            ex = EventsExecutor(context=ctx)
            ex.add_node(node)
            deadline = time.monotonic() + 30
            while len(arrivals) < JITTER_SAMPLES + 100 and time.monotonic() < deadline:
                ex.spin_once(timeout_sec=0.1)
            node.destroy_node()
        finally:
            rclpy.try_shutdown(context=ctx)
    periods = np.diff(arrivals[100:]) * 1e3  # skip the start-up
    p50, p99 = (float(x) for x in np.percentile(periods, [50, 99]))
    dev = np.abs(periods - 2.0)
    print("bench ros: real-time mode, sim_node 500 Hz wall timer, joint_states arrivals")
    print(
        f"  {periods.size} periods: p50 {p50:.3f} ms, p99 {p99:.3f} ms, max {periods.max():.3f} "
        f"ms; |period - 2 ms| p50 {np.percentile(dev, 50):.3f} ms, p99 "
        f"{np.percentile(dev, 99):.3f} ms; mean rate {1e3 / periods.mean():.1f} Hz"
    )
    return p50, p99


def bench_ros() -> int:
    """Both figures; returns 0 if the real-time factor meets ``RTF_TARGET``, else 1."""
    from rpgpe_learner.ros.transport import choose_domain_id

    domain, _ = choose_domain_id()  # a free one in the safe range (or ROS_DOMAIN_ID)
    from rpgpe_learner.benchmarks.ring import bench_ring

    with tempfile.TemporaryDirectory(prefix="rpgpe_bench_ros_") as tmp:
        rtf = bench_lockstep(Path(tmp) / "lockstep", domain)
        floor = bench_ring(domain)
        print(
            f"  the lockstep loop runs at {rtf / floor:.2f} of the speed its three hops alone "
            f"allow; the {RTF_TARGET:.0f}x target needs {1e3 * 0.002 / RTF_TARGET:.3f} ms per "
            "step for hops and work together"
        )
        bench_realtime(Path(tmp) / "realtime", domain)
    return 0 if rtf >= RTF_TARGET else 1


if __name__ == "__main__":
    raise SystemExit(bench_ros())
