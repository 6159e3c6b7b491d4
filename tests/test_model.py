"""``--method model`` (learning.model): the virtual cart-pole on arrays, the traces read back
from the bags, the learned arm and its ensemble, learning, resume and bad input.

Seeds 2601-2699 are this file's own; no experiment or doc uses them."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from rpgpe_learner.experience import episodes
from rpgpe_learner.experience.store import episode_path
from rpgpe_learner.experience.traces import read_iteration, read_trace
from rpgpe_learner.learning import model as M
from rpgpe_learner.learning.tasks import make_task
from rpgpe_learner.runtime import loop
from rpgpe_learner.runtime.backends import CartPoleInProcess, model_world
from rpgpe_learner.runtime.resume import resume_run

from rpgpe_learner import cli

os.environ.setdefault("MUJOCO_GL", "egl")

#: small settings for fast runs (the search's size only)
SMALL = {"trials": 2, "model_generations": 2, "model_population": 4, "model_members": 2}


def test_step_arrays_agrees_with_the_cart_pole_it_stands_for() -> None:
    from psmove_bridge.cartpole import CartPole, CartPoleParams, step_arrays

    params = CartPoleParams()
    rng = np.random.default_rng(2601)
    b = 12
    start = np.column_stack(
        [
            rng.uniform(-6.0, 6.0, b),  # some start at the track's ends, moving outwards
            rng.uniform(-4.0, 4.0, b),
            rng.uniform(-np.pi, np.pi, b),
            rng.uniform(-8.0, 8.0, b),
        ]
    )
    start[:3, 0] = [6.0, -6.0, 5.999]
    start[:3, 1] = [2.0, -2.0, 3.0]
    pole = CartPole(params, batch=b)
    pole.reset(state=start)
    state = pole.state.copy()
    for _ in range(300):
        force = rng.uniform(-30.0, 30.0, b)  # beyond the force limit too
        ref = pole.step(force)
        state = step_arrays(params, state, force)
        assert np.max(np.abs(state - ref)) < 1e-9
        state = ref.copy()  # compare one step at a time (the dynamics are chaotic)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    """Six random-policy cart-pole trials on the simulated robot, logged and recorded."""
    task = make_task("cartpole", {"trials": 6})
    backend = CartPoleInProcess(task, log=True)
    params = np.random.default_rng(2602).normal(0.0, task.initial_std, (6, task.policy().dim))
    batch = backend.run(0, params)
    run = tmp_path_factory.mktemp("model_bags")
    mean, std = np.zeros(params.shape[1]), np.ones(params.shape[1])
    episodes.record_batch(run, 0, "cartpole", backend, params, mean, std, batch)
    return {"task": task, "log": backend.last_log, "run": run, "idx": backend.joint_idx}


def test_a_trace_is_what_the_robot_was_commanded_and_did(recorded: dict[str, object]) -> None:
    task, log, run, idx = (recorded[k] for k in ("task", "log", "run", "idx"))
    traces = read_iteration(run, 0, range(6), task.joints, 1)  # type: ignore[arg-type,attr-defined]
    for i, t in enumerate(traces):
        q = np.vstack([log["initial_q"][i][idx], log["q"][:, i][:, idx]])  # type: ignore[index]
        qd = np.vstack([log["initial_qd"][i][idx], log["qd"][:, i][:, idx]])  # type: ignore[index]
        assert np.array_equal(t.q, q) and np.array_equal(t.qd, qd)
        assert np.array_equal(t.q_des, log["q_des"][:, i])  # type: ignore[index]
        assert np.array_equal(t.qd_des, log["qd_des"][:, i])  # type: ignore[index]
        assert np.array_equal(t.gyro, log["gyro"][:, i, 1])  # type: ignore[index]


def test_a_bag_of_other_joints_is_refused_with_what_it_holds(recorded: dict[str, object]) -> None:
    from rpgpe_learner.experience.store import IncompleteEpisodeError, episode_path

    path = episode_path(recorded["run"], 0, 0)  # type: ignore[arg-type]
    with pytest.raises(IncompleteEpisodeError, match="expected one point for"):
        read_trace(path, ("torso_yaw", "l_elbow"), 1)
    with pytest.raises(IncompleteEpisodeError, match=r"expected the joints \['knee'\]"):
        read_trace(path, ("knee",), 1)


def test_the_learned_arm_reproduces_the_episodes_it_learned_from(
    recorded: dict[str, object],
) -> None:
    """Fitted on six recorded episodes and simulated open loop over them from their
    commands: the PS Move's angular velocity within a quarter of its RMS, the joints within
    0.05 rad. (Episodes it has not seen it predicts badly when it learned from random
    policies alone: docs/investigations/model.md shows the held-out error per iteration.)"""
    task, run = recorded["task"], recorded["run"]
    traces = read_iteration(run, 0, range(6), task.joints, 1)  # type: ignore[arg-type,attr-defined]
    model = M.ArmModel.fit(traces, ridge=1e-6)
    err = M.prediction_error(model, traces)
    assert err["gyro_rmse"] < 0.25 * err["gyro_rms"], err
    assert err["joint_rmse"] < 0.05, err


def test_the_ensemble_steps_each_row_with_its_own_member(recorded: dict[str, object]) -> None:
    task, run = recorded["task"], recorded["run"]
    traces = read_iteration(run, 0, range(6), task.joints, 1)  # type: ignore[arg-type,attr-defined]
    members = M.fit_ensemble(traces, 3, 1e-6, np.random.default_rng(2603))
    assert not np.allclose(members[0].gyro.w, members[1].gyro.w)  # resampled: not the same
    ens = M.Ensemble(members)
    rng = np.random.default_rng(2604)
    rows = 3 * 4  # 4 candidates x 3 members, member i % 3
    q, qd = rng.normal(0, 0.3, (rows, 5)), rng.normal(0, 1.0, (rows, 5))
    q_des, qd_des = q + rng.normal(0, 0.05, (rows, 5)), rng.normal(0, 1.0, (rows, 5))
    got = ens.step(q, qd, q_des, qd_des)
    for i in range(rows):
        want = members[i % 3].step(q[i], qd[i], q_des[i], qd_des[i])
        for a, b in zip(got, want, strict=True):
            assert np.allclose(a[i], b, rtol=1e-9, atol=1e-9)


def test_the_model_learner_improves_the_swing_up_in_three_iterations(tmp_path: Path) -> None:
    """Three iterations of three trials, a small search: the final mean policy's return on
    the simulated robot above 150 (random policies give 5-75; set before the first run)."""
    summary = loop.learn(
        task_name="cartpole",
        method="model",
        iterations=3,
        seed=2605,
        run_dir=tmp_path,
        overrides={
            "trials": 3,
            "model_generations": 15,
            "model_population": 8,
            "model_members": 2,
            "model_starts": 0,  # this test's settings predate the starts (the ROS test uses them)
        },
        progress=None,
    )
    assert summary["final_mean_policy"]["return"] > 150.0, summary["final_mean_policy"]
    rows = summary["iterations"]
    assert "model_heldout_gyro_rmse" not in rows[0]["diagnostics"]  # nothing held out yet
    assert all(np.isfinite(r["diagnostics"]["model_heldout_gyro_rmse"]) for r in rows[1:])
    assert [r["diagnostics"]["model_episodes"] for r in rows] == [3, 6, 9]
    from rpgpe_learner.views.plots import plot_run

    assert plot_run(tmp_path).stat().st_size > 10_000  # with the panel of the model's error


def _without_times(summary: dict[str, object]) -> list[dict[str, object]]:
    rows = []
    for r in summary["iterations"]:  # type: ignore[attr-defined]
        d = {k: v for k, v in r["diagnostics"].items() if not k.endswith("_s")}
        rows.append({"returns": r["returns"], "mean_policy": r["mean_policy_return"], **d})
    return rows


def test_resume_fits_the_model_again_from_the_bags(tmp_path: Path) -> None:
    whole = loop.learn(
        task_name="cartpole", method="model", iterations=3, seed=2606,
        run_dir=tmp_path / "whole", overrides=SMALL, progress=None,
    )  # fmt: skip
    loop.learn(
        task_name="cartpole", method="model", iterations=2, seed=2606,
        run_dir=tmp_path / "cut", overrides=SMALL, progress=None,
    )  # fmt: skip
    # the last iteration's bag of trial 1 lost: that trial runs again
    shutil.rmtree(episode_path(tmp_path / "cut", 1, 1))
    resumed = resume_run(tmp_path / "cut", iterations=3, progress=None)
    a, b = loop.load_rho(tmp_path / "whole"), loop.load_rho(tmp_path / "cut")
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert _without_times(whole) == _without_times(resumed)


def test_model_without_bags_or_on_the_basketball_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    base = ["learn", "--no-media", "--method", "model", "--iterations", "1", "--quiet"]
    code = cli.main([*base, "--run-dir", str(tmp_path / "a"), "--no-record"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert "method model: expected recording on (it learns from the episode bags)" in err
    code = cli.main([*base, "--task", "basketball", "--run-dir", str(tmp_path / "b")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert "method model: expected the cartpole task, got the basketball" in err


def test_a_traces_episode_count_must_match_the_trials() -> None:
    task = make_task("cartpole", {"trials": 2})
    learner = M.ModelLearner(task, task.policy().dim, 2607)
    learner.attach(model_world(task))
    params, _ = learner.ask()
    assert params.shape == (2, task.policy().dim)
    from rpgpe_learner.learning.trials import TrialBatch

    batch = TrialBatch(returns=np.zeros(2), valid=np.ones(2, bool), success=np.zeros(2, bool))
    with pytest.raises(ValueError, match="expected the 2 recorded episodes of iteration 0, got 1"):
        learner.tell(batch, episodes=[None])  # type: ignore[list-item]


def test_the_search_score_takes_the_margin_off_the_return() -> None:
    task = make_task("cartpole", {"model_margin": 0.15, "model_margin_weight": 1000.0})
    ret = np.array([[400.0, 410.0], [400.0, 400.0]])
    worst = np.array([[0.1, 0.25], [0.15, 0.35]])  # excess 0 and 0.1; 0 and 0.2 rad
    assert np.allclose(M.search_score(task, ret, worst), [(400 + 310) / 2, (400 + 200) / 2])
    off = make_task("cartpole", {"model_margin": 0.0})  # the return alone
    assert np.array_equal(M.search_score(off, ret, worst), ret.mean(axis=1))


def test_each_perturbed_start_is_the_rollout_from_that_start(recorded: dict[str, object]) -> None:
    """model_starts: column j * K + m of a rollout with S starts is candidate i's virtual
    trial from start j in member m, as a rollout from that start alone gives it."""
    task, run = recorded["task"], recorded["run"]
    traces = read_iteration(run, 0, range(6), task.joints, 1)  # type: ignore[arg-type,attr-defined]
    members = M.fit_ensemble(traces, 2, 1e-6, np.random.default_rng(2606))
    world = model_world(task)  # type: ignore[arg-type]
    many = make_task("cartpole", {"model_starts": 3})
    starts = M.draw_starts(many, np.random.default_rng(2607), 5)
    assert (
        M.draw_starts(make_task("cartpole", {"model_starts": 0}), np.random.default_rng(0), 5)
        is None
    )
    arm, pole = starts
    assert arm.shape == (3, 5) and pole.shape == (3, 2)
    assert np.all(np.abs(arm) <= many.model_start_arm) and np.ptp(arm) > 0
    assert np.all(np.abs(pole) <= [many.model_start_pole_angle, many.model_start_pole_velocity])
    params = np.random.default_rng(2608).normal(0.0, 0.5, (2, task.policy().dim))  # type: ignore[attr-defined]
    q0, qd0 = traces[0].q[0], traces[0].qd[0]
    ret, _, worst = M.rollout(task, world, members, params, q0, qd0, starts)  # type: ignore[arg-type]
    assert ret.shape == (2, 6)
    for j in range(3):
        one = (np.zeros((1, 5)), pole[j : j + 1])
        r, _, w = M.rollout(task, world, members, params, q0 + arm[j], qd0, one)  # type: ignore[arg-type]
        assert np.allclose(ret[:, 2 * j : 2 * j + 2], r, rtol=1e-9, atol=1e-9), j
        assert np.allclose(worst[:, 2 * j : 2 * j + 2], w, rtol=1e-9, atol=1e-9), j
    nominal = M.rollout(task, world, members, params, q0, qd0)[0]  # type: ignore[arg-type]
    assert not np.allclose(ret[:, :2], nominal)  # the starts do perturb the trial
    for pole_only in ([0.1, 0.0], [0.0, 0.2]):  # the pole's angle and its velocity, each
        only = (np.zeros((1, 5)), np.array([pole_only]))
        moved = M.rollout(task, world, members, params, q0, qd0, only)  # type: ignore[arg-type]
        assert not np.allclose(moved[0], nominal), pole_only


def test_a_run_recorded_before_the_new_defaults_is_rebuilt_with_its_own() -> None:
    """rpgpe reproduce model's runs predate the margin and the starts (and ran with 4
    members): resume and evaluate rebuild their task as it ran, not with today's defaults."""
    import json

    from rpgpe_learner.learning.tasks import recorded_overrides

    root = Path(__file__).resolve().parents[1]
    doc = json.loads((root / "results/model/runs/model_seed0/summary.json").read_text())
    assert "model_margin" not in doc["task_parameters"]  # recorded before it existed
    task = make_task("cartpole", recorded_overrides(doc))
    assert (task.model_members, task.model_margin, task.model_starts) == (4, 0.0, 0)
    now = make_task("cartpole")
    assert now.model_margin > 0.0 and now.model_starts > 0  # the defaults did change
    # a basketball run has neither field: rebuilding it must not invent them
    shot = json.loads(
        (root / "results/basketball_paper/runs/riwpgpe_seed0/summary.json").read_text()
    )
    make_task("basketball", recorded_overrides(shot))
