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
from typing import Any

import numpy as np

from rpgpe_learner.config import REPOSITORY_ROOT

#: Targets of the issue (2-core machine).
CARTPOLE_RTF_TARGET = 100.0
CARTPOLE_RECORDED_RTF_TARGET = 50.0
BASKETBALL_RTF_TARGET = 10.0


def _iterations(
    task_name: str, repeats: int, record: bool, workers: int = 1
) -> tuple[list[float], list[float]]:
    """Wall and robot seconds of iterations 1..repeats of a real run (``runtime.loop.learn``, no
    mean-policy evaluation, trials on ``workers`` processes), recording every episode or
    none. With recording, bags are written behind the trials (``runtime.bag_writer.BagWriter``); the
    wait for the last iteration's bags after the loop is added to the last iteration, so no
    recording goes uncounted."""
    from rpgpe_learner.runtime import loop

    tmp = Path(tempfile.mkdtemp(prefix="rpgpe-bench-"))
    ends: list[float] = []
    try:
        summary = loop.learn(
            task_name=task_name, method="riwpgpe", iterations=repeats + 1, seed=0,
            run_dir=tmp / "run", overrides={"evaluate_every": 0}, record=record,
            progress=lambda _line: ends.append(time.perf_counter()), workers=workers,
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
        f"  {name:<44s} wall median {statistics.median(walls):6.2f} s  robot "
        f"{statistics.median(robot):5.1f} s  real-time factor median {med:6.1f}x "
        f"(min {min(rtf):.1f}, max {max(rtf):.1f}, n={len(rtf)})"
    )
    ok = True
    if target is not None:
        ok = med >= target
        line += f"  target >= {target:.0f}x: {'MET' if ok else 'NOT MET'}"
    print(line)
    return ok


def cartpole_floor(repeats: int = 5) -> dict[str, float]:
    """What an in-process cart-pole iteration is made of on this machine (median seconds over
    ``repeats``): ``batch``, the 10 trials of the first iteration's search distribution run
    as one batch (``CartPoleInProcess.run``); ``physics``, the part of it spent in the robots'
    MuJoCo steps (``CBiSimBatch.step``, timed inside the same runs); ``tell``, one full
    R-IW-PGPE tell at L = 100, S = 100 (``bench.time_tells``). ``batch - physics`` is the
    per-step Python/NumPy work: policy, reward, cart-pole, PS Move force, commands."""
    from rpgpe_learner.benchmarks.core import time_tells
    from rpgpe_learner.learning import learners, tasks
    from rpgpe_learner.runtime import backends

    task = tasks.make_task("cartpole", {})
    backend = backends.CartPoleInProcess(task)
    params, _ = learners.make_learner("riwpgpe", task, 0).ask()
    sim = backend._sim(params.shape[0])
    spent = [0.0]
    step = sim.step

    def timed_step(nsteps: int = 1) -> None:
        t0 = time.perf_counter()
        step(nsteps)
        spent[0] += time.perf_counter() - t0

    sim.step = timed_step  # on this instance only
    batch, physics = [], []
    try:
        backend.run(0, params)  # warm-up
        for _ in range(repeats):
            spent[0] = 0.0
            t0 = time.perf_counter()
            backend.run(0, params)
            batch.append(time.perf_counter() - t0)
            physics.append(spent[0])
    finally:
        del sim.step  # the class's method again
    tells, _ = time_tells(repeats)
    return {
        "batch": statistics.median(batch),
        "physics": statistics.median(physics),
        "tell": statistics.median(tells),
        "steps": float(task.steps),
        "robot_time": float(params.shape[0] * task.duration),
    }


def _report_floor(f: dict[str, float], target: float) -> None:
    budget = f["robot_time"] / target
    fixed = f["physics"] + f["tell"]
    per_step = (f["batch"] - f["physics"]) / f["steps"]
    left = (budget - fixed) / f["steps"]
    print(
        f"  cart-pole, where an iteration's time goes (1 process, medians): 10 trials "
        f"{f['batch'] * 1e3:.0f} ms, of which the robots' MuJoCo steps "
        f"{f['physics'] * 1e3:.0f} ms; "
        f"one R-IW-PGPE tell {f['tell'] * 1e3:.0f} ms. At {target:.0f}x an iteration may take "
        f"{budget * 1e3:.0f} ms: physics and tell leave {left * 1e6:.0f} us per control step "
        f"for the per-step Python/NumPy work, which takes {per_step * 1e6:.0f} us now"
    )


def bench_inprocess(repeats: int = 5) -> int:
    """Each configuration on one process, and on the CPUs' worth of trial workers that
    ``rpgpe learn`` uses by default (when there is more than one CPU); a target counts as
    met by either (the line says which)."""
    from rpgpe_learner.runtime.workers import default_workers

    os.environ.setdefault("MUJOCO_GL", "egl")
    cpus = default_workers()
    print(
        "bench inprocess: one iteration = 10 trials as one batch (first iteration excluded); "
        f"each on 1 process and on {cpus} trial workers (rpgpe learn's default here)"
    )
    ok = True
    configurations = [
        ("cart-pole, no recording", "cartpole", False, CARTPOLE_RTF_TARGET, repeats),
        ("cart-pole, recording", "cartpole", True, CARTPOLE_RECORDED_RTF_TARGET, repeats),
        ("basketball with stereo rendering", "basketball", False, BASKETBALL_RTF_TARGET, 3),
    ]
    for name, task, record, target, repeats_ in configurations:
        met = False
        for workers in dict.fromkeys((1, cpus)):
            label = f"{name}, {workers} worker{'s' if workers > 1 else ''}"
            met |= _report(label, *_iterations(task, repeats_, record, workers), target)
        ok &= met
        if task == "cartpole" and not record:
            _report_floor(cartpole_floor(repeats), target)
    return 0 if ok else 1


#: a learned shot (a run's final search distribution, learned against the tracker before
#: 02db0cb): the tracker is measured on the search distribution of a run near its end as well
#: as at its start
LEARNED_SHOT = "results/ablation_basketball_biased_tracker/runs/L010_S010_lr0.2_k1.1_seed0/rho.npz"


def tracker_errors(
    cache_static: bool, shots: int = 20, seed: int = 0, rho: Path | None = None
) -> dict[str, Any]:
    """The stereo tracker's crossing of the goal plane against the simulator's ball, on
    ``shots`` basketball shots drawn from the learner's initial search distribution (the
    widest spread of flights: most fall near the robot) or from the (mean, std) in the
    ``rho.npz`` file ``rho``, rendered with or without the static-geom cache
    (``StereoRig``). Returns per-shot errors [m] (NaN: no crossing on one side), the
    crossings, and the wall time of the shots."""
    from rpgpe_learner.learning import learners, tasks
    from rpgpe_learner.runtime import backends, loop

    task = tasks.make_task("basketball", {})
    backend = backends.BasketballInProcess(task, cache_static=cache_static)
    if rho is None:
        mean, std = learners.make_learner("riwpgpe", task, seed).rho()
    else:
        mean, std = loop.load_rho(rho.parent)
    rng = np.random.default_rng([seed, 2026])
    params = mean + std * rng.standard_normal((shots, mean.size))
    found, truth, wall = [], [], 0.0
    for rows in np.array_split(params, max(1, shots // 10)):
        t0 = time.perf_counter()
        backend.run(0, rows)
        wall += time.perf_counter() - t0
        found.append(backend.last_log["crossings"][:, :2])
        truth.append(backend.last_log["true_crossings"])
    c, t = np.concatenate(found), np.concatenate(truth)
    return {"crossings": c, "truth": t, "errors": np.hypot(*(c - t).T), "wall_s": wall}


def bench_tracker(shots: int = 20) -> int:
    """Tracker accuracy on rendered flights, full render and static-geom cache."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    print(f"bench tracker: goal-plane crossing, tracker vs simulator, {shots} shots (seed 0)")
    learned = REPOSITORY_ROOT / LEARNED_SHOT
    sources: dict[str, Path | None] = {"initial distribution": None}
    if learned.is_file():
        sources["learned distribution"] = learned
    else:
        print(f"  ({learned} not found: the learned shots are left out)")
    for label, rho in sources.items():
        runs = {cache: tracker_errors(cache, shots, rho=rho) for cache in (False, True)}
        for cache, r in runs.items():
            e = r["errors"][np.isfinite(r["errors"])] * 100
            d = np.hypot(r["truth"][:, 0], r["truth"][:, 1] - 2.0)  # from the goal
            near = np.isfinite(r["errors"]) & (d < 0.5)
            print(
                f"  {label}, {'static geoms cached' if cache else 'full render':<19s} "
                f"{e.size} of {shots} crossed: error median {np.median(e):.2f} cm, "
                f"max {e.max():.2f} cm; within 0.5 m of the goal ({near.sum()}): "
                + (f"median {np.median(r['errors'][near]) * 100:.2f} cm, max "
                   f"{np.max(r['errors'][near]) * 100:.2f} cm" if near.any() else "none")
                + f"; {r['wall_s']:.1f} s"
            )  # fmt: skip
        moved = np.hypot(*(runs[True]["crossings"] - runs[False]["crossings"]).T)
        moved = moved[np.isfinite(moved)] * 1000
        speedup = runs[False]["wall_s"] / runs[True]["wall_s"]
        print(
            f"  {label}: the two renderers' crossings differ by at most {moved.max():.3f} mm; "
            f"shots {speedup:.2f}x faster with the cache"
        )
    return 0
