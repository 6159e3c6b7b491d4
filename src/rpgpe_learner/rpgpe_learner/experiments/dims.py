"""``rpgpe reproduce dims``: reuse with fewer policy parameters (docs/investigations/dims.md).

Question: do the importance weights of the stored trials keep more weight in fewer
dimensions, so that reuse pays where it does not at 240? Protocol: L = 0 and L = 100 at
S = 100 with the default's step control, the policy driving 2 of the paper's 5 joints (the PS
Move's pitch comes from the left shoulder pitch and the elbow: d = 2 x 12 x 4 = 96) or all 5
(d = 240), on seeds 0 .. seeds - 1.
"""

from __future__ import annotations

from rpgpe_learner.experiments.grid import grid_experiment
from rpgpe_learner.experiments.reuse import ReuseComparison
from rpgpe_learner.learning.tasks import CARTPOLE_JOINTS

DIMS_JOINTS: dict[int, tuple[str, ...]] = {
    2: ("l_shoulder_pitch", "l_elbow"),
    5: CARTPOLE_JOINTS,
}
DIMS_REUSE = (0, 100)
COMPARISON = ReuseComparison(
    "j", "joints", "joints=", tuple(float(n) for n in DIMS_JOINTS), DIMS_REUSE,
    "{} joints x 48 parameters, S = 100", "with fewer policy parameters",
    joint_sets=DIMS_JOINTS,
)  # fmt: skip
EXPERIMENT = grid_experiment(
    COMPARISON.grid("dims"), "reuse with fewer policy parameters (2 of the 5 joints)"
)
