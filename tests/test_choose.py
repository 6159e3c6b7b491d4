"""The tuning criterion (``metrics.choose``) on hand-made runs: which setting it picks.

Every tuned peer of docs/results.md is chosen by it, so a wrong median, a wrong order of the
criteria, "never" counted as fast, or settings pooled across the grid would change what the
results page compares against.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from rpgpe_learner.experiments import metrics, protocol

N = 10  # trials per iteration of the hand-made runs
ITERATIONS = 100


def _write_run(
    out: Path,
    name: str,
    *,
    success_at: int | None,
    r300_at: int | None = None,
    r250_at: int | None = None,
) -> None:
    """A run whose mean policy first succeeds after ``success_at`` trials (None: never) and
    whose iterations first reach mean return 300 / 250 at ``r300_at`` / ``r250_at`` trials."""
    its = []
    for i in range(ITERATIONS):
        trials = N * (i + 1)
        ret = 100.0
        if r250_at is not None and trials >= r250_at:
            ret = 260.0
        if r300_at is not None and trials >= r300_at:
            ret = 310.0
        its.append(
            {
                "iteration": i,
                "trials_so_far": trials,
                "valid": N,
                "mean_return": ret,
                "max_return": ret,
                "success_rate": 0.0,
                "mean_policy_return": ret,
                # the mean policy is run before the iteration's trials: after trials - N
                "mean_policy_success": success_at is not None and trials - N >= success_at,
                "successes": [],
            }
        )
    run = out / "runs" / name
    run.mkdir(parents=True)
    (run / "summary.json").write_text(json.dumps({"iterations": its}))


def _specs(
    out: Path, grid: dict[float, list[dict[str, Any]]], key: str = "learning_rate"
) -> list[protocol.RunSpec]:
    specs = []
    for value, runs in grid.items():
        for seed, times in enumerate(runs, start=200):  # seeds no learner run here uses
            name = f"{key}{value:g}_seed{seed}"
            _write_run(out, name, **times)
            overrides = {} if math.isinf(value) else {key: value}
            specs.append(
                protocol.RunSpec(name, "cartpole", "pgpe", seed, ITERATIONS, overrides, str(value))
            )
    return specs


def test_choose_takes_the_median_over_seeds_not_the_mean_or_the_best_seed(tmp_path: Path) -> None:
    grid = {
        # one very early seed, a mean of 370 trials, but a median of 500
        0.5: [{"success_at": 10}, {"success_at": 500}, {"success_at": 600}],
        # median 450 (mean 437): the setting to choose
        2.0: [{"success_at": 400}, {"success_at": 450}, {"success_at": 460}],
        # two seeds of three never succeed: the median is "never", not fast
        4.0: [{"success_at": 20}, {"success_at": None}, {"success_at": None}],
    }
    c = metrics.choose(tmp_path, _specs(tmp_path, grid), "cartpole")
    assert c["chosen"] == {"learning_rate": 2.0}
    assert c["seeds"] == [200, 201, 202]
    med = {k: v["median_trials"]["trials_to_mean_policy_success"] for k, v in c["grid"].items()}
    assert med == {"learning_rate=0.5": 500, "learning_rate=2": 450, "learning_rate=4": math.inf}


def test_choose_breaks_ties_by_return_300_then_250_then_the_grid_order(tmp_path: Path) -> None:
    never = {"success_at": None}
    grid = {
        # no mean-policy success anywhere: return 300 decides, then 250
        0.2: [{**never, "r300_at": 500, "r250_at": 100}] * 3,
        1.0: [{**never, "r300_at": 400, "r250_at": 300}] * 3,  # first to 300: chosen
        8.0: [{**never, "r300_at": 400, "r250_at": 350}] * 3,  # 300 tied, later to 250
    }
    c = metrics.choose(tmp_path, _specs(tmp_path, grid), "cartpole")
    assert c["chosen"] == {"learning_rate": 1.0}
    tied = {
        0.2: [{**never, "r300_at": 400, "r250_at": 200}] * 3,  # tied with 1.0: first in the grid
        1.0: [{**never, "r300_at": 400, "r250_at": 200}] * 3,
    }
    other = tmp_path / "tied"
    c = metrics.choose(other, _specs(other, tied), "cartpole")
    assert c["chosen"] == {"learning_rate": 0.2}


def test_choose_groups_by_the_keys_it_is_given_and_names_the_default(tmp_path: Path) -> None:
    grid = {
        0.5: [{"success_at": 300}] * 3,
        math.inf: [{"success_at": 200}] * 3,  # the key left out: the task's default
    }
    specs = _specs(tmp_path, grid, key="max_mean_kl")
    c = metrics.choose(tmp_path, specs, "cartpole", ("max_mean_kl",))
    assert c["chosen"] == {}
    assert set(c["grid"]) == {"max_mean_kl=0.5", "defaults"}
    # with the default keys, every run is one setting: nothing to choose between
    pooled = metrics.choose(tmp_path, specs, "cartpole")
    assert set(pooled["grid"]) == {"defaults"}
