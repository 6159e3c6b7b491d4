"""The installed node executables over DDS: sim_node and bridge_node in lockstep.

Each test starts the nodes as separate processes through rpgpe_learner.ros.bringup (from the
colcon install space: run `make build` first) on its own ROS_DOMAIN_ID, and plays the
learner from this process with rclpy.
"""

from __future__ import annotations

import contextlib
import os
import re
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import free_domain
from rpgpe_learner.ros.bringup import Bringup
from rpgpe_learner.ros.workspace import DEFAULT_INSTALL_DIR

pytestmark = pytest.mark.ros

rclpy = pytest.importorskip("rclpy")
if not (
    DEFAULT_INSTALL_DIR / "robot_sim_bridge" / "lib" / "robot_sim_bridge" / "sim_node"
).exists():
    pytest.skip("the workspace is not built (make build)", allow_module_level=True)

from rclpy.node import Node  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile  # noqa: E402
from sensor_msgs.msg import Imu, JointState  # noqa: E402
from std_msgs.msg import Bool, UInt32  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402

DT_NS = 2_000_000
ARM = ["torso_yaw", "l_shoulder_pitch", "l_shoulder_roll", "l_shoulder_yaw", "l_elbow"]
_counter = iter(range(1000))


def domain_id() -> int:
    return free_domain(1, 30, next(_counter))  # 1..30 (see test_ros_learning), free


def ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def stamped_joint_states(learner: Any) -> dict[int, Any]:
    """Every ``/joint_states`` the test learner receives, by stamp (ns), once 50 have come."""
    js: dict[int, Any] = {}
    learner.node.create_subscription(
        JointState,
        "/joint_states",
        lambda m: js.update({ns(m.header.stamp): m}),
        QoSProfile(depth=2000),
    )
    assert learner.spin_until(lambda: len(js) > 50, 20.0)
    return js


@contextlib.contextmanager
def lockstep_sim(tmp_path: Path) -> Iterator[tuple[Bringup, Learner, dict[int, Any]]]:
    """A lockstep sim_node with deep queues on a free domain, the test's learner, and every
    joint state by stamp from a deep subscription matched before a trajectory's burst
    (:func:`_deep_joint_states`)."""
    dom = domain_id()
    with Bringup(tmp_path, dom) as b:
        b.start("robot_sim_bridge", "sim_node", params={"ros.qos_depth": 2000})
        b.wait_ready(timeout=40)
        learner = Learner(dom)
        try:
            yield b, learner, _deep_joint_states(learner)
        finally:
            learner.close()


@contextlib.contextmanager
def realtime_sim(
    tmp_path: Path, params: dict[str, object] | None = None
) -> Iterator[tuple[Bringup, Learner, dict[int, Any]]]:
    """A real-time sim_node on a free domain, the test's learner, and the joint states by
    stamp once 50 have come (:func:`stamped_joint_states`)."""
    dom = domain_id()
    with Bringup(tmp_path, dom) as b:
        b.start("robot_sim_bridge", "sim_node", params={"ros.mode": "realtime", **(params or {})})
        b.wait_ready(timeout=40)
        learner = Learner(dom)
        try:
            yield b, learner, stamped_joint_states(learner)
        finally:
            learner.close()


class Learner:
    """The test's side of the protocol: one node in its own context and domain."""

    def __init__(self, domain: int) -> None:
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = Node("test_learner", context=self.ctx)
        self.ex = rclpy.executors.SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.js: dict[int, JointState] = {}
        self.cp: dict[int, JointState] = {}
        self.imu: dict[int, Imu] = {}
        self.dropped: dict[str, int] = {}
        q = QoSProfile(depth=10)
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        n = self.node
        n.create_subscription(
            JointState, "/joint_states", lambda m: self.js.update({ns(m.header.stamp): m}), q
        )
        n.create_subscription(
            JointState,
            "/cartpole/joint_states",
            lambda m: self.cp.update({ns(m.header.stamp): m}),
            q,
        )
        n.create_subscription(
            Imu, "/psmove/imu", lambda m: self.imu.update({ns(m.header.stamp): m}), q
        )
        for t in ("/sim/dropped", "/cartpole/dropped"):
            n.create_subscription(
                UInt32, t, lambda m, t=t: self.dropped.update({t: m.data}), latched
            )
        self.cmd = n.create_publisher(JointTrajectory, "/joint_commands", q)
        self.imu_pub = n.create_publisher(Imu, "/psmove/imu", q)

    def spin_until(self, cond: Callable[[], bool], timeout: float = 10.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():
                return True
            self.ex.spin_once(timeout_sec=0.01)
        return cond()

    def call(self, srv: str) -> Trigger.Response:
        cli = self.node.create_client(Trigger, srv)
        assert cli.wait_for_service(timeout_sec=10.0), srv
        fut = cli.call_async(Trigger.Request())
        self.ex.spin_until_future_complete(fut, timeout_sec=10.0)
        assert fut.done(), srv
        return fut.result()

    def command(
        self, k: int, q: list[float], qd: list[float] | None = None, names: list[str] = ARM
    ) -> None:
        msg = JointTrajectory(joint_names=names)
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * DT_NS, 1_000_000_000)
        msg.points = [
            JointTrajectoryPoint(positions=q, velocities=qd if qd is not None else [0.0] * len(q))
        ]
        self.cmd.publish(msg)

    def close(self) -> None:
        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


@pytest.fixture
def system(tmp_path: Path) -> Iterator[tuple[Bringup, Learner]]:
    dom = domain_id()
    with Bringup(tmp_path, dom) as b:
        b.start("robot_sim_bridge", "sim_node")
        b.start("psmove_bridge", "bridge_node")
        b.wait_ready(timeout=40)
        learner = Learner(dom)
        try:
            yield b, learner
        finally:
            learner.close()


def test_the_bags_record_the_qos_the_nodes_offer(system: tuple[Bringup, Learner]) -> None:
    """Issue 22, item 7: every topic sim_node and bridge_node publish on the cart-pole is
    recorded with the QoS its publisher offers (reliability, durability, depth), so that a
    replay offering the recorded QoS is the live system (the bags said depth 10 for sim_node's
    depth 1)."""
    from rpgpe_learner.experience.messages import DEFAULT_QOS, TOPIC_QOS

    _, learner = system
    offered = {
        "/clock": "sim_node",
        "/joint_states": "sim_node",
        "/psmove/imu": "sim_node",
        "/sim/trial_done": "sim_node",
        "/cartpole/joint_states": "bridge_node",
    }
    found: dict[str, Any] = {}

    def seen() -> bool:
        for topic, node in offered.items():
            pubs = [
                p for p in learner.node.get_publishers_info_by_topic(topic) if p.node_name == node
            ]
            if pubs:
                found[topic] = pubs[0].qos_profile
        return len(found) == len(offered)

    assert learner.spin_until(seen), sorted(set(offered) - set(found))
    # the depth is not in the graph (discovery gives 0): the nodes' parameters say it
    from rcl_interfaces.srv import GetParameters

    depth = {}
    for node in ("sim_node", "bridge_node"):
        cli = learner.node.create_client(GetParameters, f"/{node}/get_parameters")
        assert cli.wait_for_service(timeout_sec=10.0), node
        fut = cli.call_async(GetParameters.Request(names=["ros.qos_depth"]))
        learner.ex.spin_until_future_complete(fut, timeout_sec=10.0)
        depth[node] = fut.result().values[0].integer_value
    for topic, qos in found.items():
        rec = TOPIC_QOS.get(topic, DEFAULT_QOS)
        live = (qos.reliability.name, qos.durability.name)
        assert live == (rec.reliability.name, rec.durability.name), topic
        if qos.durability.name == "VOLATILE":  # the per-step topics
            assert rec.depth == depth[offered[topic]], topic


def test_lockstep_command_moves_joints_and_drives_the_cartpole(
    system: tuple[Bringup, Learner],
) -> None:
    from psmove_bridge.cartpole import CartPole, force_from_gyro

    b, L = system
    assert L.call("/sim/reset").success and L.call("/cartpole/reset").success
    assert L.spin_until(lambda: 0 in L.js and 0 in L.cp)
    names = list(L.js[0].name)
    home = np.array(L.js[0].position)
    elbow = names.index("l_elbow")
    target = home[[names.index(n) for n in ARM]].copy()
    target[4] += 0.4  # flex the elbow: the PS Move pitches
    steps = 150
    for k in range(steps):
        want = (k + 1) * DT_NS
        L.command(k, target.tolist())
        assert L.spin_until(lambda w=want: w in L.js and w in L.cp and w in L.imu, 5.0), k
    b.check_alive()
    # exactly one joint_states per command, stamps t_k = k * 2 ms
    assert sorted(L.js) == [k * DT_NS for k in range(steps + 1)]
    q_end = np.array(L.js[steps * DT_NS].position)
    assert q_end[elbow] - home[elbow] > 0.2  # moved towards the target (PD at 500 Hz)
    assert np.allclose(
        np.delete(q_end, [names.index(n) for n in ARM]),
        np.delete(home, [names.index(n) for n in ARM]),
        atol=0.05,
    )
    # the cart-pole saw F_k = force_from_gyro(gyro pitch of the Imu stamped t_{k+1})
    ref = CartPole()
    for k in range(1, steps + 1):
        gyro = L.imu[k * DT_NS].angular_velocity.y
        f = float(force_from_gyro(gyro))
        ref.step([f])
        cp = L.cp[k * DT_NS]
        assert cp.name == ["cart", "pole"]
        assert cp.effort[0] == pytest.approx(f, abs=0, rel=0)
        assert np.array_equal(
            [cp.position[0], cp.velocity[0], cp.position[1], cp.velocity[1]], ref.state[0]
        )
    peak = max(abs(m.effort[0]) for m in L.cp.values())
    assert peak > 0.5  # the arm motion did push the cart
    assert abs(L.cp[steps * DT_NS].position[0]) > 0.0  # and it moved
    assert L.dropped == {"/sim/dropped": 0, "/cartpole/dropped": 0}


def test_bad_input_is_dropped_logged_and_posture_held(
    system: tuple[Bringup, Learner], tmp_path: Path
) -> None:
    b, L = system
    assert L.call("/sim/reset").success and L.call("/cartpole/reset").success
    assert L.spin_until(lambda: 0 in L.js and 0 in L.cp)
    home = [L.js[0].position[L.js[0].name.index(n)] for n in ARM]
    bad = [
        dict(
            q=home,
            names=["torso_yaw", "l_shoulder_pitch", "l_shoulder_roll", "l_shoulder_yaw", "nose"],
        ),
        dict(q=home[:4]),  # wrong length
        dict(q=[float("nan"), *home[1:]]),
        dict(q=[5.0, *home[1:]]),  # torso_yaw beyond its range
        dict(q=home, qd=[0.0, 1e6, 0.0, 0.0, 0.0]),  # 1e6 rad/s: beyond ros.max_velocity
    ]
    for i, case in enumerate(bad):
        L.command(0, case["q"], case.get("qd"), case.get("names", ARM))
        assert L.spin_until(lambda i=i: L.dropped.get("/sim/dropped") == i + 1), case
    # a trajectory whose points imply 50 rad/s (1 rad in 20 ms), with no velocities given
    fast = JointTrajectory(joint_names=ARM)
    for k, dq in ((1, 0.0), (11, 1.0)):
        pt = JointTrajectoryPoint(positions=[home[0], home[1] + dq, *home[2:]])
        pt.time_from_start.nanosec = k * DT_NS
        fast.points.append(pt)
    L.cmd.publish(fast)
    assert L.spin_until(lambda: L.dropped.get("/sim/dropped") == len(bad) + 1)
    # the segment from the posture to the first point counts (issue 22, item 2): 1 rad in
    # 10 ms (100 rad/s), and a jump of 1 rad at time_from_start 0
    for t_first in (5 * DT_NS, 0):
        first = JointTrajectory(joint_names=ARM)
        for k, dq in ((t_first, 1.0), (t_first + 100 * DT_NS, 1.0)):
            pt = JointTrajectoryPoint(positions=[home[0], home[1] + dq, *home[2:]])
            pt.time_from_start.nanosec = k
            first.points.append(pt)
        n = L.dropped.get("/sim/dropped", 0)
        L.cmd.publish(first)
        assert L.spin_until(lambda n=n: L.dropped.get("/sim/dropped") == n + 1), t_first
    L.command(7, home)  # stale stamp: the sim is at t = 0
    assert L.spin_until(lambda: L.dropped.get("/sim/dropped") == len(bad) + 4)
    imu = Imu()
    imu.header.stamp.sec = 1
    imu.angular_velocity.y = float("inf")
    L.imu_pub.publish(imu)
    assert L.spin_until(lambda: L.dropped.get("/cartpole/dropped") == 1)
    L.spin_until(lambda: False, 0.3)
    assert sorted(L.js) == [0] and sorted(L.cp) == [0]  # nothing stepped
    # the posture is held: a good command afterwards steps from home
    L.command(0, home)
    assert L.spin_until(lambda: DT_NS in L.js)
    q1 = [L.js[DT_NS].position[L.js[DT_NS].name.index(n)] for n in ARM]
    assert np.allclose(q1, home, atol=1e-3)
    b.check_alive()
    log = (tmp_path / "logs" / "sim_node.log").read_text()
    assert "dropped message #1: joint_commands: expected distinct names" in log
    blog = (tmp_path / "logs" / "bridge_node.log").read_text()
    assert "dropped message #1: psmove/imu: expected a finite angular velocity" in blog


def test_estop_holds_the_posture_refuses_commands_until_released(
    system: tuple[Bringup, Learner], tmp_path: Path
) -> None:
    from rpgpe_learner.ros.estop import set_estop

    b, L = system
    assert L.call("/sim/reset").success
    assert L.spin_until(lambda: 0 in L.js)
    home = [L.js[0].position[L.js[0].name.index(n)] for n in ARM]
    target = [home[0], home[1] + 0.3, *home[2:]]
    assert set_estop(True, domain_id=b.domain_id) < 10.0  # sim/estopped confirms
    for i in range(3):  # one at a time: sim_node's command queue is 1 deep
        L.command(0, target)
        assert L.spin_until(lambda i=i: L.dropped.get("/sim/dropped") == i + 1)
    L.spin_until(lambda: False, 0.3)
    assert sorted(L.js) == [0]  # nothing moved
    # issue 23, item 4: a stray /estop false (a script's default-QoS publisher) released the
    # e-stop with no warning; it is refused and logged, the robot stays stopped
    stray = Node("stray_script", context=L.ctx)
    release = stray.create_publisher(Bool, "/estop", 10)
    log_path = tmp_path / "logs" / "sim_node.log"
    for _ in range(80):  # 10 Hz until sim_node says it refused one, naming the publisher
        # (the refusal is logged at most once a second; under load the first can come before
        # sim_node's graph knows the stray node's name)
        release.publish(Bool(data=False))
        L.spin_until(lambda: False, 0.1)
        if "/stray_script" in log_path.read_text():
            break
    L.command(0, target)
    assert L.spin_until(lambda: L.dropped.get("/sim/dropped") == 4)
    assert sorted(L.js) == [0]  # still stopped
    stray.destroy_node()
    assert set_estop(False, domain_id=b.domain_id) < 10.0  # a sim/estop false call
    L.command(0, target)
    assert L.spin_until(lambda: DT_NS in L.js)  # commands are accepted again
    log = log_path.read_text()
    assert "/estop false refused: the e-stop stays engaged" in log
    assert "publishers of /estop: " in log and "/stray_script" in log
    assert "E-STOP engaged (/estop true)" in log
    assert "e-stop released (a sim/estop false call)" in log
    assert "joint_commands: e-stop engaged; holding posture" in log
    # the same as a std_srvs/SetBool service; bridge_node honours it too (its cart-pole
    # integrates no Imu while the robot reports the e-stop engaged)
    from std_srvs.srv import SetBool

    cli = L.node.create_client(SetBool, "/sim/estop")
    assert cli.wait_for_service(timeout_sec=10.0)

    def estop(on: bool) -> Any:
        fut = cli.call_async(SetBool.Request(data=on))
        L.ex.spin_until_future_complete(fut, timeout_sec=10.0)
        return fut.result()

    res = estop(True)
    assert res.success and "holding the posture" in res.message
    n = len(L.js)
    dropped = L.dropped.get("/sim/dropped", 0)
    L.command(0, target)
    assert L.spin_until(lambda: L.dropped.get("/sim/dropped") == dropped + 1)
    assert len(L.js) == n  # nothing moved
    L.cp.clear()
    L.spin_until(lambda: False, 0.5)  # the bridge has seen /sim/estopped true
    L.imu_pub.publish(_imu_msg(5 * DT_NS, 1.0))
    L.spin_until(lambda: False, 0.5)
    assert not L.cp  # the cart-pole held
    assert estop(False).success
    L.spin_until(lambda: False, 0.5)
    L.imu_pub.publish(_imu_msg(6 * DT_NS, 1.0))
    assert L.spin_until(lambda: bool(L.cp))  # integrated again
    bridge_log = (tmp_path / "logs" / "bridge_node.log").read_text()
    assert "e-stop engaged: the cart-pole holds" in bridge_log
    # any publisher stops it (issue 22, item 1): a default-QoS (volatile) one, as a safety
    # monitor's or a person's script, and a best-effort one; the latched one is set_estop's
    from rclpy.qos import ReliabilityPolicy

    state: list[bool] = []
    L.node.create_subscription(
        Bool,
        "/sim/estopped",
        lambda m: state.append(bool(m.data)),
        QoSProfile(depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL),
    )
    assert L.spin_until(lambda: state == [False], 5.0), state
    for qos in (
        QoSProfile(depth=10),
        QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT),
    ):
        pub = L.node.create_publisher(Bool, "/estop", qos)
        assert L.spin_until(lambda pub=pub: pub.get_subscription_count() >= 1, 10.0)
        for _ in range(100):  # as a monitor does, at 10 Hz: a volatile publisher's first
            pub.publish(Bool(data=True))  # message can precede the match on the far side
            if L.spin_until(lambda: state[-1] is True, 0.1):
                break
        assert state[-1] is True, (qos.reliability, state)
        assert estop(False).success  # the release: a sim/estop call (issue 23, item 4)
        assert L.spin_until(lambda: state[-1] is False, 5.0), state
        L.node.destroy_publisher(pub)
    b.check_alive()


def _imu_msg(t_ns: int, pitch_rate: float) -> Imu:
    m = Imu()
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
    m.angular_velocity.y = pitch_rate
    return m


def test_a_second_commander_is_refused_until_it_leaves(
    system: tuple[Bringup, Learner], tmp_path: Path
) -> None:
    """sim_node cannot tell whose command it receives, so while two nodes publish on
    joint_commands it refuses every command and every reset, naming both."""
    b, L = system
    assert L.call("/sim/reset").success
    assert L.spin_until(lambda: 0 in L.js)
    home = [L.js[0].position[L.js[0].name.index(n)] for n in ARM]
    target = [home[0], home[1] + 0.3, *home[2:]]
    other = Node("teleop", namespace="/lab", context=L.ctx)
    other.create_publisher(JointTrajectory, "/joint_commands", 10)
    res = L.call("/sim/reset")  # sim_node must see the second publisher (discovery), and
    for _ in range(50):  # its node's name: the graph can hold the endpoint before the name
        if not res.success and "not yet named" not in res.message:
            break
        L.spin_until(lambda: False, 0.1)
        res = L.call("/sim/reset")
    assert not res.success
    assert "expected one publisher on /joint_commands, got 2" in res.message
    assert "/lab/teleop" in res.message and "/test_learner" in res.message
    L.command(0, target)
    assert L.spin_until(lambda: L.dropped.get("/sim/dropped") == 1)
    L.spin_until(lambda: False, 0.3)
    assert sorted(L.js) == [0]  # nothing moved
    other.destroy_node()
    for _ in range(50):
        if (res := L.call("/sim/reset")).success:
            break
        L.spin_until(lambda: False, 0.1)
    assert res.success
    L.spin_until(lambda: False, 0.3)  # the commanders' cache ages out
    L.command(0, target)
    assert L.spin_until(lambda: DT_NS in L.js)  # accepted again
    for k in range(1, 10):  # a trial under way: the commander has numbered 11 commands
        L.command(k, target)
        assert L.spin_until(lambda k=k: (k + 1) * DT_NS in L.js)

    # issue 23, item 1: a commander that lives milliseconds is gone before the graph shows
    # it; its commands, stamped right, moved the robot. Its publication sequence numbers
    # start again at 1, below the trial's commander's: refused, counted and logged
    stray = Node("stray", context=L.ctx)
    forged = stray.create_publisher(JointTrajectory, "/joint_commands", 10)
    assert L.spin_until(lambda: forged.get_subscription_count() == 1)
    for _ in range(3):
        msg = JointTrajectory(joint_names=ARM)
        msg.header.stamp.nanosec = 10 * DT_NS  # the step sim_node waits for
        msg.points = [JointTrajectoryPoint(positions=target, velocities=[0.0] * len(ARM))]
        forged.publish(msg)
    # (sim_node's depth 1 may keep only the last of the three: at least one is refused)
    assert L.spin_until(lambda: L.dropped.get("/sim/dropped", 0) > 1), L.dropped
    stray.destroy_node()
    L.spin_until(lambda: False, 0.3)  # the rest of the three, if they came
    before = L.dropped["/sim/dropped"]
    L.command(10, target)  # the trial is spoiled: refused too, until the next reset
    assert L.spin_until(lambda: L.dropped["/sim/dropped"] == before + 1)
    L.spin_until(lambda: False, 0.3)
    assert sorted(L.js) == [k * DT_NS for k in range(11)]  # nothing moved
    assert L.call("/sim/reset").success
    L.js.clear()
    L.command(0, target)
    assert L.spin_until(lambda: DT_NS in L.js)  # the trial's commander goes on

    # a learner started again (its count restarts) is the commander after the next reset
    L.node.destroy_publisher(L.cmd)
    L.cmd = L.node.create_publisher(JointTrajectory, "/joint_commands", 10)
    assert L.spin_until(lambda: L.cmd.get_subscription_count() == 1)
    for _ in range(50):  # until the graph has forgotten the old publisher
        if (res := L.call("/sim/reset")).success:
            break
        L.spin_until(lambda: False, 0.1)
    assert res.success, res.message
    L.spin_until(lambda: False, 0.3)  # the commanders' cache ages out
    L.js.clear()
    L.command(0, target)
    assert L.spin_until(lambda: DT_NS in L.js)
    log = (tmp_path / "logs" / "sim_node.log").read_text()
    assert "2 publishers on /joint_commands (/lab/teleop, /test_learner): holding" in log
    assert "one publisher on /joint_commands again" in log
    assert (
        "/joint_commands: a command from a second publisher (its publication sequence number "
        in log
    )
    assert re.search(r"number [123] is not after 11, the trial's commander's last", log)
    assert "a new commander after the reset" in log
    b.check_alive()


def test_tracker_drops_images_of_the_wrong_encoding_or_size(tmp_path: Path) -> None:
    """tracker_node: a pair with a bgr8/mono8 image or a size other than camera_info's is
    dropped with a log line, counted on ball/dropped, and still acknowledged (lockstep)."""
    from sensor_msgs.msg import CameraInfo, Image
    from std_msgs.msg import Header

    dom = domain_id()
    with Bringup(tmp_path, dom) as b:
        b.start("ball_tracker", "tracker_node")
        b.wait_ready(timeout=40)
        ctx = rclpy.Context()
        rclpy.init(context=ctx, domain_id=dom)
        try:
            node = Node("test_camera", context=ctx)
            ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
            ex.add_node(node)
            q = QoSProfile(depth=50)
            latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
            dropped: list[int] = []
            acks: list[int] = []
            node.create_subscription(
                UInt32, "/ball/dropped", lambda m: dropped.append(m.data), latched
            )
            node.create_subscription(
                Header, "/ball/frame_ack", lambda m: acks.append(ns(m.stamp)), q
            )
            pubs = {
                side: (
                    node.create_publisher(CameraInfo, f"/stereo/{side}/camera_info", q),
                    node.create_publisher(Image, f"/stereo/{side}/image_raw", q),
                )
                for side in ("left", "right")
            }

            def spin(cond: Callable[[], bool], timeout: float = 10.0) -> bool:
                end = time.monotonic() + timeout
                while time.monotonic() < end and not cond():
                    ex.spin_once(timeout_sec=0.05)
                return cond()

            assert spin(lambda: node.count_subscribers("/stereo/right/image_raw") > 0)
            info = CameraInfo(width=320, height=240)
            info.p = [200.0, 0.0, 159.5, 0.0, 0.0, 200.0, 119.5, 0.0, 0.0, 0.0, 1.0, 0.0]
            bad = [("bgr8", 320, 240), ("rgb8", 160, 120), ("mono8", 320, 240)]
            for k, (enc, w, h) in enumerate(bad, start=1):
                for pub_info, pub_img in pubs.values():
                    info.header.stamp.nanosec = k * 1000
                    pub_info.publish(info)
                    img = Image(
                        width=w, height=h, encoding=enc, step=w * (1 if enc == "mono8" else 3)
                    )
                    img.header.stamp.nanosec = k * 1000
                    img.data = bytes(img.step * h)
                    pub_img.publish(img)
            assert spin(lambda: len(acks) >= len(bad) and dropped and dropped[-1] >= len(bad))
            assert dropped[-1] == len(bad)
            log = (tmp_path / "logs" / "tracker_node.log").read_text()
            assert "expected encoding rgb8, got 'bgr8'" in log
            node.destroy_node()
        finally:
            rclpy.shutdown(context=ctx)


def test_bridge_integrates_by_the_imu_stamps_and_keeps_a_500hz_stream(tmp_path: Path) -> None:
    """bridge_node alone: Imu messages 10 ms apart advance the cart-pole 10 ms each (five
    2 ms RK4 steps, as the core does it), a gap beyond ros.max_gap is counted and bounded,
    and 1000 messages at 500 Hz all come out."""
    from psmove_bridge.bridge_node import core_defaults
    from psmove_bridge.cartpole import CartPole, CartPoleParams, force_from_gyro

    dom = domain_id()
    with Bringup(tmp_path, dom) as b:
        b.start("psmove_bridge", "bridge_node")
        b.wait_ready(timeout=40)
        L = Learner(dom)
        gaps: list[int] = []
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        L.node.create_subscription(UInt32, "/cartpole/gaps", lambda m: gaps.append(m.data), latched)
        deep = QoSProfile(depth=2000)
        got: dict[int, JointState] = {}
        L.node.create_subscription(
            JointState,
            "/cartpole/joint_states",
            lambda m: got.update({ns(m.header.stamp): m}),
            deep,
        )
        pub = L.node.create_publisher(Imu, "/psmove/imu", deep)
        try:
            # the reset's state (stamped 0) reaches only a subscription already matched:
            # reset again until it has (discovery can lag the service on a loaded machine)
            for _ in range(5):
                assert L.call("/cartpole/reset").success
                if L.spin_until(lambda: 0 in got, 2.0):
                    break
            p = CartPoleParams.from_dict(core_defaults())
            ref = CartPole(p)
            rates = 1.5 * np.sin(np.arange(100) / 7.0)  # rad/s about the gyro axis

            def imu(t_ns: int, rate: float) -> Imu:
                m = Imu()
                m.header.stamp.sec, m.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
                setattr(m.angular_velocity, "xyz"[p.gyro_axis], float(rate))
                return m

            assert L.spin_until(lambda: 0 in got)
            for k, rate in enumerate(rates):  # stamps 10 ms apart, the first at 10 ms
                pub.publish(imu((k + 1) * 10_000_000, rate))
                f = float(force_from_gyro(rate, p.gyro_gain, p.force_limit))
                for _ in range(1 if k == 0 else 5):
                    ref.step([f])
                L.ex.spin_once(timeout_sec=0.001)
            assert L.spin_until(lambda: 1_000_000_000 in got)
            last = got[1_000_000_000]
            eta, eta_dot, psi, psi_dot = ref.state[0].tolist()
            assert np.allclose([*last.position, *last.velocity], [eta, psi, eta_dot, psi_dot])
            assert L.spin_until(lambda: gaps == [0] or (bool(gaps) and gaps[-1] == 0), 2.0)
            # a 1 s gap: counted once, integrated over ros.max_gap (0.05 s) only
            before = ref.state.copy()
            pub.publish(imu(2_000_000_000, 0.0))
            for _ in range(25):
                ref.step([0.0])
            assert L.spin_until(lambda: 2_000_000_000 in got and bool(gaps) and gaps[-1] == 1)
            m = got[2_000_000_000]
            assert not np.allclose(ref.state, before)
            assert np.allclose(m.position, [ref.state[0, 0], ref.state[0, 2]])
            # 1000 messages at 500 Hz (paced by the wall clock): every one integrated
            t0 = 3_000_000_000
            start = time.monotonic()
            for k in range(1000):
                pub.publish(imu(t0 + k * 2_000_000, 0.2))
                while time.monotonic() < start + (k + 1) * 0.002:
                    L.ex.spin_once(timeout_sec=0.0005)
            L.spin_until(lambda: t0 + 999 * 2_000_000 in got, 5.0)
            assert sum(1 for t in got if t >= t0) == 1000
            b.check_alive()
        finally:
            L.close()


def test_parameters_are_described_and_refuse_changes_on_a_running_node(
    system: tuple[Bringup, Learner],
) -> None:
    """Parameters are read once at start-up: each is declared read-only with a description,
    so `ros2 param set` on a running node is refused with a reason instead of "succeeding"."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import DescribeParameters, SetParameters

    _, L = system

    def call(srv_type: Any, name: str, request: Any) -> Any:
        cli = L.node.create_client(srv_type, name)
        assert cli.wait_for_service(timeout_sec=10.0), name
        fut = cli.call_async(request)
        L.ex.spin_until_future_complete(fut, timeout_sec=10.0)
        assert fut.done(), name
        return fut.result()

    cases = [
        (
            "sim_node",
            "ros.mode",
            ParameterValue(type=ParameterType.PARAMETER_STRING, string_value="realtime"),
        ),
        (
            "sim_node",
            "settle_time",
            ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=0.0),
        ),
        (
            "bridge_node",
            "gyro_gain",
            ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=1.0),
        ),
    ]
    for node, name, value in cases:
        req = SetParameters.Request(parameters=[Parameter(name=name, value=value)])
        res = call(SetParameters, f"/{node}/set_parameters", req).results[0]
        assert not res.successful and "read-only" in res.reason, (node, name, res.reason)
        desc = call(
            DescribeParameters,
            f"/{node}/describe_parameters",
            DescribeParameters.Request(names=[name]),
        ).descriptors[0]
        assert desc.read_only and len(desc.description) > 10, (node, name, desc)
        if name != "ros.mode":  # numbers are declared with their range
            assert len(desc.floating_point_range) == 1, (node, name, desc)
    # the robot description is latched: a late subscriber still gets the URDF
    from std_msgs.msg import String

    got: list[str] = []
    latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    L.node.create_subscription(String, "/robot_description", lambda m: got.append(m.data), latched)
    assert L.spin_until(lambda: bool(got))
    assert got[0].lstrip().startswith("<?xml") and 'name="l_shoulder_pitch"' in got[0]


def test_nested_keys_of_a_params_file_reach_every_device_node(tmp_path: Path) -> None:
    """A params file may nest ``ros:`` (and any other group) as YAML mappings: each node
    then has the dotted parameter with the file's value, not its own default."""
    import yaml
    from rcl_interfaces.srv import GetParameters

    files = {
        "sim_node": {"ros": {"max_velocity": 15.0, "ack_timeout": 3.0}},
        "bridge_node": {"ros": {"max_gap": 0.07, "max_future": 2.0}},
        "tracker_node": {"ros": {"max_pending": 33}},
    }
    pkgs = {"sim_node": "robot_sim_bridge", "bridge_node": "psmove_bridge"}
    pkgs["tracker_node"] = "ball_tracker"
    dom = domain_id()
    with Bringup(tmp_path, dom) as b:
        for node, params in files.items():
            path = tmp_path / f"{node}.yaml"
            path.write_text(yaml.safe_dump({node: {"ros__parameters": params}}))
            b.start(pkgs[node], node, params_file=path)
        b.wait_ready(timeout=40)
        L = Learner(dom)
        try:
            for node, params in files.items():
                names = [f"ros.{k}" for k in params["ros"]]
                cli = L.node.create_client(GetParameters, f"/{node}/get_parameters")
                assert cli.wait_for_service(timeout_sec=10.0), node
                fut = cli.call_async(GetParameters.Request(names=names))
                L.ex.spin_until_future_complete(fut, timeout_sec=10.0)
                values = fut.result().values
                got = [v.double_value if v.type == 3 else v.integer_value for v in values]
                assert got == list(params["ros"].values()), (node, got)
            b.check_alive()
        finally:
            L.close()


def test_a_trajectory_is_executed_at_its_time_from_start(tmp_path: Path) -> None:
    """Two points at 0.5 s and 1.0 s: sim_node interpolates from the posture at reception,
    reaches each point at its time_from_start (within the PD's tracking lag) and holds the
    last one after 1.0 s, as joint_trajectory_controller does."""
    with lockstep_sim(tmp_path) as (b, L, js):
        _trajectory_timing(b, L, js)


def _deep_joint_states(L: Learner) -> dict[int, JointState]:
    """Every /joint_states by stamp, from a deep subscription matched before a lockstep
    trajectory's burst (reset until it sees t = 0)."""
    js: dict[int, JointState] = {}
    L.node.create_subscription(
        JointState,
        "/joint_states",
        lambda m: js.update({ns(m.header.stamp): m}),
        QoSProfile(depth=2000),
    )
    for _ in range(10):
        assert L.call("/sim/reset").success
        if L.spin_until(lambda: 0 in js, 1.0):
            break
    assert 0 in js
    return js


def _trajectory_timing(b: Bringup, L: Learner, js: dict[int, JointState]) -> None:
    L.js = js
    home = np.array([L.js[0].position[L.js[0].name.index(n)] for n in ARM])
    a, c = home.copy(), home.copy()
    a[1] += 0.15  # l_shoulder_pitch
    c[1] += 0.30
    c[4] += 0.20  # l_elbow
    msg = JointTrajectory(joint_names=ARM)
    for t, q in ((0.5, a), (1.0, c)):
        pt = JointTrajectoryPoint(positions=q.tolist())
        pt.time_from_start.sec, pt.time_from_start.nanosec = divmod(round(t * 1e9), 1_000_000_000)
        msg.points.append(pt)
    L.cmd.publish(msg)
    end = 502 * DT_NS  # the points up to 1.0 s, then one step holding the last one
    assert L.spin_until(lambda: end in L.js, 20.0)
    L.spin_until(lambda: False, 0.3)
    assert max(L.js) == end  # nothing beyond: the trajectory is over

    def q_at(t_s: float) -> np.ndarray:
        m = L.js[round(t_s / 0.002) * DT_NS]
        return np.array([m.position[m.name.index(n)] for n in ARM])

    assert np.allclose(q_at(0.25), (home + a) / 2, atol=0.03)
    assert np.allclose(q_at(0.5), a, atol=0.03)
    assert np.allclose(q_at(0.75), (a + c) / 2, atol=0.03)
    assert np.allclose(q_at(1.0), c, atol=0.03)
    b.check_alive()


def test_a_future_start_is_waited_for_holding_and_one_point_keeps_its_time(
    tmp_path: Path,
) -> None:
    """Issue 22, item 4, as joint_trajectory_controller does, in lockstep: a trajectory
    whose header stamp is in the future starts then, the arm held at rest meanwhile (the
    first segment's velocity was commanded while it waited, and the arm drifted); a
    one-point trajectory with a time_from_start > 0 is reached at that time (lockstep took
    it for a set-point, and dropped it for its stamp)."""
    with lockstep_sim(tmp_path) as (b, L, js):

        def q_at(t_s: float) -> np.ndarray:
            m = js[round(t_s / 0.002) * DT_NS]
            return np.array([m.position[m.name.index(n)] for n in ARM])

        home = q_at(0.0)
        a = home.copy()
        a[1] += 0.2  # l_shoulder_pitch
        msg = JointTrajectory(joint_names=ARM)
        msg.header.stamp.nanosec = 100_000_000  # starts at t = 0.1 s (now: 0)
        pt = JointTrajectoryPoint(positions=a.tolist())
        pt.time_from_start.nanosec = 200_000_000  # one point, reached 0.2 s later
        msg.points.append(pt)
        L.cmd.publish(msg)
        end = 151 * DT_NS  # the 0.3 s of the plan, then one step holding its point
        assert L.spin_until(lambda: end in js, 20.0), L.dropped
        assert np.allclose(q_at(0.1), home, atol=0.005)  # held while it waited
        assert abs(q_at(0.2)[1] - (home[1] + a[1]) / 2) < 0.03  # half way at half time
        assert np.allclose(q_at(0.3), a, atol=0.03)
        assert L.dropped.get("/sim/dropped", 0) == 0
        b.check_alive()


def test_in_real_time_a_trajectory_stamped_in_the_future_waits_for_its_stamp(
    tmp_path: Path,
) -> None:
    """Issue 22, item 4: in real time a header stamp in the future was ignored (the arm moved
    at once). It is the start, against sim_node's clock (the wall clock here), the arm held
    at rest until then."""
    with realtime_sim(tmp_path) as (b, L, js):

        def q(k: int) -> np.ndarray:
            m = js[min(js, key=lambda t: abs(t - k))]
            return np.array([m.position[m.name.index(n)] for n in ARM])

        home = q(max(js))
        a = home.copy()
        a[1] += 0.2
        msg = JointTrajectory(joint_names=ARM)
        start = time.time_ns() + 1_000_000_000  # due in 1 s (the node clock: wall time)
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(start, 1_000_000_000)
        pt = JointTrajectoryPoint(positions=a.tolist())
        pt.time_from_start.nanosec = 300_000_000
        msg.points.append(pt)
        k0 = max(js)
        L.cmd.publish(msg)
        # 0.3 s of sim time after sending: the old behaviour had the arm at its point by
        # then; now it is still home (sim time lags the wall clock under load, never leads)
        assert L.spin_until(lambda: max(js) >= k0 + 150 * DT_NS, 20.0)
        assert np.allclose(q(k0 + 150 * DT_NS), home, atol=0.005)
        assert L.spin_until(lambda: np.allclose(q(max(js)), a, atol=0.03), 20.0)
        b.check_alive()


def test_in_real_time_a_trajectory_keeps_its_times_and_a_new_one_replaces_it(
    tmp_path: Path,
) -> None:
    """Real time (the hardware contract): points at their time_from_start from reception
    (the issue measured the arm at its end after 0.09 s instead of 1.0 s), and, as in
    joint_trajectory_controller, a new trajectory replaces the rest of the running one.
    Times are read from the joint states' stamps (sim time), so load does not matter."""
    with realtime_sim(tmp_path) as (b, L, js):

        def q(k: int) -> np.ndarray:
            m = js[min(js, key=lambda t: abs(t - k))]
            return np.array([m.position[m.name.index(n)] for n in ARM])

        def traj(points: list[tuple[float, np.ndarray]]) -> JointTrajectory:
            msg = JointTrajectory(joint_names=ARM)
            for t, p in points:
                pt = JointTrajectoryPoint(positions=p.tolist())
                pt.time_from_start.sec, pt.time_from_start.nanosec = divmod(
                    round(t * 1e9), 1_000_000_000
                )
                msg.points.append(pt)
            return msg

        home = q(max(js))
        a, c, d = home.copy(), home.copy(), home.copy()
        a[1] += 0.15  # l_shoulder_pitch
        c[1] += 0.30
        c[4] += 0.20  # l_elbow, only in the last point of the first trajectory
        d[4] -= 0.20
        k_a = max(js)
        L.cmd.publish(traj([(1.0, a), (2.0, c)]))  # the elbow moves only after 1 s
        assert L.spin_until(lambda: max(js) >= k_a + 300 * DT_NS, 20.0)  # 0.6 s
        # half way to its first point the pitch is about half way there (a few ms of
        # delivery aside), far from the end of the trajectory
        assert abs(q(k_a + 250 * DT_NS)[1] - (home[1] + a[1]) / 2) < 0.04
        k_b = max(js)
        L.cmd.publish(traj([(0.4, d)]))  # one point, due in 0.4 s
        assert L.spin_until(lambda: max(js) >= k_b + 600 * DT_NS, 20.0)  # 1.2 s
        # from the posture at reception (the elbow still at home) to d in 0.4 s
        assert abs(q(k_b + 100 * DT_NS)[4] - (home[4] + d[4]) / 2) < 0.05
        after = [t for t in js if t > k_b + 300 * DT_NS]
        for t in after:  # the replacement's end, held: never the first one's
            assert np.allclose(q(t), d, atol=0.03), (t - k_b) / 1e9
        elbow = [q(t)[4] for t in js if t > k_a]
        assert max(elbow) < home[4] + 0.03  # c's elbow was never approached
        b.check_alive()


@pytest.mark.parametrize("timeout", [0.02, 0.0])
def test_in_real_time_the_command_watchdog_holds_when_commands_stop(
    tmp_path: Path, timeout: float
) -> None:
    """Real time, one set-point far from the arm (the elbow 0.6 rad away) and then no
    more commands: with ros.command_timeout 0.02 s the watchdog holds the posture where the
    arm is 0.02 s later (it stays there, short of the target, and says so in its log); with
    the watchdog off (0) the arm goes on to the target. Times are sim time (stamps)."""
    params = {"ros.mode": "realtime", "ros.command_timeout": timeout}
    with realtime_sim(tmp_path, params) as (b, L, js):

        def elbow(t: int) -> float:
            m = js[min(js, key=lambda k: abs(k - t))]
            return float(m.position[m.name.index("r_elbow")])

        k0 = max(js)
        start = elbow(k0)
        target = start - 0.6
        msg = JointTrajectory(joint_names=["r_elbow"])
        msg.points.append(JointTrajectoryPoint(positions=[target], velocities=[0.0]))
        L.cmd.publish(msg)
        assert L.spin_until(lambda: max(js) >= k0 + 750 * DT_NS, 20.0)  # 1.5 s
        moved = [t for t in js if t > k0 and abs(elbow(t) - start) > 0.01]
        assert moved, "the set-point was never executed"
        t_move = min(moved)  # its reception, within a few steps
        late = [elbow(t) for t in js if t > t_move + 600 * DT_NS]
        log = (tmp_path / "logs" / "sim_node.log").read_text()
        if timeout > 0:
            held = elbow(t_move + 100 * DT_NS)  # 0.2 s on: held since about 0.02 s
            assert abs(held - target) > 0.1, (start, held, target)
            assert max(abs(q - held) for q in late) < 0.01
            assert "no command for 0.020 s (ros.command_timeout): holding" in log
        else:
            assert max(abs(q - target) for q in late) < 0.03
            assert "(ros.command_timeout): holding" not in log
        b.check_alive()


def test_realtime_sim_node_runs_with_use_sim_time(tmp_path: Path) -> None:
    """use_sim_time:=true on the real-time sim: its tick runs on the steady clock (it is the
    source of /clock), so it steps and publishes instead of waiting for itself."""
    dom = domain_id()
    with Bringup(tmp_path, dom) as b:
        b.start(
            "robot_sim_bridge", "sim_node", params={"ros.mode": "realtime", "use_sim_time": True}
        )
        b.wait_ready(timeout=40)
        L = Learner(dom)
        try:
            assert L.spin_until(lambda: len(L.js) >= 50, timeout=15.0), len(L.js)
            stamps = sorted(L.js)
            assert stamps[-1] > stamps[0]  # sim time advances
            b.check_alive()
        finally:
            L.close()


def test_a_future_frame_ack_is_dropped_and_counted(tmp_path: Path) -> None:
    """sim_node (basketball, lockstep) accepts a ball/frame_ack only for a frame it has
    published: a forged ack from the future is refused and counted, not obeyed."""
    from std_msgs.msg import Header

    dom = domain_id()
    with Bringup(tmp_path, dom, env={"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}) as b:
        b.start("robot_sim_bridge", "sim_node", params={"scene": "basketball"})
        b.wait_ready(timeout=60)
        L = Learner(dom)
        try:
            assert L.call("/sim/reset").success  # publishes the pair at t = 0
            ack = L.node.create_publisher(Header, "/ball/frame_ack", QoSProfile(depth=10))
            forged = Header()
            forged.stamp.sec = 10  # no frame at 10 s has been published
            assert L.spin_until(lambda: ack.get_subscription_count() > 0, 10.0)
            ack.publish(forged)
            assert L.spin_until(lambda: L.dropped.get("/sim/dropped") == 1, 10.0), L.dropped
            ack.publish(Header())  # the genuine ack of the frame at t = 0: accepted
            L.spin_until(lambda: False, 0.3)
            assert L.dropped.get("/sim/dropped") == 1
            b.check_alive()
        finally:
            L.close()
    log = (tmp_path / "logs" / "sim_node.log").read_text()
    assert "ball/frame_ack: expected the stamp of a published frame" in log


@pytest.mark.parametrize(
    ("pkg", "exe", "override", "expected"),
    [
        ("robot_sim_bridge", "sim_node", "ros.qos_depth:=0", "ros.qos_depth"),  # range 1..
        ("robot_sim_bridge", "sim_node", "ros.max_velocity:=-3.0", "ros.max_velocity"),
        (
            "robot_sim_bridge",
            "sim_node",
            "ros.mode:=fast",
            "ros.mode: expected 'lockstep' or 'realtime', got 'fast'",
        ),
        ("robot_sim_bridge", "sim_node", "settle_time:=-1.0", "settle_time out of range"),
        ("psmove_bridge", "bridge_node", "ros.max_gap:=-1.0", "ros.max_gap: expected"),
        ("ball_tracker", "tracker_node", "ros.image_qos_depth:=0", "ros.image_qos_depth"),
        ("robot_sim_bridge", "sim_node", "camera_rate_hz:=0.0", "camera_rate_hz"),
        ("psmove_bridge", "bridge_node", "pole_length:=-1.0", "pole_length"),
        ("psmove_bridge", "bridge_node", "gyro_axis:=3", "gyro_axis"),
        ("ball_tracker", "tracker_node", "min_points:=1", "min_points"),
        ("rpgpe_learner", "learner_node", "run_dir:=''", "run_dir: expected a directory"),
        ("rpgpe_learner", "learner_node", "run_dir:=/tmp/x overrides:=notjson", "overrides:"),
        ("rpgpe_learner", "learner_node", "run_dir:=/tmp/x cartpole.trials:=-3", "trials"),
        ("rpgpe_learner", "learner_node", "run_dir:=/tmp/x method:=sgd", "method: expected"),
        ("rpgpe_learner", "learner_node", "run_dir:=/tmp/x iterations:=0", "iterations"),
        ("rpgpe_learner", "learner_node", "run_dir:=/tmp/x seed:=-1", "seed"),
        ("rpgpe_learner", "learner_node", "run_dir:=/tmp/x ros.step_timeout:=0.0", "step_timeout"),
    ],
)
def test_a_bad_parameter_is_one_line_and_exit_2(
    pkg: str, exe: str, override: str, expected: str
) -> None:
    """Declared ranges are enforced at start-up; a value outside one, or of no meaning,
    ends the node with one line on stderr and exit code 2, not a traceback."""
    import subprocess

    from rpgpe_learner.ros.workspace import (
        DEFAULT_INSTALL_DIR,
        resolve_executable,
        workspace_environment,
    )

    path = resolve_executable(DEFAULT_INSTALL_DIR, pkg, exe)
    env = workspace_environment(DEFAULT_INSTALL_DIR)
    env["ROS_DOMAIN_ID"] = str(domain_id())
    out = subprocess.run(
        [str(path), "--ros-args", *(a for o in override.split() for a in ("-p", o))],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2, out.stderr[-800:]
    assert "Traceback" not in out.stderr
    errors = [ln for ln in out.stderr.splitlines() if ln.startswith(f"{exe}: error:")]
    assert len(errors) == 1 and expected in errors[0], out.stderr[-800:]


def test_after_a_trajectory_its_final_point_stays_the_set_point(tmp_path: Path) -> None:
    """Real time, the default watchdog (0.2 s): a trajectory moves the right shoulder and
    ends; its final point stays the set-point, as joint_trajectory_controller holds it. The
    watchdog used to fire 0.2 s after the end and re-target the posture the arm had sagged
    to under gravity, doubling the steady error (issue 22, item 4: 0.0128 -> 0.0256 rad).
    Fixed before the run: 0.8 s after the end the error is within 20 % of the error 0.15 s
    after it, and the log has no watchdog line."""
    with realtime_sim(tmp_path) as (b, L, js):
        joint = "r_shoulder_pitch"

        def angle(t: int) -> float:
            m = js[min(js, key=lambda k: abs(k - t))]
            return float(m.position[m.name.index(joint)])

        k0 = max(js)
        start = angle(k0)
        target = start - 0.3
        msg = JointTrajectory(joint_names=[joint])
        for k, q in ((150, start - 0.15), (300, target)):  # 1 rad/s, 0.6 s
            pt = JointTrajectoryPoint(positions=[q], velocities=[0.0])
            tfs = divmod(k * DT_NS, 1_000_000_000)
            pt.time_from_start.sec, pt.time_from_start.nanosec = tfs
            msg.points.append(pt)
        L.cmd.publish(msg)
        assert L.spin_until(lambda: max(js) >= k0 + 1200 * DT_NS, 30.0)  # 2.4 s
        moved = [t for t in js if t > k0 and abs(angle(t) - start) > 0.01]
        assert moved, "the trajectory was never executed"
        t_end = min(moved) + 300 * DT_NS  # its start within a few steps, then 0.6 s
        early = abs(angle(t_end + 75 * DT_NS) - target)
        late = abs(angle(t_end + 400 * DT_NS) - target)
        assert early > 1e-4  # gravity does sag it: the test can tell
        assert late <= 1.2 * early, (early, late)
        log = (tmp_path / "logs" / "sim_node.log").read_text()
        assert "(ros.command_timeout): holding" not in log
        b.check_alive()
