"""The in-process trials of an iteration on several processes: ``rpgpe learn --workers N``.

The trials of a batch are independent rows (each robot, cart-pole and tracker is its own,
and every per-row computation is done row by row, no BLAS across the batch), so a batch
split into contiguous chunks of rows, each run by an ordinary in-process backend in a worker
process, gives bit-identical returns, logs and bags to the one-process run
(``tests/test_workers.py``). Each worker builds its own MuJoCo models and renderers once
(processes are spawned, never forked: a forked EGL or OpenMP state is not safe).

Used only where it cannot change a result: per-step action exploration (REINFORCE's
``explorer``) draws from one generator across the whole batch, so those batches run in this
process.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

import numpy as np

from rpgpe_learner.learning.tasks import BasketballTask, CartPoleTask
from rpgpe_learner.learning.trials import TrialBatch
from rpgpe_learner.runtime.backends import BasketballInProcess, CartPoleInProcess, inprocess_backend

FloatArray = np.ndarray

#: this worker process's task and backend (built at its first batch, so that a failure,
#: e.g. no GL backend, reaches the caller as that exception, not as a broken pool)
_WORKER: dict[str, Any] = {}


class TrialWorkersFailed(RuntimeError):
    """A trial worker process died (killed, out of memory): the iteration did not finish."""


def default_workers() -> int:
    """The CPUs this process may use (its affinity mask), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def _init(task: CartPoleTask | BasketballTask, log: bool, gl: str | None) -> None:
    # Ctrl-C is the parent's to handle (it stops the pool); a worker would only print a
    # traceback of its idle wait
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if gl is not None:
        os.environ.setdefault("MUJOCO_GL", gl)
    _WORKER.update(task=task, log=log)


def _run(iteration: int, params: FloatArray) -> tuple[Any, dict[str, Any], Any]:
    backend = _WORKER.get("backend")
    if backend is None:
        backend = _WORKER["backend"] = inprocess_backend(_WORKER["task"], log=_WORKER["log"])
    batch = backend.run(iteration, params)
    return batch, backend.last_log, getattr(backend, "calibration", None)


def merge_batches(parts: list[Any]) -> Any:
    """One :class:`~rpgpe_learner.learning.trials.TrialBatch` of the row chunks ``parts``,
    in order."""
    first = parts[0]
    return TrialBatch(
        returns=np.concatenate([p.returns for p in parts]),
        valid=np.concatenate([p.valid for p in parts]),
        success=np.concatenate([p.success for p in parts]),
        components={c: np.concatenate([p.components[c] for p in parts]) for c in first.components},
        extras={c: np.concatenate([p.extras[c] for p in parts]) for c in first.extras},
        robot_time=float(sum(p.robot_time for p in parts)),
    )


class ParallelBackend:
    """An in-process backend whose batches run as row chunks on ``workers`` processes.

    ``run``, ``task``, ``last_log`` and ``calibration`` are those of the in-process backend
    (``backends.CartPoleInProcess`` / ``BasketballInProcess``); :meth:`close` stops the
    workers (also on leaving a ``with`` block).
    """

    extra_rows = True

    def __init__(self, task: CartPoleTask | BasketballTask, *, workers: int, log: bool) -> None:
        if not isinstance(workers, int) or workers < 2:
            raise ValueError(f"workers: expected an integer >= 2, got {workers!r}")
        self.task = task
        self.workers = workers
        self.log = log
        self.last_log: dict[str, Any] = {}
        self.calibration: Any = None
        kind = CartPoleInProcess if isinstance(task, CartPoleTask) else BasketballInProcess
        self._merge_logs = kind.merge_logs
        self._local: Any = None  # for batches that must run in one process (explorer)
        self._pool = ProcessPoolExecutor(
            max_workers=workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_init,
            initargs=(task, log, os.environ.get("MUJOCO_GL")),
        )

    def run(self, iteration: int, params: FloatArray, explorer: Any = None) -> Any:
        params = np.ascontiguousarray(params, dtype=float)
        if explorer is not None or params.shape[0] < 2:
            if self._local is None:
                self._local = inprocess_backend(self.task, log=self.log)
            batch = self._local.run(iteration, params, explorer)
            self.last_log = self._local.last_log
            self.calibration = getattr(self._local, "calibration", None)
            return batch
        chunks = np.array_split(params, min(self.workers, params.shape[0]))
        try:
            futures = [self._pool.submit(_run, iteration, c) for c in chunks]
            results = [f.result() for f in futures]
        except BrokenProcessPool as exc:
            raise TrialWorkersFailed(
                f"a trial worker process died during iteration {iteration} ({exc}); the "
                "iteration's trials are lost, the run up to it is kept: continue with "
                "rpgpe learn --resume"
            ) from None
        self.last_log = self._merge_logs([log for _, log, _ in results])
        self.calibration = results[0][2]
        return merge_batches([b for b, _, _ in results])

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> ParallelBackend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def make_backend(
    task: CartPoleTask | BasketballTask, *, log: bool = False, workers: int = 1
) -> Any:
    """The in-process backend of ``task``; with ``workers`` > 1 its batches run as row
    chunks on that many processes (``workers.ParallelBackend``: the same results)."""
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers: expected an integer >= 1, got {workers!r}")
    if workers > 1:
        return ParallelBackend(task, workers=workers, log=log)
    return inprocess_backend(task, log=log)


def close_backend(backend: Any) -> None:
    """Stop a backend's worker processes, if it has any."""
    close = getattr(backend, "close", None)
    if close is not None:
        close()
