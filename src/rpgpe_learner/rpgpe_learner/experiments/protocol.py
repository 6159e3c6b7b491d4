"""What every experiment of ``rpgpe reproduce`` shares, fixed before any run.

An experiment is a list of independent runs (:class:`RunSpec`: task, method, seed,
iterations, overrides), executed by :mod:`rpgpe_learner.experiments.engine`; a run writes its
own ``OUT/runs/<name>/summary.json``, and a run whose summary already holds all its
iterations is skipped, so an interrupted experiment resumes by running the same command
again (a run cut short is run again from its start).

The criteria, registered here before the runs that use them:

- every run evaluates its mean policy (rho's mean, no exploration) once per iteration
  (``evaluate_every``), so the metrics count trials both to a return threshold of the
  iteration's trials (:data:`RETURN_THRESHOLDS`) and to the first mean policy that succeeds
  (:func:`success_definition`);
- tuning runs on :data:`TUNING_SEEDS`, which no evaluation run uses (evaluation seeds are
  ``0 .. seeds - 1``), with one criterion for every tuned method
  (:func:`rpgpe_learner.experiments.metrics.choose`);
- fairness: every method of a comparison uses the same task constants, seeds and budget of
  trials; the PGPE family also shares the learning rate, except where a method's own step
  is tuned on its own grid.

Each experiment module provides one :class:`Experiment`: its question, how it runs and the
tables it prints (``rpgpe reproduce NAME --report`` prints them again from its files).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: seeds of the tuning runs; evaluation runs use seeds 0 .. seeds - 1
TUNING_SEEDS = {"cartpole": (100, 101, 102, 103, 104), "basketball": (100, 101, 102)}
#: mean return of an iteration's trials whose first reach is counted (in trials)
RETURN_THRESHOLDS = {"cartpole": (250.0, 300.0), "basketball": (50.0, 80.0)}
#: epsilon of the paper (both tasks), used with ``variant="paper"``
PAPER_LEARNING_RATE = 0.05
#: Criteria of issue 25 ("the robot must stay learned"), registered here before any of its
#: runs; every table that ranks methods uses them, first success stays a secondary column.
#: Sustained success: the trials the learner had seen when its mean policy began a streak of
#: this many consecutive successful evaluations (one per iteration; the run's final
#: evaluation counts as the next one)
SUSTAINED_ITERATIONS = 5
#: the final success share: the share of this many last evaluations of the mean policy that
#: succeed (``mean_policy_success_last10``)
FINAL_ITERATIONS = 10
#: final robustness: this many trials of the final mean policy, each with torque noise
#: (a fraction of each joint's torque limit) and, on the cart-pole, a perturbed initial
#: state (:data:`ROBUSTNESS_PERTURBATION`), seeded from :data:`ROBUSTNESS_SEED`
ROBUSTNESS_TRIALS = 20
ROBUSTNESS_TORQUE_NOISE = 0.02
#: half-widths of the perturbation (``learning.tasks.Perturbation``): the pole's angle
#: +-0.1 rad and angular velocity +-0.2 rad/s from hanging at rest, each of the 5 arm
#: joints +-0.02 rad from home; the basketball's arm is not displaced (the ball rests in
#: the hand), its robustness is the torque noise
ROBUSTNESS_PERTURBATION = {
    "cartpole": {"pole_angle": 0.1, "pole_velocity": 0.2, "arm": 0.02},
    "basketball": {},
}
#: the robustness trials' seed (torque noise and perturbation); no learning run uses it
ROBUSTNESS_SEED = 25_000
#: a final mean policy counts as robust with at least this many of its trials successful
ROBUSTNESS_PASS = 18
METHOD_LABEL = {
    "reinforce": "REINFORCE",
    "pgpe": "PGPE",
    "iwpgpe": "IW-PGPE",
    "riwpgpe": "R-IW-PGPE (proposed)",
    "cmaes": "CMA-ES",
}
METHOD_COLOUR = {
    "reinforce": "0.5",
    "pgpe": "tab:green",
    "iwpgpe": "tab:blue",
    "riwpgpe": "tab:red",
    "cmaes": "tab:purple",
}


@dataclass(frozen=True)
class RunSpec:
    name: str
    task: str
    method: str
    seed: int
    iterations: int
    overrides: dict[str, Any] = field(default_factory=dict)
    group: str = ""  # the curve this run belongs to (method, or S value)


def threshold_keys(task: str) -> tuple[str, ...]:
    """The metrics' names of the return thresholds of ``task``."""
    return tuple(f"trials_to_return_{t:g}" for t in RETURN_THRESHOLDS[task])


def success_definition(task: str) -> str:
    """What a successful trial of ``task`` is, as the metrics record it."""
    if task == "basketball":
        return "a shot whose tracked crossing of the goal plane is inside the ring radius"
    return "a trial whose pole stays within 0.3 rad of upright over the last 0.5 s"


#: what every experiment's run sets unless its spec sets it: the learner defaults of the
#: time the experiments were registered. ``hold_kl`` became the cart-pole default (0.5 nats)
#: with issue 25's stay experiment; every experiment before it ran without (and stay's own
#: default and peer arms compare against that learner), so their committed results stay what
#: their commands produce. An experiment that measures hold sets ``hold_kl`` itself.
PINNED_OVERRIDES: dict[str, dict[str, Any]] = {"cartpole": {"hold_kl": math.inf}, "basketball": {}}


def pinned(spec_task: str, overrides: dict[str, Any]) -> dict[str, Any]:
    """``overrides`` with :data:`PINNED_OVERRIDES` of ``spec_task`` below them."""
    return {**PINNED_OVERRIDES.get(spec_task, {}), **overrides}


def variant_overrides(variant: str) -> dict[str, Any]:
    """The estimator's overrides of every run: the paper's estimator runs with the paper's
    epsilon, the default with its own."""
    v: dict[str, Any] = {"variant": variant}
    if variant == "paper":
        v["learning_rate"] = PAPER_LEARNING_RATE
    return v


@dataclass(frozen=True)
class Options:
    """What ``rpgpe reproduce`` was asked: where, how many seeds and iterations, where the
    runs execute. ``seeds`` and ``iterations`` are None where the command left them out
    (each experiment then uses its own protocol's)."""

    out: Path
    seeds: int | None = None
    iterations: int | None = None
    workers: int | None = None
    variant: str = "mis"
    task: str | None = None
    tuning_seeds: Sequence[int] | None = None
    engine: str = "local"
    address: str | None = None
    record: bool = False
    test_shots: int = 50
    test_noise: float = 0.02
    #: where the other experiments' results are (experiments that read them, not rerun)
    results: Path = Path("results")


@dataclass(frozen=True)
class Experiment:
    """One experiment of ``rpgpe reproduce``.

    ``run(options)`` runs (or resumes) it and writes its files in ``options.out``, printing
    its tables; it returns its metrics. ``report(options)`` gives the same tables from the
    files of a complete experiment, running and writing nothing. ``tasks``: the tasks it
    can run on, the first the default; ``fixed``: its seeds, iterations and variant are
    those of its protocol (``--seeds``, ``--iterations`` and ``--variant`` are refused).
    """

    name: str
    question: str
    run: Callable[[Options], dict[str, Any]]
    report: Callable[[Options], str]
    tasks: tuple[str, ...] = ("cartpole",)
    fixed: bool = False


#: ``compute(options, run, say)``: an experiment of a fixed protocol, from its runs (``run``:
#: run what is missing first, else only read): its metrics document, its table lines, and
#: None or a function that draws its figure; ``say`` receives what it tells along the way
Compute = Callable[
    [Options, bool, Callable[[str], None]],
    tuple[dict[str, Any], list[str], Callable[[], Path] | None],
]


def fixed_experiment(
    name: str, question: str, compute: Compute, *, newline: bool = False
) -> Experiment:
    """The :class:`Experiment` of a fixed protocol: ``run`` prints what ``compute`` says,
    writes ``metrics.json`` (``newline``: with a final newline), draws its figure and
    prints its tables; ``report`` gives what it says and its tables, from its files."""

    def run(options: Options) -> dict[str, Any]:
        doc, lines, draw = compute(options, True, print)
        text = json.dumps(clean(doc), indent=1) + ("\n" if newline else "")
        (Path(options.out) / "metrics.json").write_text(text)
        if draw is not None:
            print(f"{name}: wrote {draw()}")
        print("\n".join(lines))
        return doc

    def report(options: Options) -> str:
        said: list[str] = []
        lines = compute(options, False, said.append)[1]
        return "\n".join([*said, *lines]) + "\n"

    return Experiment(name, question, run, report, fixed=True)


def clean(x: Any) -> Any:
    """A metrics document as JSON takes it (JSON has no infinity, no NaN): infinity as
    ``"inf"``, NaN and -inf as None, recursively."""
    if isinstance(x, dict):
        return {k: clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [clean(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return "inf" if x > 0 else None
    return x
