"""``rpgpe learn --resume DIR``: rebuild the database and rho from the recorded episodes.

The trial records in the episode bags hold, per trial, the sampling rho, the sampled w and
the return. Sampling is seeded per iteration (``default_rng([seed, k])``) and ``tell`` is
deterministic, so replaying the recorded iterations in order reproduces rho and the database
bit for bit (``RIWPGPE.replay`` checks that every recorded w is what ``ask`` draws). Trials of
an iteration that was cut short are kept; only the missing trials run again. A trial of an
earlier iteration whose bag was damaged (moved aside to ``quarantine/``) runs again before
the replay goes on, with the parameters it had, and must give the return ``summary.json``
recorded for it (:func:`_rerun_lost`).

A run made over ROS (``"transport": "ros"`` in its summary) continues over ROS
(``ros.transport.resume_over_ros``: the nodes are started again and learner_node resumes
through :func:`resume_run` with its ROS backend).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from rpgpe_learner.experience.reader import scan_run
from rpgpe_learner.experience.store import episode_path
from rpgpe_learner.experience.trial_record import TrialRecord
from rpgpe_learner.jsonio import write_json
from rpgpe_learner.learning import learners, tasks
from rpgpe_learner.runtime import backends, loop
from rpgpe_learner.runtime import workers as runtime_workers


class ResumeError(ValueError):
    """The run directory cannot be resumed (what was expected and what was found)."""


def repair_summary(run_dir: str | Path, progress: Callable[[str], None] | None = print) -> None:
    """Rebuild a run's ``summary.json`` that cannot be read (cut, overwritten, not JSON)
    from ``run.json`` (what the run is, written once when it began: ``loop.RUN_FILE``);
    :func:`resume_run` then rebuilds its rows from the episode bags, as for rows lost when
    a run was killed. The damaged file is moved to ``quarantine/``, not deleted. A readable
    summary of a run older than ``run.json`` gets one, so that it can be rebuilt later.
    Does nothing where there is nothing to rebuild from (:func:`resumable_summary` then
    says what is wrong)."""
    run = Path(run_dir)
    path, head_path = run / "summary.json", run / loop.RUN_FILE
    if not run.is_dir():
        return
    why = "missing"
    try:
        doc = json.loads(path.read_text())
        if isinstance(doc, dict) and all(k in doc for k in (*_HEAD_KEYS, "iterations")):
            if not head_path.exists():
                loop.write_run_head(run, doc)
            return
        why = "not a run's summary"
    except FileNotFoundError:
        pass
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        why = f"not JSON: {exc}"
    try:
        head = json.loads(head_path.read_text())
    except (OSError, ValueError):
        return
    if not isinstance(head, dict) or not all(k in head for k in _HEAD_KEYS):
        return
    moved = ""
    if path.exists():
        quarantine = run / "quarantine"
        quarantine.mkdir(exist_ok=True)
        target, k = quarantine / path.name, 1
        while target.exists():
            target, k = quarantine / f"{path.name}.{k}", k + 1
        path.rename(target)
        moved = f", moved to {target.relative_to(run)}"
    write_json(path, {**head, "iterations": []})
    if progress is not None:
        progress(
            f"resume: {path} {why}{moved}; rebuilt from {loop.RUN_FILE}, its rows from the "
            "episode bags"
        )


#: what a run's summary must say to be resumed
_HEAD_KEYS = ("task", "method", "seed")


def resumable_summary(run_dir: str | Path) -> dict[str, Any]:
    """The ``summary.json`` of a run that ``--resume`` can continue.

    Raises :class:`ResumeError` naming what is wrong: no summary, or a method whose state
    the episode bags do not hold (REINFORCE, CMA-ES). ``--method model`` resumes by fitting
    its model again from the bags, iteration by iteration.
    """
    summary_path = Path(run_dir) / "summary.json"
    if Path(run_dir).exists() and not Path(run_dir).is_dir():
        raise ResumeError(f"{run_dir}: expected a run directory, got a file")
    try:
        summary: dict[str, Any] = json.loads(summary_path.read_text())
    except FileNotFoundError:
        raise ResumeError(
            f"{summary_path}: expected the summary.json of a run, found none"
        ) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ResumeError(
            f"{summary_path}: expected the JSON of a run's summary, got {exc} (and no "
            f"readable {loop.RUN_FILE} beside it to rebuild it from)"
        ) from None
    if not isinstance(summary, dict):
        raise ResumeError(f"{summary_path}: expected a JSON object, got {type(summary).__name__}")
    missing = [k for k in _HEAD_KEYS if k not in summary]
    if missing:
        raise ResumeError(f"{summary_path}: expected the keys {missing} of a run's summary")
    method = summary["method"]
    if method in ("reinforce", "cmaes"):
        why = {
            "reinforce": "its per-step exploration noise is not recorded",
            "cmaes": "its evolution paths and covariance are not recorded",
        }[method]
        raise ResumeError(
            f"method: resume needs a PGPE-family or model run (pgpe, iwpgpe, riwpgpe, model), "
            f"got {method!r} "
            f"({why})"
        )
    return summary


def resume_run(
    run_dir: str | Path,
    *,
    iterations: int | None = None,
    record: bool = True,
    progress: Callable[[str], None] | None = print,
    backend: backends.TrialBackend | None = None,
    workers: int = 1,
) -> dict[str, Any]:
    """Continue the run in ``run_dir`` up to ``iterations`` in total (default: as before), on
    ``backend``, or in-process on ``workers`` processes (the same results with any number).

    A run made over ROS continues over ROS (``ros.transport.resume_over_ros``, which starts
    the nodes; learner_node calls this function with its ROS backend); without a backend such
    a run is refused here.
    """
    run = Path(run_dir)
    repair_summary(run, progress)
    summary = resumable_summary(run)
    method, task_name, seed = summary["method"], summary["task"], int(summary["seed"])
    if backend is None and summary.get("transport") == "ros":
        raise ResumeError(
            f"{run}: the run was made over ROS; continue it over ROS (rpgpe learn --resume "
            f"{run}, or rpgpe_learner.ros.transport.resume_over_ros)"
        )
    scan = scan_run(run)
    quarantine = run / "quarantine"

    def move_aside(path: Path, reason: str) -> None:
        # moved aside (not deleted: a person may want to look at it); its trial runs again
        quarantine.mkdir(exist_ok=True)
        target = quarantine / path.name
        k = 1
        while target.exists():
            target, k = quarantine / f"{path.name}.{k}", k + 1
        path.rename(target)
        if progress is not None:
            progress(f"resume: moved {path.name} to {target.relative_to(run)}: {reason}")

    for skipped in scan.skipped:
        move_aside(skipped.path, skipped.reason)
    # the invalid trials of the last recorded iteration (the run stopped there because they
    # stayed invalid: loop.IterationIncomplete) run again; invalid trials of earlier
    # iterations (runs before that rule) were told to the learner and stay
    last_it = max((r.iteration for r in scan.records), default=-1)
    for r in [r for r in scan.records if r.iteration == last_it and not r.valid]:
        move_aside(episode_path(run, r.iteration, r.trial), "an invalid trial: run again")
        scan.records.remove(r)
    task = tasks.make_task(task_name, tasks.recorded_overrides(summary))
    learner = learners.make_learner(method, task, seed)
    loop.attach_world(learner, task, record)
    by_iter: dict[int, dict[int, Any]] = {}
    for r in scan.records:
        by_iter.setdefault(r.iteration, {})[r.trial] = r
    # whether each recorded iteration's mean policy succeeded (the tell then held the mean
    # within hold_kl): from the summary; lost rows are evaluated again below
    held = {
        int(row["iteration"]): row.get("mean_policy_success")
        for row in summary["iterations"]
        if "mean_policy_success" in row
    }
    # (an iteration recorded only in part is the one to finish: the loop evaluates its mean
    # policy again when it runs the rest)
    lost = [i for i in sorted(by_iter) if i not in held and len(by_iter[i]) >= task.trials]
    evaluated: dict[int, tuple[float | None, bool | None]] = {}
    if lost and isinstance(learner, learners.PGPELearner):  # (the model's: not evaluated)
        every = int(summary.get("task_parameters", {}).get("evaluate_every", 0) or 0)
        evaluated = _evaluate_lost(run, task, method, seed, by_iter, lost, held, every)
        held.update({i: succ for i, (_, succ) in evaluated.items()})
    own = backend is None
    if backend is None:
        backend = runtime_workers.make_backend(task, log=record, workers=workers)
    try:
        return _resume(
            run, summary, task, learner, backend, by_iter, held, evaluated, iterations, record,
            progress,
        )  # fmt: skip
    finally:
        if own:
            runtime_workers.close_backend(backend)


def _resume(
    run: Path,
    summary: dict[str, Any],
    task: Any,
    learner: Any,
    backend: backends.TrialBackend,
    by_iter: dict[int, dict[int, Any]],
    held: dict[int, bool | None],
    evaluated: dict[int, tuple[float | None, bool | None]],
    iterations: int | None,
    record: bool,
    progress: Callable[[str], None] | None,
) -> dict[str, Any]:
    task_name, seed = summary["task"], int(summary["seed"])
    n = task.trials
    k = 0
    partial: dict[int, tuple[float, bool, bool]] = {}
    while k in by_iter:
        trials = by_iter[k]
        if len(trials) < n and any(i > k for i in by_iter):
            # an iteration before the last lost trials (a damaged bag, moved aside): every
            # trial is reproducible from the seed, so they run again here and must give
            # the returns the summary recorded
            trials = by_iter[k] = _rerun_lost(
                run, summary, learner, backend, k, trials, record, progress
            )
        if len(trials) < n:
            partial = {
                i: (float(r.ret), bool(r.valid), bool(r.extras.get("success", [0.0])[0] > 0.5))
                for i, r in trials.items()
            }
            # check the kept trials against what ask() draws at this iteration
            expected = learner.ask()[0]
            for i, r in trials.items():
                if not np.array_equal(expected[i], r.w):
                    raise ResumeError(
                        f"{run}: trial {i} of iteration {k} does not match what the learner "
                        f"samples with seed {seed}; the recorded run differs from its summary"
                    )
            break
        ordered = [trials[i] for i in range(n)]
        samples = np.array([r.w for r in ordered])
        returns = np.array([r.ret if r.valid else np.nan for r in ordered])
        valid = np.array([r.valid for r in ordered])
        try:
            if isinstance(learner, learners.PGPELearner):
                learner.opt.replay(samples, returns, valid=valid, hold=learner.holds(held.get(k)))
            else:
                _replay_model(learner, run, k, ordered, progress)
        except ValueError as exc:
            raise ResumeError(f"{run}: cannot replay iteration {k}: {exc}") from exc
        k += 1
    later = sorted(i for i in by_iter if i > k)
    if later:
        raise ResumeError(
            f"{run}: expected contiguous iterations, iteration {k} is incomplete or missing "
            f"but iterations {later[:5]} exist"
        )
    rows = {row["iteration"]: row for row in summary["iterations"] if row["iteration"] < k}
    trials_so_far = 0
    for i in range(k):  # rows lost when the run was killed between its bags and its summary
        recs = [r for r in by_iter[i].values() if r.valid]
        trials_so_far += len(recs)
        if i not in rows:
            rets = [r.ret for r in recs]
            rows[i] = {
                "iteration": i,
                "trials_so_far": trials_so_far,
                "mean_return": float(np.mean(rets)) if rets else float("nan"),
                "max_return": float(np.max(rets)) if rets else float("nan"),
                "success_rate": float(np.mean([r.extras.get("success", [0.0])[0] for r in recs]))
                if recs
                else 0.0,
                "valid": len(recs),
                "elapsed_s": float("nan"),
                "robot_time_s": 0.0,
                "diagnostics": {"rebuilt_from_episodes": True},
                "returns": [
                    float(by_iter[i][j].ret) if j in by_iter[i] and by_iter[i][j].valid else None
                    for j in range(n)
                ],
                "successes": [
                    bool(j in by_iter[i] and by_iter[i][j].extras.get("success", [0.0])[0] > 0.5)
                    for j in range(n)
                ],
            }
            if i in evaluated:  # its mean policy, evaluated again
                rows[i]["mean_policy_return"], rows[i]["mean_policy_success"] = evaluated[i]
    summary["iterations"] = [rows[i] for i in range(k)]
    total = (
        iterations
        if iterations is not None
        else int(summary.get("requested_iterations", len(summary["iterations"])))
    )
    if progress is not None:
        progress(
            f"resume: {run}: replayed {k} iterations ({k * n} trials)"
            + (f", {len(partial)} trials of iteration {k} kept" if partial else "")
            + f"; continuing to {total} iterations"
        )
    write_json(run / "summary.json", summary)  # its rebuilt rows, even with nothing to run
    return loop.run_loop(
        learner,
        backend,
        task_name,
        summary,
        run,
        total,
        record=record,
        progress=progress,
        done_trials=partial or None,
    )


def _rerun_lost(
    run: Path,
    summary: dict[str, Any],
    learner: Any,
    backend: backends.TrialBackend,
    k: int,
    kept: dict[int, TrialRecord],
    record: bool,
    progress: Callable[[str], None] | None,
) -> dict[int, TrialRecord]:
    """Run again the trials of iteration ``k`` whose bags were lost, with the parameters
    the learner draws there, record them as they were, and check each return against the
    one ``summary.json`` recorded (a run this machine or code does not reproduce is refused,
    not continued with other data). Returns the iteration's records, kept and new."""
    from rpgpe_learner.experience.store import EpisodeClock
    from rpgpe_learner.runtime.bag_writer import BagWriter

    params, explorer = learner.ask()
    if explorer is not None:  # (REINFORCE: not resumable, refused before)
        raise ResumeError(f"{run}: iteration {k}: its lost trials cannot run again")
    n = params.shape[0]
    for i, r in kept.items():
        if not np.array_equal(params[i], r.w):
            raise ResumeError(
                f"{run}: trial {i} of iteration {k} does not match what the learner samples "
                f"with seed {summary['seed']}; the recorded run differs from its summary"
            )
    todo = np.array([i for i in range(n) if i not in kept], dtype=int)
    row = next((r for r in summary["iterations"] if r.get("iteration") == k), None)
    recorded = None if row is None else row.get("returns")
    if progress is not None:
        progress(
            f"resume: iteration {k}: trial(s) {todo.tolist()} lost their bags; running them "
            "again with the parameters they had"
        )
    mean, std = learner.rho()
    clock = EpisodeClock.from_dict(summary.get("episode_clock"))
    if hasattr(backend, "episode_clock"):  # a backend that writes its own bags (ROS)
        backend.episode_clock = clock  # type: ignore[attr-defined]
    begin = getattr(backend, "begin_iteration", None)
    if begin is not None:
        begin(k, mean, std, todo)
    done = {
        i: (float(r.ret), bool(r.valid), bool(r.extras.get("success", [0.0])[0] > 0.5))
        for i, r in kept.items()
    }
    batch = loop._run_subset(backend, k, params, None, todo, done)
    for i in todo.tolist():
        got = float(batch.returns[i])
        if not batch.valid[i]:
            raise ResumeError(
                f"{run}: trial {i} of iteration {k}, run again, was invalid; fix the cause "
                f"and resume again"
            )
        want = None if recorded is None or i >= len(recorded) else recorded[i]
        if want is not None and got != float(want):
            raise ResumeError(
                f"{run}: trial {i} of iteration {k}, run again, returned {got!r} where "
                f"summary.json recorded {float(want)!r}: this machine or code does not "
                "reproduce the run, so it is not continued"
            )
    if record and not getattr(backend, "records_episodes", False):
        with BagWriter() as bags:
            bags.submit(run, k, summary["task"], backend, params, mean, std, batch, todo, clock)
    out = dict(kept)
    for i in todo.tolist():
        out[i] = TrialRecord(
            iteration=k,
            trial=i,
            valid=True,
            ret=float(batch.returns[i]),
            mean=mean,
            std=std,
            w=params[i],
            extras={"success": np.array([float(batch.success[i])])},
        )
    if progress is not None:
        checked = "the returns summary.json recorded" if recorded is not None else "unchecked"
        progress(f"resume: iteration {k}: trial(s) {todo.tolist()} ran again: {checked}")
    return out


def _replay_model(
    learner: Any, run: Path, k: int, ordered: list[Any], progress: Callable[[str], None] | None
) -> None:
    """Replay iteration ``k`` of a ``--method model`` run: its recorded w must be what
    ``ask`` gives, and ``tell`` fits the model again from the iteration's bags and searches
    again (deterministic: the same rho, the same next trials; as long as the search took)."""
    from rpgpe_learner.experience.traces import read_iteration
    from rpgpe_learner.learning.trials import TrialBatch

    expected = learner.ask()[0]
    for i, r in enumerate(ordered):
        if not np.array_equal(expected[i], r.w):
            raise ValueError(
                f"trial {i} does not match what the learner samples with its seed; the "
                "recorded run differs from its summary"
            )
    if progress is not None:
        progress(f"resume: iteration {k}: fitting the model and searching in it again")
    batch = TrialBatch(
        returns=np.array([r.ret for r in ordered]),
        valid=np.array([r.valid for r in ordered]),
        success=np.array([bool(r.extras.get("success", [0.0])[0] > 0.5) for r in ordered]),
    )
    task = learner.task
    traces = read_iteration(run, k, range(len(ordered)), task.joints, learner.world.gyro_axis)
    learner.tell(batch, episodes=traces)


def _evaluate_lost(
    run: Path,
    task: Any,
    method: str,
    seed: int,
    by_iter: dict[int, dict[int, Any]],
    lost: list[int],
    held: dict[int, bool | None],
    every: int,
) -> dict[int, tuple[float | None, bool | None]]:
    """The mean policy's return and success before each iteration in ``lost`` (recorded,
    but its summary row lost when the run was killed), evaluated again on the in-process
    simulator (deterministic, and the simulator of a simulated ROS run too), replaying a
    replica of the learner up to it, so that a held tell is replayed as it was told. An
    iteration not due for an evaluation (``evaluate_every``) is absent."""
    replica = learners.make_learner(method, task, seed)
    assert isinstance(replica, learners.PGPELearner)
    backend = runtime_workers.make_backend(task)
    found: dict[int, tuple[float | None, bool | None]] = {}
    try:
        for k in range(max(lost) + 1):
            if k not in by_iter or len(by_iter[k]) < task.trials:
                raise ResumeError(f"{run}: cannot evaluate iteration {k} again: it is incomplete")
            if k in lost and every > 0 and k % every == 0:
                ret, succ, _ = loop.evaluate_mean_policy(backend, k, replica.rho()[0])
                found[k] = (ret, succ)
            rows = [by_iter[k][i] for i in range(task.trials)]
            replica.opt.replay(
                np.array([r.w for r in rows]),
                np.array([r.ret if r.valid else np.nan for r in rows]),
                valid=np.array([r.valid for r in rows]),
                hold=replica.holds(found[k][1] if k in found else held.get(k)),
            )
    finally:
        runtime_workers.close_backend(backend)
    return found
