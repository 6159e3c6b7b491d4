"""Block-written bags: byte-identical messages, CRCs that catch corruption, chunking."""

from __future__ import annotations

import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
import zstandard
from mcap.reader import NonSeekingReader, SeekingReader, make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader
from rpgpe_learner.experience import episodes as E
from rpgpe_learner.experience import mcap_writer as mw
from rpgpe_learner.experience import messages, store, writer
from rpgpe_learner.experience import reader as experience_reader


def cdr(msg: Any) -> bytes:
    return bytes(messages.TYPESTORE.serialize_cdr(msg, msg.__msgtype__))


JOINTS = tuple(f"j{k}" for k in range(15))
TASK_JOINTS = JOINTS[8:13]


@pytest.mark.parametrize("seed", [11, 12])
def test_layout_rows_are_what_rosbags_serializes(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 7
    t = rng.integers(0, 3 * 10**9, size=n)
    lay = E.cartpole_layouts(JOINTS, TASK_JOINTS)
    st = mw.stamps(t)
    q, dq, tau = (rng.normal(size=(n, 15)) for _ in range(3))
    qd, qdd = rng.normal(size=(n, 5)), rng.normal(size=(n, 5))
    w, c = rng.normal(size=(n, 3)), rng.normal(size=(n, 6))
    got = {
        "/clock": lay["/clock"].rows(n, stamp=st),
        "/joint_states": lay["/joint_states"].rows(n, stamp=st, p=q, v=dq, e=tau),
        "/joint_commands": lay["/joint_commands"].rows(n, stamp=st, p=qd, v=qdd),
        "/psmove/imu": lay["/psmove/imu"].rows(n, stamp=st, w=w),
        "/cartpole/joint_states": lay["/cartpole/joint_states"].rows(
            n, stamp=st, p=c[:, :2].copy(), v=c[:, 2:4].copy(), e=c[:, 4:].copy()
        ),
    }
    for k in range(n):
        ti = int(t[k])
        want = {
            "/clock": messages.clock(ti),
            "/joint_states": messages.joint_state(ti, JOINTS, q[k], dq[k], tau[k]),
            "/joint_commands": messages.joint_trajectory(ti, TASK_JOINTS, qd[k], qdd[k], 0),
            "/psmove/imu": messages.imu(ti, w[k]),
            "/cartpole/joint_states": messages.joint_state(
                ti, ("cart", "pole"), c[k, :2], c[k, 2:4], c[k, 4:]
            ),
        }
        for topic, msg in want.items():
            assert got[topic][k].tobytes() == cdr(msg), (topic, k)


def test_layout_refuses_ambiguous_markers_and_wrong_widths() -> None:
    with pytest.raises(ValueError, match="exactly once"):
        mw.FixedLayout(b"\x00\x01abab", {"x": b"ab"})
    with pytest.raises(ValueError, match="exactly once"):
        mw.FixedLayout(b"\x00\x01abab", {"x": b"zz"})
    lay = mw.FixedLayout(b"\x00\x01\x00\x00abcd", {"x": b"abcd"})
    assert lay.rows(2, x=np.array([1, 2], dtype="<u4")).tobytes() == (
        b"\x00\x01\x00\x00\x01\x00\x00\x00\x00\x01\x00\x00\x02\x00\x00\x00"
    )
    with pytest.raises(ValueError, match="expected 4 bytes per row, got 8"):
        lay.rows(2, x=np.zeros(2))


def _cartpole_batch() -> tuple[Any, Any, Any]:
    from rpgpe_learner.learning import learners, tasks
    from rpgpe_learner.runtime import workers

    task = tasks.make_task("cartpole", {"duration": 0.5})
    backend = workers.make_backend(task, log=True)
    learner = learners.make_learner("riwpgpe", task, seed=7)
    params, explorer = learner.ask()
    batch = backend.run(0, params, explorer)
    return backend, params, learner.rho(), batch


def _per_message_cartpole(path: Path, backend: Any, i: int, record: Any, start: int) -> None:
    """The reference: one ``write`` per message, in the order of a control step."""
    from robot_sim_bridge.sim import JOINT_NAMES

    log, task = backend.last_log, backend.task
    joints = list(JOINT_NAMES)
    ns = E._ns
    with writer.EpisodeWriter(path, topics=E.CARTPOLE_TOPICS, start_ns=start) as bag:
        q0, qd0, c0 = log["initial_q"][i], log["initial_qd"][i], log["initial_cartpole"][i]
        bag.write("/clock", 0, messages.clock(0))
        bag.write(
            "/joint_states", 0, messages.joint_state(0, joints, q0, qd0, np.zeros(len(joints)))
        )
        bag.write(
            "/cartpole/joint_states",
            0,
            messages.joint_state(0, E.CARTPOLE_JOINT_NAMES, c0[[0, 2]], c0[[1, 3]], [0.0, 0.0]),
        )
        for k in range(task.steps):
            t_k, t1 = ns(k * task.dt), ns((k + 1) * task.dt)
            bag.write(
                "/joint_commands",
                t_k,
                messages.joint_trajectory(
                    t_k, task.joints, log["q_des"][k, i], log["qd_des"][k, i], 0
                ),
            )
            bag.write("/clock", t1, messages.clock(t1))
            bag.write(
                "/joint_states",
                t1,
                messages.joint_state(t1, joints, log["q"][k, i], log["qd"][k, i], log["tau"][k, i]),
            )
            bag.write("/psmove/imu", t1, messages.imu(t1, log["gyro"][k, i]))
            c = log["cartpole"][k, i]
            bag.write(
                "/cartpole/joint_states",
                t1,
                messages.joint_state(
                    t1, E.CARTPOLE_JOINT_NAMES, c[[0, 2]], c[[1, 3]], [log["force"][k, i], 0.0]
                ),
            )
        bag.write_trial_record(ns(task.steps * task.dt), record)


def _stream(mcap_file: Path) -> list[tuple[str, int, bytes]]:
    with mcap_file.open("rb") as s:
        reader = NonSeekingReader(s, validate_crcs=True)
        return [(c.topic, m.log_time, bytes(m.data)) for _, c, m in reader.iter_messages()]


def test_cartpole_blocks_equal_one_write_per_message(tmp_path: Path) -> None:
    backend, params, (mean, std), batch = _cartpole_batch()
    records = E.trial_records(0, params, mean, std, batch)
    # the second on a run's clock: its log times start 1.8e18 ns after the epoch
    for i, start in ((0, 0), (3, 1_800_000_000_123_456_789)):
        fast, ref = tmp_path / f"fast{i}", tmp_path / f"ref{i}"
        E._write_cartpole(fast, backend, i, records[i], start)
        _per_message_cartpole(ref, backend, i, records[i], start)
        got, want = _stream(fast / f"{fast.name}.mcap"), _stream(ref / f"{ref.name}.mcap")
        assert len(got) == 5 * backend.task.steps + 4
        assert got == want  # same bytes, stamps and order in the file
        assert got[0][1] == start and got[-1][1] == start + E._ns(backend.task.duration)
        episode = experience_reader.read_episode(fast)  # the reader gives robot time, and the start
        assert episode.start_ns == start == store.episode_start(fast)
        assert episode.messages["/joint_states"][0][0] == 0
        meta = [yaml.safe_load((p / "metadata.yaml").read_text()) for p in (fast, ref)]
        for m in meta:
            info = m["rosbag2_bagfile_information"]
            info["files"][0].pop("path")
            info.pop("relative_file_paths")
        assert meta[0] == meta[1]
        assert experience_reader.read_episode(fast).trial_record == records[i]


def _bag_with(tmp_path: Path, n: int, *, rows: bool) -> Path:
    path = store.episode_path(tmp_path, 0, 0)
    rng = np.random.default_rng(5)
    q = rng.normal(size=(n, 15))
    t = np.arange(n, dtype=np.int64) * 2_000_000
    with writer.EpisodeWriter(
        path, topics={"/joint_states": messages.TOPIC_TYPES["/joint_states"]}
    ) as bag:
        if rows:
            lay = E.cartpole_layouts(JOINTS, TASK_JOINTS)["/joint_states"]
            bag.write_rows(
                "/joint_states",
                t[::-1].copy(),
                lay.rows(n, stamp=mw.stamps(t), p=q, v=q, e=q)[::-1].copy(),
            )
        else:
            for k in range(n):
                bag.write(
                    "/joint_states",
                    int(t[k]),
                    messages.joint_state(int(t[k]), JOINTS, q[k], q[k], q[k]),
                )
    return path


@pytest.mark.parametrize("rows", [True, False])
def test_many_chunks_in_time_order(tmp_path: Path, rows: bool) -> None:
    path = _bag_with(tmp_path, 12000, rows=rows)  # ~4.5 MB of records: several chunks
    f = path / "iter0000_trial00.mcap"
    with f.open("rb") as s:
        summary = SeekingReader(s, validate_crcs=True).get_summary()
    assert summary is not None and len(summary.chunk_indexes) >= 4
    times = [t for _, t, _ in _stream(f)]
    assert times == sorted(times) and len(times) == 12000
    raw = experience_reader.read_episode(path, raw=True)
    assert [t for t, _ in raw.messages["/joint_states"]] == times
    with f.open("rb") as s:
        decoded = list(make_reader(s).iter_messages(log_time_order=True))
    assert [m.log_time for _, _, m in decoded] == times


def test_crcs_catch_flipped_bytes(tmp_path: Path) -> None:
    path = _bag_with(tmp_path, 300, rows=True)
    f = path / "iter0000_trial00.mcap"
    good = f.read_bytes()
    assert mw.verify_crcs(f) is True and len(_stream(f)) == 300
    chunks = [r for r in StreamReader(str(f), emit_chunks=True).records if isinstance(r, Chunk)]
    assert chunks and all(  # each chunk's own CRC, as the mcap reader defines it
        c.uncompressed_crc
        == zlib.crc32(
            zstandard.ZstdDecompressor().decompress(c.data, max_output_size=c.uncompressed_size)
        )
        for c in chunks
    )
    with f.open("rb") as s:
        summary = SeekingReader(s).get_summary()
    assert summary is not None
    (chunk,) = summary.chunk_indexes
    rng = np.random.default_rng(0)
    data_region = (len(mw.MAGIC), chunk.chunk_start_offset + chunk.chunk_length)
    summary_region = (len(good) - 200, len(good) - 40)
    for (lo, hi), what in ((data_region, "data section CRC"), (summary_region, "summary CRC")):
        for where in rng.integers(lo, hi, size=5):
            bad = bytearray(good)
            bad[where] ^= 1 << int(rng.integers(8))
            f.write_bytes(bytes(bad))
            with pytest.raises(mw.CorruptBagError, match=what):
                mw.verify_crcs(f)
    # and a flipped message byte inside the chunk: the independent reader's chunk CRC check
    records = bytearray(good)  # compressed bytes: zstd's decoder or the chunk CRC fails
    records[chunk.chunk_start_offset + chunk.chunk_length - 30] ^= 0x10
    f.write_bytes(bytes(records))
    with pytest.raises(Exception) as exc:
        list(NonSeekingReader(f.open("rb"), validate_crcs=True).iter_messages())
    assert exc.type.__name__ in ("CRCValidationError", "ZstdError", "EndOfFile", "McapError")
    f.write_bytes(good[: len(good) // 2])
    with pytest.raises(mw.CorruptBagError, match="without one"):
        mw.verify_crcs(f)
    f.write_bytes(good)
    assert mw.verify_crcs(f) and len(_stream(f)) == 300


def test_a_damaged_zstd_frame_is_an_incomplete_episode_not_a_zstd_error(tmp_path: Path) -> None:
    """Bytes of the compressed chunk changed so that the zstd decoder itself refuses them
    (its frame header's magic number, and a block header): the project's reader reports
    the bag as incomplete by name (``resume`` moves it aside), instead of letting
    ``ZstdError`` out of rosbags (found by the bag fuzz test)."""
    path = _bag_with(tmp_path, 300, rows=True)
    f = path / "iter0000_trial00.mcap"
    good = f.read_bytes()
    magic = good.index(b"\x28\xb5\x2f\xfd")  # the chunk's zstd frame
    for offset in (0, 6):  # the frame's magic number; a byte of its first block header
        bad = bytearray(good)
        bad[magic + offset] ^= 0xFF
        f.write_bytes(bytes(bad))
        with pytest.raises(store.IncompleteEpisodeError, match="cannot"):
            experience_reader.read_episode(path)
    f.write_bytes(good)
    assert len(experience_reader.read_episode(path).messages["/joint_states"]) == 300


def test_write_rows_validates(tmp_path: Path) -> None:
    with writer.EpisodeWriter(
        tmp_path / "b", topics={"/clock": messages.TOPIC_TYPES["/clock"]}
    ) as bag:
        with pytest.raises(ValueError, match="topic: expected one of"):
            bag.write_rows("/nope", np.zeros(1, dtype=np.int64), np.zeros((1, 12), np.uint8))
        with pytest.raises(ValueError, match="timestamps_ns: expected a 1-d array of integers"):
            bag.write_rows("/clock", np.array([-1]), np.zeros((1, 12), np.uint8))
        with pytest.raises(ValueError, match="timestamps_ns"):
            bag.write_rows("/clock", np.array([0.5]), np.zeros((1, 12), np.uint8))
        with pytest.raises(ValueError, match=r"rows: expected an \(n, size\) uint8"):
            bag.write_rows("/clock", np.array([1]), np.zeros((1, 12)))
        with pytest.raises(ValueError, match="rows: expected"):
            bag.write_rows("/clock", np.array([1, 2]), np.zeros((1, 12), np.uint8))
    assert experience_reader.read_episode(tmp_path / "b").count("/clock") == 0


def test_scan_run_skips_a_bag_with_flipped_bytes(tmp_path: Path) -> None:
    from test_recording import make_record

    for k in range(3):
        with writer.EpisodeWriter(store.episode_path(tmp_path, 0, k), topics={}) as bag:
            bag.write_trial_record(0, make_record(0, k, seed=k))
    f = store.episode_path(tmp_path, 0, 1) / "iter0000_trial01.mcap"
    bad = bytearray(f.read_bytes())
    bad[len(mw.MAGIC) + 40] ^= 0x01  # inside the first chunk's header fields
    f.write_bytes(bytes(bad))
    scan = experience_reader.scan_run(tmp_path)
    assert [(r.iteration, r.trial) for r in scan.records] == [(0, 0), (0, 2)]
    (skipped,) = scan.skipped
    assert skipped.path.name == "iter0000_trial01" and "CRC mismatch" in skipped.reason


def test_basketball_bags_carry_the_camera_pose_and_the_arm_joints(tmp_path: Path) -> None:
    from rpgpe_learner.learning import learners, tasks
    from rpgpe_learner.runtime import workers

    task = tasks.make_task("basketball", {"trials": 1})
    backend = workers.make_backend(task, log=True)
    learner = learners.make_learner("riwpgpe", task, seed=2)
    params, explorer = learner.ask()
    batch = backend.run(0, params, explorer)
    (path,) = E.record_batch(tmp_path, 0, "basketball", backend, params, *learner.rho(), batch)
    ep = experience_reader.read_episode(path)
    ((t_pose, pose),) = ep.messages["/stereo/left/pose"]
    T = backend.calibration.T_world_left()
    p, q = pose.pose.position, pose.pose.orientation
    assert t_pose == 0 and pose.header.frame_id == "world"
    np.testing.assert_allclose([p.x, p.y, p.z], T[:3, 3], atol=1e-12)
    x, y, z, w = q.x, q.y, q.z, q.w  # the rotation the quaternion stands for
    R_q = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    np.testing.assert_allclose(R_q, T[:3, :3], atol=1e-9)
    js = ep.messages["/joint_states"]
    assert len(js) == task.steps
    assert list(js[0][1].name) == list(task.joints)
    assert [t for t, _ in js[:3]] == [0, 2_000_000, 4_000_000]
    np.testing.assert_array_equal(js[5][1].position, backend.last_log["q"][0][5])
