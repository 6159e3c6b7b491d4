"""The episode player, run as its own process, publishes what was recorded (and /clock)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import free_domain
from rpgpe_learner.experience import messages, writer
from rpgpe_learner.experience import reader as experience_reader
from rpgpe_learner.experience import store as experience_store
from rpgpe_learner.experience.trial_record import TRIAL_TOPIC, TrialRecord

pytestmark = pytest.mark.ros

rclpy = pytest.importorskip("rclpy")

STEP_NS = 2_000_000
T0_NS = 5_000_000_000
RECORDED = {
    "/joint_states": "sensor_msgs/msg/JointState",
    "/psmove/imu": "sensor_msgs/msg/Imu",
    "/clock": "rosgraph_msgs/msg/Clock",
    "/stereo/left/image_raw": "sensor_msgs/msg/Image",
    TRIAL_TOPIC: "std_msgs/msg/Float64MultiArray",
}


def write_bag(path: Path, steps: int, step_ns: int = STEP_NS) -> None:
    rng = np.random.default_rng(4)
    with writer.EpisodeWriter(path, topics=RECORDED) as bag:
        for i in range(steps):
            t = T0_NS + i * step_ns
            q = rng.normal(size=3)
            bag.write("/clock", t, messages.clock(t))
            bag.write("/joint_states", t, messages.joint_state(t, ["a", "b", "c"], q, -q))
            bag.write("/psmove/imu", t, messages.imu(t, q))
            if i % 10 == 0:
                img = rng.integers(0, 256, size=(6, 8, 3), dtype=np.uint8)
                bag.write("/stereo/left/image_raw", t, messages.image_rgb8(t, img, frame_id="cam"))
        record = TrialRecord(0, 0, True, 1.5, np.zeros(3), np.ones(3), q)
        bag.write_trial_record(T0_NS + steps * step_ns, record)


class Listener:
    """Raw subscriptions in this process, on a private context and domain."""

    def __init__(self, domain_id: int, topics: dict[str, str], *, latched: bool = False) -> None:
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from rpgpe_learner.ros.player import message_class

        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node("player_test_listener", context=self.context)
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        if latched:
            qos.durability = DurabilityPolicy.TRANSIENT_LOCAL
        self.received: dict[str, list[tuple[float, bytes]]] = {t: [] for t in topics}
        self.lock = threading.Lock()
        for topic, msgtype in topics.items():
            self.node.create_subscription(
                message_class(msgtype), topic, self._callback(topic), qos, raw=True
            )
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        try:
            while self.context.ok():
                self.executor.spin_once(timeout_sec=0.05)
        except Exception:  # shut down while spinning
            pass

    def _callback(self, topic: str) -> Any:
        def store(data: bytes) -> None:
            with self.lock:
                self.received[topic].append((time.monotonic(), bytes(data)))

        return store

    def counts(self) -> dict[str, int]:
        with self.lock:
            return {t: len(v) for t, v in self.received.items()}

    def wait_for(self, expected: dict[str, int], timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and any(
            self.counts()[t] < n for t, n in expected.items()
        ):
            time.sleep(0.02)

    def close(self) -> None:
        self.context.try_shutdown()
        self.thread.join(timeout=5)
        self.node.destroy_node()


@pytest.fixture
def domain_id(request: pytest.FixtureRequest) -> int:
    """A ROS domain per test (pid and test), isolating parallel test runs on this machine."""
    offset = sum(map(ord, request.node.name)) % 7
    return free_domain(31, 40, offset)  # 31..40, free when chosen


@pytest.fixture
def listener_factory(domain_id: int) -> Iterator[Any]:
    made: list[Listener] = []

    def make(topics: dict[str, str], latched: bool = False) -> Listener:
        made.append(Listener(domain_id, topics, latched=latched))
        return made[-1]

    yield make
    for listener in made:
        listener.close()


def start_player(domain_id: int, *args: str) -> subprocess.Popen[str]:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id))
    return subprocess.Popen(
        [sys.executable, "-m", "rpgpe_learner.ros.player", "--flush-timeout", "0.1", *args],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def finish(proc: subprocess.Popen[str], timeout_s: float = 20.0) -> str:
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        pytest.fail(f"player did not finish:\n{out}")
    return out


def test_replays_recorded_messages_and_clock(
    tmp_path: Path, listener_factory: Any, domain_id: int
) -> None:
    bag = experience_store.episode_path(tmp_path, 0, 0)
    write_bag(bag, steps=30)
    recorded = experience_reader.read_episode(bag, raw=True)
    topics = {
        "/replay/joint_states": RECORDED["/joint_states"],
        "/psmove/imu": RECORDED["/psmove/imu"],
        "/stereo/left/image_raw": RECORDED["/stereo/left/image_raw"],
        TRIAL_TOPIC: RECORDED[TRIAL_TOPIC],
        "/clock": RECORDED["/clock"],
    }
    listener = listener_factory(topics)
    proc = start_player(
        domain_id,
        str(tmp_path),  # a run directory: all its episodes
        "--rate",
        "0",
        "--remap",
        "/joint_states:=/replay/joint_states",
        "--wait-for-subscribers",
        "1",
        "--wait-timeout",
        "30",
        "--delay",
        "0.3",
        "--ros-args",
        "--log-level",
        "info",
    )
    out = finish(proc)
    assert proc.returncode == 0, out
    expected = {
        "/replay/joint_states": recorded.count("/joint_states"),
        "/psmove/imu": 30,
        "/stereo/left/image_raw": 3,
        TRIAL_TOPIC: 1,
        "/clock": 31,  # one per distinct timestamp (30 steps + the trial record)
    }
    listener.wait_for(expected, timeout_s=10)
    assert listener.counts() == expected, out

    # the bytes on the wire are the recorded CDR bytes, in order
    for out_topic, in_topic in [
        ("/replay/joint_states", "/joint_states"),
        ("/psmove/imu", "/psmove/imu"),
        ("/stereo/left/image_raw", "/stereo/left/image_raw"),
        (TRIAL_TOPIC, TRIAL_TOPIC),
    ]:
        got = [data for _, data in listener.received[out_topic]]
        assert got == [bytes(b) for _, b in recorded.messages[in_topic]], out_topic

    # and they decode with rclpy to the recorded content
    from rclpy.serialization import deserialize_message
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    js = deserialize_message(listener.received["/replay/joint_states"][7][1], JointState)
    want = experience_reader.read_episode(bag).messages["/joint_states"][7][1]
    assert list(js.name) == ["a", "b", "c"]
    assert np.array_equal(np.asarray(js.position), want.position)
    assert (js.header.stamp.sec, js.header.stamp.nanosec) == (5, 7 * STEP_NS)
    rec = TrialRecord.from_msg(
        deserialize_message(listener.received[TRIAL_TOPIC][0][1], Float64MultiArray)
    )
    assert rec == recorded.trial_record

    # /clock follows the recorded timestamps
    clocks = [deserialize_message(d, Clock).clock for _, d in listener.received["/clock"]]
    stamps = [c.sec * 1_000_000_000 + c.nanosec for c in clocks]
    assert stamps == [T0_NS + i * STEP_NS for i in range(31)]


def test_rate_and_topic_filter(tmp_path: Path, listener_factory: Any, domain_id: int) -> None:
    bag = tmp_path / "bag"
    write_bag(bag, steps=21, step_ns=30_000_000)  # 0.6 s of recording
    listener = listener_factory(
        {"/psmove/imu": RECORDED["/psmove/imu"], "/clock": RECORDED["/clock"]}
    )
    spans = {}
    for rate in ("1.0", "3.0"):
        for values in listener.received.values():
            values.clear()
        proc = start_player(
            domain_id,
            str(bag),
            "--rate",
            rate,
            "--topics",
            "/psmove/imu",
            "--wait-for-subscribers",
            "1",
        )
        out = finish(proc)
        assert proc.returncode == 0, out
        listener.wait_for({"/psmove/imu": 21, "/clock": 21}, timeout_s=10)
        assert listener.counts() == {"/psmove/imu": 21, "/clock": 21}, out
        arrivals = [t for t, _ in listener.received["/psmove/imu"]]
        spans[rate] = arrivals[-1] - arrivals[0]
    # recorded span 0.6 s: about 0.6 s at --rate 1 and 0.2 s at --rate 3 (loose bounds: the
    # first arrival may be late on a loaded machine; nothing can arrive before it is due)
    assert 0.45 < spans["1.0"] < 1.5, spans
    assert 0.12 < spans["3.0"] < 0.7 * spans["1.0"], spans


def test_latched_topics_are_replayed_latched(
    tmp_path: Path, listener_factory: Any, domain_id: int
) -> None:
    """The bag records the camera pose as transient local (as sim_node offers it); the
    player offers it so too, and a subscriber that joins after it was played still gets it."""
    bag = tmp_path / "latched"
    topics = {
        "/stereo/left/pose": messages.TOPIC_TYPES["/stereo/left/pose"],
        **{"/psmove/imu": RECORDED["/psmove/imu"]},
    }
    pose = messages.pose_stamped(T0_NS, [0.1, -2.0, 1.5], [0.5, -0.5, 0.5, 0.5])
    with writer.EpisodeWriter(bag, topics=topics) as b:
        b.write("/stereo/left/pose", T0_NS, pose)
        for i in range(80):  # 4 s after the pose
            t = T0_NS + (i + 1) * 50_000_000
            b.write("/psmove/imu", t, messages.imu(t, [float(i), 0.0, 0.0]))
    with experience_reader.EpisodeReader(bag) as reader:
        (offered,) = reader.qos["/stereo/left/pose"]
        assert offered.durability.name == "TRANSIENT_LOCAL" and offered.depth == 1
        assert reader.qos["/psmove/imu"][0].durability.name == "VOLATILE"
    early = listener_factory(topics)
    proc = start_player(domain_id, str(bag), "--no-clock", "--wait-for-subscribers", "1")
    try:
        early.wait_for({"/psmove/imu": 5}, timeout_s=20)
        assert early.counts()["/stereo/left/pose"] == 1  # played before these imu messages
        late = listener_factory({"/stereo/left/pose": topics["/stereo/left/pose"]}, latched=True)
        late.wait_for({"/stereo/left/pose": 1}, timeout_s=10)
        assert late.counts()["/stereo/left/pose"] == 1, "a late joiner got no latched pose"
        assert late.received["/stereo/left/pose"][0][1] == bytes(
            messages.TYPESTORE.serialize_cdr(pose, pose.__msgtype__)
        )
    finally:
        out = finish(proc)
    assert proc.returncode == 0, out


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_shuts_down_cleanly(
    tmp_path: Path, listener_factory: Any, domain_id: int, signum: signal.Signals
) -> None:
    bag = tmp_path / "long"
    write_bag(bag, steps=500, step_ns=200_000_000)  # 100 s at recorded pace
    listener = listener_factory({"/psmove/imu": RECORDED["/psmove/imu"]})
    proc = start_player(
        domain_id, str(bag), "--no-clock", "--topics", "/psmove/imu", "--wait-for-subscribers", "1"
    )
    listener.wait_for({"/psmove/imu": 2}, timeout_s=15)
    assert listener.counts()["/psmove/imu"] >= 2
    proc.send_signal(signum)
    out = finish(proc, timeout_s=10)
    assert proc.returncode == 0, out
    assert "Traceback" not in out and "Failed" not in out, out


def test_the_handshake_waits_for_each_episodes_own_stamps(tmp_path: Path) -> None:
    """Episodes of a run restart their timestamps: an acknowledgement from the previous
    episode must not let the next one's frames through unacknowledged. Nobody acks here,
    so every image of every episode waits out its timeout and is counted as a miss."""
    from rpgpe_learner.ros.player import EpisodePlayer
    from std_msgs.msg import Header

    bag = tmp_path / "ep"
    write_bag(bag, steps=30)  # images at steps 0, 10, 20
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=41)
    node = rclpy.create_node("handshake_test", context=ctx)
    try:
        player = EpisodePlayer(
            node, rate=0.0, publish_clock=False, topics=["/stereo/left/image_raw"],
            handshake=("/ack", "/stereo/left/image_raw"), ack_timeout=0.05,
        )  # fmt: skip
        player.prepare(bag)
        player.play(bag)
        assert (player.ack_misses, player.acknowledged) == (3, 0)
        last = Header()
        last.stamp.sec = 10**6  # an ack past every stamp of the first episode
        player._on_ack(last)
        player.play(bag)  # the same timestamps again, as the next episode of a run
        assert (player.ack_misses, player.acknowledged) == (6, 0)
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def test_rejects_bad_arguments(tmp_path: Path) -> None:
    from rpgpe_learner.ros.player import collect_bags, message_class, parse_handshake, parse_remaps

    with pytest.raises(ValueError, match="expected '/old:=/new'"):
        parse_remaps(["/a=/b"])
    with pytest.raises(ValueError, match="expected an episode bag or a run directory"):
        collect_bags([tmp_path])
    with pytest.raises(ValueError, match="expected '/ack_topic:/after_topic'"):
        parse_handshake("/ball/frame_ack")
    with pytest.raises(ValueError, match="expected '/ack_topic:/after_topic'"):
        parse_handshake("ball/frame_ack:/stereo/right/image_raw")
    assert parse_handshake("/a:/b") == ("/a", "/b")
    with pytest.raises(ValueError, match="no Python message class"):
        message_class("nonexistent_msgs/msg/Thing")
    assert message_class("sensor_msgs/msg/JointState").__name__ == "JointState"
    proc = subprocess.run(
        [sys.executable, "-m", "rpgpe_learner.ros.player", str(tmp_path), "--rate", "-1"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert proc.returncode == 2 and "expected" in proc.stderr


def test_a_recorded_shot_replayed_into_tracker_node_gives_its_recorded_crossing(
    tmp_path: Path, listener_factory: Any, domain_id: int
) -> None:
    """A bag holds everything a tracker needs (the latched camera pose, each frame's
    camera_info and images, the flight's end on sim/trial_done): a learned shot recorded
    in-process, played into a fresh tracker_node, gives the crossing the in-process tracker
    recorded, to the last bit. The player keeps the lockstep protocol's order
    (``--handshake``: each pair acknowledged before it goes on), so sim/trial_done, recorded
    with the last pair's stamp, comes after that pair: DDS does not order messages across
    topics, and a trial_done that overtook the last pair gave another crossing in one run of
    the suite before the handshake existed."""
    import json

    from rpgpe_learner.experience import episodes
    from rpgpe_learner.learning import tasks
    from rpgpe_learner.ros.bringup import Bringup
    from rpgpe_learner.runtime import backends, loop

    learned = Path(__file__).resolve().parents[1] / "results/basketball/runs/riwpgpe_seed0"
    summary = json.loads((learned / "summary.json").read_text())
    task = tasks.make_task("basketball", summary.get("overrides") or {})
    mean, std = loop.load_rho(learned)
    backend = backends.BasketballInProcess(task, log=True)  # type: ignore[arg-type]
    batch = backend.run(0, mean[None])
    (bag,) = episodes.record_batch(tmp_path / "run", 0, "basketball", backend, mean[None],
                                   mean, std, batch)  # fmt: skip
    ((_, recorded),) = experience_reader.read_episode(
        bag, topics=["/ball/crossing"], raw=True
    ).messages["/ball/crossing"]
    with Bringup(tmp_path, domain_id) as b:
        b.start("ball_tracker", "tracker_node")
        b.wait_ready(timeout=40)
        topic = {"/ball/crossing": messages.TOPIC_TYPES["/ball/crossing"]}
        listener = listener_factory(topic, latched=True)
        # only what the tracker takes in (the bag's own crossing is what it must find)
        inputs = ["/stereo/left/pose", "/sim/trial_done", *(
            f"/stereo/{s}/{t}" for s in ("left", "right") for t in ("camera_info", "image_raw")
        )]  # fmt: skip
        proc = start_player(
            domain_id, str(bag), "--no-clock", "--wait-for-subscribers", "1", "--topics",
            *inputs, "--handshake", "/ball/frame_ack:/stereo/right/image_raw",
        )  # fmt: skip
        try:
            listener.wait_for({"/ball/crossing": 1}, timeout_s=60)
        finally:
            out = finish(proc, timeout_s=60)
        b.check_alive()
    assert proc.returncode == 0, out
    assert "acknowledgements did not come" not in out, out
    pairs = len(experience_reader.read_episode(bag, topics=["/stereo/right/image_raw"]).messages[
        "/stereo/right/image_raw"
    ])  # fmt: skip
    assert f"({pairs} acknowledged in all)" in out, out  # every pair waited for
    got = listener.received["/ball/crossing"]
    assert len(got) == 1, out
    # the same point and stamp (CDR may differ in trailing padding only)
    assert got[0][1][: len(recorded)] == bytes(recorded)[: len(got[0][1])]


def _offer(reliable: bool = True, latched: bool = False, depth: int = 10) -> Any:
    from rosbags.interfaces import QosReliability

    qos = messages.qos_profile(latched=latched, depth=depth)
    if not reliable:
        qos = qos._replace(reliability=QosReliability.BEST_EFFORT)
    return qos


@pytest.mark.parametrize(
    ("offered", "expected"),
    [
        ([], (True, False, 1000)),
        ([_offer()], (True, False, 1000)),
        ([_offer(reliable=False)], (False, False, 1000)),
        ([_offer(reliable=False), _offer(reliable=False, depth=5)], (False, False, 1000)),
        ([_offer(latched=True, depth=1)], (True, True, 1)),
        ([_offer(latched=True, depth=1), _offer(latched=True, depth=3)], (True, True, 3)),
        ([_offer(reliable=False, latched=True, depth=2)], (False, True, 2)),
        # recorded publishers that disagreed: rosbag2's fallback, reliable and volatile
        ([_offer(reliable=False), _offer()], (True, False, 1000)),
        ([_offer(latched=True, depth=1), _offer()], (True, False, 1000)),
    ],
)
def test_playback_qos_follows_the_recorded_offers(offered: list[Any], expected: Any) -> None:
    from rpgpe_learner.ros.player import playback_qos

    assert playback_qos(offered, 1000) == expected


def test_a_best_effort_recording_is_played_best_effort(
    tmp_path: Path, listener_factory: Any, domain_id: int
) -> None:
    """A hardware bag whose camera driver offered best effort: the player's publisher offers
    best effort too (seen through the graph), the reliable /joint_states stays reliable."""
    from rclpy.qos import ReliabilityPolicy

    bag = tmp_path / "best_effort"
    topics = {"/psmove/imu": RECORDED["/psmove/imu"], "/joint_states": RECORDED["/joint_states"]}
    with writer.EpisodeWriter(bag, topics=topics, qos={"/psmove/imu": _offer(reliable=False)}) as b:
        for i in range(100):
            t = T0_NS + i * 50_000_000
            b.write("/psmove/imu", t, messages.imu(t, [float(i), 0.0, 0.0]))
            b.write("/joint_states", t, messages.joint_state(t, ["a"], [0.0], [0.0]))
    watcher = listener_factory({})
    proc = start_player(domain_id, str(bag), "--no-clock")
    try:
        seen: dict[str, Any] = {}
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and len(seen) < 2:
            for topic in topics:
                for info in watcher.node.get_publishers_info_by_topic(topic):
                    if info.node_name == "episode_player":
                        seen[topic] = info.qos_profile.reliability
            time.sleep(0.05)
        assert seen == {
            "/psmove/imu": ReliabilityPolicy.BEST_EFFORT,
            "/joint_states": ReliabilityPolicy.RELIABLE,
        }
    finally:
        proc.terminate()
        finish(proc)
