"""Episode bags: one rosbag2 bag (MCAP storage, rosbag2 version 9) per PGPE trial.

Both transports (ROS nodes and the in-process runtime) leave the same run directory::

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
the typestore objects from arrays so that the in-process runtime writes the same topics
and types as the ROS nodes publish. No rclpy here.
"""

from __future__ import annotations

import os
import re
import shutil
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

EPISODES_DIR = "episodes"
"""Sub-directory of a run directory that holds the episode bags."""

_EPISODE_RE = re.compile(r"^iter(\d{4,})_trial(\d{2,})$")
PARTIAL_MARK = ".partial-"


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


def parse_episode_name(name: str) -> tuple[int, int] | None:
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
        key = parse_episode_name(entry.name)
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
