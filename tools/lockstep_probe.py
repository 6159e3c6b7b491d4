#!/usr/bin/env python3
"""Measure how fast a lockstep learner -> sim -> bridge -> learner loop runs over DDS.

Three roles mimic the per-step cart-pole protocol of ``docs/ros_protocol.md``:

* learner: on having ``/joint_states`` and ``/cartpole/joint_states`` with stamp t_k it
  publishes ``/joint_commands`` (``JointTrajectory``, one point, stamp t_k);
* sim: on a command it "advances" 2 ms and publishes ``/psmove/imu``, ``/joint_states``
  (15 joints) and ``/clock`` with stamp t_{k+1};
* bridge: on an Imu it publishes ``/cartpole/joint_states`` with stamp t_{k+1}.

No physics runs (``--work-us`` adds a busy wait per message to each role if wanted): the
figure is the cost of the transport and of the Python executor. Each configuration prints
the per-step round trip (median, p90, p99), the wall time per step over the whole run, the
CPU time per step summed over the processes, and checks that no step was lost or late.

Usage::

    .venv/bin/python tools/lockstep_probe.py                 # waits x QoS, 3 processes
    .venv/bin/python tools/lockstep_probe.py --wait events --qos reliable1 --layout robot

Waiting strategies (``--wait``):

``single``   a ``SingleThreadedExecutor`` per process, ``executor.spin_once()`` in a loop
``global``   ``rclpy.spin_once(node, timeout_sec=...)`` (global executor, add/remove per call)
``events``   ``rclpy.experimental.EventsExecutor`` (C++ event queue), ``spin_once()`` loop
``waitset``  a hand-built ``WaitSet`` over the subscriptions, ``take_message`` and the
             callback called directly: the least Python per message (private rclpy API)

Process layouts (``--layout``): ``3proc`` one process per role (the protocol as specified);
``robot`` sim and bridge share one process (two nodes, one executor; the learner apart);
``one`` all three nodes in one process (the floor: rclpy + Fast DDS intra-process).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from typing import Any

ROLES = ("learner", "sim", "bridge")
WAITS = ("single", "global", "events", "waitset")
QOS = ("reliable1", "keepall", "besteffort1")
LAYOUTS = {
    "3proc": [["sim"], ["bridge"], ["learner"]],
    "robot": [["sim", "bridge"], ["learner"]],
    "one": [["sim", "bridge", "learner"]],
}
JOINTS = [
    "torso_yaw",
    *(f"{s}_{j}" for s in "lr" for j in (
        "shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow",
        "wrist_yaw", "wrist_pitch", "wrist_roll")),
]  # fmt: skip
TASK_JOINTS = JOINTS[:5]
DT_NS = 2_000_000


def make_qos(name: str) -> Any:
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    if name == "reliable1":
        return QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
    if name == "keepall":
        return QoSProfile(
            depth=1000, history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE
        )
    if name == "besteffort1":
        return QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
    raise ValueError(f"qos: expected one of {QOS}, got {name!r}")


def busy(us: float) -> None:
    if us > 0:
        end = time.perf_counter() + us * 1e-6
        while time.perf_counter() < end:
            pass


def stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def set_stamp(stamp: Any, ns: int) -> None:
    stamp.sec, stamp.nanosec = divmod(ns, 1_000_000_000)


def topic(args: argparse.Namespace, name: str, chain: int) -> str:
    """``/name`` for one chain, ``/r<c>/name`` when ``--chains`` > 1 (one robot per chain)."""
    return f"/r{chain}{name}" if args.chains > 1 else name


class Role:
    """One node of the probe; ``done`` once the learner said stop (or finished)."""

    def __init__(self, args: argparse.Namespace, role: str, chain: int) -> None:
        from rclpy.node import Node
        from rclpy.parameter import Parameter
        from std_msgs.msg import Empty

        self.args, self.role, self.done = args, role, False
        self.node = Node(
            f"{role}{chain}",
            parameter_overrides=[Parameter("use_sim_time", value=bool(args.sim_time))],
            start_parameter_services=not args.no_param_services,
        )
        self.qos = make_qos(args.qos)
        self.expect_pubs: list[str] = []  # topics that must have a publisher before we start
        self.expect_subs: list[str] = []  # topics that must have a subscriber before we start
        if role != "learner":
            self.node.create_subscription(Empty, "/probe_stop", self.on_stop, 10)

    def on_stop(self, msg: Any) -> None:
        self.done = True

    def matched(self) -> bool:
        n = self.node
        return all(n.count_publishers(t) >= 1 for t in self.expect_pubs) and all(
            n.count_subscribers(t) >= 1 for t in self.expect_subs
        )


class Sim(Role):
    def __init__(self, args: argparse.Namespace, chain: int) -> None:
        super().__init__(args, "sim", chain)
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import Imu, JointState
        from trajectory_msgs.msg import JointTrajectory

        n, q = self.node, self.qos
        self.pub_js = n.create_publisher(JointState, topic(args, "/joint_states", chain), q)
        self.pub_imu = n.create_publisher(Imu, topic(args, "/psmove/imu", chain), q)
        self.pub_clock = n.create_publisher(Clock, topic(args, "/clock", chain), q)
        self.js = JointState(name=JOINTS, position=[0.0] * 15, velocity=[0.0] * 15)
        self.js.effort = [0.0] * 15
        self.imu, self.clock = Imu(), Clock()
        n.create_subscription(
            JointTrajectory, topic(args, "/joint_commands", chain), self.on_command, q
        )
        self.expect_pubs = [topic(args, "/joint_commands", chain)]
        self.expect_subs = [topic(args, t, chain) for t in ("/joint_states", "/psmove/imu")]

    def on_command(self, msg: Any) -> None:
        busy(self.args.work_us)
        t1 = stamp_ns(msg.header.stamp) + DT_NS
        set_stamp(self.js.header.stamp, t1)
        set_stamp(self.imu.header.stamp, t1)
        self.js.position = list(msg.points[0].positions) + [0.0] * 10
        self.imu.angular_velocity.y = float(msg.points[0].velocities[1])
        self.pub_imu.publish(self.imu)  # the critical path (-> bridge -> learner) first
        self.pub_js.publish(self.js)
        if (t1 // DT_NS) % self.args.clock_every == 0:
            set_stamp(self.clock.clock, t1)
            self.pub_clock.publish(self.clock)


class Bridge(Role):
    def __init__(self, args: argparse.Namespace, chain: int) -> None:
        super().__init__(args, "bridge", chain)
        from sensor_msgs.msg import Imu, JointState

        n, q = self.node, self.qos
        self.pub = n.create_publisher(JointState, topic(args, "/cartpole/joint_states", chain), q)
        self.cp = JointState(name=["cart", "pole"], position=[0.0, 3.14], velocity=[0.0, 0.0])
        n.create_subscription(Imu, topic(args, "/psmove/imu", chain), self.on_imu, q)
        self.expect_pubs = [topic(args, "/psmove/imu", chain)]
        self.expect_subs = [topic(args, "/cartpole/joint_states", chain)]

    def on_imu(self, msg: Any) -> None:
        busy(self.args.work_us)
        self.cp.header.stamp = msg.header.stamp
        self.cp.effort = [msg.angular_velocity.y, 0.0]
        self.pub.publish(self.cp)


class Learner(Role):
    """Drives ``--chains`` robots; each chain runs (warmup + steps) / chains steps."""

    def __init__(self, args: argparse.Namespace) -> None:
        super().__init__(args, "learner", 0)
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Empty
        from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

        n, q = self.node, self.qos
        self.steps_per_chain = (args.warmup + args.steps) // args.chains
        self.warm_per_chain = args.warmup // args.chains
        self.times: list[float] = []
        self.bad = self.finished = 0
        self.chains: list[dict[str, Any]] = []
        for c in range(args.chains):
            cmd = JointTrajectory(joint_names=TASK_JOINTS)
            cmd.points = [JointTrajectoryPoint(positions=[0.0] * 5, velocities=[0.0] * 5)]
            pub = n.create_publisher(JointTrajectory, topic(args, "/joint_commands", c), q)
            ch: dict[str, Any] = {"k": 0, "js": None, "cp": None, "t": 0.0, "cmd": cmd, "pub": pub}
            self.chains.append(ch)
            n.create_subscription(
                JointState, topic(args, "/joint_states", c), self.handler(ch, "js"), q
            )
            n.create_subscription(
                JointState, topic(args, "/cartpole/joint_states", c), self.handler(ch, "cp"), q
            )
            self.expect_pubs += [topic(args, t, c) for t in ("/joint_states", "/cartpole/joint_states")]  # fmt: skip  # noqa: E501
            self.expect_subs += [topic(args, "/joint_commands", c)]
        self.pub_stop = n.create_publisher(Empty, "/probe_stop", 10)

    def matched(self) -> bool:
        return super().matched() and self.node.count_subscribers("/probe_stop") >= 2 * len(
            self.chains
        )

    def handler(self, ch: dict[str, Any], key: str) -> Any:
        def on_state(msg: Any) -> None:
            t = stamp_ns(msg.header.stamp)
            self.bad += t != (ch["k"] + 1) * DT_NS
            ch[key] = t
            self.maybe_step(ch)

        return on_state

    def maybe_step(self, ch: dict[str, Any]) -> None:
        k = ch["k"]
        want = (k + 1) * DT_NS
        if ch["js"] != want or ch["cp"] != want:
            return
        if k >= self.warm_per_chain:
            self.times.append(time.perf_counter() - ch["t"])
        busy(self.args.work_us)
        ch["k"] = k = k + 1
        if k >= self.steps_per_chain:
            self.finished += 1
            self.done = self.finished == len(self.chains)
            return
        self.send(ch, k)

    def send(self, ch: dict[str, Any], k: int) -> None:
        cmd = ch["cmd"]
        set_stamp(cmd.header.stamp, k * DT_NS)
        cmd.points[0].positions = [1e-3 * k] * 5
        cmd.points[0].velocities = [1e-3 * k] * 5
        ch["t"] = time.perf_counter()
        ch["pub"].publish(cmd)

    def start(self) -> None:
        for ch in self.chains:
            self.send(ch, 0)

    def stop_others(self) -> None:
        from std_msgs.msg import Empty

        for _ in range(3):
            self.pub_stop.publish(Empty())
            time.sleep(0.05)

    def result(self, wall: float) -> dict[str, Any]:
        a, times = self.args, sorted(self.times)
        n, total = len(times), self.steps_per_chain * len(self.chains)
        return {
            "wait": a.wait,
            "qos": a.qos,
            "layout": a.layout,
            "chains": a.chains,
            "sim_time": bool(a.sim_time),
            "clock_every": a.clock_every,
            "param_services": not a.no_param_services,
            "work_us": a.work_us,
            "steps": total,
            "lost_or_late": int(self.bad),
            "median_ms": 1e3 * statistics.median(times) if n else None,
            "p90_ms": 1e3 * times[int(0.9 * n)] if n else None,
            "p99_ms": 1e3 * times[int(0.99 * n)] if n else None,
            # throughput: wall time of the whole run (warm-up included) per step of all chains
            "wall_ms_per_step": 1e3 * wall / total,
            "wall_s": wall,
        }


class Spinner:
    """``spinner(timeout)`` handles at most one batch of ready messages; ``close()``."""

    def __init__(self, wait: str, nodes: list[Any]) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.executor: Any = None
        if wait == "single":
            self.executor = SingleThreadedExecutor()
        elif wait == "events":
            from rclpy.experimental import EventsExecutor

            self.executor = EventsExecutor()
        elif wait == "global":
            self._spin = lambda timeout: [rclpy.spin_once(n, timeout_sec=timeout) for n in nodes]
            return
        elif wait == "waitset":
            from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

            self.subs = [s for n in nodes for s in n.subscriptions]
            handle = nodes[0].context.handle
            self.ws = _rclpy.WaitSet(len(self.subs), 0, 0, 0, 0, 0, handle)
            self.by_ptr = {s.handle.pointer: s for s in self.subs}
            self._spin = self._spin_waitset
            return
        else:
            raise ValueError(f"wait: expected one of {WAITS}, got {wait!r}")
        for n in nodes:
            self.executor.add_node(n)
        self._spin = lambda timeout: self.executor.spin_once(timeout_sec=timeout)

    def _spin_waitset(self, timeout: float) -> None:
        ws = self.ws
        ws.clear_entities()
        for s in self.subs:
            ws.add_subscription(s.handle)
        ws.wait(int(timeout * 1e9))
        for ptr in ws.get_ready_entities("subscription"):
            s = self.by_ptr[ptr]
            taken = s.handle.take_message(s.msg_type, s.raw)
            if taken is not None:
                s.callback(taken[0])

    def __call__(self, timeout: float) -> None:
        self._spin(timeout)

    def close(self) -> None:
        if self.executor is not None:
            self.executor.shutdown()


def run_process(args: argparse.Namespace, roles: list[str]) -> int:
    """Host ``roles`` (one node each, all chains) in this process; print a JSON line."""
    import rclpy

    rclpy.init(args=[])
    nodes: list[Role] = []
    learner: Learner | None = None
    for role in roles:
        if role == "learner":
            nodes.append(learner := Learner(args))
        for c in range(args.chains if role != "learner" else 0):
            nodes.append(Sim(args, c) if role == "sim" else Bridge(args, c))
    deadline = time.monotonic() + 30.0
    while not all(r.matched() for r in nodes):
        if time.monotonic() > deadline:
            print(json.dumps({"roles": roles, "error": "discovery timed out"}), flush=True)
            return 1
        time.sleep(0.02)
    spin = Spinner(args.wait, [r.node for r in nodes])
    cpu0 = time.process_time()
    if learner is not None:
        time.sleep(1.0)  # readers and writers matched on both sides
        t0 = time.perf_counter()
        learner.start()
    # the learner's process ends when the learner is done; the others when told to stop
    while rclpy.ok() and not (learner.done if learner is not None else all(r.done for r in nodes)):
        spin(1.0)
        if learner is not None and time.perf_counter() - t0 > 120.0:
            break
    out: dict[str, Any] = {"roles": roles, "cpu_s": time.process_time() - cpu0}
    if learner is not None:
        out.update(learner.result(time.perf_counter() - t0))
        learner.stop_others()
    print(json.dumps(out), flush=True)
    spin.close()
    for r in nodes:
        r.node.destroy_node()
    rclpy.try_shutdown()
    return 0


def run_config(args: argparse.Namespace, wait: str, qos: str) -> dict[str, Any]:
    from rpgpe_learner.ros.workspace import FASTDDS_PROFILE_VARS, LOCALHOST_PROFILE

    env = dict(os.environ, ROS_DOMAIN_ID=str(args.domain))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    for var in FASTDDS_PROFILE_VARS:  # the transport of the system's simulated runs
        env.setdefault(var, os.environ.get(var) or str(LOCALHOST_PROFILE))
    common = [
        "--wait", wait, "--qos", qos, "--steps", str(args.steps), "--layout", args.layout,
        "--warmup", str(args.warmup), "--work-us", str(args.work_us),
        "--chains", str(args.chains), "--clock-every", str(args.clock_every),
    ]  # fmt: skip
    if args.sim_time:
        common.append("--sim-time")
    if args.no_param_services:
        common.append("--no-param-services")
    procs = [
        subprocess.Popen(
            [sys.executable, __file__, "--roles", ",".join(roles), *common],
            env=env,
            stdout=subprocess.PIPE,
            text=True,
        )
        for roles in LAYOUTS[args.layout]
    ]
    outs = []
    try:
        for p in reversed(procs):  # the learner's process is last
            outs.append(p.communicate(timeout=240)[0])
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    lines = [json.loads(ln) for o in outs for ln in o.splitlines() if ln.startswith("{")]
    result = next((r for r in lines if "learner" in r["roles"] or "error" in r), None)
    if result is None or "error" in result:
        return {"wait": wait, "qos": qos, "error": result or outs}
    cpu = sum(r["cpu_s"] for r in lines)
    result["cpu_ms_per_step"] = 1e3 * cpu / result["steps"]
    result["cpu_ms_per_step_by_process"] = {
        "+".join(r["roles"]): round(1e3 * r["cpu_s"] / result["steps"], 4) for r in lines
    }
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--roles", help=argparse.SUPPRESS)
    parser.add_argument("--wait", choices=WAITS, action="append")
    parser.add_argument("--qos", choices=QOS, action="append")
    parser.add_argument("--layout", choices=sorted(LAYOUTS), default="3proc")
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--warmup", type=int, default=100)
    parser.add_argument("--work-us", type=float, default=0.0, help="busy wait per message")
    parser.add_argument("--sim-time", action="store_true", help="use_sim_time on every node")
    parser.add_argument("--clock-every", type=int, default=1, help="publish /clock every N steps")
    parser.add_argument("--no-param-services", action="store_true")
    parser.add_argument("--chains", type=int, default=1, help="robots driven in parallel")
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument("--json", help="append every result to this JSON-lines file")
    parser.add_argument("--domain", type=int, help="ROS_DOMAIN_ID (default: a free one, 0-101)")
    args = parser.parse_args()
    if args.roles:
        args.wait, args.qos = args.wait[0], args.qos[0]
        return run_process(args, args.roles.split(","))
    if args.domain is None:
        from rpgpe_learner.ros.transport import choose_domain_id

        args.domain = choose_domain_id()[0]
    for _ in range(args.repeat):
        for wait in args.wait or WAITS:
            for qos in args.qos or QOS:
                r = run_config(args, wait, qos)
                if args.json:
                    with open(args.json, "a") as f:
                        f.write(json.dumps(r) + "\n")
                if "error" in r:
                    print(f"{wait:8s} {qos:12s} ERROR {r['error']}", flush=True)
                    continue
                print(
                    f"{wait:8s} {qos:12s} {args.layout:5s} x{args.chains} round trip median "
                    f"{r['median_ms']:.3f} p90 {r['p90_ms']:.3f} p99 {r['p99_ms']:.3f} ms | "
                    f"wall {r['wall_ms_per_step']:.3f} ms/step | cpu "
                    f"{r['cpu_ms_per_step']:.3f} ms/step | lost/late {r['lost_or_late']}",
                    flush=True,
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
