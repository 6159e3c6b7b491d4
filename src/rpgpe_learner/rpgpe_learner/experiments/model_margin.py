"""``rpgpe reproduce model_margin``: the learned model's search with a success margin (issue
26; docs/investigations/model.md).

    .venv/bin/rpgpe reproduce model_margin --out results/model_margin [--workers 2]

Question: in ``rpgpe reproduce model`` some seeds' mean policies flicker between success and
failure at the same high return (seed 4: a return of 413 fails, 410 succeeds), as R-IW-PGPE's
did (docs/investigations/stay.md: the return hardly tells a swing-up that holds from one that
does not), and the model predicted success for policies that then failed on the robot. Does
a search that asks for a margin inside the model, the return less ``model_margin_weight``
per rad by which the pole's worst angle of the success window exceeds ``model_margin``
(``learning.model.search_score``), keep the mean policy successful?

Protocol, written before its runs, after seeing seeds 0-7 of ``rpgpe reproduce model`` (the
idea came from seeds 1 and 4 there; the comparison is paired on the same seeds 0-9, so it is
not independent of them):

- every run as in ``rpgpe reproduce model`` (N = 5, 16 iterations, the model's defaults),
  with ``model_margin`` 0.15 rad (half the success angle) and ``model_margin_weight`` 1000
  per rad (an excess of 0.1 rad costs 100, about a quarter of a successful return); neither
  is tuned, they are set here once;
- evaluation seeds 0-9; the arm without the margin is ``rpgpe reproduce model``'s, read from
  ``RESULTS/model``, not run again; and, independent of what gave the idea, both arms on
  seeds 10-14, which no run had used;
- the criteria of :mod:`~rpgpe_learner.experiments.protocol`;
- the margin becomes ``--method model``'s default if, on seeds 10-14 and on seeds 0-9 alike,
  it reaches sustained success in at least as many seeds as the arm without it and a higher
  mean final success share.

Prediction, written before the runs: with the margin the final success share rises above
0.9 and sustained success is reached in at least 9 of 10 seeds; final robustness rises but
stays below 18 of 20 in most seeds (nothing in it trains for perturbed starts or noise). It
changes no default unless it meets issue 26's targets where the arm without it does not.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rpgpe_learner.experiments import learned_model
from rpgpe_learner.experiments.engine import require_complete, run_all
from rpgpe_learner.experiments.grid import add_robustness
from rpgpe_learner.experiments.metrics import collect, summarise
from rpgpe_learner.experiments.protocol import Options, RunSpec, fixed_experiment
from rpgpe_learner.experiments.tables import criteria_table

TASK = "cartpole"
MARGIN = {"model_margin": 0.15, "model_margin_weight": 1000.0}
LABEL = "model with a success margin (0.15 rad, 1000 per rad)"
BASE = next(iter(learned_model.ARMS))  # the model's arm of rpgpe reproduce model
FRESH_SEEDS = range(10, 15)
FRESH = {LABEL: f"{LABEL}, seeds 10-14", BASE: f"{BASE}, seeds 10-14"}


def specs() -> list[RunSpec]:
    """The margin on seeds 0-9, and both arms on seeds 10-14."""
    it, n = learned_model.ITERATIONS, learned_model.TRIALS
    margin = {"trials": n, **MARGIN}
    out = [RunSpec(f"margin_seed{s}", TASK, "model", s, it, margin, LABEL) for s in
           learned_model.EVAL_SEEDS]  # fmt: skip
    out += [RunSpec(f"margin_seed{s}", TASK, "model", s, it, margin, FRESH[LABEL]) for s in
            FRESH_SEEDS]  # fmt: skip
    out += [RunSpec(f"model_seed{s}", TASK, "model", s, it, {"trials": n}, FRESH[BASE]) for s in
            FRESH_SEEDS]  # fmt: skip
    return out


def _experiment(
    options: Options, run: bool, say: Callable[[str], None]
) -> tuple[dict[str, Any], list[str], Callable[[], Path] | None]:
    out = Path(options.out)
    t0 = time.perf_counter()
    runs = specs()
    if run:  # the model learns from the bags: always recorded
        run_all(runs, out, options.workers, t0, engine=options.engine, address=options.address,
                record=True)  # fmt: skip
    else:
        require_complete(runs, out, "model_margin")
    metrics = summarise("model_margin", TASK, runs, collect(out, runs), out)
    if run:
        add_robustness(metrics, out, runs)
    else:
        saved = json.loads((out / "metrics.json").read_text())
        for label, doc in metrics["groups"].items():
            kept = {p["seed"]: p for p in saved["groups"][label]["seeds"]}
            for p in doc["seeds"]:
                p["final_robustness"] = kept[p["seed"]].get("final_robustness")
            doc["seeds_robust"] = saved["groups"][label].get("seeds_robust", 0)
        metrics["robustness"] = saved["robustness"]
    metrics["compute"] = learned_model.compute(out, runs)
    base = json.loads((Path(options.results) / "model" / "metrics.json").read_text())
    metrics["without_margin"] = {BASE: base["groups"][BASE]}
    metrics["wall_seconds_this_invocation"] = round(time.perf_counter() - t0, 1)
    groups = metrics["groups"]
    both = dict(
        metrics,
        groups={BASE: base["groups"][BASE], LABEL: groups[LABEL], **{
            FRESH[BASE]: groups[FRESH[BASE]], FRESH[LABEL]: groups[FRESH[LABEL]]}},
    )  # fmt: skip
    arms = {g: [s for s in runs if s.group == g] for g in (LABEL, FRESH[BASE], FRESH[LABEL])}
    lines = [criteria_table(both), "", learned_model.compute_table(metrics, arms), ""]
    lines.append(learned_model.error_table(metrics, arms))
    return metrics, lines, lambda: learned_model.plot(out, arms, "model_margin.png")


EXPERIMENT = fixed_experiment(
    "model_margin",
    "the learned model's search with a success margin, against the model without it (seeds "
    "0-9, and both on the fresh seeds 10-14)",
    _experiment,
    newline=True,
)
