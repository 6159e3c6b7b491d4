"""An invalid trial over ROS (a stalled or lost message) is run again with the same
parameters, so an iteration keeps its N valid trials; after the last try it is given up."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np
from rpgpe_learner.learning.tasks import make_task
from rpgpe_learner.ros import backends as ros_backends


def _backend(
    failures: dict[int, int], pauses: dict[int, int] | None = None
) -> tuple[Any, list[tuple[int, float, bool]], list[str]]:
    """A CartPoleOverRos whose trials fail the first ``failures[row]`` times (after being
    interrupted ``pauses[row]`` times by an e-stop pause)."""
    be = object.__new__(ros_backends.CartPoleOverRos)
    finished: list[tuple[int, float, bool]] = []
    logs: list[str] = []
    paused = {"flag": False}

    def take_paused() -> bool:
        was, paused["flag"] = paused["flag"], False
        return was

    link = SimpleNamespace(log=None, take_paused=take_paused)
    ros_backends._OverRos.__init__(be, link, "/tmp", record=False, mode="lockstep", log=logs.append)
    be.task = make_task("cartpole", {"trials": 3})
    tries: dict[float, int] = {}

    def trial(w: np.ndarray, explorer: Any) -> tuple[Any, str | None, list[Any]]:
        key = float(w[0, 0])
        tries[key] = tries.get(key, 0) + 1
        ep = SimpleNamespace(
            returns=np.array([10.0 * key]), success=lambda: np.array([False]),
            components=lambda: {"pole": np.array([1.0]), "tracking": np.array([0.0])},
            max_abs_psi_window=np.array([0.1]), k=10,
        )  # fmt: skip
        n_pauses = (pauses or {}).get(int(key), 0)
        if tries[key] <= n_pauses:  # as RosLink.check_estop ends a trial after a pause
            paused["flag"] = True
            return ep, "the e-stop was engaged during the trial", []
        stalled = tries[key] - n_pauses <= failures.get(int(key), 0)
        return ep, ("step 3: no joint_states within 5.0 s" if stalled else None), []

    be._trial = trial
    be._finish = lambda row, w, ret, ok, *rest, **kw: finished.append((row, ret, ok))
    return be, finished, logs


def test_a_stalled_trial_is_run_again_with_the_same_parameters() -> None:
    be, finished, logs = _backend({1: 1})
    params = np.arange(3, dtype=float)[:, None] * np.ones((3, 4))
    batch = be.run(0, params)
    assert batch.valid.tolist() == [True, True, True]
    assert batch.returns.tolist() == [0.0, 10.0, 20.0]
    assert [f[0] for f in finished] == [0, 1, 2]  # one record and bag per trial
    assert be.retried == 1 and be.last_invalid == []
    assert any("running it again with the same parameters (try 2 of 3)" in m for m in logs)


def test_an_estop_pause_does_not_use_up_a_try() -> None:
    """Two e-stop pauses, then two stalls: the trial still gets its three tries (valid at
    the third); the pauses are not retries."""
    be, finished, _ = _backend({1: 2}, pauses={1: 2})
    params = np.arange(3, dtype=float)[:, None] * np.ones((3, 4))
    batch = be.run(0, params)
    assert batch.valid.tolist() == [True, True, True]
    assert be.retried == 2 and be.last_invalid == []
    assert [f[0] for f in finished] == [0, 1, 2]  # one record and bag per trial


def test_a_trial_that_fails_every_try_is_given_up() -> None:
    be, _, _ = _backend({2: 99})
    params = np.arange(3, dtype=float)[:, None] * np.ones((3, 4))
    batch = be.run(0, params)
    assert batch.valid.tolist() == [True, True, False]
    assert np.isnan(batch.returns[2])
    assert be.retried == be.attempts - 1 and [t for t, _ in be.last_invalid] == [2]


def test_a_trial_that_stays_invalid_stops_the_run_and_resume_completes_it(
    tmp_path: Any, monkeypatch: Any, capsys: Any
) -> None:
    """An iteration that cannot keep its N valid trials is neither told to the learner nor
    recorded: the run stops with one line (exit 1) naming the trial and why; --resume runs
    the rest, and the run equals an uninterrupted one (every iteration N valid trials)."""
    import json

    from rpgpe_learner.experience import store
    from rpgpe_learner.runtime import backends, loop, workers

    from rpgpe_learner import cli

    real = workers.make_backend

    class Flaky(backends.CartPoleInProcess):
        def run(self, iteration: int, params: Any, explorer: Any = None) -> Any:
            batch = super().run(iteration, params, explorer)
            if iteration == 1 and params.shape[0] > 1:  # the learning batch (+ evaluation)
                batch.valid[1], batch.returns[1] = False, np.nan
                self.last_invalid = [(1, "step 3: no joint_states within 5.0 s")]
            return batch

    def flaky(task: Any, **kw: Any) -> Any:
        return Flaky(task, log=kw.get("log", False))

    monkeypatch.setattr(loop, "make_backend", flaky)
    run = tmp_path / "r"
    sets = ["--set", "trials=2", "--set", "duration=0.2", "--set", "recursions=1", "--quiet"]
    assert cli.main(["learn", "--no-media", "--iterations", "3", "--run-dir", str(run), *sets]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert "iteration 1: trial(s) [1] still invalid after their retries" in err
    assert "no joint_states" in err and "--resume" in err
    doc = json.loads((run / "summary.json").read_text())
    assert [r["iteration"] for r in doc["iterations"]] == [0]  # iteration 1 never told
    assert len(store.list_episodes(run)) == 2  # nor recorded
    monkeypatch.setattr(loop, "make_backend", real)
    assert cli.main(["learn", "--no-media", "--resume", str(run), "--quiet"]) == 0
    ref = loop.learn(
        task_name="cartpole", method="riwpgpe", iterations=3, seed=0, run_dir=tmp_path / "ref",
        overrides={"trials": 2, "duration": 0.2, "recursions": 1}, progress=None, record=False,
    )  # fmt: skip
    got = json.loads((run / "summary.json").read_text())["iterations"]
    assert [r["returns"] for r in got] == [r["returns"] for r in ref["iterations"]]
    assert all(r["valid"] == 2 for r in got) and len(store.list_episodes(run)) == 6


def test_resume_runs_again_the_invalid_trials_of_the_last_iteration(tmp_path: Any) -> None:
    """Over ROS the given-up trial's bag is written (valid false) before the run stops:
    --resume moves it aside and runs the trial again."""
    import dataclasses

    from rpgpe_learner.experience import reader, store, writer
    from rpgpe_learner.runtime import loop, resume

    run = tmp_path / "r"
    over = {"trials": 2, "duration": 0.2, "recursions": 1}
    kw = {"task_name": "cartpole", "method": "riwpgpe", "seed": 4, "overrides": over}
    loop.learn(iterations=2, run_dir=run, progress=None, **kw)
    bag = store.episode_path(run, 1, 0)
    record = reader.read_episode(bag).trial_record
    import shutil

    shutil.rmtree(bag)  # as the ROS backend leaves it: the trial recorded as invalid
    with writer.EpisodeWriter(bag, topics={}) as b:
        b.write_trial_record(0, dataclasses.replace(record, valid=False, ret=float("nan")))
    shutil.rmtree(store.episode_path(run, 1, 1))  # and the iteration unfinished
    resume.resume_run(run, iterations=2, progress=None)
    assert (run / "quarantine" / bag.name).is_dir()
    again = reader.read_episode(bag).trial_record
    assert again.valid and again.ret == record.ret
