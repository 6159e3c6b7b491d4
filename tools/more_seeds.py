"""The cart-pole head-to-head of docs/results.md on five more evaluation seeds (5-9).

    .venv/bin/python tools/more_seeds.py [--out results/more_seeds] [--workers 2]

On seeds 0-4 the retuned R-IW-PGPE (epsilon 1, sigma bound 1.1, `tools/wide_tuning.py`)
reached a successful mean policy in 3 of 5 seeds and the shipped default (0.2, 1.03) in 4,
tuned PGPE (epsilon 2) and CMA-ES in 4: too few seeds to tell the settings apart. This runs
the same five arms, with the same run names and settings as `rpgpe reproduce ablation`
(100 iterations, L = 100 / L = 0 at S = 100), on seeds 5-9, which no tuning used, and prints
per-seed results and the medians over all ten seeds (seeds 0-4 read from
``--ablation`` and ``--wide``, not run again). It changes no default.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from rpgpe_learner.experiments import reproduce as R
from wide_tuning import _cell  # its table cell: the median over seeds, then each seed

TASK = "cartpole"
SEEDS = range(5, 10)
KEYS = ("trials_to_return_250", "trials_to_return_300", "trials_to_mean_policy_success")
DEFAULT = {"learning_rate": 0.2, "max_std_shift": 1.03}
RETUNED = {"learning_rate": 1.0, "max_std_shift": 1.1}
#: arm label -> (run-name prefix, where seeds 0-4 are, chosen settings for R.plan)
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


def arm_table(
    per_arm: dict[str, dict[int, dict[str, Any]]], name: str, seeds: list[int]
) -> list[str]:
    """Markdown rows: per arm, the median (and each seed) of ``KEYS`` over ``seeds`` (named
    ``name``) and over all its seeds, and how many seeds reach / end with a successful mean
    policy (``per_arm``: arm label -> seed -> :func:`reproduce._run_metrics`)."""
    head = (
        "| arm | seeds | "
        + " | ".join(f"median trials to {k.replace('trials_to_', '').replace('_', ' ')}"
                     f" (per seed)" for k in KEYS)
        + " | seeds with a successful mean policy | ending with one |"
    )  # fmt: skip
    lines = [head, "|---" * (len(KEYS) + 4) + "|"]
    for label, per_seed in per_arm.items():
        all_seeds = sorted(per_seed)
        for shown, chosen in ((name, seeds), (f"{all_seeds[0]}-{all_seeds[-1]}", all_seeds)):
            ms = [per_seed[k] for k in chosen]
            hit = sum(m["trials_to_mean_policy_success"] is not None for m in ms)
            end = sum(bool(m["final_mean_policy_success"]) for m in ms)
            cells = [_cell([m[k] for m in ms]) for k in KEYS]
            lines.append(
                f"| {label} | {shown} | " + " | ".join(cells) + f" | {hit} of {len(ms)} | "
                f"{end} of {len(ms)} |"
            )
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="results/more_seeds")
    parser.add_argument("--ablation", default="results/ablation_cartpole")
    parser.add_argument("--wide", default="results/wide_tuning")
    parser.add_argument("--workers", type=int, default=None)
    args = parser.parse_args(argv)
    out = Path(args.out)
    where = {"ablation": Path(args.ablation), "wide": Path(args.wide)}
    t0 = time.perf_counter()
    specs: dict[str, list[R.RunSpec]] = {}
    for label, (prefix, _, riw) in ARMS.items():
        tuned = {"pgpe": {"learning_rate": 2.0}, "riwpgpe": riw}
        plan = R.plan("ablation", seeds=max(SEEDS) + 1, iterations=100, task=TASK, tuned=tuned)
        specs[label] = [s for s in plan if s.name.rsplit("_seed", 1)[0] == prefix]
        assert len(specs[label]) == max(SEEDS) + 1, (label, prefix)
    todo = [s for runs in specs.values() for s in runs if s.seed in SEEDS]
    R._run_all(todo, out, args.workers, t0)
    doc: dict[str, Any] = {"seeds_run_here": list(SEEDS), "arms": {}}
    per_arm: dict[str, dict[int, dict[str, Any]]] = {}
    for label, runs in specs.items():
        per_seed: dict[int, dict[str, Any]] = {}
        for s in runs:
            d = out if s.seed in SEEDS else where[ARMS[label][1]]
            rows = R.collect(d, [s])
            per_seed[s.seed] = R._run_metrics(rows, TASK)
        doc["arms"][label] = {str(k): v for k, v in per_seed.items()}
        per_arm[label] = per_seed
    lines = arm_table(per_arm, "5-9", list(SEEDS))
    doc["wall_seconds_this_invocation"] = round(time.perf_counter() - t0, 1)
    (out / "metrics.json").write_text(json.dumps(R._clean(doc), indent=1) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
