"""Real-time factor of in-process iterations: ``rpgpe bench inprocess``.

An iteration is N = 10 trials run as one batch. Robot time is what the trials would take on
the robot: 10 x 2 s for the cart-pole; for the basketball each shot's 0.5 s arm motion plus its
flight until the tracker saw the ball through the goal plane (or the timeout).
"""

from __future__ import annotations

import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

#: Targets of the issue (2-core machine).
CARTPOLE_RTF_TARGET = 100.0
CARTPOLE_RECORDED_RTF_TARGET = 50.0
BASKETBALL_RTF_TARGET = 20.0


def _iterations(task_name: str, repeats: int, record: bool) -> tuple[list[float], list[float]]:
    from rpgpe_learner import runner

    task = runner.make_task(task_name)
    backend = runner.make_backend(task, log=record)
    learner = runner.make_learner("riwpgpe", task, seed=0)
    tmp = Path(tempfile.mkdtemp(prefix="rpgpe-bench-"))
    walls, robot = [], []
    try:
        for it in range(repeats + 1):
            params, explorer = learner.ask()
            mean, std = learner.rho()
            t0 = time.perf_counter()
            batch = backend.run(it, params, explorer)
            if record:
                from rpgpe_learner.episodes import record_batch

                record_batch(tmp, it, task_name, backend, params, mean, std, batch)
            wall = time.perf_counter() - t0
            learner.tell(batch)
            if it > 0:  # the first iteration builds the models and renderers
                walls.append(wall)
                robot.append(batch.robot_time)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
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
