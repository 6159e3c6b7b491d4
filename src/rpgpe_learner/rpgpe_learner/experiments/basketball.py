"""``rpgpe reproduce basketball``: the paper's basketball shot (Fig. 10, 11), R-IW-PGPE with
N = 10, L = 10, S = 10, scored by the stereo ball tracker (docs/investigations/basketball.md).

Question: does the final mean policy score the paper's 50 of 50 test shots? Protocol:
R-IW-PGPE on seeds 0 .. seeds - 1 for the given iterations, then ``--test-shots`` shots of
each run's final mean policy on the exact simulated robot and with torque noise
(``--test-noise``, a fraction of each joint's torque limit), and the plot of the measured
right-arm joint angles over the noisy shots (cf. Fig. 11).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from rpgpe_learner.experiments.grid import Grid, grid_experiment
from rpgpe_learner.experiments.metrics import divergence
from rpgpe_learner.experiments.plots import plot_experiment
from rpgpe_learner.experiments.protocol import Options, RunSpec, variant_overrides

TITLE = "Basketball shot, R-IW-PGPE N=10 L=10 S=10 (cf. paper Fig. 10)"


def plan(
    *, seeds: int, iterations: int, variant: str = "mis", task: str = "basketball", **_: Any
) -> list[RunSpec]:
    """R-IW-PGPE on seeds 0 .. seeds - 1."""
    v = variant_overrides(variant)
    return [
        RunSpec(f"riwpgpe_seed{s}", task, "riwpgpe", s, iterations, dict(v), group="riwpgpe")
        for s in range(seeds)
    ]


def plot(task: str, specs: list[RunSpec], rows: list[dict[str, Any]], png: Path) -> Path:
    return plot_experiment("basketball", TITLE, specs, rows, png)


def basketball_test_shots(
    out: Path, specs: list[RunSpec], shots: int, noise: float
) -> dict[str, Any]:
    """``shots`` test shots with each run's final mean parameters, on the exact simulated
    robot and with torque noise, and a plot of the measured right-arm joint angles over the
    noisy ones (cf. Fig. 11)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from rpgpe_learner.experiments import evaluate

    keys = ("trials", "successes", "success_rate", "mean_return", "distance_m", "torque_noise")
    results: dict[str, Any] = {}
    for s in specs:
        stop = divergence(out, s)
        if stop is not None:  # no final policy to shoot with
            results[s.name] = {"diverged_in_iteration": stop["iteration"]}
            continue
        exact = evaluate.evaluate_run(out / "runs" / s.name, trials=1, save=False)
        noisy = evaluate.evaluate_run(
            out / "runs" / s.name, trials=shots, torque_noise=noise, seed=s.seed, save=True
        )
        results[s.name] = {
            "exact": {k: exact[k] for k in keys},
            "with_noise": {k: noisy[k] for k in keys},
        }
        evaluate.plot_joint_spread(noisy, out / f"trajectories_{s.name}.png")
    return results


def take_test_shots(out: Path, specs: list[RunSpec], options: Options) -> dict[str, Any]:
    return basketball_test_shots(out, specs, options.test_shots, options.test_noise)


GRID = Grid("basketball", plan, plot, after=take_test_shots, after_key="test_shots")
EXPERIMENT = grid_experiment(
    GRID, "the paper's basketball shot and its 50 test shots", tasks=("basketball",)
)
