"""``rpgpe reproduce trust``: reuse at the same trust region (docs/investigations/trust.md).

Question: does reuse pay when the step is bounded, so that a better estimate can only change
its direction? Protocol: L = 0 and L = 100 at S = 100 with the same per-tell bound on the
mean's KL (:data:`TRUST_KL` nats), at the default's epsilon and sigma bound, on seeds
0 .. seeds - 1.
"""

from __future__ import annotations

from rpgpe_learner.experiments.grid import grid_experiment
from rpgpe_learner.experiments.reuse import ReuseComparison

TRUST_KL = (0.5, 2.0, 8.0)
TRUST_REUSE = (0, 100)
COMPARISON = ReuseComparison(
    "kl", "max_mean_kl", "KL<=", TRUST_KL, TRUST_REUSE,
    "mean KL per tell <= {} nats, S = 100", "at the same trust region",
)  # fmt: skip
EXPERIMENT = grid_experiment(
    COMPARISON.grid("trust"), "reuse at the same trust region (a KL bound per tell)"
)
