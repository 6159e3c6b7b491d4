"""R-IW-PGPE tuned with the effort PGPE gets in the cart-pole ablation, then evaluated.

    .venv/bin/python tools/wide_tuning.py [--out results/wide_tuning] [--workers 2]

The ablation (`rpgpe reproduce ablation`) tunes PGPE's learning rate on 7 values but the
default R-IW-PGPE on 2 x 2 settings. This widens R-IW-PGPE's grid to PGPE's learning rates
(0.05 ... 4, and 0.1) x both sigma bounds (1.03, 1.1), on the same tuning seeds (100-104),
with the same criterion (`reproduce.choose`: median trials to a successful mean policy,
then to the return thresholds), and evaluates the chosen setting at S = 100 with L = 0 and
L = 100 on the evaluation seeds 0-4, the runs the ablation's tuned PGPE and CMA-ES are
compared with. Run names are the ablation's, so the ablation's own tuning runs (copied from
``--ablation``) are not run again. It does not change the default (config/learner_node.yaml):
every other experiment of docs/results.md runs the default.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Any

from rpgpe_learner.experiments import reproduce as R

LEARNING_RATES = (0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 4.0)
STD_SHIFTS = (1.03, 1.1)
TASK = "cartpole"
KEYS = ("trials_to_return_250", "trials_to_return_300", "trials_to_mean_policy_success")


def _cell(values: list[float | None]) -> str:
    median = R._median_inf(values)
    shown = "never" if median is None else f"{median:g}"
    return f"**{shown}** ({', '.join('never' if v is None else f'{v:g}' for v in values)})"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="results/wide_tuning")
    parser.add_argument("--ablation", default="results/ablation_cartpole")
    parser.add_argument("--workers", type=int, default=None)
    args = parser.parse_args(argv)
    out, ablation = Path(args.out), Path(args.ablation)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    for run in sorted((ablation / "runs").glob("tune_riwpgpe_*")):
        if not (out / "runs" / run.name).exists():  # the same runs: not run again
            shutil.copytree(run, out / "runs" / run.name)
    t0 = time.perf_counter()
    R.RIW_TUNING[TASK] = (LEARNING_RATES, STD_SHIFTS)
    tuning = [
        s for s in R.plan("ablation", seeds=5, iterations=100, task=TASK) if s.method == "riwpgpe"
    ]
    R._run_all(tuning, out, args.workers, t0)
    chosen = R.choose(out, tuning, TASK)
    tuned = {"pgpe": {"learning_rate": 2.0}, "riwpgpe": chosen["chosen"]}
    evaluation = [
        s
        for s in R.plan("ablation", seeds=5, iterations=100, task=TASK, tuned=tuned)
        if s.name.startswith(("L000_S100_", "L100_S100_"))
    ]
    R._run_all(evaluation, out, args.workers, t0)
    rows = R.collect(out, evaluation)
    groups: dict[str, dict[str, Any]] = {}
    for group in ("L=0 S=100", "L=100 S=100"):
        runs = [s for s in evaluation if s.group == group]
        metrics = [R._run_metrics([r for r in rows if r["run"] == s.name], TASK) for s in runs]
        groups[group] = {k: [m.get(k) for m in metrics] for k in KEYS}
        groups[group]["ending_successful"] = sum(
            bool(m.get("final_mean_policy_success")) for m in metrics
        )
    doc = {"tuning": chosen, "evaluation": groups, "learning_rates": LEARNING_RATES}
    (out / "metrics.json").write_text(json.dumps(R._clean(doc), indent=1) + "\n")
    print(f"chosen on seeds {chosen['seeds']}: {chosen['chosen']}\n")
    names = {KEYS[0]: "return 250", KEYS[1]: "return 300", KEYS[2]: "a successful mean policy"}
    heads = [f"median trials to {names[k]}" for k in KEYS]
    print("| riwpgpe setting | " + " | ".join(heads[::-1]) + " |")
    print("|---" * (len(KEYS) + 1) + "|")
    for label, g in chosen["grid"].items():
        m = g["median_trials"]
        cells = ["never" if m[k] in (None, float("inf")) else f"{m[k]:g}" for k in KEYS[::-1]]
        mark = (
            " (chosen)" if all(f"{k}={v:g}" in label for k, v in tuned["riwpgpe"].items()) else ""
        )
        print(f"| {label}{mark} | " + " | ".join(cells) + " |")
    print(
        "\n| group (evaluation seeds 0-4) | "
        + " | ".join(f"{h} (per seed)" for h in heads)
        + " | ending with a successful mean policy |"
    )
    print("|---" * (len(KEYS) + 2) + "|")
    for group, g in groups.items():
        print(
            f"| {group} | "
            + " | ".join(_cell(g[k]) for k in KEYS)
            + f" | {g['ending_successful']} of 5 |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
