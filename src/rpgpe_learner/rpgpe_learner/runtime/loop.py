"""The learning loop of both transports: ask -> run the trials -> tell, an iteration at a time.

:func:`learn` starts a run (its ``summary.json`` first) and :func:`run_loop` iterates: the
learner's parameters go to a trial backend (``runtime.backends.TrialBackend``: in-process,
or over topics in learner_node), the mean policy is evaluated in the same batch, the
episodes are recorded behind the trials (``runtime.bag_writer.BagWriter``, unless the
backend records its own), the returns are told to the learner, and rho and the summary are
written after every iteration, so that a killed run resumes from its bags.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rpgpe_learner.jsonio import write_json
from rpgpe_learner.learning.learners import Learner, make_learner
from rpgpe_learner.learning.tasks import BasketballTask, CartPoleTask, make_task
from rpgpe_learner.learning.trials import Explorer, TrialBatch
from rpgpe_learner.runtime.backends import TrialBackend
from rpgpe_learner.runtime.bag_writer import BagWriter
from rpgpe_learner.runtime.workers import close_backend, make_backend

FloatArray = NDArray[np.float64]


class IterationIncomplete(RuntimeError):
    """A trial of the iteration stayed invalid after its retries: the run stops before
    the iteration is told to the learner or recorded (so no iteration ever has fewer than
    N valid trials); what was completed is kept and ``--resume`` runs the rest."""


# ------------------------------------------------------------------------ the loop


@dataclass
class IterationSummary:
    iteration: int
    trials_so_far: int
    mean_return: float
    max_return: float
    success_rate: float
    valid: int
    elapsed_s: float
    robot_time_s: float
    diagnostics: dict[str, Any] = field(default_factory=dict)
    #: per trial, in order: return (None if invalid) and success
    returns: list[float | None] = field(default_factory=list)
    successes: list[bool] = field(default_factory=list)
    #: the mean policy (rho's mean, no exploration) after this iteration's update, when it
    #: was evaluated (``evaluate_every``): its return, success, and what the trial cost
    mean_policy_return: float | None = None
    mean_policy_success: bool | None = None
    evaluation_robot_time_s: float = 0.0
    evaluation_wall_s: float = 0.0


def learn(
    *,
    task_name: str,
    method: str,
    iterations: int,
    seed: int,
    run_dir: str | Path,
    record: bool = True,
    overrides: dict[str, Any] | None = None,
    backend: TrialBackend | None = None,
    progress: Callable[[str], None] | None = print,
    transport: str = "inprocess",
    workers: int = 1,
    clock_origin_ns: int | None = None,
) -> dict[str, Any]:
    """Run ``iterations`` learning iterations and write ``run_dir/summary.json``.

    Returns the summary document. ``progress`` receives one line per iteration. ``workers``
    > 1 runs each batch's trials on that many processes (unless ``backend`` is given).
    ``clock_origin_ns``: where the run's episodes begin on the wall clock (default: now;
    ``recording.EpisodeClock``); give it to make two runs' bags byte-identical.
    """
    if iterations < 1:
        raise ValueError(f"iterations: expected an integer >= 1, got {iterations}")
    run = Path(run_dir)
    run.mkdir(parents=True, exist_ok=True)
    task = make_task(task_name, overrides)
    learner = make_learner(method, task, seed)
    attach_world(learner, task, record)
    own = backend is None
    if backend is None:
        backend = make_backend(task, log=record, workers=workers)
    summary: dict[str, Any] = {
        "task": task_name,
        "method": method,
        "seed": seed,
        "transport": transport,
        "overrides": dict(overrides or {}),
        "task_parameters": _task_dict(task),
        "requested_iterations": iterations,
        "episode_clock": {
            "origin_ns": time.time_ns() if clock_origin_ns is None else int(clock_origin_ns),
            "slot_ns": episode_slot_ns(task),
            "trials": learner_trials(learner),
        },
        "iterations": [],
    }
    # the run exists from its first moment: a failure in iteration 0 resumes like any other
    write_json(run / "summary.json", summary)
    write_run_head(run, summary)
    try:
        return run_loop(
            learner, backend, task_name, summary, run, iterations, record=record, progress=progress
        )
    finally:
        if own:
            close_backend(backend)


def run_loop(
    learner: Learner,
    backend: TrialBackend,
    task_name: str,
    summary: dict[str, Any],
    run: Path,
    iterations: int,
    *,
    record: bool,
    progress: Callable[[str], None] | None,
    done_trials: dict[int, tuple[float, bool, bool]] | None = None,
) -> dict[str, Any]:
    """Iterate from ``learner.iteration`` to ``iterations`` (total), appending to ``summary``.

    ``done_trials`` (resume) maps trial index -> (return, valid, success) of trials of the
    first iteration that were already recorded: they are not run again.
    """
    t_start = time.perf_counter() - float(summary.get("elapsed_s", 0.0))
    rows = summary["iterations"]
    trials_so_far = int(rows[-1]["trials_so_far"]) if rows else 0
    every = int(summary.get("task_parameters", {}).get("evaluate_every", 0) or 0)
    from rpgpe_learner.experience.store import EpisodeClock

    clock = EpisodeClock.from_dict(summary.get("episode_clock"))
    if hasattr(backend, "episode_clock"):  # a backend that writes its own bags (ROS)
        backend.episode_clock = clock  # type: ignore[attr-defined]
    with BagWriter() as bags:
        while learner.iteration < iterations:
            it = learner.iteration
            if record:  # stop before writing when the next iteration's bags would not fit
                from rpgpe_learner.experience import store

                # the last two iterations (the last one's bags may still be being written)
                last = max(
                    [store.iteration_bytes(run, k) for k in (it - 1, it - 2) if k >= 0] or [0]
                )
                guess = BAG_BYTES_PER_TRIAL.get(task_name, 2**20) * learner_trials(learner)
                store.check_free_space(run, max(2 * last, guess))
            params, explorer = learner.ask()
            mean, std = learner.rho()
            todo = np.arange(params.shape[0])
            if done_trials:
                todo = np.array([i for i in todo if i not in done_trials], dtype=int)
            begin = getattr(backend, "begin_iteration", None)
            if begin is not None:  # e.g. the ROS backend: it records its own episodes
                begin(it, mean, std, todo)
            # the mean policy of the rho that samples this iteration, learned from the trials
            # of the iterations before it
            evaluation: tuple[float | None, bool | None, float, float] | None = None
            due = every > 0 and it % every == 0
            t_eval = time.perf_counter()
            if (
                due
                and explorer is None
                and getattr(backend, "extra_rows", False)
                and (todo.size == params.shape[0])
            ):  # in-process: one more row of the same batch (rows are independent)
                both = backend.run(it, np.concatenate([params, mean[None]]))
                batch, ev = _split_rows(both, params.shape[0])
                # its wall time: its share of the batch (the rows cost about the same)
                t_eval = time.perf_counter() - (time.perf_counter() - t_eval) / (
                    params.shape[0] + 1
                )
                evaluation = (*_evaluation(ev), float("nan"))
            else:
                batch = _run_subset(backend, it, params, explorer, todo, done_trials or {})
                if due:
                    t_eval = time.perf_counter()
                    evaluation = (*evaluate_mean_policy(backend, it, mean), float("nan"))
            if evaluation is not None:
                evaluation = (*evaluation[:3], time.perf_counter() - t_eval)
            ran = np.zeros(params.shape[0], dtype=bool)
            ran[todo] = True
            if not batch.valid[ran].all():
                why = dict(getattr(backend, "last_invalid", []) or [])
                bad = [int(i) for i in np.flatnonzero(ran & ~batch.valid)]
                raise IterationIncomplete(
                    f"iteration {it}: trial(s) {bad} still invalid after their retries ("
                    + "; ".join(f"{i}: {why.get(i, 'invalid')}" for i in bad)
                    + f"); the run stopped after its last completed trial; fix the cause and "
                    f"continue with rpgpe learn --resume {run}"
                )
            if evaluation is not None and evaluation[1] is None:  # no valid evaluation
                # a held tell depends on it: stop as for an invalid trial, before telling or
                # recording, rather than go on with a null evaluation (issue 23, item 5)
                raise IterationIncomplete(
                    f"iteration {it}: the mean policy's evaluation stayed invalid after its "
                    f"retries (the learner's log says why); the run stopped after its last "
                    f"completed iteration; fix the cause and continue with rpgpe learn "
                    f"--resume {run}"
                )
            if record and todo.size and not getattr(backend, "records_episodes", False):
                bags.submit(run, it, task_name, backend, params, mean, std, batch, todo, clock)
            done_trials = None
            told: dict[str, Any] = {}
            if getattr(learner, "needs_episodes", False):  # the model learns from the bags
                from rpgpe_learner.experience.traces import read_iteration

                t_read = time.perf_counter()
                bags.wait()
                task = learner.task  # type: ignore[attr-defined]
                told["episodes"] = read_iteration(
                    run,
                    it,
                    range(params.shape[0]),
                    task.joints,
                    learner.world.gyro_axis,  # type: ignore[attr-defined]
                )
                told_read_s = time.perf_counter() - t_read
            diag = learner.tell(
                batch, mean_policy_success=None if evaluation is None else evaluation[1], **told
            )
            if told:  # the seconds the bags took to be written (in-process) and read back
                diag["model_read_s"] = told_read_s
            ok = batch.valid
            trials_so_far += int(np.sum(ok))
            row = IterationSummary(
                iteration=it,
                trials_so_far=trials_so_far,
                mean_return=float(np.mean(batch.returns[ok])) if ok.any() else float("nan"),
                max_return=float(np.max(batch.returns[ok])) if ok.any() else float("nan"),
                success_rate=float(np.mean(batch.success[ok])) if ok.any() else 0.0,
                valid=int(np.sum(ok)),
                elapsed_s=time.perf_counter() - t_start,
                robot_time_s=batch.robot_time,
                diagnostics=diag,
                returns=[float(r) if v else None for r, v in zip(batch.returns, ok, strict=True)],
                successes=[bool(x) for x in batch.success],
            )
            if evaluation is not None:
                ret, succ, robot_s, wall_s = evaluation
                row.mean_policy_return, row.mean_policy_success = ret, succ
                row.evaluation_robot_time_s, row.evaluation_wall_s = robot_s, wall_s
            rows.append(row.__dict__)
            summary["elapsed_s"] = row.elapsed_s
            if every > 0 and learner.iteration == iterations:  # the policy the run ends with
                t_eval = time.perf_counter()
                ret, succ, robot_s = evaluate_mean_policy(
                    backend, learner.iteration, learner.rho()[0]
                )
                summary["final_mean_policy"] = {
                    "after_iterations": learner.iteration,
                    "after_trials": trials_so_far,
                    "return": ret,
                    "success": succ,
                    "robot_time_s": robot_s,
                    "wall_s": time.perf_counter() - t_eval,
                }
            save_rho(run, learner)
            write_json(run / "summary.json", summary)
            if progress is not None:
                progress(format_progress(row, iterations))
    return summary


#: what a run is (summary.json without its rows), written once when it begins: a
#: summary.json damaged later is rebuilt from it and the bags (``resume.repair_summary``)
RUN_FILE = "run.json"


def write_run_head(run: Path, summary: dict[str, Any]) -> None:
    """``run/run.json``: ``summary`` without what changes as the run goes on."""
    head = {k: v for k, v in summary.items() if k not in ("iterations", "elapsed_s")}
    head.pop("final_mean_policy", None)
    write_json(run / RUN_FILE, head)


def attach_world(learner: Any, task: CartPoleTask | BasketballTask, record: bool) -> None:
    """Give ``--method model`` what it knows without a model (``runtime.backends.
    model_world``); it learns from the episode bags, so a run without them is refused."""
    if not hasattr(learner, "attach"):
        return
    if not record:
        raise ValueError(
            "method model: expected recording on (it learns from the episode bags), got record off"
        )
    from rpgpe_learner.runtime.backends import model_world

    learner.attach(model_world(task))  # type: ignore[arg-type]


#: bag bytes per trial before any was written (measured: cart-pole 0.6 MB, basketball 16 MB)
BAG_BYTES_PER_TRIAL = {"cartpole": 2**20, "basketball": 20 * 2**20}


def episode_slot_ns(task: CartPoleTask | BasketballTask) -> int:
    """Whole seconds, at least 1 s more than the longest episode of ``task`` (its
    trial, and for the basketball the longest flight), in ns (``EpisodeClock.slot_ns``)."""
    longest = task.duration + float(getattr(task, "flight_timeout", 0.0))
    return (math.ceil(longest - 1e-9) + 1) * 1_000_000_000


def learner_trials(learner: Any) -> int:
    """Trials per iteration of a learner (N)."""
    opt = getattr(learner, "opt", None)
    return int(getattr(opt, "trials", None) or getattr(learner, "trials", 10) or 10)


def _split_rows(batch: TrialBatch, n: int) -> tuple[TrialBatch, TrialBatch]:
    """The first ``n`` rows of a batch and the rest, as two batches (robot time split per
    row: every row of a batch has the same duration)."""

    def part(sl: slice, k: int) -> TrialBatch:
        return TrialBatch(
            returns=batch.returns[sl],
            valid=batch.valid[sl],
            success=batch.success[sl],
            components={c: v[sl] for c, v in batch.components.items()},
            extras={c: v[sl] for c, v in batch.extras.items()},
            robot_time=float(np.sum(batch.extras["trial_time"][sl]))
            if "trial_time" in batch.extras
            else batch.robot_time * k / batch.returns.size,
        )

    total = batch.returns.size
    return part(slice(0, n), n), part(slice(n, total), total - n)


def _evaluation(batch: TrialBatch) -> tuple[float | None, bool | None, float]:
    ok = batch.valid
    if not ok.any():
        return None, None, float(batch.robot_time)
    return (
        float(np.mean(batch.returns[ok])),
        bool(np.all(batch.success[ok])),
        float(batch.robot_time),
    )


def evaluate_mean_policy(
    backend: TrialBackend, iteration: int, mean: FloatArray, trials: int = 1
) -> tuple[float | None, bool | None, float]:
    """Run the mean policy (no exploration) ``trials`` times: (mean return, all succeeded,
    robot seconds).  Not recorded and not told to the learner.  The simulation has no noise,
    so repeated trials of the same policy are identical; a backend that drops trials (ROS)
    may return fewer valid ones, and (None, None, t) when none was valid."""
    params = np.repeat(np.asarray(mean, dtype=float)[None], trials, axis=0)
    evaluating = getattr(backend, "evaluating", None)
    if evaluating is not None:  # the ROS backends: no trial record, no episode bag
        backend.evaluating = True  # type: ignore[attr-defined]
    # the in-process backends: the batch's log stays the last one, for its bags (the
    # evaluation's own log would otherwise replace it: a row index error, or with one trial
    # left to run on --resume the mean policy's states written as that trial's episode)
    batch_log = getattr(backend, "last_log", None)
    try:
        batch = backend.run(iteration, params)
    finally:
        if evaluating is not None:
            backend.evaluating = False  # type: ignore[attr-defined]
        if batch_log is not None:
            backend.last_log = batch_log  # type: ignore[attr-defined]
    return _evaluation(batch)


def save_rho(run: Path, learner: Learner) -> None:
    """``run/rho.npz``: the current rho (mean, std) after the last update, atomically."""
    mean, std = learner.rho()
    tmp = run / "rho.tmp.npz"
    np.savez(tmp, mean=mean, std=std, iteration=learner.iteration)
    tmp.replace(run / "rho.npz")


def load_rho(run: str | Path) -> tuple[FloatArray, FloatArray]:
    """The (mean, std) saved by the last iteration of the run in ``run``."""
    path = Path(run) / "rho.npz"
    try:
        with np.load(path) as f:
            return np.array(f["mean"]), np.array(f["std"])
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: expected the rho.npz of a run, found none") from None


def _run_subset(
    backend: TrialBackend,
    it: int,
    params: FloatArray,
    explorer: Explorer | None,
    todo: NDArray[np.int_],
    done: dict[int, tuple[float, bool, bool]],
) -> TrialBatch:
    """Run the trials ``todo`` of an iteration; fill the others from ``done`` (resume).

    Trials are independent and a batch is bit-identical to single runs, so running a subset
    gives the same returns as the full batch would have.
    """
    n = params.shape[0]
    if todo.size == n:
        return backend.run(it, params, explorer)
    returns = np.zeros(n)
    valid = np.zeros(n, dtype=bool)
    success = np.zeros(n, dtype=bool)
    for i, (r, v, s_) in done.items():
        returns[i], valid[i], success[i] = r, v, s_
    part = backend.run(it, params[todo], explorer) if todo.size else None
    robot_time = 0.0
    components: dict[str, FloatArray] = {}
    if part is not None:
        returns[todo], valid[todo], success[todo] = part.returns, part.valid, part.success
        robot_time = part.robot_time
        for name, values in part.components.items():
            components[name] = np.full(n, np.nan)
            components[name][todo] = values
    return TrialBatch(
        returns=returns,
        valid=valid,
        success=success,
        components=components,
        robot_time=robot_time,
        extras={"resumed_trials": np.array(sorted(done), dtype=float)},
    )


def format_progress(row: IterationSummary, iterations: int) -> str:
    d = row.diagnostics
    extra = ""
    if row.mean_policy_return is not None:
        extra += f"  mean policy {row.mean_policy_return:8.2f}" + (
            " (success)" if row.mean_policy_success else ""
        )
    if "ess_total" in d:
        extra += f"  ESS {d['ess_total']:6.2f}  std {d['std_mean']:.3f}"
    return (
        f"iter {row.iteration + 1:4d}/{iterations}  trials {row.trials_so_far:5d}  "
        f"mean return {row.mean_return:9.3f}  best {row.max_return:9.3f}  "
        f"success {100 * row.success_rate:5.1f}%{extra}  elapsed {elapsed_str(row.elapsed_s)}"
    )


def _task_dict(task: CartPoleTask | BasketballTask) -> dict[str, Any]:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in task.__dict__.items()}


def elapsed_str(seconds: float) -> str:
    m, s = divmod(seconds, 60.0)
    return f"{int(m)}m{s:04.1f}s" if m else f"{s:.1f}s"
