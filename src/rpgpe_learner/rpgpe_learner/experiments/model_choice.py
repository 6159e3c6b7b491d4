"""``rpgpe reproduce model_choice``: which settings of ``--method model`` become its default
(issue 26; docs/investigations/model.md).

    .venv/bin/rpgpe reproduce model_choice --out results/model_choice [--workers 2]

Question: ``rpgpe reproduce model`` left two findings. Its ablation without uncertainty (one
model instead of the ensemble of 4) reached sustained success in 5 of 5 seeds (the ensemble
3 of those 5), a final success share of 0.90 (0.60) and final policies that succeed in 13-17
of 20 robustness trials (4-11). And some seeds' mean policies flicker between success and
failure at the same high return (seed 4: a return of 413 fails, 410 succeeds), as
R-IW-PGPE's did (docs/investigations/stay.md), with the model predicting success for
policies that then fail. Does one model hold on more seeds, and does a search that asks for
a margin inside the model (the return less ``model_margin_weight`` per rad by which the
pole's worst angle of the success window exceeds ``model_margin``,
``learning.model.search_score``) keep the mean policy successful and make it robust?

Protocol, written before its runs, after seeing ``rpgpe reproduce model`` (so seeds 0-9 gave
the ideas; the choice is made on them, and seeds 10-14, which no run had used, show the
chosen setting out of sample):

- every run as in ``rpgpe reproduce model`` (N = 5, 16 iterations, the model's other
  settings its defaults);
- arms: one model (``model_members`` 1) on seeds 5-14 (seeds 0-4 are ``rpgpe reproduce
  model``'s ablation, read from ``RESULTS/model``); one model with the margin,
  ``model_margin`` 0.15 rad (half the success angle) and ``model_margin_weight`` 1000 per
  rad (an excess of 0.1 rad costs 100, a quarter of a successful return), on seeds 0-14;
  the ensemble (the default until now) on seeds 0-9 is ``rpgpe reproduce model``'s; neither
  margin setting is tuned, they are set here once;
- the choice, on seeds 0-9, among the ensemble, one model, one model with the margin: the
  most seeds with a robust final policy (at least 18 of 20), then the highest mean final
  success share, then the fewest median trials to sustained success. The chosen settings
  become ``--method model``'s defaults; seeds 10-14 report both one-model arms.

Prediction, written before the runs: one model reaches sustained success in at least 8 of
10 seeds with a final success share of at least 0.85; the margin raises the final success
share and the robustness (to at least 18 of 20 in half the seeds or more); the margin's arm
is chosen.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rpgpe_learner.experiments import learned_model
from rpgpe_learner.experiments.engine import require_complete, run_all
from rpgpe_learner.experiments.grid import add_robustness, keep_robustness
from rpgpe_learner.experiments.metrics import collect, summarise
from rpgpe_learner.experiments.protocol import Options, RunSpec, fixed_experiment
from rpgpe_learner.experiments.tables import criteria_table

TASK = "cartpole"
ONE = {**learned_model.PINNED, "model_members": 1}
MARGIN = {**ONE, "model_margin": 0.15, "model_margin_weight": 1000.0}
ENSEMBLE = "model (4 members, every iteration's data)"  # rpgpe reproduce model's arm
ONE_LABEL = "model without uncertainty (1 member)"  # and its ablation's
MARGIN_LABEL = "one model with a success margin (0.15 rad, 1000 per rad)"
CHOICE_SEEDS = range(10)
FRESH_SEEDS = range(10, 15)


def _spec(name: str, seed: int, overrides: dict[str, Any], group: str) -> RunSpec:
    over = {"trials": learned_model.TRIALS, **overrides}
    return RunSpec(f"{name}_seed{seed}", TASK, "model", seed, learned_model.ITERATIONS, over, group)


def specs() -> list[RunSpec]:
    """The runs this experiment makes (one model on seeds 5-14, with the margin on 0-14)."""
    out = [_spec("model_members1", s, ONE, ONE_LABEL) for s in range(5, 10)]
    out += [_spec("margin", s, MARGIN, MARGIN_LABEL) for s in CHOICE_SEEDS]
    out += [_spec("model_members1", s, ONE, f"{ONE_LABEL}, seeds 10-14") for s in FRESH_SEEDS]
    out += [_spec("margin", s, MARGIN, f"{MARGIN_LABEL}, seeds 10-14") for s in FRESH_SEEDS]
    return out


def borrowed() -> list[RunSpec]:
    """``rpgpe reproduce model``'s runs this experiment reads: its ensemble on seeds 0-9,
    one model on seeds 0-4."""
    arms = learned_model.specs()
    return [*arms[ENSEMBLE], *arms[ONE_LABEL]]


def choose_arm(
    groups: dict[str, Any], labels: tuple[str, ...] = (ENSEMBLE, ONE_LABEL, MARGIN_LABEL)
) -> str:
    """The chosen arm among ``labels`` of the seeds 0-9 groups (the protocol's rule)."""

    def key(label: str) -> tuple[float, float, float]:
        g = groups[label]
        sustained = g["median_trials"]["trials_to_sustained_success"]
        return (
            -float(g.get("seeds_robust", 0)),
            -float(g["final_success_share"]["mean"] or 0.0),
            float("inf") if sustained is None else float(sustained),
        )

    return min(labels, key=key)


def gather(
    name: str,
    runs: list[RunSpec],
    old: list[RunSpec],
    source: str,
    options: Options,
    run: bool,
    t0: float,
) -> tuple[list[RunSpec], dict[str, Any]]:
    """The runs of a --method model experiment and its metrics: ``old`` copied in from
    ``RESULTS/source`` (their summary and rho, not run again), ``runs`` run (always
    recorded: the model learns from the bags), the final robustness measured; with
    ``run`` false (``--report``) both read back as they were measured."""
    out = Path(options.out)
    if run:
        for s in old:
            dest = out / "runs" / s.name
            if not dest.exists():
                dest.mkdir(parents=True)
                for f in ("summary.json", "rho.npz"):
                    shutil.copy2(Path(options.results) / source / "runs" / s.name / f, dest / f)
        run_all(runs, out, options.workers, t0, engine=options.engine, address=options.address,
                record=True)  # fmt: skip
    else:
        require_complete(runs + old, out, name)
    every = old + runs
    metrics = summarise(name, TASK, every, collect(out, every), out)
    if run:
        add_robustness(metrics, out, every)
    else:
        keep_robustness(metrics, out)
    return every, metrics


def compare_arms(
    name: str,
    runs: list[RunSpec],
    old: list[RunSpec],
    source: str,
    labels: tuple[str, ...],
    options: Options,
    run: bool,
    say: Callable[[str], None],
) -> tuple[dict[str, Any], list[str], Callable[[], Path] | None]:
    """An experiment of new arms (``runs``) against arms borrowed from ``RESULTS/source``
    (``old``; ``model_starts``, ``model_more_starts``): :func:`gather`, the compute of
    every arm, the choice among ``labels`` by the rule, the criteria, compute and
    prediction-error tables of every arm, and the plot ``<name>.png``."""
    out = Path(options.out)
    t0 = time.perf_counter()
    every, metrics = gather(name, runs, old, source, options, run, t0)
    metrics["compute"] = learned_model.compute(out, every)
    chosen = choose_arm(metrics["groups"], labels)
    metrics["chosen"] = chosen
    say(f"{name}: chosen on seeds 0-9: {chosen}")
    metrics["wall_seconds_this_invocation"] = round(time.perf_counter() - t0, 1)
    arms = {g: [s for s in every if s.group == g] for g in metrics["groups"]}
    lines = [criteria_table(metrics), "", f"Chosen on seeds 0-9: **{chosen}**.", ""]
    lines += [learned_model.compute_table(metrics, arms), ""]
    lines.append(learned_model.error_table(metrics, arms))
    return metrics, lines, lambda: learned_model.plot(out, arms, f"{name}.png")


def _experiment(
    options: Options, run: bool, say: Callable[[str], None]
) -> tuple[dict[str, Any], list[str], Callable[[], Path] | None]:
    out = Path(options.out)
    t0 = time.perf_counter()
    runs, old = specs(), borrowed()
    # rpgpe reproduce model's runs are copied in (their summary and rho), not run again
    every, metrics = gather("model_choice", runs, old, "model", options, run, t0)
    metrics["compute"] = learned_model.compute(out, runs)
    chosen = choose_arm(metrics["groups"])
    metrics["chosen"] = chosen
    say(f"model_choice: chosen on seeds 0-9: {chosen}")
    metrics["wall_seconds_this_invocation"] = round(time.perf_counter() - t0, 1)
    arms = {g: [s for s in every if s.group == g] for g in metrics["groups"]}
    lines = [criteria_table(metrics), "", f"Chosen on seeds 0-9: **{chosen}**.", ""]
    mine = {g: [s for s in runs if s.group == g] for g in dict.fromkeys(s.group for s in runs)}
    lines += [learned_model.compute_table(metrics, mine), ""]
    lines.append(learned_model.error_table(metrics, mine))
    return metrics, lines, lambda: learned_model.plot(out, arms, "model_choice.png")


EXPERIMENT = fixed_experiment(
    "model_choice",
    "which settings of --method model become its default: the ensemble, one model, one model "
    "with a success margin (chosen on seeds 0-9, shown on the fresh seeds 10-14)",
    _experiment,
    newline=True,
)
