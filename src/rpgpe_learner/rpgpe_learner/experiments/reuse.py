"""The reuse comparisons (trust, bound, dims, batch): L = 0 against L = 100 at S = 100, the
default's estimator, one column per value of one task parameter (:class:`ReuseComparison`);
each experiment module gives its comparison and its question."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rpgpe_learner.experiments.grid import Grid
from rpgpe_learner.experiments.metrics import ratios
from rpgpe_learner.experiments.plots import plot_columns
from rpgpe_learner.experiments.protocol import RunSpec, variant_overrides


@dataclass(frozen=True)
class ReuseComparison:
    """An experiment that runs L = 0 against L = 100 at S = 100 (the default's estimator),
    one column per value ``x`` of one task parameter; runs are named
    ``{prefix}{x:g}_L{L:03d}_seed{s}`` and grouped as ``{label}{x:g} L={L}``."""

    prefix: str  # run-name prefix
    key: str  # the task parameter the columns set
    label: str  # group-label prefix
    values: tuple[float, ...]  # one column each
    reuses: tuple[int, int]  # the two L
    column: str  # the plot's column title, "{}" standing for the value
    question: str  # the plot's title after "Reuse "
    #: ``key == "joints"``: the joints of a column of ``x`` joints
    joint_sets: dict[int, tuple[str, ...]] = field(default_factory=dict)

    def setting(self, x: float) -> dict[str, Any]:
        """The task parameters of column ``x`` (``joints``: the joints of
        :attr:`joint_sets` for ``x`` joints; ``trials``: N = ``x``)."""
        if self.key == "joints":
            return {"joints": list(self.joint_sets[int(x)])}
        if self.key == "trials":
            return {"trials": int(x)}
        return {self.key: x}

    def iterations(self, x: float, iterations: int) -> int:
        """Iterations of a run of column ``x``: ``iterations`` of 10 trials, or as many
        trials at N = ``x`` for the batch experiment."""
        return iterations * 10 // int(x) if self.key == "trials" else iterations

    def plan(
        self,
        *,
        seeds: int,
        iterations: int,
        variant: str = "mis",
        task: str = "cartpole",
        **_: Any,
    ) -> list[RunSpec]:
        """Per column and L, R-IW-PGPE at S = 100 on seeds 0 .. seeds - 1."""
        v = variant_overrides(variant)
        return [
            RunSpec(
                f"{self.prefix}{x:g}_L{L:03d}_seed{s}",
                task,
                "riwpgpe",
                s,
                self.iterations(x, iterations),
                {**v, "reuse": L, "recursions": 100, **self.setting(x)},
                group=f"{self.label}{x:g} L={L}",
            )
            for x in self.values
            for L in self.reuses
            for s in range(seeds)
        ]  # fmt: skip

    def extras(self, task: str, groups: dict[str, Any]) -> dict[str, Any]:
        """Per column: median trials of L = 0 over those of L = 100."""
        lo, hi = self.reuses
        return {
            "reuse_ratio_L0_over_Lmax": {
                f"{self.label}{x:g}": ratios(
                    groups, f"{self.label}{x:g} L={lo}", f"{self.label}{x:g} L={hi}"
                )
                for x in self.values
            }
        }

    def plot(self, task: str, specs: list[RunSpec], rows: list[dict[str, Any]], png: Path) -> Path:
        """One column per setting, L = 0 against L = 100 in each (the ablation's layout)."""
        columns = [[f"{self.label}{x:g} L={L}" for L in self.reuses] for x in self.values]
        titles = [self.column.format(f"{x:g}") for x in self.values]
        n_seeds = len({s.seed for s in specs})
        title = (
            f"Reuse {self.question} (cart-pole; {n_seeds} seeds each: thin lines; thick: median)"
        )
        return plot_columns(columns, titles, specs, rows, title, png)

    def grid(self, name: str) -> Grid:
        return Grid(name, self.plan, self.plot, extras=self.extras)
