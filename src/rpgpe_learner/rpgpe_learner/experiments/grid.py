"""The experiments of runs in groups (fig4, fig5, basketball, the ablation, the reuse
comparisons): one flow for all of them, each experiment giving its plan, its plot and its
own ratios (:class:`Grid`).

The flow: tune (the ablation only, on the tuning seeds), run the plan's runs not yet
complete, then write ``OUT/<name>.csv`` (raw per-iteration data), ``OUT/<name>.png`` (per
seed and median over seeds per group) and ``OUT/metrics.json``, and print the tables
(:func:`~rpgpe_learner.experiments.tables.grid_report`).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rpgpe_learner.experiments.engine import engine_options, run_all
from rpgpe_learner.experiments.metrics import collect, run_times, summarise, write_csv
from rpgpe_learner.experiments.protocol import (
    ROBUSTNESS_PASS,
    ROBUSTNESS_PERTURBATION,
    ROBUSTNESS_SEED,
    ROBUSTNESS_TORQUE_NOISE,
    ROBUSTNESS_TRIALS,
    Experiment,
    Options,
    RunSpec,
    clean,
)
from rpgpe_learner.experiments.tables import grid_report

#: ``plan(seeds=, iterations=, variant=, task=, tuned=, tuning_seeds=)``: the runs
Plan = Callable[..., list[RunSpec]]


@dataclass(frozen=True)
class Grid:
    """What an experiment of runs in groups gives the shared flow.

    ``plan``: its runs (with ``tuned``, the ablation's evaluation runs at the chosen
    settings); ``plot(task, specs, rows, png)``: its figure; ``extras(task, groups)``: the
    ratios its metrics add; ``tune(options, task, t0)``: runs its tuning and returns the
    choice per tuned method (the ablation); ``after(out, specs, options)``: what follows
    the runs, stored under ``after_key`` in the metrics (the basketball's test shots).
    """

    name: str
    plan: Plan
    plot: Callable[[str, list[RunSpec], list[dict[str, Any]], Path], Path]
    extras: Callable[[str, dict[str, Any]], dict[str, Any]] | None = None
    tune: Callable[[Options, str, float], dict[str, Any]] | None = None
    after: Callable[[Path, list[RunSpec], Options], dict[str, Any]] | None = None
    after_key: str = ""


def run_grid(grid: Grid, options: Options, task: str) -> dict[str, Any]:
    """Run (or resume) the experiment and write its CSV, plot and metrics into
    ``options.out``; print its tables; return its metrics."""
    out = Path(options.out)
    out.mkdir(parents=True, exist_ok=True)
    seeds = 5 if options.seeds is None else options.seeds
    iterations = 100 if options.iterations is None else options.iterations
    t0 = time.perf_counter()
    print(
        f"rpgpe reproduce {grid.name}: task {task}, variant {options.variant}, {seeds} "
        f"seed(s), {iterations} iterations per run -> {out}",
        flush=True,
    )
    engine = engine_options(options)
    tuning: dict[str, Any] | None = None
    tuned = None
    if grid.tune is not None:
        tuning = grid.tune(options, task, t0)
        tuned = {m: t["chosen"] for m, t in tuning.items()}
        print(f"rpgpe reproduce: chosen on seeds {tuning['pgpe']['seeds']}: {tuned}", flush=True)
    specs = grid.plan(
        seeds=seeds, iterations=iterations, variant=options.variant, task=task, tuned=tuned
    )
    n_workers = run_all(specs, out, options.workers, t0, **engine)
    rows = collect(out, specs)
    write_csv(out / f"{grid.name}.csv", rows)
    extras = None if grid.extras is None else _bind(grid.extras, task)
    metrics = summarise(grid.name, task, specs, rows, out, extras)
    metrics["variant"] = options.variant
    if tuning is not None:
        metrics["tuning"] = tuning
    metrics["wall_seconds_this_invocation"] = round(time.perf_counter() - t0, 1)
    # sum of the run times over all invocations (each run's own wall time, as measured)
    metrics["run_wall_seconds"] = run_times(out, specs)
    metrics["workers"] = n_workers
    metrics["engine"] = options.engine
    metrics["recorded"] = options.record
    if grid.after is not None:
        metrics[grid.after_key] = grid.after(out, specs, options)
    if task in ROBUSTNESS_TASKS:
        add_robustness(metrics, out, specs)
    (out / "metrics.json").write_text(json.dumps(clean(metrics), indent=1))
    png = grid.plot(task, specs, rows, out / f"{grid.name}.png")
    print(f"rpgpe reproduce: {out / f'{grid.name}.csv'}, {png}, {out / 'metrics.json'}")
    print(grid_report(out), end="", flush=True)
    return metrics


#: the tasks whose experiments measure final robustness (the basketball's test shots are its
#: robustness: ``basketball.take_test_shots``)
ROBUSTNESS_TASKS = ("cartpole",)


def keep_robustness(metrics: dict[str, Any], out: Path) -> None:
    """``--report``: the final robustness as measured when the runs ran (``out``'s
    metrics.json), into ``metrics``."""
    saved = json.loads((out / "metrics.json").read_text())
    for label, doc in metrics["groups"].items():
        kept = {p["seed"]: p for p in saved["groups"][label]["seeds"]}
        for p in doc["seeds"]:
            p["final_robustness"] = kept[p["seed"]].get("final_robustness")
        doc["seeds_robust"] = saved["groups"][label].get("seeds_robust", 0)
    metrics["robustness"] = saved["robustness"]


def add_robustness(metrics: dict[str, Any], out: Path, specs: list[RunSpec]) -> None:
    """Final robustness (``protocol.ROBUSTNESS_*``) of every run that did not diverge, into
    its per-seed metrics (``final_robustness``: successful trials of
    ``ROBUSTNESS_TRIALS``), and per group the seeds with at least ``ROBUSTNESS_PASS``."""
    from rpgpe_learner.experiments import evaluate

    print(
        f"rpgpe reproduce: final robustness of {len(specs)} runs ({ROBUSTNESS_TRIALS} trials each)",
        flush=True,
    )
    for group, doc in metrics["groups"].items():
        runs = {s.seed: s for s in specs if s.group == group}
        for entry in doc["seeds"]:
            if "diverged_in_iteration" in entry:
                entry["final_robustness"] = None
                continue
            result = evaluate.robustness(out / "runs" / runs[entry["seed"]].name)
            entry["final_robustness"] = result["successes"]
        done = [e["final_robustness"] for e in doc["seeds"] if e["final_robustness"] is not None]
        doc["seeds_robust"] = sum(n >= ROBUSTNESS_PASS for n in done)
    metrics["robustness"] = {
        "trials": ROBUSTNESS_TRIALS,
        "pass": ROBUSTNESS_PASS,
        "torque_noise": ROBUSTNESS_TORQUE_NOISE,
        "perturbation": ROBUSTNESS_PERTURBATION["cartpole"],
        "seed": ROBUSTNESS_SEED,
    }


def _bind(
    extras: Callable[[str, dict[str, Any]], dict[str, Any]], task: str
) -> Callable[[dict[str, Any]], dict[str, Any]]:
    return lambda groups: extras(task, groups)


def grid_experiment(grid: Grid, question: str, tasks: Sequence[str] = ("cartpole",)) -> Experiment:
    """The :class:`~rpgpe_learner.experiments.protocol.Experiment` of a grid."""

    def run(options: Options) -> dict[str, Any]:
        return run_grid(grid, options, task_of(options, tuple(tasks), grid.name))

    def report(options: Options) -> str:
        return grid_report(Path(options.out))

    return Experiment(grid.name, question, run, report, tasks=tuple(tasks))


def task_of(options: Options, tasks: tuple[str, ...], name: str) -> str:
    """The task an experiment runs on: ``--task`` if it takes one, else its own."""
    if options.task is None:
        return tasks[0]
    if options.task not in tasks:
        raise ValueError(f"--task: expected one of {list(tasks)} for {name}, got {options.task}")
    return options.task
