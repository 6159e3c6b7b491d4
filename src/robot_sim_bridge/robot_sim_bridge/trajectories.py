"""Joint trajectories of the basketball task's right arm: the paper's nominal trajectory and
minimum-jerk throws (targets for :meth:`robot_sim_bridge.sim.CBiSim.command`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from robot_sim_bridge.robot_model import BASKETBALL_JOINTS, HOME_POSTURE, FloatArray

BASKETBALL_DURATION = 0.5  # s (250 control steps)
_R_HOME = HOME_POSTURE[8:]
_ELBOW = BASKETBALL_JOINTS.index("r_elbow")


def nominal_basketball_trajectory(t: float) -> tuple[FloatArray, FloatArray]:
    """The paper's "simple nominal trajectory ... that slowly extended" the elbow.

    ``(q_des, qd_des)`` for the 7 right-arm joints (BASKETBALL_JOINTS) at time ``t`` (s): the
    other joints stay at home, the elbow extends by 0.3 rad with a constant 0.6 rad/s over
    0.5 s (then holds). It does not throw the ball.
    """
    q = _R_HOME.copy()
    qd = np.zeros(7)
    rate = 0.6
    tc = min(max(t, 0.0), BASKETBALL_DURATION)
    q[_ELBOW] -= rate * tc
    if 0.0 <= t < BASKETBALL_DURATION:
        qd[_ELBOW] = -rate
    return q, qd


def smooth_step(s: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Minimum-jerk step ``10 s^3 - 15 s^4 + 6 s^5`` on [0, 1] and its derivative d/ds."""
    x = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
    inside = (np.asarray(s) > 0.0) & (np.asarray(s) < 1.0)
    y = x**3 * (10.0 - 15.0 * x + 6.0 * x**2)
    dy = np.where(inside, 30.0 * x**2 * (1.0 - x) ** 2, 0.0)
    return y, dy


def throw_trajectory(
    t: float, delta: ArrayLike, start: ArrayLike, duration: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Right-arm throw: joint j moves from home by ``delta[j]`` (rad) along a minimum-jerk
    step starting at ``start[j]`` and lasting ``duration[j]`` (s). Returns (q_des, qd_des) (7,)."""
    dl = np.asarray(delta, dtype=float)
    t0 = np.asarray(start, dtype=float)
    T = np.asarray(duration, dtype=float)
    y, dy = smooth_step((t - t0) / T)
    return _R_HOME + dl * y, dl * dy / T
