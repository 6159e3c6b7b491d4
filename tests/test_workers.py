"""``rpgpe learn --workers N``: a batch's trials as row chunks on N processes give the same
run as one process, to the bit (returns, mean-policy evaluations, rho, episode bags)."""

from __future__ import annotations

import filecmp
import os
import signal
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rpgpe_learner.learning import tasks
from rpgpe_learner.runtime import loop
from rpgpe_learner.runtime.workers import ParallelBackend, TrialWorkersFailed

from rpgpe_learner import cli

os.environ.setdefault("MUJOCO_GL", "egl")


def _learn(tmp: Path, task: str, workers: int, **kw: Any) -> tuple[dict[str, Any], Path]:
    run = tmp / f"{task}_w{workers}"
    summary = loop.learn(  # one clock origin: bags comparable byte for byte
        task_name=task, run_dir=run, progress=None, workers=workers,
        clock_origin_ns=1_765_000_000_000_000_000, **kw
    )  # fmt: skip
    return summary, run


def _same_runs(a: tuple[dict[str, Any], Path], b: tuple[dict[str, Any], Path]) -> None:
    (sa, ra), (sb, rb) = a, b
    for key in ("returns", "successes", "mean_policy_return", "robot_time_s"):
        assert [r.get(key) for r in sa["iterations"]] == [r.get(key) for r in sb["iterations"]]
    assert sa.get("final_mean_policy", {}).get("return") == sb.get("final_mean_policy", {}).get(
        "return"
    )
    with np.load(ra / "rho.npz") as fa, np.load(rb / "rho.npz") as fb:
        assert np.array_equal(fa["mean"], fb["mean"]) and np.array_equal(fa["std"], fb["std"])
    bags_a = sorted(p.relative_to(ra) for p in ra.rglob("*.mcap"))
    bags_b = sorted(p.relative_to(rb) for p in rb.rglob("*.mcap"))
    assert bags_a == bags_b
    for p in bags_a:  # the same messages and stamps: the same bytes
        assert filecmp.cmp(ra / p, rb / p, shallow=False), p


def test_cartpole_on_three_workers_is_the_one_process_run(tmp_path: Path) -> None:
    """11 rows (10 trials and the mean policy) in uneven chunks 4 / 4 / 3, recorded."""
    kw: dict[str, Any] = dict(method="riwpgpe", iterations=2, seed=7, record=True)
    kw["overrides"] = {"evaluate_every": 1}
    one = _learn(tmp_path, "cartpole", 1, **kw)
    three = _learn(tmp_path, "cartpole", 3, **kw)
    assert len(list(one[1].rglob("*.mcap"))) == 20
    _same_runs(one, three)


def test_basketball_on_two_workers_is_the_one_process_run(tmp_path: Path) -> None:
    """Rendered stereo pairs and tracker crossings per shot: the bags hold the images."""
    kw: dict[str, Any] = dict(method="riwpgpe", iterations=1, seed=5, record=True)
    kw["overrides"] = {"trials": 3, "evaluate_every": 0}
    one = _learn(tmp_path, "basketball", 1, **kw)
    two = _learn(tmp_path, "basketball", 2, **kw)
    assert len(list(one[1].rglob("*.mcap"))) == 3
    _same_runs(one, two)


def test_per_step_exploration_runs_in_this_process_with_the_same_result(tmp_path: Path) -> None:
    """REINFORCE draws its action noise from one generator across the batch."""
    kw: dict[str, Any] = dict(method="reinforce", iterations=1, seed=2, record=False)
    kw["overrides"] = {"trials": 4, "evaluate_every": 0}
    _same_runs(_learn(tmp_path, "cartpole", 1, **kw), _learn(tmp_path, "cartpole", 2, **kw))


def test_a_killed_worker_is_named_and_the_iteration_lost() -> None:
    task = tasks.make_task("cartpole", {"duration": 0.1})
    dim = task.policy().dim
    params = np.zeros((4, dim))
    with ParallelBackend(task, workers=2, log=False) as backend:
        backend.run(0, params)
        for pid in list(backend._pool._processes):  # type: ignore[attr-defined]
            os.kill(pid, signal.SIGKILL)
        with pytest.raises(TrialWorkersFailed, match="a trial worker process died during "):
            backend.run(1, params)


def test_workers_with_the_ros_transport_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = cli.main(
        ["learn", "--transport", "ros", "--workers", "2", "--run-dir", str(tmp_path / "r")]
    )
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert "--workers: expected only with --transport inprocess" in err
    assert not (tmp_path / "r").exists()


def test_the_default_splits_basketball_batches_only(tmp_path: Path) -> None:
    """The cart-pole's step costs mostly per batch (README, measured): 1 process by default;
    the basketball's rendering costs per shot: the usable CPUs."""
    from rpgpe_learner.runtime.workers import default_workers

    from rpgpe_learner import commands

    args = cli.build_parser().parse_args(["learn"])
    assert commands._workers(args, "cartpole") == 1
    assert commands._workers(args, "basketball") == default_workers()
    args = cli.build_parser().parse_args(["learn", "--workers", "3"])
    assert commands._workers(args, "cartpole") == 3
