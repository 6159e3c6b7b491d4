"""``rpgpe reproduce batch``: reuse with 5 or 20 trials per iteration
(docs/investigations/batch.md).

Question: do stored trials pay more when each iteration brings fewer new ones? Protocol:
L = 0 and L = 100 at S = 100, the default's step control, N = 5 or 20 trials per iteration
instead of 10, for the same budget of trials (``--iterations`` counts iterations of 10
trials), on seeds 0 .. seeds - 1.
"""

from __future__ import annotations

from rpgpe_learner.experiments.grid import grid_experiment
from rpgpe_learner.experiments.reuse import ReuseComparison

BATCH_TRIALS = (5.0, 20.0)
BATCH_REUSE = (0, 100)
COMPARISON = ReuseComparison(
    "n", "trials", "N=", BATCH_TRIALS, BATCH_REUSE,
    "N = {} trials per iteration, S = 100", "with 5 or 20 trials per iteration",
)  # fmt: skip
EXPERIMENT = grid_experiment(
    COMPARISON.grid("batch"), "reuse with N = 5 or 20 trials per iteration (the same budget)"
)
