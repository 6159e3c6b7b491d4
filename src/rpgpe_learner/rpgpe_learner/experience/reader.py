"""Episode bags read back: one episode (:class:`EpisodeReader`, :func:`read_episode`) or a
whole run's trial records (:func:`scan_run`), never trusting a bag: CRCs checked, damaged,
partial, misnamed and duplicate bags skipped with their reason."""

from __future__ import annotations

import importlib
import logging
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

from rosbags.interfaces import (
    Qos,
)
from rosbags.rosbag2 import Reader, ReaderError
from rosbags.serde import SerdeError

from rpgpe_learner.experience.mcap_writer import verify_crcs
from rpgpe_learner.experience.messages import TYPESTORE
from rpgpe_learner.experience.store import (
    EPISODES_DIR,
    PARTIAL_MARK,
    IncompleteEpisodeError,
    RecordingError,
    episode_start,
    parse_episode_name,
)
from rpgpe_learner.experience.trial_record import TRIAL_MSGTYPE, TRIAL_TOPIC, TrialRecord

_log = logging.getLogger(__name__)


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
        key = parse_episode_name(entry.name)
        if key is None:
            if PARTIAL_MARK in entry.name:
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
