"""``rpgpe reproduce NAME``: every experiment behind docs/results.md, from one entry point.

The paper's (``fig4``, ``fig5``, ``basketball``) and the project's investigations (the
``ablation``, the reuse comparisons ``trust``, ``bound``, ``dims``, ``batch``, and
``wide_tuning``, ``more_seeds``, ``batch5_peers``, ``tuned_reuse``, issue 25's ``stay``, and
issue 26's ``model``, ``model_choice`` and ``model_starts``),
one module each, all on
the protocol of :mod:`rpgpe_learner.experiments.protocol`. ``run_experiment`` runs (or
resumes) one and prints its tables; ``report`` prints the tables of a complete one from its
files, running and writing nothing.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rpgpe_learner.experiments import (
    ablation,
    basketball,
    batch,
    batch5_peers,
    bound,
    dims,
    fig4,
    fig5,
    learned_model,
    model_choice,
    model_more_starts,
    model_starts,
    more_seeds,
    stay,
    trust,
    tuned_reuse,
    wide_tuning,
)
from rpgpe_learner.experiments.grid import Grid, task_of
from rpgpe_learner.experiments.protocol import Experiment, Options, RunSpec

#: every experiment, by name, in the order ``rpgpe reproduce --help`` lists them
REGISTRY: dict[str, Experiment] = {
    e.name: e
    for e in (
        fig4.EXPERIMENT,
        fig5.EXPERIMENT,
        basketball.EXPERIMENT,
        ablation.EXPERIMENT,
        trust.EXPERIMENT,
        bound.EXPERIMENT,
        dims.EXPERIMENT,
        batch.EXPERIMENT,
        wide_tuning.EXPERIMENT,
        more_seeds.EXPERIMENT,
        batch5_peers.EXPERIMENT,
        tuned_reuse.EXPERIMENT,
        stay.EXPERIMENT,
        learned_model.EXPERIMENT,
        model_choice.EXPERIMENT,
        model_starts.EXPERIMENT,
        model_more_starts.EXPERIMENT,
    )
}
EXPERIMENTS = tuple(REGISTRY)
#: the experiments of runs in groups, whose runs :func:`plan` gives
GRIDS: dict[str, Grid] = {
    "fig4": fig4.GRID,
    "fig5": fig5.GRID,
    "basketball": basketball.GRID,
    "ablation": ablation.GRID,
    "trust": trust.COMPARISON.grid("trust"),
    "bound": bound.COMPARISON.grid("bound"),
    "dims": dims.COMPARISON.grid("dims"),
    "batch": batch.COMPARISON.grid("batch"),
}


def experiment(name: str) -> Experiment:
    """The experiment called ``name``."""
    if name not in REGISTRY:
        raise ValueError(f"experiment: expected one of {EXPERIMENTS}, got {name!r}")
    return REGISTRY[name]


def plan(
    experiment_name: str,
    *,
    seeds: int,
    iterations: int,
    variant: str = "mis",
    task: str | None = None,
    tuned: dict[str, dict[str, float]] | None = None,
    tuning_seeds: Sequence[int] | None = None,
) -> list[RunSpec]:
    """The runs of a grid experiment (for the ablation without ``tuned``: its tuning runs;
    with the chosen settings, its evaluation runs)."""
    if experiment_name not in GRIDS:
        raise ValueError(f"experiment: expected one of {tuple(GRIDS)}, got {experiment_name!r}")
    exp = REGISTRY[experiment_name]
    on = task_of(Options(out=Path("."), task=task), exp.tasks, experiment_name)
    return GRIDS[experiment_name].plan(
        seeds=seeds,
        iterations=iterations,
        variant=variant,
        task=on,
        tuned=tuned,
        tuning_seeds=tuning_seeds,
    )


def check_options(exp: Experiment, options: Options) -> None:
    """Refuse what an experiment's protocol fixes (``ValueError`` naming it)."""
    if exp.fixed:
        given = [
            flag
            for flag, value in (
                ("--seeds", options.seeds),
                ("--iterations", options.iterations),
                ("--task", options.task),
            )
            if value is not None
        ]
        if options.variant != "mis":
            given.append("--variant")
        if given:
            raise ValueError(
                f"{exp.name}: its seeds, iterations, task and variant are fixed by its "
                f"protocol; got {', '.join(given)}"
            )
    elif options.task is not None and len(exp.tasks) == 1:
        raise ValueError(f"--task: expected only with 'ablation', got {exp.name}")


def run_experiment(
    name: str,
    out: str | Path,
    *,
    seeds: int | None = None,
    iterations: int | None = None,
    workers: int | None = None,
    test_shots: int = 50,
    test_noise: float = 0.02,
    variant: str = "mis",
    task: str | None = None,
    tuning_seeds: Sequence[int] | None = None,
    engine: str = "local",
    address: str | None = None,
    record: bool = False,
    results: str | Path = "results",
) -> dict[str, Any]:
    """Run (or resume) the experiment ``name`` and write its files into ``out``: for a grid
    experiment its CSV, plot and metrics (``tuning_seeds``: the ablation's, default
    :data:`protocol.TUNING_SEEDS <rpgpe_learner.experiments.protocol.TUNING_SEEDS>`;
    ``engine``: "local" process pool or "ray", on the cluster at ``address`` or a local Ray
    instance; ``record``: every episode of the runs it runs recorded to MCAP in their run
    directories, as ``rpgpe learn`` does); ``results``: where the experiments it reads are.
    ``seeds`` and ``iterations`` left out: the experiment's own (a grid: 5 and 100)."""
    exp = experiment(name)
    options = Options(
        out=Path(out),
        seeds=seeds,
        iterations=iterations,
        workers=workers,
        variant=variant,
        task=task,
        tuning_seeds=tuning_seeds,
        engine=engine,
        address=address,
        record=record,
        test_shots=test_shots,
        test_noise=test_noise,
        results=Path(results),
    )
    check_options(exp, options)
    return exp.run(options)


def report(name: str, out: str | Path, *, results: str | Path = "results") -> str:
    """The tables of the complete experiment ``name`` in ``out``, from its files."""
    exp = experiment(name)
    out = Path(out)
    if not out.is_dir():
        raise ValueError(f"{name} --report: expected the experiment's folder at {out}, found none")
    if exp.name in GRIDS and not (out / "metrics.json").is_file():
        raise ValueError(
            f"{name} --report: expected {out / 'metrics.json'} (run the experiment first)"
        )
    return exp.report(Options(out=out, results=Path(results)))
