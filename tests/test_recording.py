"""Episode bags: what is written is what rosbags and an independent MCAP reader read back."""

from __future__ import annotations

import itertools
import json
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rpgpe_learner.experience import messages, store, writer
from rpgpe_learner.experience import reader as experience_reader
from rpgpe_learner.experience.trial_record import TRIAL_MSGTYPE, TRIAL_TOPIC, TrialRecord

JOINTS = [
    "torso_yaw",
    "l_shoulder_pitch",
    "l_shoulder_roll",
    "l_shoulder_yaw",
    "l_elbow",
    "l_wrist_yaw",
    "l_wrist_pitch",
    "l_wrist_roll",
    "r_shoulder_pitch",
    "r_shoulder_roll",
    "r_shoulder_yaw",
    "r_elbow",
    "r_wrist_yaw",
    "r_wrist_pitch",
    "r_wrist_roll",
]
TASK = JOINTS[:5]
STEP_NS = 2_000_000


def make_record(iteration: int = 3, trial: int = 7, dim: int = 6, seed: int = 0) -> TrialRecord:
    rng = np.random.default_rng(seed)
    return TrialRecord(
        iteration=iteration,
        trial=trial,
        valid=True,
        ret=float(rng.normal()),
        mean=rng.normal(size=dim),
        std=rng.uniform(0.1, 1.0, size=dim),
        w=rng.normal(size=dim),
        extras={"seed": np.array([12345.0]), "return_components": rng.normal(size=3)},
    )


def sample_messages() -> list[tuple[str, int, Any]]:
    """A few messages of every type the project records, in time order."""
    rng = np.random.default_rng(1)
    K = np.array([[200.0, 0.0, 80.0], [0.0, 200.0, 60.0], [0.0, 0.0, 1.0]])
    P_left = np.hstack([K, np.zeros((3, 1))])
    P_right = P_left.copy()
    P_right[0, 3] = -200.0 * 0.06
    msgs: list[tuple[str, int, Any]] = []
    for i in range(5):
        t = 1_000_000_000 + i * STEP_NS
        q = rng.normal(size=15)
        msgs += [
            ("/clock", t, messages.clock(t)),
            ("/joint_states", t, messages.joint_state(t, JOINTS, q, 2 * q, 3 * q)),
            ("/psmove/imu", t, messages.imu(t, q[:3], linear_acceleration=q[3:6])),
            ("/cartpole/joint_states", t, messages.joint_state(t, ["cart", "pole"], q[:2], q[2:4])),
            (
                "/joint_commands",
                t,
                messages.joint_trajectory(
                    t,
                    TASK,
                    np.stack([q[:5], q[5:10]]),
                    np.stack([q[:5], q[5:10]]) * 0.5,
                    [STEP_NS, 2 * STEP_NS],
                ),
            ),
        ]
        if i % 2 == 0:
            img = rng.integers(0, 256, size=(12, 16, 3), dtype=np.uint8)
            msgs += [
                ("/stereo/left/image_raw", t, messages.image_rgb8(t, img, frame_id="left_optical")),
                (
                    "/stereo/right/image_raw",
                    t,
                    messages.image_rgb8(t, img[::-1], frame_id="right_opt"),
                ),
                (
                    "/stereo/left/camera_info",
                    t,
                    messages.camera_info(t, K, P_left, 16, 12, frame_id="l"),
                ),
                (
                    "/stereo/right/camera_info",
                    t,
                    messages.camera_info(t, K, P_right, 16, 12, frame_id="r"),
                ),
                ("/ball/position", t, messages.point_stamped(t, q[:3])),
            ]
    t_end = 1_000_000_000 + 5 * STEP_NS
    msgs.append(("/ball/crossing", t_end, messages.point_stamped(t_end, [0.1, 2.0, 0.3])))
    msgs.append((TRIAL_TOPIC, t_end, make_record().to_msg()))
    return msgs


def cdr(msg: Any) -> bytes:
    return bytes(messages.TYPESTORE.serialize_cdr(msg, msg.__msgtype__))


def write_sample(path: Path, *, raw_topics: tuple[str, ...] = ("/psmove/imu",)) -> list:
    msgs = sample_messages()
    with writer.EpisodeWriter(path, topics=messages.TOPIC_TYPES) as bag:
        for topic, t, msg in msgs:
            # raw CDR bytes (as from a raw=True subscription) and objects both work
            bag.write(topic, t, cdr(msg) if topic in raw_topics else msg)
    return msgs


def test_episode_path_layout(tmp_path: Path) -> None:
    assert store.episode_path(tmp_path, 3, 7) == tmp_path / "episodes" / "iter0003_trial07"
    with pytest.raises(ValueError, match="iteration: expected"):
        store.episode_path(tmp_path, -1, 0)


def test_roundtrip_with_rosbags_and_mcap_ros2(tmp_path: Path) -> None:
    path = store.episode_path(tmp_path, 3, 7)
    written = write_sample(path)

    # rosbag2 layout: metadata.yaml v9 with mcap storage, and the mcap file it names
    meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9
    assert meta["storage_identifier"] == "mcap" and meta["ros_distro"] == "jazzy"
    assert meta["relative_file_paths"] == ["iter0003_trial07.mcap"]
    assert (path / "iter0003_trial07.mcap").is_file()
    assert meta["message_count"] == len(written)
    counts = {
        t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]
    }
    expected_counts = {
        topic: sum(1 for t, _, _ in written if t == topic) for topic in messages.TOPIC_TYPES
    }
    assert counts == expected_counts
    types = {
        t["topic_metadata"]["name"]: t["topic_metadata"]["type"]
        for t in meta["topics_with_message_count"]
    }
    assert types == messages.TOPIC_TYPES
    assert all(
        t["topic_metadata"]["type_description_hash"].startswith("RIHS01_")
        for t in meta["topics_with_message_count"]
    )
    assert not list(path.parent.glob(".*")), "no partial directory left behind"

    # rosbags: same bytes, timestamps and order per topic
    raw = experience_reader.read_episode(path, raw=True)
    assert raw.topics == messages.TOPIC_TYPES
    for topic in messages.TOPIC_TYPES:
        expected = [(t, cdr(m)) for tp, t, m in written if tp == topic]
        assert [(t, bytes(b)) for t, b in raw.messages[topic]] == expected, topic
    decoded = experience_reader.read_episode(path)
    js = [m for tp, _, m in written if tp == "/joint_states"]
    for (_, got), want in zip(decoded.messages["/joint_states"], js, strict=True):
        assert got.name == JOINTS
        np.testing.assert_array_equal(got.position, want.position)
        np.testing.assert_array_equal(got.effort, want.effort)
        assert got.header.stamp.sec == want.header.stamp.sec
        assert got.header.stamp.nanosec == want.header.stamp.nanosec
    assert decoded.trial_record == make_record()
    assert raw.trial_record == make_record()

    # independent reader: mcap + mcap_ros2 decode the same file
    with (path / "iter0003_trial07.mcap").open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == len(written)
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
        seen = list(reader.iter_decoded_messages(log_time_order=True))
    assert len(seen) == len(written)
    got_index = sorted((channel.topic, message.log_time) for _, channel, message, _ in seen)
    assert got_index == sorted((tp, t) for tp, t, _ in written)
    by_topic: dict[str, list[Any]] = {}
    for schema, channel, _, ros_msg in seen:
        assert schema is not None and schema.name == messages.TOPIC_TYPES[channel.topic]
        assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
        by_topic.setdefault(channel.topic, []).append(ros_msg)
    want_js = js[2]
    got_js = by_topic["/joint_states"][2]
    assert list(got_js.name) == JOINTS
    assert np.array_equal(np.asarray(got_js.position), want_js.position)
    assert np.array_equal(np.asarray(got_js.velocity), want_js.velocity)
    imu0 = next(m for tp, _, m in written if tp == "/psmove/imu")
    got_imu = by_topic["/psmove/imu"][0]
    assert got_imu.angular_velocity.x == imu0.angular_velocity.x
    assert got_imu.orientation_covariance[0] == -1.0
    img = [m for tp, _, m in written if tp == "/stereo/left/image_raw"][1]
    got_img = by_topic["/stereo/left/image_raw"][1]
    assert (got_img.height, got_img.width, got_img.encoding, got_img.step) == (12, 16, "rgb8", 48)
    assert bytes(got_img.data) == img.data.tobytes()
    info = next(m for tp, _, m in written if tp == "/stereo/right/camera_info")
    got_info = by_topic["/stereo/right/camera_info"][0]
    assert list(got_info.p) == info.p.tolist()
    assert list(got_info.k) == info.k.tolist()
    traj = by_topic["/joint_commands"][4]
    want_traj = [m for tp, _, m in written if tp == "/joint_commands"][4]
    assert list(traj.joint_names) == TASK
    assert list(traj.points[1].positions) == want_traj.points[1].positions.tolist()
    assert traj.points[1].time_from_start.nanosec == 2 * STEP_NS
    assert by_topic["/clock"][3].clock.nanosec == 3 * STEP_NS
    (trial_msg,) = by_topic[TRIAL_TOPIC]
    assert TrialRecord.from_msg(trial_msg) == make_record()


def test_refuses_overwrite(tmp_path: Path) -> None:
    path = store.episode_path(tmp_path, 0, 0)
    write_sample(path)
    before = (path / "iter0000_trial00.mcap").read_bytes()
    with pytest.raises(store.EpisodeExistsError, match="exists already"):
        writer.EpisodeWriter(path, topics=messages.TOPIC_TYPES)
    assert (path / "iter0000_trial00.mcap").read_bytes() == before
    # and a bag that appears at the final path while writing is not replaced either
    other = store.episode_path(tmp_path, 0, 1)
    bag = writer.EpisodeWriter(other, topics={"/clock": "rosgraph_msgs/msg/Clock"})
    bag.write("/clock", 0, messages.clock(0))
    other.mkdir()
    with pytest.raises(store.EpisodeExistsError, match="appeared while writing"):
        bag.close()
    assert list(other.iterdir()) == []


def test_close_is_idempotent_and_errors_discard(tmp_path: Path) -> None:
    path = store.episode_path(tmp_path, 1, 2)
    bag = writer.EpisodeWriter(path, topics={"/clock": "rosgraph_msgs/msg/Clock"})
    bag.write("/clock", 5, messages.clock(5))
    bag.close()
    bag.close()
    assert bag.closed and path.is_dir()
    with pytest.raises(store.RecordingError, match="closed"):
        bag.write("/clock", 6, messages.clock(6))

    failed = store.episode_path(tmp_path, 1, 3)
    with pytest.raises(RuntimeError, match="boom"), writer.EpisodeWriter(failed, topics={}) as bag2:
        bag2.write_trial_record(0, make_record(1, 3))
        raise RuntimeError("boom")
    assert not failed.exists()
    assert sorted(p.name for p in failed.parent.iterdir()) == ["iter0001_trial02"]


def test_write_validates(tmp_path: Path) -> None:
    with writer.EpisodeWriter(
        tmp_path / "bag", topics={"/joint_states": "sensor_msgs/msg/JointState"}
    ) as bag:
        with pytest.raises(ValueError, match="expected one of"):
            bag.write("/nope", 0, messages.clock(0))
        with pytest.raises(ValueError, match="expected sensor_msgs/msg/JointState"):
            bag.write("/joint_states", 0, messages.clock(0))
        with pytest.raises(ValueError, match="timestamp_ns"):
            bag.write("/joint_states", -1, messages.joint_state(0, ["a"], [0.0]))
    with pytest.raises(ValueError, match="expected a ROS 2 Jazzy type"):
        writer.EpisodeWriter(tmp_path / "bag2", topics={"/x": "my_msgs/msg/Custom"})
    with pytest.raises(ValueError, match="positions: expected 2 values, got 3"):
        messages.joint_state(0, ["a", "b"], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="pixels: expected"):
        messages.image_rgb8(0, np.zeros((4, 4)), frame_id="x")


KILLED_WRITER = textwrap.dedent(
    """
    import sys
    import numpy as np
    from rpgpe_learner.experience import messages, store, writer
    path = store.episode_path(sys.argv[1], 0, 2)
    bag = writer.EpisodeWriter(path, topics=messages.TOPIC_TYPES)
    names = ["j%d" % k for k in range(15)]
    rng = np.random.default_rng(7)  # values that zstd cannot squeeze to nothing
    t = 0
    while True:
        q, qd = rng.standard_normal(15), rng.standard_normal(15)
        bag.write("/joint_states", t, messages.joint_state(t, names, q, qd))
        t += 2_000_000
        if t == 2_000_000 * 20000:
            print("written", flush=True)
    """
)


def test_killed_writer_loses_no_completed_trial(tmp_path: Path) -> None:
    for iteration, trial in [(1, 0), (0, 1), (0, 0)]:  # written out of order
        with writer.EpisodeWriter(store.episode_path(tmp_path, iteration, trial), topics={}) as bag:
            bag.write_trial_record(0, make_record(iteration, trial, seed=trial))
    proc = subprocess.Popen(
        [sys.executable, "-c", KILLED_WRITER, str(tmp_path)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "written"  # > 1 MiB: chunks are on disk
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    assert not store.episode_path(tmp_path, 0, 2).exists()
    (partial,) = [p for p in (tmp_path / "episodes").iterdir() if p.name.startswith(".")]
    assert (partial / "iter0000_trial02" / "iter0000_trial02.mcap").stat().st_size > 2**20

    # the half-written bag copied under a final name, and a complete bag truncated:
    shutil.copytree(partial / "iter0000_trial02", store.episode_path(tmp_path, 0, 3))
    truncated = store.episode_path(tmp_path, 0, 4)
    write_sample(truncated)
    mcap_file = truncated / "iter0000_trial04.mcap"
    mcap_file.write_bytes(mcap_file.read_bytes()[: mcap_file.stat().st_size // 2])
    # a bag whose record disagrees with its name, and one without a record
    with writer.EpisodeWriter(store.episode_path(tmp_path, 2, 0), topics={}) as bag:
        bag.write_trial_record(0, make_record(2, 1))
    with writer.EpisodeWriter(store.episode_path(tmp_path, 2, 2), topics={}):
        pass

    assert store.list_episodes(tmp_path) == [
        store.episode_path(tmp_path, i, k)
        for i, k in [(0, 0), (0, 1), (0, 3), (0, 4), (1, 0), (2, 0), (2, 2)]
    ]
    scan = experience_reader.scan_run(tmp_path)
    assert [(r.iteration, r.trial) for r in scan.records] == [(0, 0), (0, 1), (1, 0)]
    assert scan.records[1] == make_record(0, 1, seed=1)
    assert scan.paths == [store.episode_path(tmp_path, i, k) for i, k in [(0, 0), (0, 1), (1, 0)]]
    reasons = {s.path.name: s.reason for s in scan.skipped}
    assert set(reasons) == {
        partial.name,
        "iter0000_trial03",
        "iter0000_trial04",
        "iter0002_trial00",
        "iter0002_trial02",
    }
    assert "incomplete" in reasons[partial.name]
    assert "cannot open bag" in reasons["iter0000_trial03"]
    assert "expected an MCAP file with a footer" in reasons["iter0000_trial04"]  # truncated
    assert "trial record says iteration 2 trial 1" in reasons["iter0002_trial00"]
    assert f"expected 1 message on {TRIAL_TOPIC}, got 0" in reasons["iter0002_trial02"]
    assert experience_reader.read_run(tmp_path) == scan.records
    assert experience_reader.read_run(tmp_path / "episodes" / "..") == scan.records
    with pytest.raises(FileNotFoundError):
        experience_reader.read_run(tmp_path / "missing")
    (tmp_path / "fresh").mkdir()
    assert experience_reader.read_run(tmp_path / "fresh") == []


# --- trial record ---------------------------------------------------------------------


def bits(x: Any) -> bytes:
    return np.asarray(x, dtype=np.float64).tobytes()


def awkward_record() -> TrialRecord:
    """Values whose bits a lossy encoding would change (subnormal, -0.0, NaN payload)."""
    nan_payload = np.array([0x7FF8_0000_DEAD_BEEF], dtype=np.uint64).view(np.float64)[0]
    return TrialRecord(
        iteration=2**53 - 1,
        trial=99,
        valid=False,
        ret=float(nan_payload),
        mean=np.array([5e-324, -0.0, 1.0 / 3.0, 1e308]),
        std=np.array([0.0, 2.2250738585072014e-308, np.pi, 1e-300]),
        w=np.array([-1e-310, np.nextafter(1.0, 2.0), -np.e, 0.1]),
        extras={
            "return_components": np.array([np.inf, -np.inf, nan_payload]),
            "n_steps": np.array([1000.0]),
        },
    )


def test_trial_record_roundtrip_bit_exact() -> None:
    rec = awkward_record()
    for encoded in (rec.to_msg(), rec.to_ros_msg()):
        back = TrialRecord.from_msg(encoded)
        assert back == rec
        assert (back.iteration, back.trial, back.valid) == (2**53 - 1, 99, False)
        assert bits(back.ret) == bits(rec.ret)
        for name in ("mean", "std", "w"):
            assert bits(getattr(back, name)) == bits(getattr(rec, name))
        assert bits(back.extras["return_components"]) == bits(rec.extras["return_components"])
        assert list(back.extras) == ["return_components", "n_steps"]
    # through CDR, as on the wire and in the bag
    wire = messages.TYPESTORE.serialize_cdr(rec.to_msg(), TRIAL_MSGTYPE)
    assert TrialRecord.from_msg(messages.TYPESTORE.deserialize_cdr(wire, TRIAL_MSGTYPE)) == rec
    labels = [(d.label, d.size) for d in rec.to_msg().layout.dim]
    assert labels[:7] == [
        ("iteration", 1),
        ("trial", 1),
        ("valid", 1),
        ("return", 1),
        ("mean", 4),
        ("std", 4),
        ("w", 4),
    ]
    assert rec != make_record()


def _msg(sections: list[tuple[str, int]], data: list[float]) -> Any:
    types = messages.TYPESTORE.types
    dims = [
        types["std_msgs/msg/MultiArrayDimension"](label=lb, size=n, stride=n) for lb, n in sections
    ]
    layout = types["std_msgs/msg/MultiArrayLayout"](dim=dims, data_offset=0)
    return types[TRIAL_MSGTYPE](layout=layout, data=np.array(data, dtype=np.float64))


CORE2 = [
    ("iteration", 1),
    ("trial", 1),
    ("valid", 1),
    ("return", 1),
    ("mean", 2),
    ("std", 2),
    ("w", 2),
]
GOOD = [1.0, 2.0, 1.0, 0.5, 0.0, 0.0, 1.0, 1.0, 0.2, 0.3]


@pytest.mark.parametrize(
    ("sections", "data", "match"),
    [
        (CORE2[:-1], GOOD[:-2], "expected sections to start with"),  # missing w
        (CORE2[1:] + CORE2[:1], GOOD, "expected sections to start with"),  # misordered
        ([*CORE2, ("mystery", 1)], [*GOOD, 0.0], "expected an extra section in"),  # unknown
        ([*CORE2, ("seed", 1), ("seed", 1)], [*GOOD, 0.0, 1.0], "appears twice"),
        (CORE2, [*GOOD, 1.0], "expected 10 data values .* got 11"),  # sizes vs data length
        (CORE2, GOOD[:-1], "expected 10 data values .* got 9"),
        ([*CORE2[:4], ("mean", 2), ("std", 1), ("w", 2)], GOOD[:-1], "equal size"),
        ([("iteration", 2), *CORE2[1:]], [0.0, *GOOD], "expected size 1 for 'iteration'"),
        (CORE2, [1.5, *GOOD[1:]], "non-negative integer iteration, got 1.5"),
        (CORE2, [1.0, -1.0, *GOOD[2:]], "non-negative integer trial"),
        (CORE2, [1.0, 2.0, 0.5, *GOOD[3:]], "valid 0 or 1, got 0.5"),
        (CORE2, [*GOOD[:3], np.nan, *GOOD[4:]], "finite return for a valid trial"),
        (CORE2, [*GOOD[:4], np.inf, *GOOD[5:]], "mean: expected finite"),
        (CORE2, [*GOOD[:6], -1.0, *GOOD[7:]], "std: expected values >= 0"),
        (CORE2, [*GOOD[:8], np.nan, *GOOD[9:]], "w: expected finite"),
    ],
)
def test_bad_trial_records_rejected(
    sections: list[tuple[str, int]], data: list[float], match: str
) -> None:
    assert TrialRecord.from_msg(_msg(CORE2, GOOD)).iteration == 1  # the unmutated one is fine
    with pytest.raises(ValueError, match=match):
        TrialRecord.from_msg(_msg(sections, data))


def test_trial_record_rejects_other_messages_and_bad_fields() -> None:
    with pytest.raises(
        ValueError, match="expected a std_msgs/msg/Float64MultiArray, got rosgraph_msgs/msg/Clock"
    ):
        TrialRecord.from_msg(messages.clock(0))
    bad_offset = _msg(CORE2, GOOD)
    bad_offset.layout.data_offset = 3
    with pytest.raises(ValueError, match="data_offset 0, got 3"):
        TrialRecord.from_msg(bad_offset)
    with pytest.raises(ValueError, match="w: expected shape"):
        TrialRecord(0, 0, True, 1.0, np.zeros(2), np.ones(2), np.zeros(3))
    with pytest.raises(ValueError, match="iteration: expected an int"):
        TrialRecord(1.0, 0, True, 1.0, np.zeros(2), np.ones(2), np.zeros(2))  # type: ignore[arg-type]
    # an invalid trial may carry a NaN return
    assert not TrialRecord(0, 0, False, float("nan"), np.zeros(2), np.ones(2), np.zeros(2)).valid


def test_a_runs_episodes_follow_one_another_on_its_clock(tmp_path: Path) -> None:
    """Episode (i, j) starts at origin + (i N + j) slot; the log times of the bags (what
    Foxglove orders by) are disjoint and in (iteration, trial) order; header stamps and
    the reader keep the robot time; resume keeps the run's clock."""
    from mcap.reader import make_reader
    from rpgpe_learner.runtime import loop, resume

    origin = 1_765_432_100_000_000_000
    kw = {"task_name": "cartpole", "method": "riwpgpe", "seed": 21, "progress": None}
    over = {"trials": 3, "recursions": 0, "duration": 0.5}
    run = tmp_path / "run"
    loop.learn(iterations=2, run_dir=run, overrides=over, clock_origin_ns=origin, **kw)
    clock = json.loads((run / "summary.json").read_text())["episode_clock"]
    assert clock == {"origin_ns": origin, "slot_ns": 1_000_000_000 * 2, "trials": 3}
    spans = []
    for path in store.list_episodes(run):
        i, j = (int(x) for x in path.name.removeprefix("iter").split("_trial"))
        with open(next(path.glob("*.mcap")), "rb") as f:
            msgs = list(make_reader(f).iter_messages(log_time_order=True))
        times = [m.log_time for _, _, m in msgs]
        start = origin + (3 * i + j) * 2_000_000_000
        assert times[0] == start and store.episode_start(path) == start
        spans.append((times[0], times[-1]))
        js = [m for _, c, m in msgs if c.topic == "/joint_states"]
        stamp = messages.TYPESTORE.deserialize_cdr(js[-1].data, "sensor_msgs/msg/JointState")
        header_ns = stamp.header.stamp.sec * 1_000_000_000 + stamp.header.stamp.nanosec
        assert header_ns == js[-1].log_time - start == 500_000_000  # robot time
        ep = experience_reader.read_episode(path)
        assert ep.messages["/joint_states"][-1][0] == 500_000_000
    assert len(spans) == 6
    assert all(a[1] < b[0] for a, b in itertools.pairwise(spans))
    # --resume continues on the same clock
    resume.resume_run(run, iterations=3, progress=None)
    last = store.episode_path(run, 2, 2)
    assert store.episode_start(last) == origin + 8 * 2_000_000_000
    # a run without a clock (older summaries) and a damaged entry
    assert store.EpisodeClock.from_dict(None).start_ns(5, 2) == 0
    with pytest.raises(ValueError, match=r"episode_clock\.slot_ns: expected an integer >= 0"):
        store.EpisodeClock.from_dict({"origin_ns": 1, "slot_ns": -2, "trials": 3})


def test_the_mean_policy_evaluation_leaves_the_batchs_log_for_its_bags(tmp_path: Path) -> None:
    """The evaluation after a batch (REINFORCE's, or a resumed iteration's few trials) is
    not what the bags record: a REINFORCE run records every trial, and a resume that runs
    one last trial of an iteration writes the same bag as the uninterrupted run (before the
    fix: an index error, and the mean policy's states in that trial's bag)."""
    from rpgpe_learner.runtime import loop

    from rpgpe_learner import cli

    small = {"trials": 4, "duration": 0.2}
    origin = 1_700_000_000 * 10**9
    loop.learn(
        task_name="cartpole", method="reinforce", iterations=1, seed=2, run_dir=tmp_path / "rf",
        overrides=small, progress=None, clock_origin_ns=origin,
    )  # fmt: skip
    assert len(store.list_episodes(tmp_path / "rf")) == 4
    ref = tmp_path / "ref"
    loop.learn(
        task_name="cartpole", method="riwpgpe", iterations=1, seed=2, run_dir=ref,
        overrides=small, progress=None, clock_origin_ns=origin,
    )  # fmt: skip
    run = tmp_path / "r"
    shutil.copytree(ref, run)
    shutil.rmtree(store.episode_path(run, 0, 3))  # killed before trial 3's bag
    doc = json.loads((run / "summary.json").read_text())
    doc["iterations"] = []
    (run / "summary.json").write_text(json.dumps(doc))
    assert cli.main(["learn", "--no-media", "--resume", str(run), "--quiet"]) == 0

    def data(d: Path) -> bytes:
        return b"".join(p.read_bytes() for p in sorted(d.glob("*.mcap")))

    assert data(store.episode_path(run, 0, 3)) == data(store.episode_path(ref, 0, 3))
