"""Episode bags: one rosbag2 bag (MCAP storage, rosbag2 version 9) per PGPE trial.

Both transports (ROS nodes and the in-process runner) leave the same run directory::

    DIR/
      episodes/
        iter0000_trial00/            one complete episode (bag directory)
          metadata.yaml              rosbag2 v9, storage_identifier: mcap
          iter0000_trial00.mcap      every topic of the trial + /rpgpe/trials
        iter0000_trial01/
        .iter0000_trial02.partial-<pid>-<hex>/iter0000_trial02/
                                     a bag whose writer did not close (killed);
                                     never read as an episode

An :class:`EpisodeWriter` writes under a hidden ``.partial`` directory next to the final
path and renames the finished bag onto the final path in :meth:`EpisodeWriter.close`
(``rename(2)`` of a directory is atomic on one file system). So a bag present under its
final name is complete, and a killed learner loses no completed trial.

Messages are rosbags typestore objects (``get_typestore(Stores.ROS2_JAZZY)``) or CDR
bytes as handed over by an rclpy ``raw=True`` subscription; the constructors below build
the typestore objects from arrays so that the in-process runner writes the same topics
and types as the ROS nodes publish. No rclpy here.
"""

from __future__ import annotations

import importlib
import logging
import os
import re
import secrets
import shutil
import struct
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import Reader, ReaderError, WriterError
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_typestore

from .mcap_writer import CHUNK_BYTES, McapBag, bag_template, verify_crcs
from .mcap_writer import fsync_path as _fsync
from .trial_record import TRIAL_MSGTYPE, TRIAL_TOPIC, TrialRecord

__all__ = [
    "EPISODES_DIR",
    "TOPIC_QOS",
    "TOPIC_TYPES",
    "TRIAL_MSGTYPE",
    "TRIAL_TOPIC",
    "Episode",
    "EpisodeExistsError",
    "EpisodeReader",
    "EpisodeWriter",
    "IncompleteEpisodeError",
    "RecordingError",
    "RunScan",
    "SkippedEpisode",
    "camera_info",
    "clock",
    "episode_path",
    "image_rgb8",
    "imu",
    "joint_state",
    "joint_trajectory",
    "list_episodes",
    "point_stamped",
    "pose_stamped",
    "qos_profile",
    "read_episode",
    "read_run",
    "scan_run",
    "stamp",
]

_log = logging.getLogger(__name__)

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
"""The rosbags typestore of ROS 2 Jazzy (standard interfaces only)."""

EPISODES_DIR = "episodes"
"""Sub-directory of a run directory that holds the episode bags."""

TOPIC_TYPES: dict[str, str] = {
    "/clock": "rosgraph_msgs/msg/Clock",
    "/joint_states": "sensor_msgs/msg/JointState",
    "/joint_commands": "trajectory_msgs/msg/JointTrajectory",
    "/psmove/imu": "sensor_msgs/msg/Imu",
    "/cartpole/joint_states": "sensor_msgs/msg/JointState",
    "/stereo/left/image_raw": "sensor_msgs/msg/Image",
    "/stereo/left/camera_info": "sensor_msgs/msg/CameraInfo",
    "/stereo/right/image_raw": "sensor_msgs/msg/Image",
    "/stereo/right/camera_info": "sensor_msgs/msg/CameraInfo",
    "/stereo/left/pose": "geometry_msgs/msg/PoseStamped",
    "/ball/position": "geometry_msgs/msg/PointStamped",
    "/ball/crossing": "geometry_msgs/msg/PointStamped",
    "/sim/trial_done": "std_msgs/msg/Header",
    TRIAL_TOPIC: TRIAL_MSGTYPE,
}
"""The project's topics and their types (a writer may record any subset, or others)."""


def qos_profile(*, latched: bool = False, depth: int = 10) -> Qos:
    """The QoS a topic's publisher offers, as rosbag2 records it (``offered_qos_profiles``):
    reliable keep-last ``depth``, transient local where ``latched`` (late joiners get the
    last ``depth`` messages), volatile otherwise; no deadline, lifespan or lease."""
    never = QosTime(sec=0, nsec=0)
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=depth,
        reliability=QosReliability.RELIABLE,
        durability=QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
        deadline=never,
        lifespan=never,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=never,
        avoid_ros_namespace_conventions=False,
    )


#: what the project's publishers offer where it is not ``qos_profile()``: the camera pose
#: (sim_node) and the ball crossing (tracker_node), latched, and the trial records
#: (learner_node, the last 100 kept)
TOPIC_QOS: dict[str, Qos] = {
    "/stereo/left/pose": qos_profile(latched=True, depth=1),
    "/ball/crossing": qos_profile(latched=True, depth=1),
    "/sim/trial_done": qos_profile(latched=True, depth=1),
    TRIAL_TOPIC: qos_profile(latched=True, depth=100),
}

_DEFAULT_QOS = qos_profile()

_EPISODE_RE = re.compile(r"^iter(\d{4,})_trial(\d{2,})$")
_PARTIAL_MARK = ".partial-"


def _decompress_error_types() -> tuple[type[Exception], ...]:
    """The exceptions rosbags' MCAP reader lets out of a damaged compressed chunk: the
    zstd module's ``ZstdError`` (``compression.zstd`` on Python 3.14, ``backports.zstd``
    before; ``zstandard``'s too, for the mcap reader)."""
    found: list[type[Exception]] = []
    for module in ("compression.zstd", "backports.zstd", "zstandard"):
        try:
            error = importlib.import_module(module).ZstdError
        except (ImportError, AttributeError):
            continue
        if isinstance(error, type) and issubclass(error, Exception):
            found.append(error)
    return tuple(found)


_DECOMPRESS_ERRORS = _decompress_error_types()
#: what opening / reading a damaged bag can raise, reported as IncompleteEpisodeError
_OPEN_ERRORS: tuple[type[Exception], ...] = (
    ReaderError, OSError, ValueError, KeyError, TypeError, OverflowError, *_DECOMPRESS_ERRORS,
)  # fmt: skip
_READ_ERRORS: tuple[type[Exception], ...] = (
    ReaderError, SerdeError, OSError, ValueError, KeyError, OverflowError, *_DECOMPRESS_ERRORS,
)  # fmt: skip


class RecordingError(Exception):
    """Base of the errors raised when writing or reading episode bags."""


class EpisodeExistsError(RecordingError, FileExistsError):
    """The target bag exists already; episodes are never overwritten."""


class IncompleteEpisodeError(RecordingError):
    """A bag cannot be read back completely (killed writer, truncated or foreign file)."""


# ---------------------------------------------------------------------------------------
# Paths


def episode_path(run_dir: str | os.PathLike[str], iteration: int, trial: int) -> Path:
    """``run_dir/episodes/iter{iteration:04d}_trial{trial:02d}``.

    Raises:
        ValueError: ``iteration`` or ``trial`` is not a non-negative int.
    """
    for name, value in (("iteration", iteration), ("trial", trial)):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
            raise ValueError(f"{name}: expected a non-negative int, got {value!r}")
    return Path(run_dir) / EPISODES_DIR / f"iter{int(iteration):04d}_trial{int(trial):02d}"


def _parse_episode_name(name: str) -> tuple[int, int] | None:
    match = _EPISODE_RE.match(name)
    return (int(match.group(1)), int(match.group(2))) if match else None


def list_episodes(run_dir: str | os.PathLike[str]) -> list[Path]:
    """Complete-by-name episode bags of a run, ordered by (iteration, trial).

    Only final names (``iterNNNN_trialNN``) are listed, never ``.partial`` directories;
    whether a listed bag can be read is checked by :func:`scan_run`.

    Raises:
        FileNotFoundError: ``run_dir`` does not exist.
    """
    run = Path(run_dir)
    if not run.is_dir():
        raise FileNotFoundError(f"run_dir: expected an existing directory, got {str(run)!r}")
    episodes = run / EPISODES_DIR
    if not episodes.is_dir():
        return []
    found = []
    for entry in episodes.iterdir():
        key = _parse_episode_name(entry.name)
        if key is not None and entry.is_dir():
            found.append((key, entry))
    return [path for _, path in sorted(found)]


# ---------------------------------------------------------------------------------------
# The run's clock

#: ``metadata.yaml`` custom_data key: where the episode starts on its run's clock (ns)
EPISODE_START_KEY = "rpgpe.episode_start_ns"


@dataclass(frozen=True)
class EpisodeClock:
    """Where a run's episodes lie on one time axis, so that they follow one another.

    Episode (i, j) (iteration i, trial j) starts at ``origin_ns + (i * trials + j) *
    slot_ns``: ``origin_ns`` is the wall-clock time the run began (``summary.json``,
    kept by ``--resume``), ``slot_ns`` a whole number of seconds longer than any episode of
    the task. A bag's log times are its episode's start plus the robot time of each message
    since the trial's reset; the messages' header stamps keep the robot time (the trials
    of an in-process batch ran at once, so this is the run's clock, not when each trial
    was computed). The default (all zero) is the clock of bags before it existed: every
    episode from 0.
    """

    origin_ns: int = 0
    slot_ns: int = 0
    trials: int = 0

    def start_ns(self, iteration: int, trial: int) -> int:
        """Start of episode (``iteration``, ``trial``) on the run's clock (ns)."""
        return self.origin_ns + (int(iteration) * self.trials + int(trial)) * self.slot_ns

    def to_dict(self) -> dict[str, int]:
        return {"origin_ns": self.origin_ns, "slot_ns": self.slot_ns, "trials": self.trials}

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any] | None) -> EpisodeClock:
        """The clock of a ``summary.json`` entry (None or absent: the zero clock).

        Raises:
            ValueError: an entry that is not three integers >= 0.
        """
        if not doc:
            return cls()
        try:
            values = {k: doc[k] for k in ("origin_ns", "slot_ns", "trials")}
        except (KeyError, TypeError):
            raise ValueError(
                f"episode_clock: expected origin_ns, slot_ns and trials, got {doc!r}"
            ) from None
        for k, v in values.items():
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"episode_clock.{k}: expected an integer >= 0, got {v!r}")
        return cls(**values)


def episode_start(path: str | os.PathLike[str]) -> int:
    """The episode's start on its run's clock (``metadata.yaml``; 0 for older bags)."""
    import yaml

    try:
        meta = yaml.safe_load((Path(path) / "metadata.yaml").read_text()) or {}
        custom = meta["rosbag2_bagfile_information"].get("custom_data") or {}
        return int(custom.get(EPISODE_START_KEY, 0))
    except (OSError, KeyError, TypeError, ValueError, AttributeError, yaml.YAMLError):
        return 0


# ---------------------------------------------------------------------------------------
# Writing


class EpisodeWriter:
    """Writes one episode bag (rosbag2 v9, MCAP), atomically renamed into place on close.

    Usage::

        with EpisodeWriter(episode_path(run, i, k), topics=TOPIC_TYPES) as bag:
            bag.write("/joint_states", t_ns, joint_state(t_ns, names, q, dq))
            bag.write("/psmove/imu", t_ns, raw_cdr_bytes)
            bag.write_trial_record(t_ns, record)

    The trial-record topic ``/rpgpe/trials`` is always part of the bag. Leaving the
    ``with`` block by an exception discards the episode (nothing appears under ``path``).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        topics: Mapping[str, str],
        fsync: bool = True,
        qos: Mapping[str, Qos] | None = None,
        start_ns: int = 0,
    ) -> None:
        """Open a new bag for ``topics`` (topic name -> ROS 2 type, e.g. ``sensor_msgs/msg/Imu``).

        ``start_ns``: the episode's start on its run's clock (:class:`EpisodeClock`): added
        to every timestamp given to :meth:`write` and :meth:`write_rows` (which stay the
        robot time since the trial's reset) and kept in ``metadata.yaml``.

        With ``fsync`` (default) the finished files are flushed to disk before the rename,
        so a completed episode also survives a power cut (costs ~25 ms per episode here).
        ``qos``: the offered QoS recorded per topic (default :data:`TOPIC_QOS`, else
        :func:`qos_profile`), which ``rpgpe replay`` publishes with.

        Raises:
            ValueError: a topic name is not absolute, or a type is not a standard Jazzy
                interface known to the typestore, or ``/rpgpe/trials`` has another type.
            EpisodeExistsError: ``path`` exists already.
            RecordingError: the bag cannot be created.
        """
        self.path = Path(path)
        if not self.path.name:
            raise ValueError(f"path: expected a bag directory path, got {str(path)!r}")
        topics = dict(topics)
        if topics.setdefault(TRIAL_TOPIC, TRIAL_MSGTYPE) != TRIAL_MSGTYPE:
            raise ValueError(
                f"topics[{TRIAL_TOPIC!r}]: expected {TRIAL_MSGTYPE!r}, got {topics[TRIAL_TOPIC]!r}"
            )
        for topic, msgtype in topics.items():
            if not isinstance(topic, str) or not topic.startswith("/"):
                raise ValueError(f"topics: expected absolute topic names, got {topic!r}")
            if msgtype not in TYPESTORE.types:
                raise ValueError(
                    f"topics[{topic!r}]: expected a ROS 2 Jazzy type like "
                    f"'sensor_msgs/msg/JointState', got {msgtype!r}"
                )
        if self.path.exists():
            raise EpisodeExistsError(f"{self.path} exists already, not overwriting")
        if isinstance(start_ns, bool) or not isinstance(start_ns, int | np.integer) or start_ns < 0:
            raise ValueError(f"start_ns: expected an int >= 0, got {start_ns!r}")
        self.start_ns = int(start_ns)
        self.topics: dict[str, str] = topics
        self.counts: dict[str, int] = dict.fromkeys(topics, 0)
        self._closed = False
        self._fsync = fsync
        tag = f"{_PARTIAL_MARK}{os.getpid()}-{secrets.token_hex(4)}"
        self._partial_root = self.path.parent / f".{self.path.name}{tag}"
        self._partial_bag = self._partial_root / self.path.name
        try:
            self._partial_root.mkdir(parents=True)
            # zstd per MCAP chunk (rosbag2's storage-level compression): about 3x smaller,
            # read by rosbags, the mcap reader and ros2 bag without extra settings
            offered = {t: (qos or TOPIC_QOS).get(t, _DEFAULT_QOS) for t in topics}
            custom = {EPISODE_START_KEY: str(self.start_ns)} if self.start_ns else None
            self._bag = McapBag(self._partial_bag, bag_template(topics, offered), custom)
        except (OSError, WriterError) as exc:
            self._discard()
            raise RecordingError(f"{self.path}: cannot create bag: {exc}") from exc
        self._msgtypes = topics
        self._serializers = {
            topic: TYPESTORE.get_msgdef(msgtype) for topic, msgtype in topics.items()
        }

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` or :meth:`abort` has run."""
        return self._closed

    def write(self, topic: str, timestamp_ns: int, msg: Any) -> None:
        """Write one message received (or produced) at ``timestamp_ns``.

        Args:
            topic: one of the writer's topics.
            timestamp_ns: the robot time since the trial's reset (integer ns >= 0); the
                bag's log time is ``start_ns + timestamp_ns``.
            msg: a rosbags typestore message of the topic's type, or its CDR bytes
                (``bytes``/``bytearray``/``memoryview``, e.g. from a raw subscription).

        Raises:
            ValueError: unknown topic, negative or non-integer timestamp, or a message
                object of another type than the topic's.
            RecordingError: the writer is closed, or the message cannot be serialized.
        """
        if self._closed:
            raise RecordingError(f"{self.path}: writer is closed")
        msgtype_expected = self._msgtypes.get(topic)
        if msgtype_expected is None:
            raise ValueError(f"topic: expected one of {sorted(self._msgtypes)}, got {topic!r}")
        if not isinstance(timestamp_ns, int | np.integer) or timestamp_ns < 0:
            raise ValueError(f"timestamp_ns: expected an int >= 0, got {timestamp_ns!r}")
        data: bytes | memoryview
        if isinstance(msg, bytes | memoryview):
            data = msg
        elif isinstance(msg, bytearray):
            data = memoryview(msg)
        else:
            msgtype = getattr(msg, "__msgtype__", None)
            if msgtype != msgtype_expected:
                raise ValueError(
                    f"msg on {topic}: expected {msgtype_expected} (typestore object or CDR "
                    f"bytes), got {msgtype or type(msg).__name__}"
                )
            try:
                data = _serialize(self._serializers[topic], msg)
            except (
                TypeError,
                ValueError,
                AttributeError,
                OverflowError,
                IndexError,
                struct.error,
            ) as exc:
                raise RecordingError(f"{topic}: cannot serialize {msgtype}: {exc}") from exc
        self._bag.add(topic, self.start_ns + int(timestamp_ns), data)
        self.counts[topic] += 1
        if self._bag.pending_bytes > CHUNK_BYTES:  # streamed recording: chunks reach the disk
            self._flush()

    def write_rows(self, topic: str, timestamps_ns: ArrayLike, rows: np.ndarray) -> None:
        """Write ``len(rows)`` messages on ``topic`` at once: row i holds the CDR bytes
        (encapsulation header included) of the message logged at ``timestamps_ns[i]``, e.g.
        from :meth:`mcap_writer.FixedLayout.rows`. Nothing is written to disk before
        :meth:`close` (or the next chunk of :meth:`write`), and messages of all calls are
        stored in time order.

        Raises:
            ValueError: unknown topic, negative timestamps, or rows not (n, size) uint8.
            RecordingError: the writer is closed.
        """
        if self._closed:
            raise RecordingError(f"{self.path}: writer is closed")
        if topic not in self._msgtypes:
            raise ValueError(f"topic: expected one of {sorted(self._msgtypes)}, got {topic!r}")
        t = np.asarray(timestamps_ns)
        if t.ndim != 1 or not np.issubdtype(t.dtype, np.integer) or (t.size and t.min() < 0):
            raise ValueError(
                f"timestamps_ns: expected a 1-d array of integers >= 0, got {t.dtype} {t.shape}"
            )
        if not isinstance(rows, np.ndarray) or rows.dtype != np.uint8 or rows.ndim != 2:
            raise ValueError(f"rows: expected an (n, size) uint8 array, got {rows!r:.80}")
        self._bag.add_rows(topic, t + self.start_ns if self.start_ns else t, rows)
        self.counts[topic] += int(t.size)

    def _flush(self) -> None:
        try:
            self._bag.flush()
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot write bag: {exc}") from exc

    def write_trial_record(self, timestamp_ns: int, record: TrialRecord) -> None:
        """Write the episode's trial record on ``/rpgpe/trials``.

        Raises:
            ValueError: see :meth:`write`.
            RecordingError: see :meth:`write`.
        """
        self.write(TRIAL_TOPIC, timestamp_ns, record.to_msg())

    def close(self) -> None:
        """Finish the bag and rename it onto its final path; a no-op once closed/aborted.

        Raises:
            EpisodeExistsError: something appeared at the final path meanwhile (the
                finished bag stays in its ``.partial`` directory).
            RecordingError: finishing or renaming the bag failed.
        """
        if self._closed:
            return
        self._closed = True
        try:
            self._bag.close(fsync=self._fsync)
        except OSError as exc:  # e.g. ENOSPC: the unfinished bag is removed, nothing torn
            try:
                self._bag.abort()
            except OSError:
                pass
            self._discard()
            raise RecordingError(f"{self.path}: cannot finish bag: {exc}") from exc
        if self.path.exists():
            raise EpisodeExistsError(
                f"{self.path} appeared while writing, not overwriting; the episode is kept "
                f"in {self._partial_bag}"
            )
        try:
            os.rename(self._partial_bag, self.path)
            self._partial_root.rmdir()
            if self._fsync:
                _fsync(self.path.parent)
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot rename finished bag: {exc}") from exc

    def abort(self) -> None:
        """Discard the episode: nothing is left under the final or the partial path."""
        if self._closed:
            return
        self._closed = True
        try:
            self._bag.abort()
        finally:
            self._discard()

    def _discard(self) -> None:
        shutil.rmtree(self._partial_root, ignore_errors=True)

    def __enter__(self) -> EpisodeWriter:
        """Return self (the bag is already open)."""
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc_val: BaseException | None,
        exc_tb: TracebackType | None,
    ) -> None:
        """Close on success, abort if the block raised."""
        if exc_type is None:
            self.close()
        else:
            self.abort()


#: free space kept in reserve beyond the next iteration's bags (summary, rho, logs, the OS)
FREE_SPACE_RESERVE = 64 * 2**20


class DiskNearlyFull(RecordingError):
    """Too little free space for the next iteration's bags: the run stops before writing."""


def check_free_space(run_dir: str | os.PathLike[str], need_bytes: int) -> int:
    """Raise :class:`DiskNearlyFull` unless the file system of ``run_dir`` has
    ``need_bytes + FREE_SPACE_RESERVE`` free; return the free bytes."""
    free = shutil.disk_usage(run_dir).free
    want = int(need_bytes) + FREE_SPACE_RESERVE
    if free < want:
        raise DiskNearlyFull(
            f"{run_dir}: {free / 2**20:.0f} MiB free, expected at least {want / 2**20:.0f} MiB "
            f"(the next iteration's bags, about {need_bytes / 2**20:.0f} MiB, and a reserve); "
            f"free some space and continue with rpgpe learn --resume {run_dir}"
        )
    return free


def iteration_bytes(run_dir: str | os.PathLike[str], iteration: int) -> int:
    """Bytes of the episode bags of ``iteration`` on disk (0 if none)."""
    total = 0
    for bag in Path(run_dir, EPISODES_DIR).glob(f"iter{iteration:04d}_trial*"):
        total += sum(f.stat().st_size for f in bag.iterdir() if f.is_file())
    return total


def _serialize(msgdef: Any, message: object) -> memoryview:
    """``Typestore.serialize_cdr`` (little endian) without its per-call type lookup."""
    size = 4 + msgdef.getsize_cdr(0, message, TYPESTORE)
    rawdata = memoryview(bytearray(size))
    rawdata[1] = 1  # CDR_LE encapsulation header: 00 01 00 00
    pos = msgdef.serialize_cdr_le(rawdata[4:], 0, message, TYPESTORE)
    if pos + 4 != size:
        raise ValueError(f"serialized {pos + 4} bytes, expected {size}")
    return rawdata


# ---------------------------------------------------------------------------------------
# Message constructors (rosbags typestore objects, the same types the nodes publish)

_T = TYPESTORE.types
_Time = _T["builtin_interfaces/msg/Time"]
_Duration = _T["builtin_interfaces/msg/Duration"]
_Header = _T["std_msgs/msg/Header"]
_JointState = _T["sensor_msgs/msg/JointState"]
_Imu = _T["sensor_msgs/msg/Imu"]
_Quaternion = _T["geometry_msgs/msg/Quaternion"]
_Vector3 = _T["geometry_msgs/msg/Vector3"]
_Point = _T["geometry_msgs/msg/Point"]
_PointStamped = _T["geometry_msgs/msg/PointStamped"]
_Pose = _T["geometry_msgs/msg/Pose"]
_PoseStamped = _T["geometry_msgs/msg/PoseStamped"]
_JointTrajectory = _T["trajectory_msgs/msg/JointTrajectory"]
_JointTrajectoryPoint = _T["trajectory_msgs/msg/JointTrajectoryPoint"]
_Clock = _T["rosgraph_msgs/msg/Clock"]
_Image = _T["sensor_msgs/msg/Image"]
_CameraInfo = _T["sensor_msgs/msg/CameraInfo"]
_RegionOfInterest = _T["sensor_msgs/msg/RegionOfInterest"]

_EMPTY = np.zeros(0, dtype=np.float64)
_EMPTY.setflags(write=False)
_UNKNOWN_COVARIANCE = np.array([-1.0] + [0.0] * 8)  # REP 145: "no estimate"
_ZERO_COVARIANCE = np.zeros(9)
_IDENTITY_3 = np.eye(3).ravel()
_PLUMB_BOB_ZERO = np.zeros(5)


def stamp(t_ns: int) -> Any:
    """``builtin_interfaces/msg/Time`` of integer nanoseconds ``t_ns`` (>= 0).

    Raises:
        ValueError: ``t_ns`` is negative.
    """
    if t_ns < 0:
        raise ValueError(f"t_ns: expected >= 0, got {t_ns}")
    sec, nanosec = divmod(int(t_ns), 1_000_000_000)
    return _Time(sec=sec, nanosec=nanosec)


def _header(t_ns: int, frame_id: str) -> Any:
    return _Header(stamp=stamp(t_ns), frame_id=frame_id)


def header(t_ns: int, frame_id: str) -> Any:
    """A ``std_msgs/Header`` (e.g. sim_node's ``sim/trial_done``: frame_id the reason)."""
    return _header(t_ns, frame_id)


def _f64(name: str, value: ArrayLike | None, size: int | None = None) -> np.ndarray:
    if value is None:
        return _EMPTY
    arr = np.asarray(value, dtype=np.float64).ravel()
    if size is not None and arr.shape[0] != size:
        raise ValueError(f"{name}: expected {size} values, got {arr.shape[0]}")
    return arr


def joint_state(
    t_ns: int,
    names: Sequence[str],
    positions: ArrayLike,
    velocities: ArrayLike | None = None,
    efforts: ArrayLike | None = None,
    *,
    frame_id: str = "",
) -> Any:
    """``sensor_msgs/msg/JointState`` (velocities/efforts empty when None).

    Raises:
        ValueError: an array's length differs from ``len(names)``.
    """
    n = len(names)
    return _JointState(
        header=_header(t_ns, frame_id),
        name=list(names),
        position=_f64("positions", positions, n),
        velocity=_f64("velocities", velocities, n),
        effort=_f64("efforts", efforts, n),
    )


def imu(
    t_ns: int,
    angular_velocity: ArrayLike,
    linear_acceleration: ArrayLike | None = None,
    orientation_xyzw: ArrayLike | None = None,
    *,
    frame_id: str = "psmove",
) -> Any:
    """``sensor_msgs/msg/Imu``; a missing estimate gets covariance[0] = -1 (REP 145).

    Raises:
        ValueError: a vector does not have 3 (orientation: 4) values.
    """
    wx, wy, wz = _f64("angular_velocity", angular_velocity, 3).tolist()
    if linear_acceleration is None:
        acc, acc_cov = _Vector3(x=0.0, y=0.0, z=0.0), _UNKNOWN_COVARIANCE
    else:
        ax, ay, az = _f64("linear_acceleration", linear_acceleration, 3).tolist()
        acc, acc_cov = _Vector3(x=ax, y=ay, z=az), _ZERO_COVARIANCE
    if orientation_xyzw is None:
        quat, quat_cov = _Quaternion(x=0.0, y=0.0, z=0.0, w=1.0), _UNKNOWN_COVARIANCE
    else:
        qx, qy, qz, qw = _f64("orientation_xyzw", orientation_xyzw, 4).tolist()
        quat, quat_cov = _Quaternion(x=qx, y=qy, z=qz, w=qw), _ZERO_COVARIANCE
    return _Imu(
        header=_header(t_ns, frame_id),
        orientation=quat,
        orientation_covariance=quat_cov,
        angular_velocity=_Vector3(x=wx, y=wy, z=wz),
        angular_velocity_covariance=_ZERO_COVARIANCE,
        linear_acceleration=acc,
        linear_acceleration_covariance=acc_cov,
    )


def joint_trajectory(
    t_ns: int,
    joint_names: Sequence[str],
    positions: ArrayLike,
    velocities: ArrayLike | None = None,
    time_from_start_ns: ArrayLike | int = 0,
    *,
    frame_id: str = "",
) -> Any:
    """``trajectory_msgs/msg/JointTrajectory`` with P points.

    Args:
        positions: shape (P, J) or (J,) for a single point.
        velocities: same shape as ``positions``, or None (empty).
        time_from_start_ns: P integers (or one for a single point).

    Raises:
        ValueError: shapes do not match ``len(joint_names)`` / P.
    """
    n = len(joint_names)
    q = np.asarray(positions, dtype=np.float64)
    q = q.reshape(1, -1) if q.ndim == 1 else q
    if q.ndim != 2 or q.shape[1] != n:
        raise ValueError(f"positions: expected shape (P, {n}) or ({n},), got {q.shape}")
    dq = None if velocities is None else np.asarray(velocities, dtype=np.float64).reshape(q.shape)
    tfs = np.asarray(time_from_start_ns, dtype=np.int64).reshape(-1)
    if tfs.shape[0] != q.shape[0]:
        raise ValueError(f"time_from_start_ns: expected {q.shape[0]} values, got {tfs.shape[0]}")
    points = []
    for k in range(q.shape[0]):
        sec, nanosec = divmod(int(tfs[k]), 1_000_000_000)
        points.append(
            _JointTrajectoryPoint(
                positions=q[k],
                velocities=_EMPTY if dq is None else dq[k],
                accelerations=_EMPTY,
                effort=_EMPTY,
                time_from_start=_Duration(sec=sec, nanosec=nanosec),
            )
        )
    return _JointTrajectory(
        header=_header(t_ns, frame_id), joint_names=list(joint_names), points=points
    )


def point_stamped(t_ns: int, xyz: ArrayLike, *, frame_id: str = "world") -> Any:
    """``geometry_msgs/msg/PointStamped``.

    Raises:
        ValueError: ``xyz`` does not have 3 values.
    """
    x, y, z = _f64("xyz", xyz, 3).tolist()
    return _PointStamped(header=_header(t_ns, frame_id), point=_Point(x=x, y=y, z=z))


def pose_stamped(
    t_ns: int, position: ArrayLike, quaternion_xyzw: ArrayLike, *, frame_id: str = "world"
) -> Any:
    """``geometry_msgs/msg/PoseStamped``.

    Raises:
        ValueError: ``position`` does not have 3 values or the quaternion 4.
    """
    x, y, z = _f64("position", position, 3).tolist()
    qx, qy, qz, qw = _f64("quaternion_xyzw", quaternion_xyzw, 4).tolist()
    return _PoseStamped(
        header=_header(t_ns, frame_id),
        pose=_Pose(position=_Point(x=x, y=y, z=z), orientation=_Quaternion(x=qx, y=qy, z=qz, w=qw)),
    )


def clock(t_ns: int) -> Any:
    """``rosgraph_msgs/msg/Clock``.

    Raises:
        ValueError: ``t_ns`` is negative.
    """
    return _Clock(clock=stamp(t_ns))


def image_rgb8(t_ns: int, pixels: ArrayLike, *, frame_id: str) -> Any:
    """``sensor_msgs/msg/Image``, encoding ``rgb8``, from an (H, W, 3) uint8 array.

    Raises:
        ValueError: ``pixels`` is not (H, W, 3) uint8.
    """
    img = np.asarray(pixels)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"pixels: expected (H, W, 3) uint8, got {img.shape} {img.dtype}")
    height, width = img.shape[:2]
    return _Image(
        header=_header(t_ns, frame_id),
        height=height,
        width=width,
        encoding="rgb8",
        is_bigendian=0,
        step=3 * width,
        data=np.ascontiguousarray(img).reshape(-1),
    )


def camera_info(
    t_ns: int,
    K: ArrayLike,
    P: ArrayLike,
    width: int,
    height: int,
    *,
    frame_id: str,
    R: ArrayLike | None = None,
    D: ArrayLike | None = None,
) -> Any:
    """``sensor_msgs/msg/CameraInfo`` (plumb_bob; R identity and D zero by default).

    Raises:
        ValueError: K is not 3x3, P not 3x4, R not 3x3 or D not 5 values.
    """
    return _CameraInfo(
        header=_header(t_ns, frame_id),
        height=int(height),
        width=int(width),
        distortion_model="plumb_bob",
        d=_PLUMB_BOB_ZERO if D is None else _f64("D", D, 5),
        k=_f64("K", K, 9),
        r=_IDENTITY_3 if R is None else _f64("R", R, 9),
        p=_f64("P", P, 12),
        binning_x=0,
        binning_y=0,
        roi=_RegionOfInterest(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )


# ---------------------------------------------------------------------------------------
# Reading


@dataclass
class Episode:
    """One episode read back: topic -> type and topic -> [(t_ns, message)] in time order
    (``t_ns``: robot time since the trial's reset; ``start_ns``: the episode's start on its
    run's clock)."""

    path: Path
    topics: dict[str, str]
    messages: dict[str, list[tuple[int, Any]]]
    start_ns: int = 0

    def count(self, topic: str) -> int:
        """Number of messages on ``topic`` (0 if absent)."""
        return len(self.messages.get(topic, ()))

    @property
    def trial_record(self) -> TrialRecord:
        """The decoded trial record of the episode (raw bytes are decoded too).

        Raises:
            IncompleteEpisodeError: the bag has no, or more than one, trial record.
            ValueError: the record is malformed (see :meth:`TrialRecord.from_msg`).
        """
        records = self.messages.get(TRIAL_TOPIC, [])
        if len(records) != 1:
            raise IncompleteEpisodeError(
                f"{self.path}: expected 1 message on {TRIAL_TOPIC}, got {len(records)}"
            )
        msg = records[0][1]
        if isinstance(msg, bytes | memoryview):
            msg = TYPESTORE.deserialize_cdr(msg, TRIAL_MSGTYPE)
        return TrialRecord.from_msg(msg)


class EpisodeReader:
    """Reads an episode bag with rosbags; a context manager.

    Raises (from the constructor):
        FileNotFoundError: ``path`` does not exist.
        IncompleteEpisodeError: rosbags cannot open it (no or bad metadata.yaml, truncated
            or foreign MCAP file).
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        """Open the bag at ``path`` (a bag directory)."""
        self.path = Path(path)
        if not self.path.is_dir():
            raise FileNotFoundError(f"path: expected an episode bag directory, got {str(path)!r}")
        try:
            self._reader = Reader(self.path)
            self._reader.open()
        except _OPEN_ERRORS as exc:
            raise IncompleteEpisodeError(f"{self.path}: cannot open bag: {exc}") from exc
        except MemoryError:  # a damaged length field: rosbags tried to read exabytes
            raise IncompleteEpisodeError(
                f"{self.path}: cannot open bag: a record length beyond the file (damaged)"
            ) from None
        self._open = True
        #: the episode's start on its run's clock (:class:`EpisodeClock`; 0 for older bags)
        self.start_ns = episode_start(self.path)

    @property
    def topics(self) -> dict[str, str]:
        """Topic -> ROS 2 type name."""
        return {c.topic: c.msgtype for c in self._reader.connections}

    @property
    def qos(self) -> dict[str, list[Qos]]:
        """Topic -> the offered QoS profiles recorded for it (empty where none was)."""
        return {
            c.topic: list(getattr(c.ext, "offered_qos_profiles", []) or [])
            for c in self._reader.connections
        }

    @property
    def message_counts(self) -> dict[str, int]:
        """Topic -> message count (from the bag's metadata)."""
        return {c.topic: c.msgcount for c in self._reader.connections}

    def messages(
        self, topics: Iterable[str] | None = None, *, raw: bool = False
    ) -> Iterator[tuple[str, str, int, Any]]:
        """Yield ``(topic, msgtype, t_ns, message)`` in timestamp order; ``t_ns`` is the
        robot time since the trial's reset (the log time less :attr:`start_ns`).

        Args:
            topics: only these topics (None: all).
            raw: yield the CDR bytes instead of deserialized typestore messages.

        Raises:
            IncompleteEpisodeError: a message cannot be read or deserialized.
        """
        wanted = None if topics is None else set(topics)
        connections = [c for c in self._reader.connections if wanted is None or c.topic in wanted]
        if not connections:
            return
        try:
            start = self.start_ns
            for conn, t_ns, data in self._reader.messages(connections=connections):
                msg = data if raw else TYPESTORE.deserialize_cdr(data, conn.msgtype)
                yield conn.topic, conn.msgtype, t_ns - start, msg
        except _READ_ERRORS as exc:
            raise IncompleteEpisodeError(f"{self.path}: cannot read messages: {exc}") from exc
        except MemoryError:
            raise IncompleteEpisodeError(
                f"{self.path}: cannot read messages: a record length beyond the file (damaged)"
            ) from None

    def close(self) -> None:
        """Close the bag (idempotent)."""
        if self._open:
            self._open = False
            self._reader.close()

    def __enter__(self) -> EpisodeReader:
        """Return self."""
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc_val: BaseException | None,
        exc_tb: TracebackType | None,
    ) -> None:
        """Close."""
        self.close()


def read_episode(
    path: str | os.PathLike[str], *, topics: Iterable[str] | None = None, raw: bool = False
) -> Episode:
    """Read a whole episode bag (see :class:`EpisodeReader` for arguments).

    Raises:
        FileNotFoundError: ``path`` does not exist.
        IncompleteEpisodeError: the bag cannot be opened or read completely.
    """
    wanted = None if topics is None else set(topics)
    with EpisodeReader(path) as reader:
        types = reader.topics
        messages: dict[str, list[tuple[int, Any]]] = {
            t: [] for t in types if wanted is None or t in wanted
        }
        for topic, _, t_ns, msg in reader.messages(wanted, raw=raw):
            messages[topic].append((t_ns, msg))
        start = reader.start_ns
    return Episode(path=Path(path), topics=types, messages=messages, start_ns=start)


@dataclass(frozen=True)
class SkippedEpisode:
    """A bag (or partial directory) of a run that was not used, and why."""

    path: Path
    reason: str


@dataclass
class RunScan:
    """What :func:`scan_run` found: the usable trial records and the skipped bags."""

    records: list[TrialRecord] = field(default_factory=list)
    paths: list[Path] = field(default_factory=list)
    skipped: list[SkippedEpisode] = field(default_factory=list)


def scan_run(run_dir: str | os.PathLike[str]) -> RunScan:
    """Read the trial record of every complete episode of a run, never raising on a bag.

    Records come ordered by (iteration, trial), ``paths[k]`` is the bag of ``records[k]``.
    Skipped, each with its reason: ``.partial`` directories (writer did not finish),
    bags whose MCAP CRCs do not match their bytes, bags rosbags cannot open or read, bags
    without exactly one valid trial record, bags whose name disagrees with their record,
    duplicates, and foreign entries.

    Raises:
        FileNotFoundError: ``run_dir`` does not exist.
    """
    run = Path(run_dir)
    if not run.is_dir():
        raise FileNotFoundError(f"run_dir: expected an existing directory, got {str(run)!r}")
    scan = RunScan()
    episodes = run / EPISODES_DIR
    if not episodes.is_dir():
        return scan
    found: list[tuple[tuple[int, int], Path, TrialRecord]] = []
    for entry in sorted(episodes.iterdir()):
        key = _parse_episode_name(entry.name)
        if key is None:
            if _PARTIAL_MARK in entry.name:
                reason = "incomplete: its writer never closed it (killed or crashed)"
            else:
                reason = "not an episode bag name (expected iterNNNN_trialNN)"
            scan.skipped.append(SkippedEpisode(entry, reason))
            continue
        try:
            mcap_file = entry / f"{entry.name}.mcap"
            if mcap_file.is_file():
                verify_crcs(mcap_file)  # flipped bytes anywhere (bags of rosbags have none)
            record = read_episode(entry, topics=[TRIAL_TOPIC]).trial_record
        except (RecordingError, OSError, ValueError) as exc:
            scan.skipped.append(SkippedEpisode(entry, str(exc)))
            continue
        if (record.iteration, record.trial) != key:
            reason = (
                f"name says iteration {key[0]} trial {key[1]}, its trial record says "
                f"iteration {record.iteration} trial {record.trial}"
            )
            scan.skipped.append(SkippedEpisode(entry, reason))
            continue
        found.append((key, entry, record))
    found.sort(key=lambda item: item[0])
    for key, path, record in found:
        if scan.records and (scan.records[-1].iteration, scan.records[-1].trial) == key:
            scan.skipped.append(SkippedEpisode(path, f"duplicate of {scan.paths[-1]}"))
            continue
        scan.records.append(record)
        scan.paths.append(path)
    return scan


def read_run(run_dir: str | os.PathLike[str]) -> list[TrialRecord]:
    """Trial records of all complete episodes of a run, ordered by (iteration, trial).

    Skipped bags are logged as warnings with their reason (use :func:`scan_run` to get
    them as data). Used by ``rpgpe learn --resume DIR``.

    Raises:
        FileNotFoundError: ``run_dir`` does not exist.
    """
    scan = scan_run(run_dir)
    for skipped in scan.skipped:
        _log.warning("skipping %s: %s", skipped.path, skipped.reason)
    return scan.records
