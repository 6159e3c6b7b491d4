"""How a final mean policy ends (experiments.evaluate.how_it_ends, docs/investigations/stay.md):
the track's end, the pole leaving the success angle, the same policy without track ends."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from rpgpe_learner.experiments.evaluate import EvaluationError, how_it_ends
from rpgpe_learner.learning import tasks
from rpgpe_learner.runtime import loop
from rpgpe_learner.runtime.backends import CartPoleInProcess, default_cartpole_params

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def short_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One iteration of a seed no doc or experiment uses: the pole still hangs."""
    run = tmp_path_factory.mktemp("ends") / "run"
    loop.learn(
        task_name="cartpole", method="riwpgpe", iterations=1, seed=9137, run_dir=run,
        record=False, progress=None,
    )  # fmt: skip
    return run


def test_a_hanging_pole_is_out_from_the_first_step_of_the_success_window(short_run: Path) -> None:
    res = how_it_ends(short_run, dict(default_cartpole_params(), track_half_length=float("inf")))
    assert res["success"] is False and res["succeeds_without_track_ends"] is False
    assert res["pole_out_s"] == pytest.approx(1.5, abs=1e-12)  # 2 s trial, 0.5 s window
    assert res["track_end_s"] is None and res["at_end_first"] is False


def test_the_nominal_evaluation_is_the_one_the_run_recorded(short_run: Path) -> None:
    res = how_it_ends(short_run)  # bridge_node's cart-pole, as the run had it
    summary = json.loads((short_run / "summary.json").read_text())
    assert res["mean_policy_return"] == summary["final_mean_policy"]["return"]
    assert res["success"] == summary["final_mean_policy"]["success"]
    task = tasks.make_task("cartpole", tasks.recorded_overrides(summary))
    mean, _ = loop.load_rho(short_run)
    batch = CartPoleInProcess(task).run(0, mean[None])
    assert res["worst_psi_in_window"] == batch.extras["max_abs_psi_last_window"][0]


def test_a_short_track_is_reached_and_the_time_is_the_first_step_at_its_end(
    short_run: Path,
) -> None:
    """On a 2 mm track the cart reaches an end within the first steps; on a longer one later
    or never: the time is where the cart first stands on the end (the stop's projection
    puts it there exactly)."""
    short = how_it_ends(short_run, dict(default_cartpole_params(), track_half_length=0.002))
    assert short["track_end_s"] is not None and 0 < short["track_end_s"] < 0.5
    assert short["at_end_first"] is True and short["track_half_length"] == 0.002
    longer = how_it_ends(short_run, dict(default_cartpole_params(), track_half_length=0.02))
    assert longer["track_end_s"] is None or longer["track_end_s"] > short["track_end_s"]


@pytest.mark.parametrize("name", ["hold0.5_L100_seed3", "hold0.5_L100_seed0"])
def test_the_committed_final_policies_end_as_their_runs_recorded(name: str) -> None:
    """The nominal evaluation is the one the run recorded, bit for bit (a successful and a
    failed final mean policy of results/stay)."""
    run = ROOT / "results" / "stay" / "runs" / name
    res = how_it_ends(run)
    final = json.loads((run / "summary.json").read_text())["final_mean_policy"]
    assert res["success"] == final["success"]
    assert res["mean_policy_return"] == final["return"]
    assert (res["pole_out_s"] is None) == final["success"]
    # the window's worst angle as the episode itself accounts it (CartPoleEpisode)
    summary = json.loads((run / "summary.json").read_text())
    task = tasks.make_task("cartpole", tasks.recorded_overrides(summary))
    mean, _ = loop.load_rho(run)
    batch = CartPoleInProcess(task).run(0, mean[None])
    assert res["worst_psi_in_window"] == batch.extras["max_abs_psi_last_window"][0]


def test_a_basketball_run_is_refused_by_name(tmp_path: Path) -> None:
    (tmp_path / "summary.json").write_text(json.dumps({"task": "basketball"}))
    (tmp_path / "rho.npz").write_bytes(b"")
    with pytest.raises(EvaluationError, match="expected a cart-pole run"):
        how_it_ends(tmp_path)
