"""Holding a successful mean (``hold_kl``, issue 25): after an evaluation of the mean policy
that succeeded, the next tell moves the mean at most ``hold_kl`` nats; otherwise the learner
is unchanged. Both transports share the loop; resume replays each tell as it was told."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from rpgpe_learner.experiments import protocol
from rpgpe_learner.learning import learners, tasks
from rpgpe_learner.learning.pgpe import RIWPGPE
from rpgpe_learner.learning.trials import TrialBatch
from rpgpe_learner.runtime import loop, resume

os.environ.setdefault("MUJOCO_GL", "egl")


def _mean_kl(opt: RIWPGPE, mu0: np.ndarray, s0: np.ndarray) -> float:
    d = (opt.mean - mu0) / s0
    return 0.5 * float(np.dot(d, d))


def test_a_held_tell_moves_the_mean_at_most_hold_kl() -> None:
    def pair() -> tuple[RIWPGPE, RIWPGPE]:
        kw = dict(reuse=0, recursions=20, seed=3, learning_rate=0.5)
        return RIWPGPE(np.zeros(6), np.ones(6), **kw), RIWPGPE(
            np.zeros(6), np.ones(6), hold_kl=0.25, **kw
        )

    plain, holding = pair()
    w = plain.ask()
    assert np.array_equal(w, holding.ask())
    returns = w @ np.arange(1.0, 7.0)  # a slope: the unbounded tell moves far
    plain.tell(returns)
    holding.tell(returns)  # not held: the same tell as without hold_kl
    assert np.array_equal(plain.mean, holding.mean) and np.array_equal(plain.std, holding.std)
    assert _mean_kl(plain, np.zeros(6), np.ones(6)) > 1.0
    mu0, s0 = holding.mean, holding.std
    holding.tell(holding.ask() @ np.arange(1.0, 7.0), hold=True)
    assert _mean_kl(holding, mu0, s0) == pytest.approx(0.25)  # bound reached, not exceeded
    both = RIWPGPE(np.zeros(6), np.ones(6), reuse=0, seed=3, max_mean_kl=0.1, hold_kl=0.25)
    both.tell(both.ask() @ np.arange(1.0, 7.0), hold=True)
    assert _mean_kl(both, np.zeros(6), np.ones(6)) == pytest.approx(0.1)  # the smaller bound


def test_the_learner_holds_only_after_a_successful_mean_policy() -> None:
    task = tasks.make_task("cartpole", {"trials": 4, "recursions": 2, "hold_kl": 0.5})
    learner = learners.make_learner("riwpgpe", task, 1)
    assert isinstance(learner, learners.PGPELearner)
    assert [learner.holds(x) for x in (True, False, None)] == [True, False, False]
    params, _ = learner.ask()
    batch = TrialBatch(params[:, 0] * 100.0, np.ones(4, bool), np.zeros(4, bool))
    assert learner.tell(batch, mean_policy_success=True)["held"] is True
    off = {"trials": 4, "hold_kl": float("inf")}
    free = learners.make_learner("riwpgpe", tasks.make_task("cartpole", off), 1)
    assert isinstance(free, learners.PGPELearner)
    assert free.holds(True) is False  # hold_kl inf: never held


def test_hold_is_the_cartpole_default_and_experiments_pin_it_off() -> None:
    # the cart-pole default since issue 25 (docs/investigations/stay.md); basketball: none
    assert tasks.make_task("cartpole").hold_kl == 0.5
    assert tasks.make_task("basketball").hold_kl == float("inf")
    # the experiments registered before it ran without: their runs pin it off, and a spec
    # that measures hold keeps its own
    assert protocol.pinned("cartpole", {"reuse": 0}) == {"hold_kl": float("inf"), "reuse": 0}
    assert protocol.pinned("cartpole", {"hold_kl": 0.5})["hold_kl"] == 0.5
    assert protocol.pinned("basketball", {}) == {}


def _learn(run: Path, iterations: int, **extra: object) -> dict[str, object]:
    # success_angle 3.2 rad: every mean policy succeeds, so every tell is held
    overrides = {"trials": 4, "recursions": 3, "duration": 0.2, "hold_kl": 0.01,
                 "success_angle": 3.2, **extra}  # fmt: skip
    return loop.learn(
        task_name="cartpole", method="riwpgpe", iterations=iterations, seed=6, run_dir=run,
        record=True, overrides=overrides, progress=None,
    )  # fmt: skip


def test_held_tells_are_in_the_summary_and_resume_replays_them(tmp_path: Path) -> None:
    ref = _learn(tmp_path / "ref", 4)
    rows = ref["iterations"]
    assert all(r["mean_policy_success"] for r in rows)
    assert all(r["diagnostics"]["held"] for r in rows)
    free = _learn(tmp_path / "free", 2, hold_kl=float("inf"))["iterations"]
    assert not any(r["diagnostics"]["held"] for r in free)
    # the same first tell, held: its step (mean <= 0.01 nats; sigma as before) is far smaller
    assert rows[0]["diagnostics"]["kl"] < 0.2 * free[0]["diagnostics"]["kl"]
    # a run killed after iteration 2 whose last summary row was lost: resume evaluates that
    # iteration's mean policy again and replays it held, bit for bit
    run = tmp_path / "cut"
    _learn(run, 3)
    doc = json.loads((run / "summary.json").read_text())
    doc["iterations"] = doc["iterations"][:2]
    del doc["final_mean_policy"]
    (run / "summary.json").write_text(json.dumps(doc))
    again = resume.resume_run(run, iterations=4, progress=None)
    assert again["iterations"][2]["diagnostics"] == {"rebuilt_from_episodes": True}
    assert again["iterations"][3]["returns"] == rows[3]["returns"]  # the run goes on alike
    with np.load(tmp_path / "ref" / "rho.npz") as a, np.load(run / "rho.npz") as b:
        assert np.array_equal(a["mean"], b["mean"]) and np.array_equal(a["std"], b["std"])


def test_a_recorded_run_is_rebuilt_with_what_it_ran_with_whatever_the_defaults_are() -> None:
    # a run recorded before hold existed (no hold_kl in its task parameters) ran without it;
    # JSON's null for an infinite bound reads back as that infinity
    old = {"task_parameters": {"learning_rate": 2.0, "max_mean_kl": None}, "overrides": {}}
    task = tasks.make_task("cartpole", tasks.recorded_overrides(old))
    assert task.hold_kl == float("inf") and task.max_mean_kl == float("inf")
    assert task.learning_rate == 2.0  # the recorded value, not today's default (0.2)
    pinned = {"task_parameters": {"hold_kl": None}, "overrides": {"hold_kl": None}}
    assert tasks.make_task("cartpole", tasks.recorded_overrides(pinned)).hold_kl == float("inf")
    held = {"task_parameters": {"hold_kl": 0.5}, "overrides": {}}
    assert tasks.make_task("cartpole", tasks.recorded_overrides(held)).hold_kl == 0.5
    assert tasks.recorded_overrides({"overrides": {"trials": 4}}) == {"trials": 4}
