"""The metrics of an experiment's runs, from their summaries: one row per iteration
(:func:`collect`), what each run reached and when (:func:`run_metrics`), medians over seeds
per group (:func:`summarise`), ratios of two groups, and the tuning criterion every tuned
method is chosen by (:func:`choose`). A run that never reaches a criterion counts as "more
than the budget" (infinity) in a median."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rpgpe_learner.experiments.protocol import (
    FINAL_ITERATIONS,
    RETURN_THRESHOLDS,
    SUSTAINED_ITERATIONS,
    RunSpec,
    success_definition,
    threshold_keys,
)

#: issue 25's tuning criterion: the mean over the tuning seeds of the final success share
#: (higher is better), then the median trials to sustained success, then to a first
#: successful mean policy, then to return 300. (The first streak alone was not enough: in a
#: pilot on the tuning seeds it favoured a hold_kl of 0.1 under which the mean policy
#: did not stay successful, final share 0.34.)
STAY_CRITERIA = (
    "mean_policy_success_last10",
    "trials_to_sustained_success",
    "trials_to_mean_policy_success",
    "trials_to_return_300",
)
#: metrics of :func:`run_metrics` that :func:`choose` ranks by their mean over the seeds,
#: higher first (a run without the value counts as 0); all others by their median, lower
#: first (a run that never got there counts as infinity)
HIGHER_IS_BETTER = ("mean_policy_success_last10",)


def choose(
    out: Path,
    specs: list[RunSpec],
    task: str,
    tuned_keys: Sequence[str] = ("learning_rate", "max_std_shift"),
    criteria: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Pick the settings of one method's tuning grid (the values of ``tuned_keys`` in the
    specs' overrides; a key a spec leaves out keeps the task's default): the smallest median
    (over the tuning seeds) of trials to the first successful mean policy; ties, and all
    never, broken by trials to the higher return threshold, then the lower (never counts as
    infinity), then by the order of the grid. ``criteria``: other metrics of
    :func:`run_metrics` (trials, lower is better) in their order of precedence, e.g.
    :data:`STAY_CRITERIA`."""
    rows = collect(out, specs)
    configs: dict[tuple[Any, ...], list[RunSpec]] = {}
    for s in specs:
        key = tuple((k, s.overrides[k]) for k in tuned_keys if k in s.overrides)
        configs.setdefault(key, []).append(s)
    said = "median trials to mean-policy success, then to the return thresholds"
    if criteria is None:
        criteria = ("trials_to_mean_policy_success", *threshold_keys(task)[::-1])
    else:
        said = ", then ".join(
            ("the highest mean " if c in HIGHER_IS_BETTER else "median ") + c.replace("_", " ")
            for c in criteria
        )
    grid: dict[str, Any] = {}
    scored = []
    for order, (key, runs) in enumerate(configs.items()):
        m = [run_metrics([r for r in rows if r["run"] == s.name], task) for s in runs]
        score = tuple(
            -float(np.mean([x[k] or 0.0 for x in m])) if k in HIGHER_IS_BETTER
            else median_inf([x[k] for x in m])
            for k in criteria
        )  # fmt: skip
        label = ", ".join(f"{k}={v:g}" for k, v in key) or "defaults"
        grid[label] = {"median_trials": dict(zip(criteria, score, strict=True)), "per_seed": m}
        scored.append((tuple(math.inf if v is None else v for v in score), order, key))
    best = min(scored)[2]
    return {
        "chosen": dict(best),
        "seeds": sorted({s.seed for s in specs}),
        "criterion": said,
        "grid": grid,
    }


def divergence(out: Path, spec: RunSpec) -> dict[str, Any] | None:
    """The ``diverged`` record of a run (``engine.execute``), None for a run that did not."""
    doc = json.loads((out / "runs" / spec.name / "summary.json").read_text())
    stop = doc.get("diverged")
    return dict(stop) if stop is not None else None


def run_times(out: Path, specs: list[RunSpec]) -> dict[str, float]:
    """Total and per-run wall seconds, from each run's summary (its elapsed time)."""
    per = {}
    for s in specs:
        doc = json.loads((out / "runs" / s.name / "summary.json").read_text())
        per[s.name] = round(float(doc.get("elapsed_s") or 0.0), 1)
    return {
        "sum_over_runs": round(sum(per.values()), 1),
        "median_run": float(np.median(list(per.values()))),
    }


def collect(out: Path, specs: Sequence[RunSpec]) -> list[dict[str, Any]]:
    """One row per iteration and run; a last row per run (``iteration`` = iterations + 1,
    no trials) carries the evaluation of the policy the run ended with."""
    rows = []
    for s in specs:
        doc = json.loads((out / "runs" / s.name / "summary.json").read_text())
        its = doc["iterations"][: s.iterations]
        for r in its:
            rows.append(
                {
                    "run": s.name,
                    "group": s.group,
                    "method": s.method,
                    "seed": s.seed,
                    "iteration": r["iteration"] + 1,
                    "trials": r["trials_so_far"],
                    "trials_before": r["trials_so_far"] - r["valid"],
                    "mean_return": r["mean_return"],
                    "max_return": r["max_return"],
                    "success_rate": r["success_rate"],
                    "mean_policy_return": r.get("mean_policy_return"),
                    "mean_policy_success": r.get("mean_policy_success"),
                    "successes": r.get("successes") or [],
                }
            )
        final = doc.get("final_mean_policy")
        if final is not None and its:
            last = its[-1]["trials_so_far"]
            rows.append(
                {
                    "run": s.name,
                    "group": s.group,
                    "method": s.method,
                    "seed": s.seed,
                    "iteration": len(its) + 1,
                    "trials": last,
                    "trials_before": last,
                    "mean_return": None,
                    "max_return": None,
                    "success_rate": None,
                    "mean_policy_return": final["return"],
                    "mean_policy_success": final["success"],
                    "successes": [],
                }
            )
    return rows


def write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def run_metrics(rs: list[dict[str, Any]], task: str) -> dict[str, Any]:
    """What one run reached and when (trials; None: not within the run)."""
    learn = [r for r in rs if r["mean_return"] is not None]
    evals = [r for r in rs if r["mean_policy_success"] is not None]
    out: dict[str, Any] = {}
    for thr, key in zip(RETURN_THRESHOLDS[task], threshold_keys(task), strict=True):
        hit = next((r for r in learn if r["mean_return"] >= thr), None)
        out[key] = int(hit["trials"]) if hit else None
    first = next((r for r in evals if r["mean_policy_success"]), None)
    out["trials_to_mean_policy_success"] = int(first["trials_before"]) if first else None
    ok = [bool(r["mean_policy_success"]) for r in evals]
    k = SUSTAINED_ITERATIONS
    streak = next((i for i in range(len(ok) - k + 1) if all(ok[i : i + k])), None)
    out["trials_to_sustained_success"] = (
        int(evals[streak]["trials_before"]) if streak is not None else None
    )
    trial_success = next((r for r in learn if r["success_rate"] > 0), None)
    out["trials_to_first_successful_trial"] = (
        int(trial_success["trials"]) if trial_success else None
    )
    last = evals[-1] if evals else None
    out["final_mean_policy_success"] = bool(last["mean_policy_success"]) if last else None
    out["final_mean_policy_return"] = last["mean_policy_return"] if last else None
    recent = ok[-FINAL_ITERATIONS:]
    out["mean_policy_success_last10"] = float(np.mean(recent)) if recent else None
    out["final_mean_return_last10"] = (
        float(np.mean([r["mean_return"] for r in learn[-10:]])) if learn else None
    )
    out["successful_trials"] = int(sum(sum(bool(x) for x in r["successes"]) for r in learn))
    return out


def summarise(
    experiment: str,
    task: str,
    specs: list[RunSpec],
    rows: list[dict[str, Any]],
    out: Path,
    extras: Callable[[dict[str, Any]], dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """Per group: per-seed metrics (:func:`run_metrics`) and their medians over seeds
    (a run that never got there counts as "more than the budget", infinity); then what
    ``extras(groups)`` adds (the experiment's own ratios)."""
    groups: dict[str, dict[str, Any]] = {}
    for g in dict.fromkeys(s.group for s in specs):
        runs = [s for s in specs if s.group == g]
        per_seed = []
        diverged = 0
        for s in runs:
            m = run_metrics([r for r in rows if r["run"] == s.name], task)
            per_seed.append({"seed": s.seed, **m})
            stop = divergence(out, s)
            if stop is not None:
                per_seed[-1]["diverged_in_iteration"] = stop["iteration"]
                diverged += 1
        med = {
            k: median_inf([p[k] for p in per_seed])
            for k in (*threshold_keys(task), "trials_to_mean_policy_success")
        }
        med["trials_to_sustained_success"] = median_inf(
            [p["trials_to_sustained_success"] for p in per_seed]
        )
        groups[g] = {
            "seeds": per_seed,
            "median_trials": med,
            "seeds_with_mean_policy_success": sum(
                p["trials_to_mean_policy_success"] is not None for p in per_seed
            ),
            "seeds_ending_with_successful_mean_policy": sum(
                bool(p["final_mean_policy_success"]) for p in per_seed
            ),
            "final_mean_return_last10": mean_std([p["final_mean_return_last10"] for p in per_seed]),
            "seeds_with_sustained_success": sum(
                p["trials_to_sustained_success"] is not None for p in per_seed
            ),
            "final_success_share": mean_std([p["mean_policy_success_last10"] for p in per_seed]),
        }
        if diverged:
            groups[g]["seeds_diverged"] = diverged
    metrics: dict[str, Any] = {
        "experiment": experiment,
        "task": task,
        "groups": groups,
        "success_definition": success_definition(task),
        "return_thresholds": list(RETURN_THRESHOLDS[task]),
        "budget_trials": max(int(r["trials"]) for r in rows),
    }
    if extras is not None:
        metrics.update(extras(groups))
    return metrics


def ratios(groups: dict[str, Any], a: str, b: str) -> dict[str, Any]:
    """Median trials of group ``a`` over those of group ``b``, per criterion (a lower bound
    ``>x`` when ``a`` never got there within the budget)."""
    out: dict[str, Any] = {}
    for k, va in groups[a]["median_trials"].items():
        vb = groups[b]["median_trials"][k]
        if va is None or vb is None or vb <= 0 or not (math.isfinite(va) or math.isfinite(vb)):
            out[k] = None  # neither got there
        elif not math.isfinite(va):
            out[k] = "inf"  # only b got there
        elif not math.isfinite(vb):
            out[k] = "b_never"  # only a got there
        else:
            out[k] = round(va / vb, 3)
    return out


def mean_std(values: list[Any]) -> dict[str, float | None]:
    """Mean and std of the values that are not None (runs that diverged before learning
    have none); None where no value is left."""
    a = np.asarray([v for v in values if v is not None], dtype=float)
    if a.size == 0:
        return {"mean": None, "std": None}
    return {"mean": float(np.mean(a)), "std": float(np.std(a))}


def median_inf(values: list[Any]) -> float | None:
    a = np.array([math.inf if v is None else float(v) for v in values])
    if a.size == 0:
        return None
    return float(np.median(a))
