"""What a batch of trials gives back (:class:`TrialBatch`), and the per-step action
exploration interface (:class:`Explorer`, REINFORCE): the currency between the learners,
the trial backends (in-process and over ROS) and the episode recorder."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass
class TrialBatch:
    """What a batch of trials gave back: one entry per trial (row of ``params``)."""

    returns: FloatArray
    valid: NDArray[np.bool_]
    success: NDArray[np.bool_]
    components: dict[str, FloatArray] = field(default_factory=dict)
    extras: dict[str, FloatArray] = field(default_factory=dict)
    robot_time: float = 0.0  # simulated seconds of this batch (all trials together)


class Explorer(Protocol):
    """Per-step action exploration (REINFORCE): actions from features and mean actions."""

    def act(self, features: FloatArray, mean_action: FloatArray) -> FloatArray: ...
