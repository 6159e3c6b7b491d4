"""``rpgpe reproduce fig5``: the paper's Fig. 5, R-IW-PGPE with S recursions in {0 .. 100} on
the cart-pole swing-up (docs/investigations/fig5.md).

Question: do more recursions S mean fewer trials, as the paper's Fig. 5 shows? Protocol:
R-IW-PGPE at every S of :data:`FIG5_S` on seeds 0 .. seeds - 1, the rest of the task as the
default; the criteria of :mod:`rpgpe_learner.experiments.protocol`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rpgpe_learner.experiments.grid import Grid, grid_experiment
from rpgpe_learner.experiments.plots import plot_experiment
from rpgpe_learner.experiments.protocol import RunSpec, variant_overrides

FIG5_S = (0, 1, 2, 3, 4, 5, 10, 15, 20, 30, 40, 60, 80, 100)
TITLE = "Cart-pole swing-up: number of recursions S (cf. paper Fig. 5)"


def plan(
    *, seeds: int, iterations: int, variant: str = "mis", task: str = "cartpole", **_: Any
) -> list[RunSpec]:
    """R-IW-PGPE at each S of :data:`FIG5_S` on seeds 0 .. seeds - 1."""
    v = variant_overrides(variant)
    return [
        RunSpec(
            f"S{S:03d}_seed{s}",
            task,
            "riwpgpe",
            s,
            iterations,
            {**v, "recursions": S},
            group=f"S={S}",
        )
        for S in FIG5_S
        for s in range(seeds)
    ]


def plot(task: str, specs: list[RunSpec], rows: list[dict[str, Any]], png: Path) -> Path:
    return plot_experiment("fig5", TITLE, specs, rows, png)


GRID = Grid("fig5", plan, plot)
EXPERIMENT = grid_experiment(GRID, "the paper's Fig. 5: the number of recursions S")
