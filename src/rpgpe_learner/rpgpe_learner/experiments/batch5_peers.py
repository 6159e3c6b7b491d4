"""``rpgpe reproduce batch5_peers``: the peers at N = 5 trials per iteration (cart-pole), for
the note of `rpgpe reproduce batch` (docs/investigations/batch5_peers.md).

    .venv/bin/rpgpe reproduce batch5_peers --out results/batch5_peers [--workers 2]

`rpgpe reproduce batch` found R-IW-PGPE with N = 5 and L = 0 (the default's estimator and
step control, S = 100) the fastest setting of docs/results.md to a successful mean policy on
seeds 0-4, but its peers ran at N = 10. This gives them N = 5 too, tuned alike: PGPE's
learning rate on the ablation's grid and tuning seeds (100-104, :func:`metrics.choose`'s
criterion), then on the evaluation seeds 0-9: tuned PGPE, CMA-ES with population 5, and
R-IW-PGPE at N = 5 with L = 0 and L = 100 (seeds 0-4 of these two read from
``RESULTS/batch``, not run again; the R-IW-PGPE setting is not retuned for N = 5). The same
budget of 1000 trials (200 iterations), thresholds and success criterion as the ablation.
It changes no default.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rpgpe_learner.experiments import ablation, batch
from rpgpe_learner.experiments.engine import engine_options, require_complete, run_all
from rpgpe_learner.experiments.metrics import choose, collect, run_metrics
from rpgpe_learner.experiments.protocol import TUNING_SEEDS, Options, RunSpec, fixed_experiment
from rpgpe_learner.experiments.tables import arm_table

TASK = "cartpole"
N = 5
ITERATIONS = 1000 // N
EVAL_SEEDS = range(10)
BATCH_SEEDS = range(5)  # the seeds `rpgpe reproduce batch --seeds 5` ran


def _spec(name: str, method: str, seed: int, overrides: dict[str, Any], group: str) -> RunSpec:
    return RunSpec(
        f"{name}_seed{seed}", TASK, method, seed, ITERATIONS,
        {"variant": "mis", "trials": N, **overrides}, group=group,
    )  # fmt: skip


def _experiment(
    options: Options, run: bool, say: Callable[[str], None]
) -> tuple[dict[str, Any], list[str], Callable[[], Path] | None]:
    out, source = Path(options.out), Path(options.results) / "batch"
    t0 = time.perf_counter()
    tuning = [
        _spec(f"tune_pgpe_n{N}_lr{lr:g}", "pgpe", s, {"learning_rate": lr}, f"lr={lr:g}")
        for lr in ablation.PGPE_LEARNING_RATES[TASK]
        for s in TUNING_SEEDS[TASK]
    ]
    if run:
        run_all(tuning, out, options.workers, t0, **engine_options(options))
    else:
        require_complete(tuning, out, "batch5_peers")
    chosen = choose(out, tuning, TASK)
    lr = float(chosen["chosen"]["learning_rate"])
    say(f"batch5_peers: PGPE at N = {N}: learning rate {lr:g} chosen on the tuning seeds")
    riw = {"reuse": 0, "recursions": 100}
    arms: dict[str, list[RunSpec]] = {
        f"R-IW-PGPE N={N} L=0 S=100 (default step control)": [
            _spec(f"n{N}_L000", "riwpgpe", s, riw, "riw L0") for s in EVAL_SEEDS
        ],
        f"R-IW-PGPE N={N} L=100 S=100 (default step control)": [
            _spec(f"n{N}_L100", "riwpgpe", s, {**riw, "reuse": 100}, "riw L100") for s in EVAL_SEEDS
        ],
        f"PGPE tuned at N={N} (lr {lr:g})": [
            _spec(f"pgpe_n{N}_lr{lr:g}", "pgpe", s, {"learning_rate": lr}, "pgpe")
            for s in EVAL_SEEDS
        ],
        f"CMA-ES, population {N}": [
            _spec(f"cmaes_n{N}", "cmaes", s, {}, "cmaes") for s in EVAL_SEEDS
        ],
    }
    # the R-IW-PGPE runs of seeds 0-4 are the batch experiment's: the same specification
    for runs in list(arms.values())[:2]:
        for s in runs:
            if s.seed in BATCH_SEEDS:
                ref = batch.COMPARISON.plan(seeds=len(BATCH_SEEDS), iterations=100)
                (same,) = [r for r in ref if r.name == s.name]
                assert same.overrides == s.overrides and same.iterations == s.iterations, s.name
    done = {s.name for runs in list(arms.values())[:2] for s in runs if s.seed in BATCH_SEEDS}
    todo = [s for runs in arms.values() for s in runs if s.name not in done]
    if run:
        run_all(todo, out, options.workers, t0, **engine_options(options))
    else:
        require_complete(todo, out, "batch5_peers")
    doc: dict[str, Any] = {"pgpe_tuning": chosen, "arms": {}}
    per_arm: dict[str, dict[int, dict[str, Any]]] = {}
    for label, runs in arms.items():
        per_seed = {}
        for s in runs:
            d = source if s.name in done else out
            per_seed[s.seed] = run_metrics(collect(d, [s]), TASK)
        doc["arms"][label] = {str(k): v for k, v in per_seed.items()}
        per_arm[label] = per_seed
    lines = arm_table(per_arm, "0-4", list(BATCH_SEEDS))
    doc["wall_seconds_this_invocation"] = round(time.perf_counter() - t0, 1)
    return doc, lines, None


EXPERIMENT = fixed_experiment(
    "batch5_peers",
    "the peers at N = 5 too: PGPE retuned at N = 5, CMA-ES population 5, on seeds 0-9",
    _experiment,
)
