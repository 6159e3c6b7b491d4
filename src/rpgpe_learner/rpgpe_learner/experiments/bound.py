"""``rpgpe reproduce bound``: reuse with a data-driven recursion (docs/investigations/bound.md).

Question: does more stored data let the recursion go further? Protocol: L = 0 and L = 100
at S = 100 with the recursion stopped by the data (``bound_penalty``: P-POIS's bound on the
recursion's path, lambda in :data:`BOUND_PENALTIES`; the default's epsilon and sigma bound
otherwise), on seeds 0 .. seeds - 1.
"""

from __future__ import annotations

from rpgpe_learner.experiments.grid import grid_experiment
from rpgpe_learner.experiments.reuse import ReuseComparison

BOUND_PENALTIES = (0.1, 0.3, 1.0)
BOUND_REUSE = (0, 100)
COMPARISON = ReuseComparison(
    "lam", "bound_penalty", "lambda=", BOUND_PENALTIES, BOUND_REUSE,
    "bound stops the recursion, lambda = {}", "with a data-driven recursion",
)  # fmt: skip
EXPERIMENT = grid_experiment(
    COMPARISON.grid("bound"), "reuse with the recursion stopped by a P-POIS-style bound"
)
