"""The hardware contract (docs/hardware.md), checked over DDS against a robot driver: the same
tests run against sim_node in real time (the reference) and tools/standin_driver.py (the
stand-in for the real CB-i driver). A new driver passes when it passes these.

Each driver runs as its own process on a free domain; the test is the learner's side with
rclpy. Times are read from the joint states' stamps (sim time for sim_node, the wall clock
for the stand-in; both 2 ms apart), so load on the machine moves no threshold. The
command timeout is 0.05 s on both (a heavier stand-in arm, ``--tau 0.3``), so that the
watchdog's hold is visibly short of a far target.
"""

from __future__ import annotations

import itertools
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import free_domain
from rpgpe_learner.ros.bringup import Bringup
from rpgpe_learner.ros.workspace import DEFAULT_INSTALL_DIR, workspace_environment

pytestmark = pytest.mark.ros

rclpy = pytest.importorskip("rclpy")
if not (
    DEFAULT_INSTALL_DIR / "robot_sim_bridge" / "lib" / "robot_sim_bridge" / "sim_node"
).exists():
    pytest.skip("the workspace is not built (make build)", allow_module_level=True)

from rclpy.node import Node  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from robot_sim_bridge.robot_model import HOME_POSTURE, JOINT_NAMES  # noqa: E402
from rpgpe_common.node import latched_qos  # noqa: E402
from rpgpe_learner.ros.backends import homing_command, joint_limits  # noqa: E402
from sensor_msgs.msg import Imu, JointState  # noqa: E402
from std_msgs.msg import Bool  # noqa: E402
from std_srvs.srv import SetBool  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402

STANDIN = Path(__file__).resolve().parents[1] / "tools" / "standin_driver.py"
DT_NS = 2_000_000
NS = 1_000_000_000
TIMEOUT = 0.05  # s, the command timeout both drivers run with here
ELBOW = "l_elbow"


def ns(stamp: Any) -> int:
    return int(stamp.sec) * NS + int(stamp.nanosec)


def duration(t: float) -> Any:
    from builtin_interfaces.msg import Duration

    sec, nanosec = divmod(round(t * NS), NS)
    return Duration(sec=sec, nanosec=nanosec)


@dataclass
class Driver:
    """The driver under test and the test's node on its domain."""

    name: str
    log: Path
    node: Any
    ex: Any
    js: dict[int, Any] = field(default_factory=dict)
    imu: list[Any] = field(default_factory=list)
    estopped: list[bool] = field(default_factory=list)
    cmd: Any = None

    def spin_until(self, cond: Callable[[], bool], timeout: float = 10.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():
                return True
            self.ex.spin_once(timeout_sec=0.01)
        return cond()

    def spin_for(self, seconds: float) -> None:
        """Spin for ``seconds`` of the driver's time (its joint-state stamps)."""
        assert self.spin_until(lambda: bool(self.js), 10.0), "no joint_states"
        start = max(self.js)
        assert self.spin_until(lambda: max(self.js) >= start + round(seconds * NS), 20.0)

    def q(self, t: int | None = None, joint: str = ELBOW) -> float:
        """``joint``'s position in the joint state stamped nearest ``t`` (default: last)."""
        m = self.js[max(self.js) if t is None else min(self.js, key=lambda k: abs(k - t))]
        return float(m.position[list(m.name).index(joint)])

    def posture(self) -> np.ndarray:
        m = self.js[max(self.js)]
        return np.array([m.position[list(m.name).index(j)] for j in JOINT_NAMES])

    def send(self, points: list[tuple[float, list[float], list[float]]], names: list[str]) -> int:
        """Publish a trajectory of ``(time_from_start, positions, velocities)`` points;
        return the newest joint-state stamp at publishing."""
        msg = JointTrajectory(joint_names=names)
        msg.points = [
            JointTrajectoryPoint(positions=p, velocities=v, time_from_start=duration(t))
            for t, p, v in points
        ]
        k = max(self.js)
        self.cmd.publish(msg)
        return k

    def set_estop_service(self, engage: bool) -> Any:
        cli = self.node.create_client(SetBool, "/sim/estop")
        assert cli.wait_for_service(timeout_sec=10.0)
        fut = cli.call_async(SetBool.Request(data=engage))
        self.ex.spin_until_future_complete(fut, timeout_sec=10.0)
        assert fut.done()
        return fut.result()

    def log_text(self) -> str:
        return self.log.read_text(errors="replace")


def _test_node(domain: int) -> tuple[Any, Any, Any]:
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = Node("conformance_test", context=ctx)
    ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    return ctx, node, ex


@pytest.fixture(scope="module", params=["sim_node", "standin_driver"])
def driver(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Driver]:
    tmp = tmp_path_factory.mktemp(request.param)
    domain = free_domain(83, 87)  # 83..87: no other test file's range
    env = workspace_environment(DEFAULT_INSTALL_DIR)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    process = None
    bringup = None
    if request.param == "sim_node":
        bringup = Bringup(tmp, domain)
        bringup.__enter__()
        params = {"ros.mode": "realtime", "ros.command_timeout": TIMEOUT}
        bringup.start("robot_sim_bridge", "sim_node", params=params)
        bringup.wait_ready(timeout=40)
        log = tmp / "logs" / "sim_node.log"
    else:
        log = tmp / "standin.log"
        args = [sys.executable, str(STANDIN), "--tau", "0.3", "--command-timeout", str(TIMEOUT)]
        process = subprocess.Popen(args, env=env, stdout=log.open("wb"), stderr=subprocess.STDOUT)
    ctx, node, ex = _test_node(domain)
    d = Driver(request.param, log, node, ex)
    node.create_subscription(
        JointState, "/joint_states", lambda m: d.js.update({ns(m.header.stamp): m}),
        QoSProfile(depth=1000),
    )  # fmt: skip
    # a best-effort subscriber (sensor-data QoS), as most IMU consumers use
    node.create_subscription(
        Imu, "/psmove/imu", d.imu.append,
        QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT),
    )  # fmt: skip
    node.create_subscription(
        Bool, "/sim/estopped", lambda m: d.estopped.append(m.data), latched_qos()
    )
    d.cmd = node.create_publisher(JointTrajectory, "/joint_commands", 10)
    try:
        ready = d.spin_until(lambda: len(d.js) > 100 and d.cmd.get_subscription_count() > 0, 40)
        assert ready, (
            f"{request.param}: no joint_states or joint_commands subscriber: "
            + (d.log_text()[-2000:])
        )
        yield d
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        if process is not None:
            process.terminate()
            process.wait(timeout=10)
        if bringup is not None:
            bringup.__exit__(None, None, None)


def _arm_still(d: Driver, seconds: float = 0.2) -> None:
    """Wait until the arm has settled (the previous test's motion over)."""
    d.spin_for(seconds)


def test_joint_states_and_imu_stream_at_500_hz_with_increasing_stamps(driver: Driver) -> None:
    d = driver
    d.js.clear()
    d.imu.clear()
    d.spin_for(1.0)
    stamps = sorted(d.js)
    gaps = np.diff(stamps)
    assert np.median(gaps) == pytest.approx(DT_NS, rel=0.1), np.median(gaps)
    m = d.js[stamps[-1]]
    assert list(m.name) == list(JOINT_NAMES)
    assert len(m.position) == len(m.velocity) == len(m.effort) == len(JOINT_NAMES)
    assert np.all(np.isfinite(m.position)) and np.all(np.isfinite(m.velocity))
    imu = [ns(x.header.stamp) for x in d.imu]
    assert len(imu) > 300, len(imu)  # a best-effort subscriber gets the stream
    assert all(b > a for a, b in itertools.pairwise(imu))
    assert {x.header.frame_id for x in d.imu} == {"psmove"}


def test_a_set_point_stream_is_followed(driver: Driver) -> None:
    d = driver
    _arm_still(d)
    start = d.q()
    target = start - 0.15
    for _ in range(100):  # 1 s of set-points every 10 ms, within the command timeout
        d.send([(0.0, [target], [0.0])], [ELBOW])
        d.spin_for(0.01)
    assert abs(d.q() - target) < 0.03, (start, d.q(), target)


def test_a_trajectory_runs_at_its_time_from_start_and_its_end_is_held(driver: Driver) -> None:
    """One point due in 1 s, 0.3 rad away: a quarter and a half of the way at a quarter and
    a half of the time (linear, from the posture at reception; a driver that takes the point
    as its set-point at once is far ahead), then held after the end (no watchdog)."""
    d = driver
    _arm_still(d)
    start = d.q()
    target = start + 0.3
    k = d.send([(1.0, [target], [])], [ELBOW])
    d.spin_for(1.8)
    for share in (0.25, 0.5):
        q = d.q(k + round(share * 500) * DT_NS)
        assert abs(q - (start + share * 0.3)) < 0.04, (share, start, q, target)
    late = [d.q(t) for t in d.js if t > k + 650 * DT_NS]  # 1.3 s on
    assert late and max(abs(q - target) for q in late) < 0.03  # held, no watchdog


def test_the_watchdog_holds_the_posture_when_set_points_stop(driver: Driver) -> None:
    d = driver
    _arm_still(d)
    start = d.q()
    target = start - 0.6
    k = d.send([(0.0, [target], [0.0])], [ELBOW])  # one set-point, then nothing
    d.spin_for(1.0)
    late = [d.q(t) for t in d.js if t > k + 300 * DT_NS]
    held = late[-1]
    assert abs(held - target) > 0.1, (start, held, target)  # stopped short of the target
    assert max(late) - min(late) < 0.01  # and it stays there
    # it comes back for the next tests
    d.send([(0.8, [start], [])], [ELBOW])
    d.spin_for(1.0)


BAD_COMMANDS: dict[str, tuple[Callable[[np.ndarray], Any], str]] = {
    "outside the range": (
        lambda q: ([ELBOW], [(0.0, [float(joint_limits("cartpole")[1][4]) + 0.1], [0.0])]),
        "expected positions inside the joint range",
    ),
    "a velocity above the limit": (
        lambda q: ([ELBOW], [(0.0, [q[4]], [25.0])]),
        "expected joint speeds within",
    ),
    "an implied speed above the limit": (  # 0.5 rad in 0.01 s from the posture: 50 rad/s
        lambda q: ([ELBOW], [(0.01, [q[4] - 0.5], [])]),
        "expected joint speeds within",
    ),
    "not finite": (lambda q: ([ELBOW], [(0.0, [float("nan")], [0.0])]), "expected finite"),
    "an unknown joint": (lambda q: (["l_knee"], [(0.0, [0.0], [0.0])]), "expected distinct"),
    "times not increasing": (
        lambda q: ([ELBOW], [(0.5, [q[4] - 0.1], []), (0.5, [q[4] - 0.2], [])]),
        "expected time_from_start after the previous point's",
    ),
}


@pytest.mark.parametrize("bad", list(BAD_COMMANDS))
def test_a_command_outside_the_contract_is_refused_and_the_posture_held(
    driver: Driver, bad: str
) -> None:
    d = driver
    _arm_still(d, 1.1)  # refusals are logged at most once a second
    make, why = BAD_COMMANDS[bad]
    before = d.posture()
    names, points = make(before)
    d.send(points, names)
    d.spin_for(0.3)
    assert np.max(np.abs(d.posture() - before)) < 0.01, bad
    assert d.spin_until(lambda: why in d.log_text(), 5.0), (bad, d.log_text()[-1500:])


def test_the_estop_from_any_publisher_holds_until_the_service_releases_it(driver: Driver) -> None:
    d = driver
    _arm_still(d)
    # a default-QoS (volatile) publisher, as a safety monitor's script has
    pub = d.node.create_publisher(Bool, "/estop", 10)
    assert d.spin_until(lambda: pub.get_subscription_count() > 0, 10.0)
    for _ in range(50):  # as a safety monitor does, until the stop is confirmed (a first
        # message right after discovery can be lost to the reader's side of the match)
        pub.publish(Bool(data=True))
        if d.spin_until(lambda: d.estopped[-1], 0.1):
            break
    assert d.estopped[-1] is True, d.estopped
    before = d.q()
    d.send([(0.3, [before - 0.2], [])], [ELBOW])  # refused while engaged
    pub.publish(Bool(data=False))  # releases nothing
    d.spin_for(0.6)
    # held (a PD arm holding the posture it was stopped in sags by its steady error, about
    # 0.013 rad here): not the 0.2 rad the refused command asked for
    assert abs(d.q() - before) < 0.03
    assert d.estopped[-1] is True
    assert d.set_estop_service(False).success
    assert d.spin_until(lambda: d.estopped[-1] is False, 5.0)
    k = d.send([(0.3, [before - 0.2], [])], [ELBOW])  # accepted again
    d.spin_for(0.8)
    assert abs(d.q() - (before - 0.2)) < 0.03, (before, d.q(k), d.q())
    d.node.destroy_publisher(pub)


def test_the_learners_homing_trajectory_brings_every_joint_home_in_its_time(
    driver: Driver,
) -> None:
    """Homing on hardware is the learner's one-point trajectory to the home posture
    (``ros.backends.homing_command``, ``ros.home_speed``): a driver that keeps the contract
    is home when its time is over, plus the settle time the learner waits (0.5 s)."""
    d = driver
    _arm_still(d)
    away = d.posture()
    away[[1, 4, 11]] += [0.3, -0.4, -0.3]  # l_shoulder_pitch, l_elbow, r_elbow
    d.send([(1.0, away.tolist(), [])], list(JOINT_NAMES))
    d.spin_for(1.6)
    msg, seconds = homing_command(d.posture(), 0.5)
    assert seconds == pytest.approx(np.max(np.abs(d.posture() - HOME_POSTURE)) / 0.5)
    assert seconds > 0.5
    d.cmd.publish(msg)
    d.spin_for(seconds + 0.5)
    assert np.max(np.abs(d.posture() - HOME_POSTURE)) < 0.05  # ros.home_tolerance
