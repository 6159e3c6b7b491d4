"""``rpgpe reproduce fig4``: the paper's Fig. 4, REINFORCE, PGPE, IW-PGPE and R-IW-PGPE on the
cart-pole swing-up (docs/investigations/fig4.md).

Question: does the paper's ordering (R-IW-PGPE > IW-PGPE > PGPE > REINFORCE) hold, with the
default estimator and with the paper's (``--variant paper``)? Protocol: every method with
the same task constants, learning rate, seeds (0 .. seeds - 1) and budget; the criteria of
:mod:`rpgpe_learner.experiments.protocol`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rpgpe_learner.experiments.grid import Grid, grid_experiment
from rpgpe_learner.experiments.metrics import ratios
from rpgpe_learner.experiments.plots import plot_experiment
from rpgpe_learner.experiments.protocol import RunSpec, variant_overrides

FIG4_METHODS = ("reinforce", "pgpe", "iwpgpe", "riwpgpe")
TITLE = "Cart-pole swing-up: methods compared (cf. paper Fig. 4)"


def plan(
    *, seeds: int, iterations: int, variant: str = "mis", task: str = "cartpole", **_: Any
) -> list[RunSpec]:
    """Each method on seeds 0 .. seeds - 1."""
    v = variant_overrides(variant)
    return [
        RunSpec(f"{m}_seed{s}", task, m, s, iterations, dict(v), group=m)
        for m in FIG4_METHODS
        for s in range(seeds)
    ]


def extras(task: str, groups: dict[str, Any]) -> dict[str, Any]:
    return {"ratios_pgpe_over_riwpgpe": ratios(groups, "pgpe", "riwpgpe")}


def plot(task: str, specs: list[RunSpec], rows: list[dict[str, Any]], png: Path) -> Path:
    return plot_experiment("fig4", TITLE, specs, rows, png)


GRID = Grid("fig4", plan, plot, extras=extras)
EXPERIMENT = grid_experiment(GRID, "the paper's Fig. 4: the four methods on the cart-pole")
