"""One episode bag written (:class:`EpisodeWriter`): rosbag2 v9 with MCAP storage, zstd
chunks, written under a hidden ``.partial`` directory and renamed onto its final path when
complete (``rename(2)`` of a directory is atomic on one file system), so a bag present under
its final name is complete and a killed learner loses no completed trial."""

from __future__ import annotations

import os
import secrets
import shutil
import struct
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from rosbags.interfaces import (
    Qos,
)
from rosbags.rosbag2 import WriterError

from rpgpe_learner.experience.mcap_writer import CHUNK_BYTES, McapBag, bag_template
from rpgpe_learner.experience.mcap_writer import fsync_path as _fsync
from rpgpe_learner.experience.messages import DEFAULT_QOS, TOPIC_QOS, TYPESTORE, serialize_message
from rpgpe_learner.experience.store import (
    EPISODE_START_KEY,
    PARTIAL_MARK,
    EpisodeExistsError,
    RecordingError,
)
from rpgpe_learner.experience.trial_record import TRIAL_MSGTYPE, TRIAL_TOPIC, TrialRecord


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
        tag = f"{PARTIAL_MARK}{os.getpid()}-{secrets.token_hex(4)}"
        self._partial_root = self.path.parent / f".{self.path.name}{tag}"
        self._partial_bag = self._partial_root / self.path.name
        try:
            self._partial_root.mkdir(parents=True)
            # zstd per MCAP chunk (rosbag2's storage-level compression): about 3x smaller,
            # read by rosbags, the mcap reader and ros2 bag without extra settings
            offered = {t: (qos or TOPIC_QOS).get(t, DEFAULT_QOS) for t in topics}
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
                data = serialize_message(self._serializers[topic], msg)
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
