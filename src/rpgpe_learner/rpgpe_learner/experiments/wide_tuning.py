"""``rpgpe reproduce wide_tuning``: R-IW-PGPE tuned with the effort PGPE gets in the cart-pole
ablation, then evaluated (docs/investigations/wide_tuning.md).

    .venv/bin/rpgpe reproduce wide_tuning --out results/wide_tuning [--workers 2]

The ablation (`rpgpe reproduce ablation`) tunes PGPE's learning rate on 7 values but the
default R-IW-PGPE on 2 x 2 settings. This widens R-IW-PGPE's grid to PGPE's learning rates
(0.05 ... 4, and 0.1) x both sigma bounds (1.03, 1.1), on the same tuning seeds (100-104),
with the same criterion (`metrics.choose`: median trials to a successful mean policy,
then to the return thresholds), and evaluates the chosen setting at S = 100 with L = 0 and
L = 100 on the evaluation seeds 0-4, the runs the ablation's tuned PGPE and CMA-ES are
compared with. Run names are the ablation's, so the ablation's own tuning runs (copied from
``RESULTS/ablation_cartpole``) are not run again. It does not change the default
(config/learner_node.yaml): every other experiment of docs/results.md runs the default.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rpgpe_learner.experiments import ablation
from rpgpe_learner.experiments.engine import engine_options, require_complete, run_all
from rpgpe_learner.experiments.metrics import choose, collect, run_metrics
from rpgpe_learner.experiments.protocol import Options, fixed_experiment
from rpgpe_learner.experiments.tables import KEYS, cell

LEARNING_RATES = (0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 4.0)
STD_SHIFTS = (1.03, 1.1)
TASK = "cartpole"


def _experiment(
    options: Options, run: bool, say: Callable[[str], None]
) -> tuple[dict[str, Any], list[str], Callable[[], Path] | None]:
    """Its metrics and table lines (:data:`~rpgpe_learner.experiments.protocol.Compute`)."""
    out = Path(options.out)
    t0 = time.perf_counter()
    if run:
        (out / "runs").mkdir(parents=True, exist_ok=True)
        source = Path(options.results) / "ablation_cartpole"
        for done in sorted((source / "runs").glob("tune_riwpgpe_*")):
            if not (out / "runs" / done.name).exists():  # the same runs: not run again
                shutil.copytree(done, out / "runs" / done.name)
    tuning = [
        s
        for s in ablation.plan(
            seeds=5, iterations=100, task=TASK, riw_tuning=(LEARNING_RATES, STD_SHIFTS)
        )
        if s.method == "riwpgpe"
    ]
    if run:
        run_all(tuning, out, options.workers, t0, **engine_options(options))
    else:
        require_complete(tuning, out, "wide_tuning")
    chosen = choose(out, tuning, TASK)
    tuned = {"pgpe": {"learning_rate": 2.0}, "riwpgpe": chosen["chosen"]}
    evaluation = [
        s
        for s in ablation.plan(seeds=5, iterations=100, task=TASK, tuned=tuned)
        if s.name.startswith(("L000_S100_", "L100_S100_"))
    ]
    if run:
        run_all(evaluation, out, options.workers, t0, **engine_options(options))
    else:
        require_complete(evaluation, out, "wide_tuning")
    rows = collect(out, evaluation)
    groups: dict[str, dict[str, Any]] = {}
    for group in ("L=0 S=100", "L=100 S=100"):
        runs = [s for s in evaluation if s.group == group]
        metrics = [run_metrics([r for r in rows if r["run"] == s.name], TASK) for s in runs]
        groups[group] = {k: [m.get(k) for m in metrics] for k in KEYS}
        groups[group]["ending_successful"] = sum(
            bool(m.get("final_mean_policy_success")) for m in metrics
        )
    doc = {"tuning": chosen, "evaluation": groups, "learning_rates": LEARNING_RATES}
    lines = [f"chosen on seeds {chosen['seeds']}: {chosen['chosen']}", ""]
    names = {KEYS[0]: "return 250", KEYS[1]: "return 300", KEYS[2]: "a successful mean policy"}
    heads = [f"median trials to {names[k]}" for k in KEYS]
    lines.append("| riwpgpe setting | " + " | ".join(heads[::-1]) + " |")
    lines.append("|---" * (len(KEYS) + 1) + "|")
    for label, g in chosen["grid"].items():
        m = g["median_trials"]
        cells = ["never" if m[k] in (None, float("inf")) else f"{m[k]:g}" for k in KEYS[::-1]]
        mark = (
            " (chosen)" if all(f"{k}={v:g}" in label for k, v in tuned["riwpgpe"].items()) else ""
        )
        lines.append(f"| {label}{mark} | " + " | ".join(cells) + " |")
    lines.append(
        "\n| group (evaluation seeds 0-4) | "
        + " | ".join(f"{h} (per seed)" for h in heads)
        + " | ending with a successful mean policy |"
    )
    lines.append("|---" * (len(KEYS) + 2) + "|")
    for group, g in groups.items():
        lines.append(
            f"| {group} | "
            + " | ".join(cell(g[k]) for k in KEYS)
            + f" | {g['ending_successful']} of 5 |"
        )
    return doc, lines, None


EXPERIMENT = fixed_experiment(
    "wide_tuning",
    "R-IW-PGPE tuned with PGPE's effort (14 settings), evaluated at L = 0 and L = 100",
    _experiment,
    newline=True,
)
