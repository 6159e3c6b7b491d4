#!/usr/bin/env python3
"""How far a learned model of the basketball goes (issue 26): can the tracker-measured
crossing be predicted from the feedforward policy well enough to search in?

    .venv/bin/python tools/basketball_model_probe.py [--seed 0] [--iterations 20]
        [--out results/basketball_model_probe]

1. Learns the basketball with the default (R-IW-PGPE, N = 10) in-process for
   ``--iterations`` iterations, every shot recorded to its episode bag.
2. From the bags only (the policy's w in the trial record, ``/joint_states``,
   ``/ball/position`` and ``/ball/crossing`` of the tracker), fits three models of the
   crossing (x, y) and predicts each iteration k >= 5 from the shots of iterations < k
   (what a model-based learner would have to do), reporting the held-out RMSE (m) against
   the ring's radius (0.23 m) and the spread of the shots it predicts. ``theta``: ridge
   regression on the 70 policy parameters; ``arm``: on the right arm's measured joint
   positions and velocities at the end of the throw (t = 0.5 s, the arm's "release
   state"; the velocity from the last two positions where the bag has none);
   ``release``: the ball's release state (position and velocity at t = 0.5 s, fitted to
   the tracker's ball positions after it with gravity 9.81 m/s^2) as a ridge map of the
   arm's state, then the ballistic flight to the goal plane.
3. Around the final mean policy, shoots ``--probe`` shots at each of four perturbation
   sizes (per-parameter standard deviations 0.1, 0.3, 0.6, 1.2) and reports the share of dropped shots (crossing nearer than 1 m
   to the robot: the ball fell out of the hand instead of flying), the spread of the
   thrown ones and a linear model's held-out RMSE on three quarters of them.

Prints the tables and writes ``probe.json`` to ``--out``. Ridge penalties: 0.1 per row of
standardised features (fixed before the runs).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

GRAVITY = 9.81
ARM_END = 0.5  # s, the end of the throw (BasketballTask.duration)
RIDGE = 0.1
DROP_Y = 1.0  # m: a crossing nearer than this to the robot is a dropped ball
SCALES = (0.1, 0.3, 0.6, 1.2)
FIRST_PREDICTED = 5
DT = 0.002  # s between joint states


def read_shot(path: Path, joints: list[str]) -> dict[str, Any]:
    from rpgpe_learner.experience.reader import EpisodeReader
    from rpgpe_learner.experience.trial_record import TrialRecord

    q, qd, ball = [], [], []
    crossing = w = None
    with EpisodeReader(path) as reader:
        for topic, _, t_ns, msg in reader.messages():
            if topic == "/joint_states":
                idx = [list(msg.name).index(j) for j in joints]
                q.append([msg.position[i] for i in idx])
                if len(msg.velocity):
                    qd.append([msg.velocity[i] for i in idx])
            elif topic == "/ball/position":
                ball.append((t_ns * 1e-9, msg.point.x, msg.point.y, msg.point.z))
            elif topic == "/ball/crossing":
                crossing = (msg.point.x, msg.point.y)
            elif topic == "/rpgpe/trials":
                w = TrialRecord.from_msg(msg).w
    if crossing is None or w is None or not ball:
        raise ValueError(f"{path}: expected a crossing, a trial record and ball positions")
    # the in-process bags record positions only: the end velocity by the last difference
    arm_qd = qd[-1] if qd else (np.array(q[-1]) - np.array(q[-2])) / DT
    return {
        "w": np.asarray(w), "arm": np.r_[q[-1], arm_qd], "ball": np.array(ball),
        "crossing": np.array(crossing),
    }  # fmt: skip


def release_state(ball: np.ndarray) -> np.ndarray:
    """Position and velocity of the ball at t = 0.5 s, fitted to the tracker's positions
    from then on (x, y linear, z with gravity); the last three if fewer."""
    s = ball[ball[:, 0] >= ARM_END - 1e-9]
    if len(s) < 3:
        s = ball[-3:]
    t = s[:, 0] - ARM_END
    a = np.c_[np.ones_like(t), t]
    px, vx = np.linalg.lstsq(a, s[:, 1], rcond=None)[0]
    py, vy = np.linalg.lstsq(a, s[:, 2], rcond=None)[0]
    pz, vz = np.linalg.lstsq(a, s[:, 3] + 0.5 * GRAVITY * t * t, rcond=None)[0]
    return np.array([px, py, pz, vx, vy, vz])


def ballistic_crossing(r: np.ndarray, height: float) -> np.ndarray:
    """Where a ball of release states ``r`` (..., 6) crosses z = ``height`` going down."""
    px, py, pz, vx, vy, vz = np.moveaxis(r, -1, 0)
    t = (vz + np.sqrt(np.maximum(vz * vz + 2 * GRAVITY * (pz - height), 0.0))) / GRAVITY
    return np.stack([px + vx * t, py + vy * t], axis=-1)


def ridge(x: np.ndarray, y: np.ndarray) -> Any:
    mu, sd = x.mean(0), x.std(0)
    sd[sd < 1e-12] = 1.0
    xs = (x - mu) / sd
    w = np.linalg.solve(xs.T @ xs + RIDGE * len(x) * np.eye(x.shape[1]), xs.T @ (y - y.mean(0)))
    return lambda z: ((z - mu) / sd) @ w + y.mean(0)


def rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=-1))))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seed", type=int, default=0, help="the learning run's seed")
    parser.add_argument("--iterations", type=int, default=20)
    parser.add_argument("--probe", type=int, default=60, help="shots per perturbation size")
    parser.add_argument("--out", type=Path, default=Path("results/basketball_model_probe"))
    args = parser.parse_args()
    if args.iterations <= FIRST_PREDICTED:
        parser.error(f"--iterations: expected more than {FIRST_PREDICTED}, got {args.iterations}")
    from rpgpe_learner.experience.store import episode_path
    from rpgpe_learner.learning.tasks import make_task
    from rpgpe_learner.runtime.backends import inprocess_backend
    from rpgpe_learner.runtime.loop import learn

    task = make_task("basketball")
    joints = list(task.joints)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        print(f"learning: R-IW-PGPE, seed {args.seed}, {args.iterations} iterations", flush=True)
        summary = learn(
            task_name="basketball", method="riwpgpe", iterations=args.iterations,
            seed=args.seed, run_dir=run, progress=None,
        )  # fmt: skip
        n = task.trials
        shots = [
            [read_shot(episode_path(run, k, j), joints) for j in range(n)]
            for k in range(args.iterations)
        ]
        mean = np.load(run / "rho.npz")["mean"]
    flat = [s for it in shots for s in it]
    y = np.array([s["crossing"] for s in flat])
    feats = {
        "theta": np.array([s["w"] for s in flat]),
        "arm": np.array([s["arm"] for s in flat]),
    }
    rel = np.array([release_state(s["ball"]) for s in flat])
    rel_err = np.hypot(*(ballistic_crossing(rel, task.plane_height) - y).T)
    per_it: dict[str, list[float]] = {"theta": [], "arm": [], "release": [], "spread": []}
    for k in range(FIRST_PREDICTED, args.iterations):
        tr, te = slice(0, k * n), slice(k * n, (k + 1) * n)
        for name, x in feats.items():
            per_it[name].append(rmse(ridge(x[tr], y[tr])(x[te]), y[te]))
        r = ridge(feats["arm"][tr], rel[tr])(feats["arm"][te])
        per_it["release"].append(rmse(ballistic_crossing(r, task.plane_height), y[te]))
        per_it["spread"].append(rmse(y[te], y[te].mean(0)))
    mean_returns = [round(float(it["mean_policy_return"]), 2) for it in summary["iterations"]]

    backend = inprocess_backend(task)
    rng = np.random.default_rng([args.seed, 2026])
    probe = []
    for scale in SCALES:
        x = mean + scale * rng.standard_normal((args.probe, mean.size))
        batch = backend.run(0, x)
        c = np.c_[batch.extras["crossing_x"], batch.extras["crossing_y"]]
        thrown = c[:, 1] >= DROP_Y
        xt, ct = x[thrown] - mean, c[thrown]
        m = int(len(xt) * 0.75)
        fit = rmse(ridge(xt[:m], ct[:m])(xt[m:]), ct[m:]) if m >= 2 and len(xt) > m else None
        probe.append(
            {
                "scale": scale,
                "dropped": float(1.0 - thrown.mean()),
                "thrown_spread_m": rmse(ct, ct.mean(0)) if len(ct) else None,
                "thrown_linear_heldout_rmse_m": fit,
                "success": float(batch.success.mean()),
            }
        )
    out = {
        "seed": args.seed,
        "iterations": args.iterations,
        "ring_radius_m": task.ring_radius,
        "mean_policy_return": mean_returns,
        "release_fit_error_m": {
            "median": float(np.median(rel_err)),
            "p90": float(np.percentile(rel_err, 90)),
        },
        "heldout_rmse_m": {k: [round(v, 4) for v in vs] for k, vs in per_it.items()},
        "heldout_rmse_median_m": {k: float(np.median(vs)) for k, vs in per_it.items()},
        "probe": probe,
        "seconds": time.perf_counter() - t0,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "probe.json").write_text(json.dumps(out, indent=1) + "\n")
    print(f"mean policy return per iteration: {mean_returns}")
    print(
        f"tracker release fit -> ballistic crossing vs the tracker's crossing: median "
        f"{out['release_fit_error_m']['median']:.3f} m, 90th percentile "
        f"{out['release_fit_error_m']['p90']:.3f} m"
    )
    print(f"held-out crossing RMSE (m), iterations {FIRST_PREDICTED}-{args.iterations - 1}, "
          f"ring radius {task.ring_radius} m:")  # fmt: skip
    print("| model | median | last 5 iterations |")
    print("|---|---|---|")
    for k in ("theta", "arm", "release", "spread"):
        last = " ".join(f"{v:.2f}" for v in per_it[k][-5:])
        label = {"spread": "the shots' own spread (predict their mean)"}.get(k, k)
        print(f"| {label} | {np.median(per_it[k]):.3f} | {last} |")
    print("around the final mean policy:")
    print("| std per parameter | dropped | thrown spread (m) | linear held-out RMSE (m) |", end="")
    print(" success |")
    print("|---|---|---|---|---|")
    for p in probe:
        spread = "-" if p["thrown_spread_m"] is None else f"{p['thrown_spread_m']:.3f}"
        fit = (
            "-"
            if p["thrown_linear_heldout_rmse_m"] is None
            else (f"{p['thrown_linear_heldout_rmse_m']:.3f}")
        )
        print(f"| {p['scale']} | {p['dropped']:.2f} | {spread} | {fit} | {p['success']:.2f} |")
    print(f"{out['seconds']:.0f} s; {args.out / 'probe.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
