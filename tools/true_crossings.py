"""Where the final mean policy of basketball runs really sends the ball.

    .venv/bin/python tools/true_crossings.py results/basketball/runs/riwpgpe_seed*

For each run: one shot of its final mean policy (rho.npz) on the exact simulated robot,
in-process; the goal-plane crossing as the stereo tracker of this commit measures it, and
as the simulator's ball crossed it (``true_crossings``), each with its distance from the
goal centre and whether it is within the ring. The runs' own summaries were scored by the
tracker of the commit that ran them.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np


def main(runs: list[str]) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from rpgpe_learner.learning import tasks
    from rpgpe_learner.runtime import backends, loop

    if not runs:
        print("usage: tools/true_crossings.py RUN_DIR...", file=sys.stderr)
        return 2
    task = tasks.make_task("basketball", {})
    means = []
    for r in runs:
        summary = json.loads((Path(r) / "summary.json").read_text())
        if summary["task"] != "basketball":
            print(f"{r}: expected a basketball run, got {summary['task']}", file=sys.stderr)
            return 2
        means.append(loop.load_rho(r)[0])
    backend = backends.BasketballInProcess(task)
    backend.run(0, np.array(means))
    log = backend.last_log
    goal = np.array([0.0, task.goal_y])
    print(
        "| run | tracker: distance from the goal (m) | simulator's ball: distance (m) "
        "| within the ring (tracker / ball) |"
    )
    print("|---|---|---|---|")
    for r, c, t in zip(runs, log["crossings"][:, :2], log["true_crossings"], strict=True):
        dc, dt = float(np.linalg.norm(c - goal)), float(np.linalg.norm(t - goal))
        ring = task.ring_radius
        print(
            f"| {Path(r).name} | {dc:.3f} | {dt:.3f} | "
            f"{'yes' if dc < ring else 'no'} / {'yes' if dt < ring else 'no'} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
