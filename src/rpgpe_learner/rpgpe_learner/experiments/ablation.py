"""``rpgpe reproduce ablation``: does reusing old trials make learning faster, and what else?

Question: the reuse window L and the recursions S, each with and without the other, against
tuned PGPE and CMA-ES; on the cart-pole also the default without each of its safeguards and
the paper's estimator (docs/investigations/ablation_cartpole.md, ablation_basketball.md).

Protocol, fixed before the runs: first the tuning runs on :data:`protocol.TUNING_SEEDS
<rpgpe_learner.experiments.protocol.TUNING_SEEDS>` (never evaluated): PGPE's learning rate on
its grid (:data:`PGPE_LEARNING_RATES`), and the default R-IW-PGPE's learning rate and sigma
bound at the largest L and S (:data:`RIW_TUNING`), both chosen by
:func:`~rpgpe_learner.experiments.metrics.choose`; then on the evaluation seeds the L x S grid
(:data:`ABLATION_GRID`) at R-IW-PGPE's chosen step control, tuned PGPE, CMA-ES, and on the
tasks of :data:`SAFEGUARD_ABLATION_TASKS` the safeguards removed and the paper's estimator.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rpgpe_learner.experiments.engine import engine_options, run_all
from rpgpe_learner.experiments.grid import Grid, grid_experiment
from rpgpe_learner.experiments.metrics import choose, ratios
from rpgpe_learner.experiments.plots import plot_columns
from rpgpe_learner.experiments.protocol import (
    PAPER_LEARNING_RATE,
    TUNING_SEEDS,
    Options,
    RunSpec,
    variant_overrides,
)

#: the ablation's grid of reuse windows L and recursions S, per task
ABLATION_GRID = {
    "cartpole": ((0, 10, 100), (0, 10, 100)),
    # a basketball trial renders stereo pairs for the tracker (about 1 s per trial on the
    # 2-core machine), so its ablation is the paper's S=10 with and without reuse
    "basketball": ((0, 10), (10,)),
}
#: the ablation's tuning grids, run on seeds that are never evaluation seeds (those are
#: 0 .. seeds-1): PGPE's learning rate, and the default R-IW-PGPE's learning rate and sigma
#: bound (at the largest L and S); the same seeds and criterion for both (:func:`choose`)
PGPE_LEARNING_RATES = {
    "cartpole": (0.05, 0.2, 0.5, 1.0, 2.0, 4.0, 8.0),
    "basketball": (0.5, 1.0, 2.0, 4.0),
}
#: R-IW-PGPE's tuning grid per task: learning rates x sigma bounds; the basketball's is the
#: task default alone (not tuned, for budget: PGPE is tuned, the proposed method is not)
RIW_TUNING = {
    "cartpole": ((0.05, 0.2), (1.03, 1.1)),
    "basketball": ((0.2,), (1.1,)),
}
#: tasks whose ablation also removes each safeguard and runs the paper's estimator
SAFEGUARD_ABLATION_TASKS = ("cartpole",)


def plan(
    *,
    seeds: int,
    iterations: int,
    variant: str = "mis",
    task: str = "cartpole",
    tuned: dict[str, dict[str, float]] | None = None,
    tuning_seeds: Sequence[int] | None = None,
    riw_tuning: tuple[tuple[float, ...], tuple[float, ...]] | None = None,
) -> list[RunSpec]:
    """The ablation's runs. Without ``tuned`` these are the tuning runs (PGPE's and
    R-IW-PGPE's grids on the tuning seeds; ``riw_tuning``: R-IW-PGPE's grid of learning
    rates x sigma bounds, default :data:`RIW_TUNING`); with the chosen settings
    (``{"pgpe": {...}, "riwpgpe": {...}}``), the evaluation runs: the L x S grid at
    R-IW-PGPE's chosen step control, tuned PGPE, CMA-ES, the safeguards removed and the
    paper's estimator."""
    name = task
    v = variant_overrides(variant)
    reuse, recursions = ABLATION_GRID[name]
    full = {"reuse": max(reuse), "recursions": max(recursions)}
    if tuned is None:  # the tuning runs
        t_seeds = TUNING_SEEDS[name] if tuning_seeds is None else tuple(tuning_seeds)
        rates, shifts = RIW_TUNING[name] if riw_tuning is None else riw_tuning
        specs = [
            RunSpec(
                f"tune_pgpe_lr{lr:g}_seed{s}",
                name,
                "pgpe",
                s,
                iterations,
                {**v, "learning_rate": lr},
                group=f"tune pgpe lr={lr:g}",
            )
            for lr in PGPE_LEARNING_RATES[name]
            for s in t_seeds
        ]
        specs += [
            RunSpec(
                f"tune_riwpgpe_lr{lr:g}_k{k:g}_seed{s}",
                name,
                "riwpgpe",
                s,
                iterations,
                {**v, **full, "learning_rate": lr, "max_std_shift": k},
                group=f"tune riwpgpe lr={lr:g} k={k:g}",
            )
            for lr in rates
            for k in shifts
            for s in t_seeds
            if len(rates) * len(shifts) > 1
        ]
        return specs
    riw = tuned["riwpgpe"]
    tag = f"lr{riw['learning_rate']:g}_k{riw['max_std_shift']:g}"
    specs = [
        RunSpec(
            f"L{L:03d}_S{S:03d}_{tag}_seed{s}",
            name,
            "riwpgpe",
            s,
            iterations,
            {**v, **riw, "reuse": L, "recursions": S},
            group=f"L={L} S={S}",
        )
        for L in reuse
        for S in recursions
        for s in range(seeds)
    ]
    lr_p = tuned["pgpe"]["learning_rate"]
    specs += [
        RunSpec(
            f"pgpe_tuned_lr{lr_p:g}_seed{s}",
            name,
            "pgpe",
            s,
            iterations,
            {**v, "learning_rate": lr_p},
            group=f"PGPE tuned (lr={lr_p:g})",
        )
        for s in range(seeds)
    ]
    specs += [
        RunSpec(f"cmaes_seed{s}", name, "cmaes", s, iterations, {}, group="CMA-ES")
        for s in range(seeds)
    ]
    # the default's safeguards, each removed on its own, and the paper's estimator (with its
    # own epsilon), at the largest L and S (1e12 stands for "no bound": JSON has no infinity)
    for label, name_tag, extra in (
        ()
        if name not in SAFEGUARD_ABLATION_TASKS
        else (
            ("default without truncation", f"no_truncation_{tag}", {**riw, "max_weight": 1e12}),
            (
                "default without the sigma bound",
                f"no_sigma_bound_{tag}",
                {**riw, "max_std_shift": 1e12},
            ),
            (
                "paper variant (eq. 4-7)",
                "paper",
                {"variant": "paper", "learning_rate": PAPER_LEARNING_RATE},
            ),
        )
    ):
        specs += [
            RunSpec(
                f"{name_tag}_seed{s}",
                name,
                "riwpgpe",
                s,
                iterations,
                {**v, **full, **extra},
                group=label,
            )
            for s in range(seeds)
        ]
    return specs


def tune(options: Options, task: str, t0: float) -> dict[str, Any]:
    """Run the tuning runs and choose, per tuned method, its setting on the tuning seeds."""
    tune_specs = plan(
        seeds=5 if options.seeds is None else options.seeds,
        iterations=100 if options.iterations is None else options.iterations,
        variant=options.variant,
        task=task,
        tuning_seeds=options.tuning_seeds,
    )
    engine = engine_options(options)
    run_all(tune_specs, Path(options.out), options.workers, t0, **engine)
    tuning = {
        m: choose(Path(options.out), [s for s in tune_specs if s.method == m], task)
        for m in ("pgpe", "riwpgpe")
        if any(s.method == m for s in tune_specs)
    }
    if "riwpgpe" not in tuning:  # one setting: nothing to choose
        (lr,), (k,) = RIW_TUNING[task]
        tuning["riwpgpe"] = {
            "chosen": {"learning_rate": lr, "max_std_shift": k},
            "seeds": [],
            "criterion": "not tuned (one setting)",
            "grid": {},
        }
    return tuning


def extras(task: str, groups: dict[str, Any]) -> dict[str, Any]:
    """Reuse at each S (L = 0 over the largest L), and the peers over the default."""
    reuse, recursions = ABLATION_GRID[task]
    lo, hi = min(reuse), max(reuse)
    metrics: dict[str, Any] = {
        "reuse_ratio_L0_over_Lmax": {
            f"S={S}": ratios(groups, f"L={lo} S={S}", f"L={hi} S={S}") for S in recursions
        }
    }
    best = f"L={hi} S={max(recursions)}"
    metrics["default_group"] = best
    for g in groups:
        if g.startswith("PGPE tuned"):
            metrics["ratio_pgpe_tuned_over_default"] = ratios(groups, g, best)
    metrics["ratio_cmaes_over_default"] = ratios(groups, "CMA-ES", best)
    return metrics


def plot_ablation(task: str, specs: list[RunSpec], rows: list[dict[str, Any]], png: Path) -> Path:
    """One column per number of recursions S (a line per reuse window L) and one for the
    peers; top: the iteration's mean return, bottom: the mean policy's (dots: success).
    Thin lines are seeds, thick ones their median."""
    reuse, recursions = ABLATION_GRID[task]
    groups = list(dict.fromkeys(s.group for s in specs))
    peers = [g for g in groups if not g.startswith("L=")] + [f"L={max(reuse)} S={max(recursions)}"]
    columns = [[f"L={L} S={S}" for L in reuse] for S in recursions] + [peers]
    titles = [f"S = {S}" for S in recursions] + ["peers vs. the default"]
    n_seeds = len([s for s in specs if s.group == groups[0]])
    title = (
        f"Ablation on the {task}: reuse window L x recursions S, and peers "
        f"({n_seeds} seeds each: thin lines; thick: median)"
    )
    return plot_columns(columns, titles, specs, rows, title, png)


GRID = Grid("ablation", plan, plot_ablation, extras=extras, tune=tune)
EXPERIMENT = grid_experiment(
    GRID,
    "the reuse window L x the recursions S, against tuned PGPE and CMA-ES (tuned on their "
    "own seeds)",
    tasks=("cartpole", "basketball"),
)
