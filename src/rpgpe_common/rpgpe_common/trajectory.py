"""The joint-command contract, ROS-free: which ``trajectory_msgs/JointTrajectory`` a robot
driver accepts and how it samples one, as joint_trajectory_controller does (linear
interpolation). sim_node (the simulated CB-i) and tools/standin_driver.py (a stand-in for
the real driver) both execute commands through these functions, so the contract that the
conformance test (tests/test_conformance.py) checks over DDS is one piece of code; a real
driver may use it too (docs/hardware.md).

Messages are duck-typed: a point has ``positions``, ``velocities`` and ``time_from_start``
(``sec``, ``nanosec``), as the ROS message has.
"""

from __future__ import annotations

import bisect
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

NS = 1_000_000_000
#: ns: one control period (500 Hz), the shortest time a jump to a first point may take
CONTROL_PERIOD_NS = 2_000_000

FloatArray = NDArray[np.float64]


def stamp_ns(stamp: Any) -> int:
    """A ``builtin_interfaces/Time`` or ``Duration`` in integer nanoseconds."""
    return int(stamp.sec) * NS + int(stamp.nanosec)


def check_command(
    names: Sequence[str],
    points: Sequence[Any],
    *,
    index: Mapping[str, int],
    lower: FloatArray,
    upper: FloatArray,
    max_velocity: float,
    q_now: FloatArray | None,
    busy: bool = False,
) -> str | None:
    """None if the command is one the driver executes, else what is wrong with it (the
    driver refuses it whole, holds its posture and logs this).

    Args:
        names, points: the message's ``joint_names`` and ``points``.
        index: joint name to its index into ``lower``, ``upper`` and ``q_now``.
        lower, upper: the accepted position range per joint (its tolerance included).
        max_velocity: rad/s; a commanded velocity, or the speed a trajectory implies between
            consecutive points, above it is refused.
        q_now: the present posture (every joint, by ``index``) when the command is a
            trajectory to be executed from it (several points, or one with a
            ``time_from_start`` > 0 in real time): the segment from it to the first point
            counts too, a jump at ``time_from_start`` 0 as one control period. None for a
            set-point (one point, due now).
        busy: a trajectory is being executed that this command may not replace (lockstep).
    """
    names = list(names)
    unknown = [n for n in names if n not in index]
    if not names or unknown or len(set(names)) != len(names):
        return f"expected distinct names from {list(index)}, got {names}"
    if not points:
        return "expected at least one trajectory point, got none"
    if busy:
        return "a trajectory is being executed; expected no command until sim/trial_done"
    idx = [index[n] for n in names]
    lo, hi = lower[idx], upper[idx]
    q_start = None if q_now is None else np.asarray(q_now, dtype=float)[idx]
    for i, pt in enumerate(points):
        q, qd = np.asarray(pt.positions), np.asarray(pt.velocities)
        if q.shape != (len(names),) or qd.shape not in ((0,), (len(names),)):
            return (
                f"point {i}: expected {len(names)} positions and 0 or {len(names)} "
                f"velocities, got {q.size} and {qd.size}"
            )
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
            return f"point {i}: expected finite values, got NaN or inf"
        if i and stamp_ns(pt.time_from_start) <= stamp_ns(points[i - 1].time_from_start):
            return f"point {i}: expected time_from_start after the previous point's"
        if np.any(q < lo) or np.any(q > hi):
            bad = [n for n, v, a, b in zip(names, q, lo, hi, strict=True) if not a <= v <= b]
            return f"point {i}: expected positions inside the joint range, got {bad} outside"
        fast = [(n, v) for n, v in zip(names, qd, strict=False) if abs(v) > max_velocity]
        if i or q_start is not None:  # the speed a trajectory implies counts too
            if i:
                t_prev = stamp_ns(points[i - 1].time_from_start)
                q_prev = np.asarray(points[i - 1].positions)
                dt = (stamp_ns(pt.time_from_start) - t_prev) / NS
            else:  # from the posture: a jump at 0 counts as one control period
                assert q_start is not None
                q_prev = q_start
                dt = max(stamp_ns(pt.time_from_start), CONTROL_PERIOD_NS) / NS
            implied = np.abs(q - q_prev) / dt
            fast += [(n, v) for n, v in zip(names, implied, strict=True) if v > max_velocity]
        if fast:
            n, v = fast[0]
            return (
                f"point {i}: expected joint speeds within ros.max_velocity = "
                f"{max_velocity:g} rad/s, got {abs(v):.3g} rad/s on {n}"
            )
    return None


def sample(
    points: Sequence[Any], tfs: Sequence[int], q0: FloatArray, tau_ns: int
) -> tuple[Any, Any]:
    """Targets ``(positions, velocities or None)`` of a trajectory ``tau_ns`` after its
    start, as joint_trajectory_controller samples it (linear here): a point's own positions
    and velocities at its ``time_from_start`` (``tfs``, ns); between points, positions
    interpolated linearly and velocities linearly if both points give them, else the
    segment's constant velocity; before the first point, from ``q0`` (the commanded joints'
    positions at reception, at rest). ``tau_ns`` at most the last point's time."""
    j = bisect.bisect_right(tfs, tau_ns) - 1
    if j >= 0 and tfs[j] == tau_ns:
        return points[j].positions, points[j].velocities or None
    if j < 0:
        qa, va, ta = q0, np.zeros(len(q0)), 0
    else:
        qa, va, ta = np.asarray(points[j].positions), points[j].velocities, tfs[j]
    b = points[j + 1]
    qb, vb, tb = np.asarray(b.positions), b.velocities, tfs[j + 1]
    s = (tau_ns - ta) / (tb - ta)
    q = qa + s * (qb - qa)
    if len(va) and len(vb):
        qd = np.asarray(va) + s * (np.asarray(vb) - np.asarray(va))
    else:
        qd = (qb - qa) / ((tb - ta) / NS)
    return q, qd
