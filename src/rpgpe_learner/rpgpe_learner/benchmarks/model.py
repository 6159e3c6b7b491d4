"""``rpgpe bench model``: the learner's seconds per iteration of ``--method model`` (issue
26's budget: at most 30 s on this 2-core machine, so that over ROS the robot waits less than
it works). A short run in-process with the defaults and N = 5 (seed 0, a temporary
directory): per iteration the bags' write and read-back, the fit and the search."""

from __future__ import annotations

import statistics
import tempfile

from rpgpe_learner.runtime import loop

#: issue 26: learner computation per iteration at most this (s)
TARGET_S = 30.0


def bench_model(iterations: int = 4) -> int:
    print(f"rpgpe bench model: {iterations} iterations of --method model (N = 5, seed 0)")
    with tempfile.TemporaryDirectory(prefix="rpgpe_bench_model_") as run:
        summary = loop.learn(
            task_name="cartpole",
            method="model",
            iterations=iterations,
            seed=0,
            run_dir=run,
            overrides={"trials": 5},
            progress=None,
        )
    totals = []
    for row in summary["iterations"]:
        d = row["diagnostics"]
        total = d["model_read_s"] + d["model_fit_s"] + d["model_search_s"]
        totals.append(total)
        print(
            f"  iteration {row['iteration'] + 1}: bags {d['model_read_s']:5.2f} s  fit "
            f"{d['model_fit_s']:5.2f} s  search {d['model_search_s']:5.2f} s  total {total:5.2f} s"
        )
    med, worst = statistics.median(totals), max(totals)
    ok = worst <= TARGET_S
    print(
        f"  learner seconds per iteration: median {med:.1f} s, max {worst:.1f} s  target <= "
        f"{TARGET_S:.0f} s: {'MET' if ok else 'NOT MET'}"
    )
    return 0 if ok else 1
