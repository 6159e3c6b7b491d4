#!/usr/bin/env python3
"""Which liveliness lease decides when Fast DDS reports a writer not alive: the one the
writer offers or the one its reader requests (docs/ros_protocol.md, "Liveliness").

A heartbeat writer (MANUAL_BY_TOPIC, like the nodes' ``~/heartbeat``, every 0.25 s) and a
reader in one process; the writer goes quiet for 1.5 s, beats again, then stops for good;
prints when the reader was told it lost and regained liveliness, for the given pairs of
(offered, requested) leases.

    .venv/bin/python tools/lease_probe.py [--domain-id 98] [OFFERED:REQUESTED ...]
    (default pairs: 1:1 1:3 3:3 3:10)
"""

from __future__ import annotations

import argparse
import time

import rclpy
from rclpy.duration import Duration
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import LivelinessPolicy, QoSProfile
from std_msgs.msg import Empty


def probe(offered: float, requested: float, domain_id: int) -> str:
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    try:
        w = rclpy.create_node("lease_writer", context=ctx)
        r = rclpy.create_node("lease_reader", context=ctx)

        def qos(lease: float) -> QoSProfile:
            return QoSProfile(
                depth=1,
                liveliness=LivelinessPolicy.MANUAL_BY_TOPIC,
                liveliness_lease_duration=Duration(seconds=lease),
            )

        pub = w.create_publisher(Empty, "lease_probe", qos(offered))
        events: list[str] = []
        t0 = time.monotonic()

        def on_liveliness(info: object) -> None:
            kind = "alive" if info.alive_count_change > 0 else "NOT alive"  # type: ignore[attr-defined]
            events.append(f"{kind} at {time.monotonic() - t0:.2f} s")

        r.create_subscription(
            Empty,
            "lease_probe",
            lambda _m: None,
            qos(requested),
            event_callbacks=SubscriptionEventCallbacks(liveliness=on_liveliness),
        )
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(r)

        def run(seconds: float, beat: bool) -> None:
            end, nxt = time.monotonic() + seconds, 0.0
            while time.monotonic() < end:
                if beat and time.monotonic() >= nxt:
                    pub.publish(Empty())
                    nxt = time.monotonic() + 0.25
                ex.spin_once(timeout_sec=0.02)

        run(2.0, True)  # alive
        run(1.5, False)  # a 1.5 s pause
        run(2.0, True)
        stop = time.monotonic() - t0
        run(6.0, False)  # stopped for good
        return (
            f"offered {offered:g} s, requested {requested:g} s: pause 2.00-3.50 s, "
            f"stopped at {stop:.2f} s; reader told: {', '.join(events) or 'nothing'}"
        )
    finally:
        ctx.try_shutdown()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--domain-id", type=int, default=98)
    ap.add_argument("pairs", nargs="*", default=["1:1", "1:3", "3:3", "3:10"])
    args = ap.parse_args()
    for pair in args.pairs:
        offered, requested = (float(x) for x in pair.split(":"))
        print(probe(offered, requested, args.domain_id), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
