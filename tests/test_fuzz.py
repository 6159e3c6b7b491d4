"""Property-based fuzzing (hypothesis) of the message handlers and of the bag reader.

The handlers run on real nodes built in this process (their own rclpy context, never spun:
each generated message goes straight into the callback the subscription would call). The
properties: no handler raises; nothing non-finite reaches the simulator, the cart-pole or a
published state; every message is either used or dropped and counted; a mutated bag is
either skipped with a reason or yields exactly the recorded trial. ``derandomize``: CI runs
the same examples every time (a failure is reproducible from the seed hypothesis prints).
"""

from __future__ import annotations

import math
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
rclpy = pytest.importorskip("rclpy")

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

SETTINGS = settings(
    derandomize=True,
    deadline=None,
    max_examples=150,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
special = st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, -0.0, 35.0001])
wild = st.one_of(floats, special)
int32 = st.integers(-(2**31), 2**31 - 1)
uint32 = st.integers(0, 2**32 - 1)


@pytest.fixture(scope="module")
def context() -> Iterator[Any]:
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=85)  # no peers: nothing is spun or discovered
    yield ctx
    ctx.try_shutdown()


class _Capture:
    """Stands in for a publisher: keeps what the node published."""

    def __init__(self) -> None:
        self.sent: list[Any] = []

    def publish(self, msg: Any) -> None:
        self.sent.append(msg)


# ------------------------------------------------------------------------- bridge_node


@pytest.fixture(scope="module")
def bridge(context: Any) -> Iterator[Any]:
    from psmove_bridge.bridge_node import BridgeNode

    node = BridgeNode(context=context)
    yield node
    node.destroy_node()


def _imu(sec: int, nanosec: int, w: tuple[float, float, float]) -> Any:
    from sensor_msgs.msg import Imu

    m = Imu()
    m.header.stamp.sec, m.header.stamp.nanosec = sec, nanosec
    m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = w
    return m


@SETTINGS
@given(
    st.lists(
        st.tuples(st.one_of(int32, st.integers(0, 5)), uint32, st.tuples(wild, wild, wild)),
        min_size=1,
        max_size=12,
    )
)
def test_bridge_never_lets_a_bad_imu_into_the_cartpole(bridge: Any, stream: list[Any]) -> None:
    from std_srvs.srv import Trigger

    bridge.on_reset(Trigger.Request(), Trigger.Response())
    out = _Capture()
    bridge.pub = out
    for sec, nanosec, w in stream:
        dropped, before = bridge.drop.count, len(out.sent)
        bridge.on_imu(_imu(sec, nanosec, w))
        assert np.all(np.isfinite(bridge.cartpole.state))
        used = len(out.sent) - before
        stamp = sec * 10**9 + nanosec
        # each message: integrated (one state published), dropped (counted) or, stamped 0,
        # the reset's state that has no step to take
        assert used + (bridge.drop.count - dropped) == (0 if stamp == 0 else 1)
    for m in out.sent:
        assert all(math.isfinite(v) for v in (*m.position, *m.velocity, *m.effort))
        assert abs(m.effort[0]) <= bridge.params.force_limit


def test_one_future_stamp_does_not_block_the_stream(bridge: Any) -> None:
    from std_srvs.srv import Trigger

    bridge.on_reset(Trigger.Request(), Trigger.Response())
    now = bridge.get_clock().now().nanoseconds
    dropped = bridge.drop.count
    bridge.on_imu(_imu((now // 10**9) + 3600, 0, (0.0, 1.0, 0.0)))  # an hour ahead
    assert bridge.drop.count == dropped + 1
    out = _Capture()
    bridge.pub = out
    bridge.on_imu(_imu(now // 10**9, now % 10**9, (0.0, 1.0, 0.0)))
    assert len(out.sent) == 1 and bridge.drop.count == dropped + 1


# ------------------------------------------------------------------------- sim_node


@pytest.fixture(scope="module")
def sim(context: Any) -> Iterator[Any]:
    from robot_sim_bridge.sim_node import SimNode

    node = SimNode(context=context)
    yield node
    node.destroy_node()


def _names() -> st.SearchStrategy[list[str]]:
    from robot_sim_bridge.sim import JOINT_NAMES

    valid = st.lists(st.sampled_from(JOINT_NAMES), min_size=1, max_size=7, unique=True)
    anything = st.lists(st.sampled_from([*JOINT_NAMES, "bogus", ""]), max_size=8)
    return st.one_of(valid, valid, anything)


def _vector(n: int, sane: st.SearchStrategy[float]) -> st.SearchStrategy[list[float]]:
    """Mostly ``n`` values (what a command of n joints needs), sometimes another length."""
    return st.one_of(
        st.lists(st.one_of(sane, wild), min_size=n, max_size=n),
        st.lists(sane, min_size=n, max_size=n),
        st.lists(st.one_of(sane, wild), max_size=9),
    )


def _spoilt(n: int) -> st.SearchStrategy[list[float]]:
    """A valid vector of n positions (near home) with one value replaced by a bad one."""

    def put(args: tuple[list[float], int, float]) -> list[float]:
        q, i, bad = args
        if q:
            q[i % len(q)] = bad
        return q

    near = st.lists(st.floats(-0.05, 0.05), min_size=n, max_size=n)
    return st.tuples(near, st.integers(0, 15), special).map(put)


def _command(names: list[str]) -> st.SearchStrategy[Any]:
    n = len(names)
    point = st.tuples(
        st.one_of(_vector(n, st.floats(-1.5, 1.5)), _spoilt(n)),
        st.one_of(st.just([]), _vector(n, st.floats(-25.0, 25.0)), _spoilt(n)),
        st.integers(0, 3),
    )
    return st.tuples(st.just(names), st.lists(point, max_size=3), st.booleans())


@SETTINGS
@given(_names().flatmap(_command))
def test_sim_node_never_lets_a_bad_command_into_the_simulator(sim: Any, command: Any) -> None:
    names, points, now = command
    from builtin_interfaces.msg import Duration
    from std_srvs.srv import Trigger
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    sim.on_reset(Trigger.Request(), Trigger.Response())
    msg = JointTrajectory(joint_names=names)
    for q, qd, t in points:
        msg.points.append(
            JointTrajectoryPoint(positions=q, velocities=qd, time_from_start=Duration(sec=t))
        )
    if not now:
        msg.header.stamp.sec = 7
    dropped = sim.drop.count
    sim.on_command(msg, None)
    q_des, qd_des = sim.sim.targets()
    assert np.all(np.isfinite(q_des)) and np.all(np.isfinite(qd_des))
    assert np.all(np.isfinite(sim.sim.qpos())) and np.all(np.isfinite(sim.sim.qvel()))
    lo, hi = sim.sim.batch.q_min - sim.tol, sim.sim.batch.q_max + sim.tol
    assert np.all(q_des >= lo) and np.all(q_des <= hi)
    assert np.all(np.abs(qd_des) <= sim.max_velocity)
    accepted = sim.drop.count == dropped
    assert accepted or sim.drop.count == dropped + 1  # used, or dropped and counted once
    values = [v for q, qd, _ in points for v in (*q, *qd)]
    if not all(math.isfinite(v) for v in values):
        assert not accepted  # never used, never passed on silently: dropped and counted
    if names and all(n in sim.index for n in names):
        idx = [sim.index[n] for n in names]
        outside = any(
            len(q) == len(idx) and any(not lo[j] <= v <= hi[j] for j, v in zip(idx, q, strict=True))
            for q, _, _ in points
        )
        if outside:
            assert not accepted  # a position beyond a joint's range is refused, not clamped


@SETTINGS
@given(
    st.integers(-1, 10**12),
    st.lists(st.tuples(int32, uint32), min_size=1, max_size=6),
)
def test_sim_node_takes_only_acks_of_published_frames(
    sim: Any, last_frame_ns: int, acks: list[tuple[int, int]]
) -> None:
    """``ball/frame_ack`` with any stamp (negative seconds, nanoseconds past 1e9): never
    raises; an ack of a frame not yet published is dropped and counted, any other one
    moves the acknowledged stamp to the newest acknowledged, never past the last frame."""
    from std_msgs.msg import Header
    from std_srvs.srv import Trigger

    sim.on_reset(Trigger.Request(), Trigger.Response())
    sim.last_frame_ns = last_frame_ns  # as if the frames up to it were published
    for sec, nanosec in acks:
        before, dropped = sim.acked_ns, sim.drop.count
        msg = Header()
        msg.stamp.sec, msg.stamp.nanosec = sec, nanosec
        sim.on_ack(msg)
        t_ns = sec * 1_000_000_000 + nanosec
        if t_ns > last_frame_ns:
            assert sim.drop.count == dropped + 1 and sim.acked_ns == before
        else:
            assert sim.drop.count == dropped and sim.acked_ns == max(before, t_ns)
        assert sim.acked_ns <= last_frame_ns


@SETTINGS
@given(
    st.lists(
        st.one_of(
            st.tuples(st.sampled_from(["topic", "service"]), st.booleans()),
            st.tuples(st.just("command"), st.floats(-0.5, 0.5)),
        ),
        min_size=1,
        max_size=10,
    )
)
def test_sim_node_follows_every_estop_sequence(sim: Any, events: list[Any]) -> None:
    """Any sequence of ``/estop`` messages, ``sim/estop`` calls and valid commands: the
    node is stopped exactly when the last e-stop said so (an ``/estop`` false releases
    nothing: only a ``sim/estop`` false call does); ``sim/estopped`` announces each
    change once, with its value; while stopped every command is dropped and counted and
    the targets stay the held posture; once released a command is used again."""
    from std_msgs.msg import Bool
    from std_srvs.srv import SetBool, Trigger
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    sim.on_estop_service(SetBool.Request(data=False), SetBool.Response())
    sim.on_reset(Trigger.Request(), Trigger.Response())
    announced = _Capture()
    real = sim.pub_estopped
    sim.pub_estopped = announced
    try:
        stopped = False
        expected_announcements: list[bool] = []
        for kind, value in events:
            if kind == "topic":
                sim.on_estop(Bool(data=value))
            elif kind == "service":
                response = sim.on_estop_service(SetBool.Request(data=value), SetBool.Response())
                assert response.success
            if kind != "command":
                # /estop false releases nothing (issue 23, item 4): only a sim/estop call does
                value = value or (stopped and kind == "topic")
                if value != stopped:
                    expected_announcements.append(value)
                stopped = value
                assert sim.estopped == stopped
                continue
            held = [a.copy() for a in sim.sim.targets()]
            dropped = sim.drop.count
            msg = JointTrajectory(joint_names=["r_elbow"])
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(sim.k * 2_000_000, 10**9)
            msg.points.append(JointTrajectoryPoint(positions=[1.0 + value], velocities=[0.0]))
            sim.on_command(msg, None)
            if stopped:
                assert sim.drop.count == dropped + 1
                for a, b in zip(sim.sim.targets(), held, strict=True):
                    assert np.array_equal(a, b)
            else:
                assert sim.drop.count == dropped, "a valid command was refused after the release"
        assert [m.data for m in announced.sent] == expected_announcements
    finally:
        sim.pub_estopped = real
        sim.on_estop_service(SetBool.Request(data=False), SetBool.Response())


# ------------------------------------------------------------------------- bag reader


@pytest.fixture(scope="module")
def bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Any]:
    from rpgpe_learner.experience import reader, store
    from rpgpe_learner.runtime import loop

    run = tmp_path_factory.mktemp("bag")
    loop.learn(
        task_name="cartpole",
        method="riwpgpe",
        iterations=1,
        seed=3,
        run_dir=run,
        overrides={"trials": 1, "duration": 0.05},
        progress=None,
        clock_origin_ns=1_800_000_000_000_000_000,  # the same bytes every run: derandomize
    )  # reproduces a failure (with the wall clock as origin the bytes changed per run)
    (path,) = store.list_episodes(run)
    return path, reader.read_episode(path).trial_record


@SETTINGS
@given(
    st.one_of(
        st.lists(st.tuples(st.floats(0, 1), st.integers(1, 255)), min_size=1, max_size=6),
        st.floats(0, 1),
    )
)
def test_a_mutated_bag_is_skipped_with_a_reason_or_gives_the_recorded_trial(
    bag: tuple[Path, Any], tmp_path_factory: pytest.TempPathFactory, mutation: Any
) -> None:
    from rpgpe_learner.experience import reader, store

    src, record = bag
    run = tmp_path_factory.mktemp("mutant")
    dst = run / store.EPISODES_DIR / src.name
    shutil.copytree(src, dst)
    mcap = dst / f"{src.name}.mcap"
    data = bytearray(mcap.read_bytes())
    if isinstance(mutation, float):  # cut it off
        data = data[: int(mutation * (len(data) - 1))]
    else:  # flip bits
        for where, bits in mutation:
            data[int(where * (len(data) - 1))] ^= bits
    mcap.write_bytes(bytes(data))
    scan = reader.scan_run(run)  # never raises on a bag
    if scan.records:
        assert scan.records == [record]  # accepted only if it is the recorded trial
    else:
        assert len(scan.skipped) == 1 and scan.skipped[0].reason
    try:
        ep = reader.read_episode(dst)
    except (store.RecordingError, ValueError):
        return  # a clear error (IncompleteEpisodeError, CorruptBagError)
    if scan.records:
        assert ep.trial_record == record


# ------------------------------------------------------------------------- tracker_node


@pytest.fixture(scope="module")
def tracker(context: Any) -> Iterator[Any]:
    from ball_tracker.tracker_node import TrackerNode
    from sensor_msgs.msg import CameraInfo

    node = TrackerNode(context=context)
    f, cx, cy, baseline = 300.0, 160.0, 120.0, 0.1  # a rectified pair, left camera at origin
    for i, shift in enumerate((0.0, -f * baseline)):
        info = CameraInfo(width=320, height=240)
        info.p = [f, 0.0, cx, shift, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
        node.on_info(i, info)
    yield node
    node.destroy_node()


def _frame(spec: tuple[Any, ...]) -> Any:
    """An Image from (size, encoding, length change, seed, ball at (u, v) or None, stamp)."""
    from sensor_msgs.msg import Image

    (w, h), encoding, extra, seed, ball, stamp = spec
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 40, (h, w, 3), dtype=np.uint8)  # dark noise
    if ball is not None and w and h:
        u, v = ball
        yy, xx = np.ogrid[:h, :w]
        img[(xx - u * w) ** 2 + (yy - v * h) ** 2 <= 36] = (255, 110, 0)  # orange (rgb8)
    data = img.tobytes()
    data = data[: max(0, len(data) + extra)] if extra < 0 else data + bytes(extra)
    m = Image(width=w, height=h, encoding=encoding, step=3 * w, data=data)
    m.header.stamp.sec, m.header.stamp.nanosec = 0, stamp
    return m


frames = st.tuples(
    st.sampled_from([(320, 240), (320, 240), (320, 240), (16, 12), (0, 0), (320, 239)]),
    st.sampled_from(["rgb8", "rgb8", "bgr8", "mono8", ""]),
    st.sampled_from([0, 0, 0, -1, 3]),
    st.integers(0, 2**16),
    st.one_of(st.none(), st.tuples(st.floats(0, 1), st.floats(0, 1))),
    st.integers(0, 5).map(lambda k: k * 16_666_667),
)


@SETTINGS
@given(st.lists(st.tuples(st.integers(0, 1), frames), min_size=1, max_size=8))
def test_tracker_never_raises_and_publishes_only_finite_positions(
    tracker: Any, stream: list[Any]
) -> None:
    from std_srvs.srv import Trigger

    tracker.on_reset(Trigger.Request(), Trigger.Response())
    positions, acks = _Capture(), _Capture()
    tracker.pub_pos, tracker.pub_ack = positions, acks
    waiting: list[dict[int, Any]] = [{}, {}]  # the specs of the frames the node keeps
    for side, spec in stream:
        pending, dropped, ack = len(tracker.pending[1 - side]), tracker.drop.count, len(acks.sent)
        stamp = spec[-1]
        matched = stamp in tracker.pending[1 - side]
        other = waiting[1 - side].pop(stamp, None) if matched else None
        if not matched:
            waiting[side][stamp] = spec
        tracker.on_image(side, _frame(spec))
        if matched:  # a pair: acknowledged once, then used or dropped (counted)
            assert len(acks.sent) == ack + 1 and len(tracker.pending[1 - side]) == pending - 1
            bad = [s for s in (spec, other) if s is not None and (s[:3] != ((320, 240), "rgb8", 0))]
            if bad:  # a frame of another size, encoding or length: never used
                assert tracker.drop.count == dropped + 1
        else:
            assert len(acks.sent) == ack and tracker.drop.count == dropped
        assert all(len(p) <= tracker.max_pending for p in tracker.pending)
    for pt in positions.sent:
        assert all(math.isfinite(v) for v in (pt.point.x, pt.point.y, pt.point.z))


# ------------------------------------------------------------------------- the learner


@pytest.fixture(scope="module")
def link(context: Any) -> Iterator[Any]:
    """The learner's RosLink (real subscriptions on a node of its own, never spun)."""
    from geometry_msgs.msg import PointStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rpgpe_learner.ros.link import RosLink
    from sensor_msgs.msg import JointState

    node = Node("fuzz_learner", context=context)
    ex = SingleThreadedExecutor(context=context)
    decode = {
        "/joint_states": JointState,
        "/cartpole/joint_states": JointState,
        "/ball/crossing": PointStamped,
    }
    yield RosLink(node, ex, record={}, decode=decode)
    node.destroy_node()


def _joint_state(names: list[str], p: list[float], v: list[float], e: list[float]) -> Any:
    from sensor_msgs.msg import JointState

    m = JointState(name=names, position=p, velocity=v, effort=e)
    m.header.stamp.sec = 1
    return m


def _usable(topic: str, m: Any) -> bool:
    """The property the learner relies on, stated independently of check_message."""
    if topic == "/ball/crossing":
        return not any(math.isinf(x) for x in (m.point.x, m.point.y, m.point.z))
    n = len(m.name)
    if topic == "/cartpole/joint_states" and (list(m.name) != ["cart", "pole"] or
                                              len(m.velocity) != 2):  # fmt: skip
        return False
    return (
        len(m.position) == n
        and len(m.velocity) in (0, n)
        and len(m.effort) in (0, n)
        and all(math.isfinite(x) for x in (*m.position, *m.velocity, *m.effort))
    )


names_st = st.one_of(
    st.just(["cart", "pole"]),
    st.lists(st.sampled_from(["cart", "pole", "torso_yaw", "l_elbow", ""]), max_size=4),
)


def _fields(names: list[str]) -> st.SearchStrategy[tuple[Any, ...]]:
    """Mostly as many values as names (sound, or one bad value), sometimes another count."""
    n = len(names)
    sane = st.floats(-3.0, 3.0)

    def vec() -> st.SearchStrategy[list[float]]:
        return st.one_of(
            st.lists(sane, min_size=n, max_size=n),
            st.lists(st.one_of(sane, special), min_size=n, max_size=n),
            st.lists(st.one_of(sane, wild), max_size=4),
        )

    return st.tuples(
        st.just(names), vec(), st.one_of(st.just([]), vec()), st.one_of(st.just([]), vec())
    )


@settings(SETTINGS, max_examples=500)
@given(
    st.sampled_from(["/joint_states", "/cartpole/joint_states", "/ball/crossing"]),
    names_st.flatmap(_fields),
    st.one_of(st.none(), st.none(), st.binary(max_size=40), st.integers(0, 60)),
)
def test_the_learner_uses_only_sound_messages_and_counts_the_others(
    link: Any, topic: str, fields: tuple[Any, ...], garbage: Any
) -> None:
    """Any bytes on the learner's decoded topics (valid CDR with any values, random bytes,
    a message cut short): the handler never raises; a message reaches the learner's inbox
    only if it is sound (finite, consistent lengths, [cart, pole]); every other one is
    refused and counted, and the trial waiting on it stops as invalid (run again)."""
    from geometry_msgs.msg import PointStamped
    from rclpy.serialization import deserialize_message, serialize_message
    from rpgpe_learner.ros.link import TrialStalled

    names, p, v, e = fields
    if topic == "/ball/crossing":
        msg: Any = PointStamped()
        msg.header.stamp.sec = 1
        msg.point.x, msg.point.y, msg.point.z = ([*p, 0.0, 0.0, 0.0])[:3]
    else:
        msg = _joint_state(names, p, v, e)
    data = serialize_message(msg)
    if isinstance(garbage, bytes):
        data = garbage  # not CDR at all
    elif isinstance(garbage, int):
        data = data[:garbage]  # cut short
    cls = type(msg)
    try:
        decoded = deserialize_message(data, cls)
        sound = len(data) >= 12 and _usable(topic, decoded)
    except Exception:
        sound = False
    link.rejected, link.rejected_total = [], 0
    for box in link.inbox.values():
        box.clear()
    for stamps in link.stamps.values():  # each example is a trial of its own
        stamps.clear()
    link._on_raw(topic, cls)(data, {})  # what the raw subscription calls (no sequence number)
    got = list(link.inbox[topic].values())
    if sound:
        assert len(got) == 1 and not link.rejected, link.rejected
        assert _usable(topic, got[0])
    else:
        assert got == [] and link.rejected_total == 1 and link.rejected[0][1]
        with pytest.raises(TrialStalled, match="input rejected"):
            link.spin_until(lambda: False, timeout=0.01)
