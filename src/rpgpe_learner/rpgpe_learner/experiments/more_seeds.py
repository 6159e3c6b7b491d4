"""``rpgpe reproduce more_seeds``: the cart-pole head-to-head on five more evaluation seeds
(5-9) (docs/investigations/more_seeds.md).

    .venv/bin/rpgpe reproduce more_seeds --out results/more_seeds [--workers 2]

On seeds 0-4 the retuned R-IW-PGPE (epsilon 1, sigma bound 1.1, `rpgpe reproduce
wide_tuning`) reached a successful mean policy in 3 of 5 seeds and the shipped default (0.2,
1.03) in 4, tuned PGPE (epsilon 2) and CMA-ES in 4: too few seeds to tell the settings
apart. This runs the same five arms, with the same run names and settings as `rpgpe
reproduce ablation` (100 iterations, L = 100 / L = 0 at S = 100), on seeds 5-9, which no
tuning used, and prints per-seed results and the medians over all ten seeds (seeds 0-4 read
from ``RESULTS/ablation_cartpole`` and ``RESULTS/wide_tuning``, not run again). It changes
no default.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rpgpe_learner.experiments import ablation
from rpgpe_learner.experiments.engine import engine_options, require_complete, run_all
from rpgpe_learner.experiments.metrics import collect, run_metrics
from rpgpe_learner.experiments.protocol import Options, RunSpec, fixed_experiment
from rpgpe_learner.experiments.tables import arm_table

TASK = "cartpole"
SEEDS = range(5, 10)
DEFAULT = {"learning_rate": 0.2, "max_std_shift": 1.03}
RETUNED = {"learning_rate": 1.0, "max_std_shift": 1.1}
#: arm label -> (run-name prefix, where seeds 0-4 are, chosen settings for ablation.plan)
ARMS: dict[str, tuple[str, str, dict[str, Any]]] = {
    "default R-IW-PGPE, L=100 S=100 (lr 0.2, k 1.03)": (
        "L100_S100_lr0.2_k1.03",
        "ablation",
        DEFAULT,
    ),
    "default, L=0 S=100": ("L000_S100_lr0.2_k1.03", "ablation", DEFAULT),
    "retuned R-IW-PGPE, L=100 S=100 (lr 1, k 1.1)": ("L100_S100_lr1_k1.1", "wide", RETUNED),
    "retuned, L=0 S=100": ("L000_S100_lr1_k1.1", "wide", RETUNED),
    "PGPE tuned (lr 2)": ("pgpe_tuned_lr2", "ablation", DEFAULT),
    "CMA-ES": ("cmaes", "ablation", DEFAULT),
}
#: where the seeds 0-4 of an arm are, under ``--results``
SOURCES = {"ablation": "ablation_cartpole", "wide": "wide_tuning"}


def _experiment(
    options: Options, run: bool, say: Callable[[str], None]
) -> tuple[dict[str, Any], list[str], Callable[[], Path] | None]:
    out = Path(options.out)
    where = {k: Path(options.results) / v for k, v in SOURCES.items()}
    t0 = time.perf_counter()
    specs: dict[str, list[RunSpec]] = {}
    for label, (prefix, _, riw) in ARMS.items():
        tuned = {"pgpe": {"learning_rate": 2.0}, "riwpgpe": riw}
        plan = ablation.plan(seeds=max(SEEDS) + 1, iterations=100, task=TASK, tuned=tuned)
        specs[label] = [s for s in plan if s.name.rsplit("_seed", 1)[0] == prefix]
        assert len(specs[label]) == max(SEEDS) + 1, (label, prefix)
    todo = [s for runs in specs.values() for s in runs if s.seed in SEEDS]
    if run:
        run_all(todo, out, options.workers, t0, **engine_options(options))
    else:
        require_complete(todo, out, "more_seeds")
    doc: dict[str, Any] = {"seeds_run_here": list(SEEDS), "arms": {}}
    per_arm: dict[str, dict[int, dict[str, Any]]] = {}
    for label, runs in specs.items():
        per_seed: dict[int, dict[str, Any]] = {}
        for s in runs:
            d = out if s.seed in SEEDS else where[ARMS[label][1]]
            rows = collect(d, [s])
            per_seed[s.seed] = run_metrics(rows, TASK)
        doc["arms"][label] = {str(k): v for k, v in per_seed.items()}
        per_arm[label] = per_seed
    lines = arm_table(per_arm, "5-9", list(SEEDS))
    doc["wall_seconds_this_invocation"] = round(time.perf_counter() - t0, 1)
    return doc, lines, None


EXPERIMENT = fixed_experiment(
    "more_seeds",
    "the cart-pole head-to-head (default, retuned, tuned PGPE, CMA-ES) on seeds 5-9 too",
    _experiment,
    newline=True,
)
