"""The mean policy: evaluated during learning, by ``rpgpe evaluate``, and CMA-ES as a peer."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from rpgpe_learner.experiments import evaluate
from rpgpe_learner.learning import learners, tasks
from rpgpe_learner.runtime import loop, workers

from rpgpe_learner import cli

os.environ.setdefault("MUJOCO_GL", "egl")


def _learn(tmp_path: Path, task: str, iterations: int, **overrides: object) -> Path:
    run = tmp_path / task
    loop.learn(
        task_name=task,
        method="riwpgpe",
        iterations=iterations,
        seed=3,
        run_dir=run,
        record=False,
        overrides=dict(overrides),
        progress=None,
    )
    return run


def test_every_iteration_evaluates_the_mean_policy_that_sampled_it(tmp_path: Path) -> None:
    """Row i holds the return of rho_i's mean (the rho that drew iteration i's trials), run in
    the same batch as the trials; it equals a separate trial of that policy bit for bit."""
    run = _learn(tmp_path, "cartpole", 3, trials=4, reuse=2, recursions=3)
    doc = json.loads((run / "summary.json").read_text())
    rows = doc["iterations"]
    assert all(r["mean_policy_return"] is not None for r in rows)
    # replay the learner to get rho_i's mean at every iteration
    task = tasks.make_task("cartpole", doc["overrides"])
    learner = learners.make_learner("riwpgpe", task, 3)
    backend = workers.make_backend(task)
    for r in rows:
        mean = learner.rho()[0]
        alone = backend.run(0, mean[None])
        assert alone.returns[0] == r["mean_policy_return"]
        assert bool(alone.success[0]) == r["mean_policy_success"]
        params, _ = learner.ask()
        batch = backend.run(0, params)
        assert [float(x) for x in batch.returns] == r["returns"]
        learner.tell(batch)
    final = doc["final_mean_policy"]
    assert final["after_trials"] == 12
    assert final["return"] == backend.run(0, learner.rho()[0][None]).returns[0]
    assert all(r["evaluation_robot_time_s"] == 2.0 for r in rows)  # the cost is reported


def test_evaluate_every_k_iterations_and_never(tmp_path: Path) -> None:
    run = _learn(tmp_path, "cartpole", 3, trials=2, recursions=1, evaluate_every=2)
    rows = json.loads((run / "summary.json").read_text())["iterations"]
    assert [r["mean_policy_return"] is not None for r in rows] == [True, False, True]
    run0 = tmp_path / "never"
    loop.learn(
        task_name="cartpole",
        method="pgpe",
        iterations=1,
        seed=0,
        run_dir=run0,
        record=False,
        overrides={"trials": 2, "evaluate_every": 0},
        progress=None,
    )
    doc = json.loads((run0 / "summary.json").read_text())
    assert doc["iterations"][0]["mean_policy_return"] is None
    assert "final_mean_policy" not in doc


def test_rpgpe_evaluate_runs_the_saved_mean_and_saves_the_result(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = _learn(tmp_path, "cartpole", 2, trials=2, recursions=2)
    assert cli.main(["evaluate", str(run)]) == 0
    out = capsys.readouterr().out
    assert "mean policy after 4 trials" in out and "evaluation.json" in out
    res = json.loads((run / "evaluation.json").read_text())
    final = json.loads((run / "summary.json").read_text())["final_mean_policy"]
    assert res["trials"] == 1 and res["returns"] == [final["return"]]
    # deterministic: three trials of one policy are the same trial
    assert cli.main(["evaluate", str(run), "--trials", "3"]) == 0
    again = json.loads((run / "evaluation.json").read_text())
    assert again["returns"] == [final["return"]] * 3


def test_rpgpe_evaluate_bad_input_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["evaluate", str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rpgpe: error: ") and "summary" in err and err.count("\n") == 1
    run = _learn(tmp_path, "cartpole", 1, trials=2, recursions=0)
    np.savez(run / "rho.npz", mean=np.zeros(7), std=np.ones(7), iteration=1)
    assert cli.main(["evaluate", str(run)]) == 2
    assert "expected a mean of 240 parameters" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["evaluate", str(run), "--torque-noise", "2"])
    assert "expected a number in [0, 1]" in capsys.readouterr().err


@pytest.mark.slow
def test_basketball_test_shots_with_torque_noise_spread_and_repeat(tmp_path: Path) -> None:
    run = _learn(tmp_path, "basketball", 1, trials=2, recursions=1)
    exact = evaluate.evaluate_run(run, trials=2, save=False)
    assert exact["returns"][0] == exact["returns"][1]
    noisy = evaluate.evaluate_run(run, trials=3, torque_noise=0.02, seed=5)
    assert len(set(noisy["returns"])) == 3  # every shot disturbed differently
    q = noisy["_joints"]["q"]
    assert q.shape == (3, 250, 7) and np.all(q[:, 50:].std(axis=0).max(axis=0) > 0)
    again = evaluate.evaluate_run(run, trials=3, torque_noise=0.02, seed=5, save=False)
    assert again["returns"] == noisy["returns"]  # seeded: reproducible
    png = evaluate.plot_joint_spread(noisy, tmp_path / "fig11.png")
    assert png.stat().st_size > 10_000
    saved = np.load(run / "evaluation_joints.npz")
    assert saved["q"].shape == (3, 250, 7)


def test_cmaes_peer_runs_with_the_same_policy_and_budget(tmp_path: Path) -> None:
    loop.learn(
        task_name="cartpole",
        method="cmaes",
        iterations=2,
        seed=1,
        run_dir=tmp_path / "c",
        record=False,
        overrides={"trials": 4},
        progress=None,
    )
    doc = json.loads((tmp_path / "c" / "summary.json").read_text())
    assert [r["trials_so_far"] for r in doc["iterations"]] == [4, 8]
    assert doc["iterations"][0]["mean_policy_return"] is not None
    mean, std = loop.load_rho(tmp_path / "c")
    assert mean.shape == (240,) and np.all(np.isfinite(mean)) and np.all(std > 0)


def test_rpgpe_show_draws_the_swing_up_of_the_mean_policy(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = _learn(tmp_path, "cartpole", 1, trials=2, recursions=1)
    assert cli.main(["show", str(run), "--out", str(tmp_path / "s.png")]) == 0
    assert (tmp_path / "s.png").stat().st_size > 30_000
    assert "s.png" in capsys.readouterr().out
    bb = _learn(tmp_path, "basketball", 1, trials=2, recursions=0)
    assert cli.main(["show", str(bb)]) == 2
    err = capsys.readouterr().err
    assert "expected a cart-pole run" in err and err.count("\n") == 1


def test_the_saved_shots_plot_as_fig11(tmp_path: Path) -> None:
    """plot_saved_joint_spread draws a saved basketball evaluation (no new shots), and says
    what is missing when there is none."""
    import json

    import numpy as np
    from rpgpe_learner.experiments import evaluate

    run = tmp_path / "run"
    run.mkdir()
    with pytest.raises(FileNotFoundError, match=r"expected evaluation\.json"):
        evaluate.plot_saved_joint_spread(run)
    (run / "summary.json").write_text(json.dumps({"task": "basketball", "overrides": {}}))
    (run / "evaluation.json").write_text(
        json.dumps({"trials": 4, "successes": 3, "torque_noise": 0.02})
    )
    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 0.5, 250)
    q = rng.normal(size=(4, 250, 7))
    np.savez(run / "evaluation_joints.npz", times=t, q=q, q_des=q + 0.01)
    png = evaluate.plot_saved_joint_spread(run)
    assert png == run / "evaluation_joints.png" and png.stat().st_size > 10_000


def test_a_perturbed_start_is_drawn_per_trial_within_its_bounds(tmp_path: Path) -> None:
    """``Perturbation``: trial i's draw does not depend on the batch it is in; every offset
    within its half-width; the cart-pole backend starts each trial from its own draw (the
    pole's and the arm's), and a zero perturbation is the exact start, bit for bit."""
    p = tasks.Perturbation(pole_angle=0.1, pole_velocity=0.2, arm=0.02)
    arm3, pole3 = p.draw(17, 3, 5)
    arm5, pole5 = p.draw(17, 5, 5)
    assert np.array_equal(arm3, arm5[:3]) and np.array_equal(pole3, pole5[:3])
    assert not np.array_equal(p.draw(18, 3, 5)[1], pole3)  # the seed matters
    assert np.all(np.abs(arm5) <= 0.02) and np.all(np.abs(pole5) <= [0.1, 0.2])
    assert np.all(np.abs(pole5[:, 0]) > 1e-4)  # drawn, not zero
    task = tasks.make_task("cartpole", {"duration": 0.1})
    backend = workers.make_backend(task, log=True)
    params = np.zeros((3, task.policy().dim))
    exact = backend.run(0, params)
    backend.perturbation, backend.perturb_seed = tasks.Perturbation(), 17
    assert np.array_equal(backend.run(0, params).returns, exact.returns)
    backend.perturbation = p
    moved = backend.run(0, params)
    log = backend.last_log
    home = log["initial_q"][:, backend.joint_idx]
    reference = workers.make_backend(task, log=True)
    reference.run(0, params)
    np.testing.assert_allclose(home - reference.last_log["initial_q"][:, backend.joint_idx], arm3)
    start = log["initial_cartpole"]
    off = (start[:, 2] - np.pi + np.pi) % (2 * np.pi) - np.pi  # psi is kept in (-pi, pi]
    np.testing.assert_allclose(off, pole3[:, 0], atol=1e-12)
    np.testing.assert_allclose(start[:, 3], pole3[:, 1], atol=1e-12)
    assert not np.array_equal(moved.returns, exact.returns)


def test_rpgpe_evaluate_perturb_uses_the_registered_perturbation(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from rpgpe_learner.experiments import protocol

    run = _learn(tmp_path, "cartpole", 1, trials=2, recursions=1, duration=0.5)
    args = ["evaluate", str(run), "--trials", "3", "--perturb", "--seed", "5"]
    assert cli.main(args) == 0
    assert "perturbed initial states: pole angle +-0.1" in capsys.readouterr().out
    saved = json.loads((run / "evaluation.json").read_text())
    assert saved["perturbation"] == protocol.ROBUSTNESS_PERTURBATION["cartpole"]
    assert len(set(saved["returns"])) == 3  # three different starts
    again = evaluate.evaluate_run(run, trials=3, seed=5, perturb=True, save=False)
    assert again["returns"] == saved["returns"]  # seeded
    plain = evaluate.evaluate_run(run, trials=3, seed=5, save=False)
    assert len(set(plain["returns"])) == 1  # the exact start: three identical trials
