"""Episode bags written behind the trials: one background thread, one iteration in flight."""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from types import SimpleNamespace
from typing import Any


class BagWriter:
    """Writes each iteration's episode bags on one background thread, so that recording
    overlaps the next iteration's trials (zstd, CRC-32, file writes and fsync release the
    GIL). At most one iteration is in flight: :meth:`submit` first waits for the previous
    one and re-raises its error; leaving the ``with`` block waits for the last one, also
    when the loop stops by an exception (Ctrl-C), so no finished trial loses its bag.

    ``summary.json`` may list an iteration whose bags are still being written; a run killed
    then resumes correctly, because ``--resume`` trusts the bags, not the summary (the
    missing trials run again with the same seeded parameters).
    """

    def __init__(self) -> None:
        self._pool: ThreadPoolExecutor | None = None
        self._pending: Future[Any] | None = None

    def submit(self, run: Path, it: int, task_name: str, backend: Any, *args: Any) -> None:
        # what the writer thread imports, imported here first: an extension module loaded
        # on that thread (dlopen, holding the GIL) deadlocks against threadpoolctl walking
        # the loaded libraries (dl_iterate_phdr, then a Python callback) in tell (seen with
        # the trials on worker processes, where this process had not loaded MuJoCo)
        import robot_sim_bridge.sim  # noqa: F401

        from rpgpe_learner.experience.episodes import record_batch

        self.wait()
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="rpgpe-bags")
        # the backend's next run makes a new log: keep references to this one's
        snapshot = SimpleNamespace(
            last_log=backend.last_log,
            task=backend.task,
            calibration=getattr(backend, "calibration", None),
        )
        params, mean, std, batch, todo, clock = args
        self._pending = self._pool.submit(
            record_batch,
            run,
            it,
            task_name,
            snapshot,
            params,
            mean,
            std,
            batch,
            trials=todo,
            clock=clock,
        )

    def wait(self) -> None:
        pending, self._pending = self._pending, None
        if pending is not None:
            pending.result()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            self.wait()
        finally:
            if self._pool is not None:
                self._pool.shutdown(wait=True)
