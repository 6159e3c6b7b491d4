"""``rpgpe reproduce fig4|fig5|basketball``: the paper's experiments with the in-process runner.

Each experiment is a list of independent runs (task, method, seed, overrides), executed in
parallel worker processes (one per core by default). A run writes its own
``OUT/runs/<name>/summary.json``; a run whose summary already holds all its iterations is
skipped, so an interrupted experiment resumes by running the same command again (a run cut
short is run again from its start). Outputs per experiment in ``OUT``: ``<exp>.csv`` (raw
per-iteration data), ``<exp>.png`` (mean and std over seeds per method, as the paper's
figures) and ``metrics.json``.

Fairness: every method of a comparison uses the same task constants, learning rate, seeds and
budget of trials; the only differences are the method's own L and S.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import multiprocessing as mp
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

EXPERIMENTS = ("fig4", "fig5", "basketball")
FIG4_METHODS = ("reinforce", "pgpe", "iwpgpe", "riwpgpe")
FIG5_S = (0, 1, 2, 3, 4, 5, 10, 15, 20, 30, 40, 60, 80, 100)
METHOD_LABEL = {
    "reinforce": "REINFORCE",
    "pgpe": "PGPE",
    "iwpgpe": "IW-PGPE",
    "riwpgpe": "R-IW-PGPE (proposed)",
}
METHOD_COLOUR = {"reinforce": "0.5", "pgpe": "tab:green", "iwpgpe": "tab:blue",
                 "riwpgpe": "tab:red"}  # fmt: skip


@dataclass(frozen=True)
class RunSpec:
    name: str
    task: str
    method: str
    seed: int
    iterations: int
    overrides: dict[str, Any] = field(default_factory=dict)
    group: str = ""  # the curve this run belongs to (method, or S value)


def plan(experiment: str, *, seeds: int, iterations: int) -> list[RunSpec]:
    """The runs of an experiment."""
    if experiment == "fig4":
        return [
            RunSpec(f"{m}_seed{s}", "cartpole", m, s, iterations, group=m)
            for m in FIG4_METHODS
            for s in range(seeds)
        ]
    if experiment == "fig5":
        return [
            RunSpec(f"S{S:03d}_seed{s}", "cartpole", "riwpgpe", s, iterations,
                    {"recursions": S}, group=f"S={S}")
            for S in FIG5_S
            for s in range(seeds)
        ]  # fmt: skip
    if experiment == "basketball":
        return [
            RunSpec(f"riwpgpe_seed{s}", "basketball", "riwpgpe", s, iterations, group="riwpgpe")
            for s in range(seeds)
        ]
    raise ValueError(f"experiment: expected one of {EXPERIMENTS}, got {experiment!r}")


def _complete(run_dir: Path, iterations: int) -> bool:
    try:
        doc = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError):
        return False
    return len(doc.get("iterations", [])) >= iterations


def _execute(args: tuple[RunSpec, str]) -> tuple[str, float]:
    """Worker: run one spec (fresh run directory), return (name, wall seconds)."""
    spec, out = args
    os.environ.setdefault("MUJOCO_GL", "egl")
    from rpgpe_learner import runner

    run_dir = Path(out) / "runs" / spec.name
    if run_dir.exists():
        shutil.rmtree(run_dir)
    t0 = time.perf_counter()

    def progress(line: str) -> None:
        it = int(line.split()[1].split("/")[0])
        if it % 10 == 0 or it == spec.iterations:
            print(f"  [{spec.name}] {line}", flush=True)

    runner.learn(
        task_name=spec.task, method=spec.method, iterations=spec.iterations, seed=spec.seed,
        run_dir=run_dir, record=False, overrides=dict(spec.overrides), progress=progress,
    )  # fmt: skip
    return spec.name, time.perf_counter() - t0


def run_experiment(
    experiment: str,
    out: str | Path,
    *,
    seeds: int = 5,
    iterations: int = 100,
    workers: int | None = None,
    test_shots: int = 50,
) -> dict[str, Any]:
    """Run (or resume) an experiment and write its CSV, plot and metrics into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    specs = plan(experiment, seeds=seeds, iterations=iterations)
    todo = [s for s in specs if not _complete(out / "runs" / s.name, s.iterations)]
    n_workers = max(1, min(workers or os.cpu_count() or 1, len(todo) or 1))
    print(f"rpgpe reproduce {experiment}: {len(specs)} runs x {iterations} iterations, "
          f"{len(specs) - len(todo)} already complete, {len(todo)} to run on {n_workers} "
          f"worker(s) -> {out}", flush=True)  # fmt: skip
    t0 = time.perf_counter()
    if todo:
        ctx = mp.get_context("spawn")  # fresh interpreters: no inherited GL/DDS state
        with ctx.Pool(n_workers, maxtasksperchild=1) as pool:
            for k, (name, wall) in enumerate(
                pool.imap_unordered(_execute, [(s, str(out)) for s in todo]), 1
            ):
                print(f"rpgpe reproduce: run {name} done in {wall:.0f} s ({k}/{len(todo)}, "
                      f"elapsed {time.perf_counter() - t0:.0f} s)", flush=True)  # fmt: skip
    rows = collect(out, specs)
    write_csv(out / f"{experiment}.csv", rows)
    metrics = summarise(experiment, specs, rows)
    metrics["wall_seconds_this_invocation"] = round(time.perf_counter() - t0, 1)
    # sum of the run times over all invocations (each run's own wall time, as measured)
    metrics["run_wall_seconds"] = _run_times(out, specs)
    metrics["workers"] = n_workers
    if experiment == "basketball":
        metrics["test_shots"] = basketball_test_shots(out, specs, test_shots)
    (out / "metrics.json").write_text(json.dumps(_clean(metrics), indent=1))
    png = plot_experiment(experiment, specs, rows, out / f"{experiment}.png")
    print(f"rpgpe reproduce: {out / f'{experiment}.csv'}, {png}, {out / 'metrics.json'}")
    return metrics


def _run_times(out: Path, specs: list[RunSpec]) -> dict[str, float]:
    """Total and per-run wall seconds, from each run's summary (its elapsed time)."""
    per = {}
    for s in specs:
        doc = json.loads((out / "runs" / s.name / "summary.json").read_text())
        per[s.name] = round(float(doc.get("elapsed_s") or 0.0), 1)
    return {"sum_over_runs": round(sum(per.values()), 1), "median_run": float(
        np.median(list(per.values())))}  # fmt: skip


def collect(out: Path, specs: list[RunSpec]) -> list[dict[str, Any]]:
    rows = []
    for s in specs:
        doc = json.loads((out / "runs" / s.name / "summary.json").read_text())
        for r in doc["iterations"][: s.iterations]:
            rows.append({
                "run": s.name, "group": s.group, "method": s.method, "seed": s.seed,
                "iteration": r["iteration"] + 1, "trials": r["trials_so_far"],
                "mean_return": r["mean_return"], "max_return": r["max_return"],
                "success_rate": r["success_rate"], "successes": r.get("successes") or [],
            })  # fmt: skip
    return rows


def write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def _first(rows: list[dict[str, Any]], pred: Any) -> dict[str, Any] | None:
    return next((r for r in rows if pred(r)), None)


def summarise(experiment: str, specs: list[RunSpec], rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per group: final return (mean, std over seeds), iterations/trials to first success."""
    groups: dict[str, dict[str, Any]] = {}
    for g in dict.fromkeys(s.group for s in specs):
        per_seed: list[dict[str, Any]] = []
        for s in (s for s in specs if s.group == g):
            rs = [r for r in rows if r["run"] == s.name]
            first = _first(rs, lambda r: r["success_rate"] > 0)
            last10 = [r["mean_return"] for r in rs[-10:]]
            per_seed.append({
                "seed": s.seed,
                "final_mean_return_last10": float(np.mean(last10)),
                "first_success_iteration": first["iteration"] if first else None,
                "first_success_trials": first["trials"] if first else None,
                "final_success_rate_last10": float(np.mean([r["success_rate"] for r in rs[-10:]])),
            })  # fmt: skip
        trials = [p["first_success_trials"] for p in per_seed]
        reached = [t for t in trials if t is not None]
        groups[g] = {
            "seeds": per_seed,
            "final_mean_return_last10": _mean_std(
                [p["final_mean_return_last10"] for p in per_seed]
            ),
            "seeds_with_a_success": len(reached),
            # runs that never succeeded count as "more than the budget" (infinity) in the median
            "median_trials_to_first_success": _median_inf(trials),
            "median_trials_to_mean_return": {
                str(thr): _median_inf(
                    [_trials_to(rows, s.name, thr) for s in specs if s.group == g]
                )
                for thr in RETURN_THRESHOLDS.get(experiment, ())
            },
            "successful_trials_total": round(
                sum(10 * r["success_rate"] for r in rows if r["group"] == g)
            ),
        }
    metrics: dict[str, Any] = {
        "experiment": experiment,
        "groups": groups,
        "success_definition": _success_definition(experiment),
    }
    if experiment == "basketball":
        for grp in groups.values():
            for p_ in grp["seeds"]:
                p_["ten_in_a_row"] = _ten_in_a_row([r for r in rows if r["seed"] == p_["seed"]])
    if experiment == "fig4":
        p, r = (groups[m]["median_trials_to_first_success"] for m in ("pgpe", "riwpgpe"))
        metrics["trials_ratio_pgpe_over_riwpgpe"] = _ratio(p, r)
        budget = max(int(row["trials"]) for row in rows)
        if p is not None and not math.isfinite(p) and r is not None and math.isfinite(r):
            metrics["trials_ratio_pgpe_over_riwpgpe_lower_bound"] = budget / r
        metrics["trials_ratio_to_mean_return"] = {
            thr: _ratio(groups["pgpe"]["median_trials_to_mean_return"][thr],
                        groups["riwpgpe"]["median_trials_to_mean_return"][thr])
            for thr in groups["riwpgpe"]["median_trials_to_mean_return"]
        }  # fmt: skip
    return metrics


def _ten_in_a_row(rs: list[dict[str, Any]]) -> dict[str, Any]:
    """First time 10 consecutive trials succeeded (from per-trial successes when the summary
    has them; else whether the per-iteration counts even allow it)."""
    if all(r.get("successes") for r in rs):
        streak = 0
        for r in rs:
            for k, ok in enumerate(r["successes"]):
                streak = streak + 1 if ok else 0
                if streak >= 10:
                    trials = int(r["trials"]) - len(r["successes"]) + k + 1
                    return {"iteration": r["iteration"], "trials": trials}
        return {"iteration": None, "trials": None}
    counts = [round(10 * r["success_rate"]) for r in rs]
    possible = any(a + b >= 10 for a, b in itertools.pairwise(counts)) or any(
        c >= 10 for c in counts
    )
    return {"iteration": None if not possible else "unknown", "possible": possible,
            "max_successes_in_an_iteration": max(counts, default=0)}  # fmt: skip


#: Returns whose first reach (the iteration's mean return) is counted, in trials.
RETURN_THRESHOLDS = {"fig4": (150, 200, 250), "fig5": (150, 200, 250)}


def _trials_to(rows: list[dict[str, Any]], run: str, threshold: float) -> int | None:
    hit = _first([r for r in rows if r["run"] == run], lambda r: r["mean_return"] >= threshold)
    return int(hit["trials"]) if hit else None


def _ratio(a: float | None, b: float | None) -> float | None:
    if a is None or b is None or not (math.isfinite(a) and math.isfinite(b)) or b <= 0:
        return None
    return a / b


def _success_definition(experiment: str) -> str:
    if experiment == "basketball":
        return "a shot whose tracked crossing of the goal plane is inside the ring radius"
    return "a trial whose pole stays within 0.3 rad of upright over the last 0.5 s"


def _mean_std(values: list[Any]) -> dict[str, float]:
    a = np.asarray(values, dtype=float)
    return {"mean": float(np.mean(a)), "std": float(np.std(a))}


def _median_inf(values: list[Any]) -> float | None:
    a = np.array([math.inf if v is None else float(v) for v in values])
    if a.size == 0:
        return None
    return float(np.median(a))


def _clean(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return "inf" if x > 0 else None
    return x


def plot_experiment(
    experiment: str, specs: list[RunSpec], rows: list[dict[str, Any]], png: Path
) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(7.5, 6), sharex=True,
                                  gridspec_kw={"height_ratios": [3, 1]})  # fmt: skip
    group_names = list(dict.fromkeys(s.group for s in specs))
    cmap = plt.get_cmap("turbo")  # S = 0 blue ... S = 100 red, as the paper
    for k, g in enumerate(group_names):
        runs = [s.name for s in specs if s.group == g]
        curves = [[r["mean_return"] for r in rows if r["run"] == n] for n in runs]
        succ = [[r["success_rate"] for r in rows if r["run"] == n] for n in runs]
        n = min(len(c) for c in curves)
        y = np.array([c[:n] for c in curves], dtype=float)
        sr = 100 * np.array([c[:n] for c in succ], dtype=float)
        x = np.arange(1, n + 1)
        if experiment == "fig5":
            colour: Any = cmap(k / max(1, len(group_names) - 1))
            label = g
        else:
            colour = METHOD_COLOUR.get(g, None)
            label = METHOD_LABEL.get(g, g)
        ax.plot(x, y.mean(0), color=colour, label=label, lw=1.6)
        ax.fill_between(x, y.mean(0) - y.std(0), y.mean(0) + y.std(0), color=colour, alpha=0.15)
        ax2.plot(x, sr.mean(0), color=colour, lw=1.2)
    title = {
        "fig4": "Cart-pole swing-up: methods compared (cf. paper Fig. 4)",
        "fig5": "Cart-pole swing-up: number of recursions S (cf. paper Fig. 5)",
        "basketball": "Basketball shot, R-IW-PGPE N=10 L=10 S=10 (cf. paper Fig. 10)",
    }[experiment]
    ax.set_title(title + f"\nmean and std over {len(specs) // len(group_names)} seeds")
    ax.set_ylabel("mean return of the iteration")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7 if experiment == "fig5" else 9, ncol=2 if experiment == "fig5" else 1,
              loc="lower right")  # fmt: skip
    ax2.set_ylabel("success %")
    ax2.set_xlabel("iteration (10 trials each)")
    ax2.set_ylim(-5, 105)
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


def basketball_test_shots(out: Path, specs: list[RunSpec], shots: int) -> dict[str, Any]:
    """Shots with each run's final mean parameters (and samples of its final p(w|rho)).

    The simulation has no noise, so the shots with the mean parameters are identical: the
    std of their joint trajectories is zero. Shots sampled from the final distribution show
    the spread the learner still explores with.
    """
    os.environ.setdefault("MUJOCO_GL", "egl")
    from rpgpe_learner import runner

    results: dict[str, Any] = {}
    for s in specs:
        mean, std = runner.load_rho(out / "runs" / s.name)
        task = runner.make_task("basketball", dict(s.overrides))
        backend = runner.BasketballInProcess(task, log=True)
        batch = backend.run(0, np.repeat(mean[None], shots, axis=0))
        rng = np.random.default_rng([s.seed, 12345])
        sampled = backend.run(0, mean + std * rng.standard_normal((shots, mean.size)))
        plan_ = backend.last_log["plan"]
        results[s.name] = {
            "mean_parameters": {"successes": int(batch.success.sum()), "shots": shots,
                                "distance_m": _mean_std(list(batch.extras["distance"]))},
            "sampled_from_final_rho": {"successes": int(sampled.success.sum()), "shots": shots,
                                       "distance_m": _mean_std(list(sampled.extras["distance"]))},
        }  # fmt: skip
        _plot_trajectories(out / f"trajectories_{s.name}.png", task, plan_)
    return results


def _plot_trajectories(png: Path, task: Any, plan_: Any) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pos = plan_.positions  # (B, K, 7)
    fig, axes = plt.subplots(7, 1, figsize=(6, 9), sharex=True)
    for j, ax in enumerate(axes):
        m, sd = pos[:, :, j].mean(0), pos[:, :, j].std(0)
        ax.plot(plan_.times, m, color="tab:red")
        ax.fill_between(plan_.times, m - sd, m + sd, color="tab:red", alpha=0.2)
        ax.set_ylabel(task.joints[j].removeprefix("r_") + " (rad)", fontsize=7)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(
        f"desired right-arm joint trajectories, {pos.shape[0]} shots sampled from the final\n"
        "p(w | rho): mean and std (cf. Fig. 11; with the mean parameters the std is 0)",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    plt.close(fig)
