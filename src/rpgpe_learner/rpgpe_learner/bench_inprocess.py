"""Real-time factor of in-process iterations: ``rpgpe bench inprocess``.

An iteration is N = 10 trials run as one batch. Robot time is what the trials would take on
the robot: 10 x 2 s for the cart-pole; for the basketball each shot's 0.5 s arm motion plus its
flight until the tracker saw the ball through the goal plane (or the timeout).
"""

from __future__ import annotations

import itertools
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

#: Targets of the issue (2-core machine).
CARTPOLE_RTF_TARGET = 100.0
CARTPOLE_RECORDED_RTF_TARGET = 50.0
BASKETBALL_RTF_TARGET = 10.0


def _iterations(task_name: str, repeats: int, record: bool) -> tuple[list[float], list[float]]:
    """Wall and robot seconds of iterations 1..repeats of a real run (``runner.learn``, no
    mean-policy evaluation), recording every episode or none. With recording, bags are
    written behind the trials (``runner._BagWriter``); the wait for the last iteration's
    bags after the loop is added to the last iteration, so no recording goes uncounted."""
    from rpgpe_learner import runner

    tmp = Path(tempfile.mkdtemp(prefix="rpgpe-bench-"))
    ends: list[float] = []
    try:
        summary = runner.learn(
            task_name=task_name, method="riwpgpe", iterations=repeats + 1, seed=0,
            run_dir=tmp / "run", overrides={"evaluate_every": 0}, record=record,
            progress=lambda _line: ends.append(time.perf_counter()),
        )  # fmt: skip
        done = time.perf_counter()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    # the first iteration builds the models and renderers: excluded
    walls = [b - a for a, b in itertools.pairwise(ends)]
    walls[-1] += done - ends[-1]
    robot = [float(r["robot_time_s"]) for r in summary["iterations"][1:]]
    return walls, robot


def _report(name: str, walls: list[float], robot: list[float], target: float | None) -> bool:
    rtf = [r / w for r, w in zip(robot, walls, strict=True)]
    med = statistics.median(rtf)
    line = (
        f"  {name:<34s} wall median {statistics.median(walls):6.2f} s  robot "
        f"{statistics.median(robot):5.1f} s  real-time factor median {med:6.1f}x "
        f"(min {min(rtf):.1f}, max {max(rtf):.1f}, n={len(rtf)})"
    )
    ok = True
    if target is not None:
        ok = med >= target
        line += f"  target >= {target:.0f}x: {'MET' if ok else 'NOT MET'}"
    print(line)
    return ok


def bench_inprocess(repeats: int = 5) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    print("bench inprocess: one iteration = 10 trials as one batch (first iteration excluded)")
    ok = _report(
        "cart-pole, no recording", *_iterations("cartpole", repeats, False), CARTPOLE_RTF_TARGET
    )
    ok &= _report(
        "cart-pole, recording every episode",
        *_iterations("cartpole", repeats, True),
        CARTPOLE_RECORDED_RTF_TARGET,
    )
    ok &= _report(
        "basketball with stereo rendering",
        *_iterations("basketball", 3, False),
        BASKETBALL_RTF_TARGET,
    )
    return 0 if ok else 1
