"""The experiments' tables (Markdown), printed from their files: every number of the tables
in docs/results.md and docs/investigations/ comes from one of these, nothing is typed in by
hand. :func:`grid_report` gives every table of an experiment of runs in groups (fig4, fig5,
basketball, the ablations, the reuse comparisons) from its ``metrics.json`` and runs."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from rpgpe_learner.experiments.metrics import collect, median_inf, run_metrics
from rpgpe_learner.experiments.protocol import (
    FINAL_ITERATIONS,
    SUSTAINED_ITERATIONS,
    RunSpec,
    threshold_keys,
)

#: the per-seed criteria of the arm tables (to the two return thresholds and to a
#: successful mean policy)
KEYS = ("trials_to_return_250", "trials_to_return_300", "trials_to_mean_policy_success")


def cell(values: list[float | None]) -> str:
    median = median_inf(values)
    shown = "never" if median is None else f"{median:g}"
    return f"**{shown}** ({', '.join('never' if v is None else f'{v:g}' for v in values)})"


def arm_table(
    per_arm: dict[str, dict[int, dict[str, Any]]], name: str, seeds: list[int]
) -> list[str]:
    """Markdown rows: per arm, the median (and each seed) of ``KEYS`` over ``seeds`` (named
    ``name``) and over all its seeds, and how many seeds reach / end with a successful mean
    policy (``per_arm``: arm label -> seed -> :func:`metrics.run_metrics
    <rpgpe_learner.experiments.metrics.run_metrics>`)."""
    head = (
        "| arm | seeds | median trials to sustained success (per seed) | final success "
        "share, mean | "
        + " | ".join(f"median trials to {k.replace('trials_to_', '').replace('_', ' ')}"
                     f" (per seed)" for k in KEYS)
        + " | seeds with a successful mean policy | ending with one |"
    )  # fmt: skip
    lines = [head, "|---" * (len(KEYS) + 6) + "|"]
    for label, per_seed in per_arm.items():
        all_seeds = sorted(per_seed)
        for shown, chosen in ((name, seeds), (f"{all_seeds[0]}-{all_seeds[-1]}", all_seeds)):
            ms = [per_seed[k] for k in chosen]
            hit = sum(m["trials_to_mean_policy_success"] is not None for m in ms)
            end = sum(bool(m["final_mean_policy_success"]) for m in ms)
            cells = [cell([m[k] for m in ms]) for k in KEYS]
            # issue 25's criteria first (metrics of runs before them: n/a)
            known = all("trials_to_sustained_success" in m for m in ms)
            sustained = cell([m["trials_to_sustained_success"] for m in ms]) if known else "n/a"
            shares = [m.get("mean_policy_success_last10") for m in ms]
            share = f"{np.mean([x or 0.0 for x in shares]):.2f}" if known else "n/a"
            lines.append(
                f"| {label} | {shown} | {sustained} | {share} | " + " | ".join(cells)
                + f" | {hit} of {len(ms)} | {end} of {len(ms)} |"
            )  # fmt: skip
    return lines


def _t(x: Any) -> str:
    """Trials (or '>budget' for never)."""
    if x is None:
        return "never"
    if isinstance(x, str) and x == "inf":
        return "never"
    if isinstance(x, float) and not math.isfinite(x):
        return "never"
    return f"{int(x)}" if float(x) == int(x) else f"{x:.0f}"


def _med(x: Any, budget: int) -> str:
    if x is None or x == "inf" or (isinstance(x, float) and not math.isfinite(x)):
        return f"> {budget}"
    return f"{x:.0f}"


def _ratio(x: Any) -> str:
    if x is None:
        return "n/a (neither got there)"
    if x == "inf":
        return "inf (the first never got there)"
    if x == "b_never":
        return "0 (the second never got there)"
    return f"{x:.2f}"


def group_table(m: dict[str, Any]) -> str:
    keys = [f"trials_to_return_{t:g}" for t in m["return_thresholds"]]
    keys.append("trials_to_mean_policy_success")
    budget = m["budget_trials"]
    head = (
        ["group"]
        + [f"median trials to mean return {t:g} (per seed)" for t in m["return_thresholds"]]
        + [
            "median trials to a successful mean policy (per seed)",
            "seeds whose mean policy succeeded",
            "seeds ending with a successful mean policy",
            "mean return, last 10 iterations",
        ]
    )
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for g, d in m["groups"].items():
        cells = [g]
        for k in keys:
            per = ", ".join(
                f"diverged in iteration {p['diverged_in_iteration']}"
                if "diverged_in_iteration" in p
                else _t(p[k])
                for p in d["seeds"]
            )
            cells.append(f"**{_med(d['median_trials'][k], budget)}** ({per})")
        n = len(d["seeds"])
        cells.append(f"{d['seeds_with_mean_policy_success']} of {n}")
        cells.append(f"{d['seeds_ending_with_successful_mean_policy']} of {n}")
        f = d["final_mean_return_last10"]
        ended = d.get("seeds_diverged", 0)
        cells.append(
            "n/a"
            if f["mean"] is None
            else f"{f['mean']:.1f} ± {f['std']:.1f}"
            + (f" (the {n - ended} that did not diverge)" if ended else "")
        )
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def ratio_table(m: dict[str, Any]) -> str:
    rows = []
    if "reuse_ratio_L0_over_Lmax" in m:
        for S, r in m["reuse_ratio_L0_over_Lmax"].items():
            rows.append((f"reuse: L = 0 over L = max, {S}", r))
    for key, label in (
        ("ratio_pgpe_tuned_over_default", "tuned PGPE over the default"),
        ("ratio_cmaes_over_default", "CMA-ES over the default"),
        ("ratios_pgpe_over_riwpgpe", "PGPE over R-IW-PGPE"),
    ):
        if key in m:
            rows.append((label, m[key]))
    if not rows:
        return ""
    keys = list(rows[0][1])
    head = ["median trials, ratio"] + [k.replace("trials_to_", "").replace("_", " ") for k in keys]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for label, r in rows:
        lines.append("| " + " | ".join([label] + [_ratio(r[k]) for k in keys]) + " |")
    return "\n".join(lines)


def tuning_table(m: dict[str, Any]) -> str:
    """One table per tuned method: each setting's median trials on the tuning seeds."""
    out = []
    for method, t in (m.get("tuning") or {}).items():
        if not t.get("grid"):
            out.append(f"{method}: not tuned, {t['chosen']} ({t['criterion']}).")
            continue
        crit = list(next(iter(t["grid"].values()))["median_trials"])
        chosen = ", ".join(f"{k}={v:g}" for k, v in t["chosen"].items())
        head = [f"{method} setting"] + [
            f"median trials to {c.removeprefix('trials_to_').replace('_', ' ')}" for c in crit
        ]
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for label, g in t["grid"].items():
            mark = " (chosen)" if label == chosen else ""
            cells = [label + mark] + [_t(g["median_trials"][c]) for c in crit]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append(f"\nTuning seeds {t['seeds']}; criterion: {t['criterion']}.")
        out.append("\n".join(lines))
    return "\n\n".join(out)


def shots_table(m: dict[str, Any]) -> str:
    shots = m.get("test_shots")
    if not shots:
        return ""
    lines = [
        "| run | exact robot: shot scores | with torque noise: shots scored | distance from "
        "the goal centre (mean ± std, m) |",
        "|---|---|---|---|",
    ]
    for name, r in shots.items():
        if "diverged_in_iteration" in r:
            lines.append(f"| {name} | diverged in iteration {r['diverged_in_iteration']} | | |")
            continue
        e, n = r["exact"], r["with_noise"]
        d = n["distance_m"]
        dist = "no crossing" if d["mean"] is None else f"{d['mean']:.3f} ± {d['std']:.3f}"
        lines.append(
            f"| {name} | {'yes' if e['successes'] else 'no'} | {n['successes']} of "
            f"{n['trials']} | {dist} |"
        )
    shot = next((r for r in shots.values() if "with_noise" in r), None)
    if shot is None:
        return "\n".join(lines)
    noise = shot["with_noise"]["torque_noise"]
    return "\n".join(lines) + f"\n\nTorque noise: {100 * noise:g} % of each joint's limit."


def evaluations_table(d: Path) -> str:
    """The ``rpgpe evaluate`` results saved in the runs (``runs/*/evaluation.json``)."""
    docs = [
        (run.name, json.loads((run / "evaluation.json").read_text()))
        for run in sorted((d / "runs").iterdir())
        if (run / "evaluation.json").is_file()
    ]
    if not docs:
        return ""
    lines = [
        "| run | mean policy after | exact robot (summary.json) | with torque noise: "
        "successful | distance from the goal centre (mean ± std, max; m) |",
        "|---|---|---|---|---|",
    ]
    for name, e in docs:
        final = json.loads((d / "runs" / name / "summary.json").read_text())["final_mean_policy"]
        dist = e.get("distance_m") or {}
        where = (
            "no crossing"
            if dist.get("mean") is None
            else f"{dist['mean']:.3f} ± {dist['std']:.3f}, {dist['max']:.3f}"
        )
        lines.append(
            f"| {name} | {e['after_iterations']} iterations ({e['after_trials']} trials) | "
            f"{'scores' if final['success'] else 'misses'} | {e['successes']} of {e['trials']} "
            f"| {where} |"
        )
    noise = docs[0][1]["torque_noise"]
    return "\n".join(lines) + f"\n\nTorque noise: {100 * noise:g} % of each joint's limit."


def all_runs_table(d: Path, task: str) -> str:
    """Every complete evaluation run on disk, grouped by name (also seeds beyond the
    experiment's ``--seeds``), with the same per-run criteria as metrics.json."""
    groups: dict[str, list[Any]] = {}
    for run in sorted((d / "runs").iterdir()):
        doc = json.loads((run / "summary.json").read_text())
        if run.name.startswith("tune_") or "final_mean_policy" not in doc:
            continue
        group, seed = run.name.rsplit("_seed", 1)
        spec = RunSpec(run.name, task, "x", int(seed), len(doc["iterations"]), {}, group)
        groups.setdefault(group, []).append(spec)
    keys = [*threshold_keys(task), "trials_to_mean_policy_success"]
    lines = [
        "| runs on disk | seeds | " + " | ".join(k.replace("trials_to_", "median trials to ")
        .replace("_", " ") for k in keys) + " |",
        "|---|---|" + "---|" * len(keys),
    ]  # fmt: skip
    for group, specs in groups.items():
        rows = collect(d, specs)
        per = [run_metrics([r for r in rows if r["run"] == s.name], task) for s in specs]
        cells = []
        for k in keys:
            med = median_inf([m[k] for m in per])
            seeds = ", ".join(_t(m[k]) for m in per)
            cells.append(f"**{_med(med, specs[0].iterations * 10)}** ({seeds})")
        seeds = ",".join(str(s.seed) for s in specs)
        lines.append(f"| {group} | {seeds} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def first_tell_table(d: Path, m: dict[str, Any]) -> str:
    """Paper-variant runs: what the first update did to rho and how the run ended
    (``diagnostics`` of iteration 0 and of the last iteration, ``runs/*/summary.json``)."""
    if m.get("variant") != "paper":
        return ""
    lines = [
        "| run | KL of the first tell (nats) | mean sigma after it | mean sigma at the end | "
        "successful trials | diverged in iteration |",
        "|---|---|---|---|---|---|",
    ]
    for run in sorted((d / "runs").iterdir()):
        doc = json.loads((run / "summary.json").read_text())
        its = doc["iterations"]
        if run.name.startswith("tune_") or not its:
            continue
        first, last = its[0]["diagnostics"], its[-1]["diagnostics"]
        ok = sum(sum(bool(x) for x in r.get("successes") or []) for r in its)
        stop = (doc.get("diverged") or {}).get("iteration", "")
        lines.append(
            f"| {run.name} | {first['kl']:.2g} | {first['std_mean']:.2g} | "
            f"{last['std_mean']:.2g} | {ok} of {sum(len(r['returns']) for r in its)} | {stop} |"
        )
    return "\n".join(lines)


def reuse_diagnostics(d: Path) -> str:
    """Per L x S group of an ablation: how much of the update the stored older sets carry
    (median over seeds of each run's median over iterations, from ``runs/*/summary.json``)."""
    groups: dict[str, list[dict[str, float]]] = {}
    runs = [
        *sorted((d / "runs").glob("L*_S*_seed*")),
        *sorted((d / "runs").glob("kl*_L*_seed*")),
        *sorted((d / "runs").glob("lam*_L*_seed*")),
        *sorted((d / "runs").glob("j[0-9]*_L*_seed*")),
        *sorted((d / "runs").glob("n[0-9]*_L*_seed*")),
        *sorted((d / "runs").glob("pgpe_tuned_*_seed*")),
    ]
    for run in runs:
        doc = json.loads((run / "summary.json").read_text())
        diag = [it.get("diagnostics") or {} for it in doc["iterations"]]
        keys = ("old_data_weight", "ess_total", "kl", "recursions")
        per = {k: [x[k] for x in diag if x.get(k) is not None] for k in keys}
        a, b = run.name.split("_")[:2]
        if a == "pgpe":  # the ablation's tuned PGPE: pgpe_tuned_lr<epsilon>
            label = "PGPE tuned (" + run.name.rsplit("_seed", 1)[0].split("_")[2] + ")"
        elif a.startswith("kl"):  # the trust experiment: kl<bound>_L<reuse>
            label = f"KL<={a[2:]} L={int(b[1:])}"
        elif a.startswith("lam"):  # the bound experiment: lam<penalty>_L<reuse>
            label = f"lambda={a[3:]} L={int(b[1:])}"
        elif a.startswith("j"):  # the dimension experiment: j<joints>_L<reuse>
            label = f"joints={a[1:]} L={int(b[1:])}"
        elif a.startswith("n"):  # the batch experiment: n<trials>_L<reuse>
            label = f"N={a[1:]} L={int(b[1:])}"
        else:
            label = f"L={int(a[1:])} S={int(b[1:])}"
        groups.setdefault(label, []).append(
            {k: float(np.median(v)) if v else math.nan for k, v in per.items()}
        )
    if not groups:
        return ""
    lines = [
        "| group | weight share of the older sets | ESS of all stored samples "
        "| KL(rho_new, rho_old) per tell (nats) | recursions per tell |",
        "|---|---|---|---|---|",
    ]
    for label, per_run in groups.items():
        cells = [
            np.median([r[k] for r in per_run])
            for k in ("old_data_weight", "ess_total", "kl", "recursions")
        ]
        lines.append(
            f"| {label} | {cells[0]:.3f} | {cells[1]:.1f} | {cells[2]:.2f} | {cells[3]:.0f} |"
        )
    return "\n".join(lines) + (
        "\n\nMedian over seeds of each run's median over its iterations (`diagnostics` in "
        "`runs/*/summary.json`)."
    )


def joint_spread_table(d: Path) -> str:
    """Per run with saved test shots (``evaluation_joints.npz``, Fig. 11): the spread of the
    measured joint angles over the shots and the largest gap between their mean and the
    desired trajectory, per joint (rad)."""
    lines = []
    for npz in sorted((d / "runs").glob("*/evaluation_joints.npz")):
        with np.load(npz) as j:
            q, q_des = j["q"], j["q_des"]
        std = q.std(axis=0)
        gap = np.abs(q.mean(axis=0) - q_des.mean(axis=0)).max(axis=0)
        lines.append(
            f"| {npz.parent.name} | {q.shape[0]} | {std.max():.4f} | {np.median(std):.4f} | "
            + ", ".join(f"{g:.3f}" for g in gap)
            + " |"
        )
    if not lines:
        return ""
    head = [
        "| run | shots | largest std over the shots | median std | largest abs(mean - desired) "
        "per joint |",
        "|---|---|---|---|---|",
    ]
    return "\n".join(head + lines) + "\n\nRadians, from `runs/*/evaluation_joints.npz`."


def criteria_table(m: dict[str, Any]) -> str:
    """Issue 25's criteria per group (``protocol``): sustained success, the final success
    share, final robustness; the first successful mean policy as a secondary column. Empty
    for metrics written before the criteria."""
    groups = m["groups"]
    if not groups or "trials_to_sustained_success" not in next(iter(groups.values()))["seeds"][0]:
        return ""
    budget = m["budget_trials"]
    robust = m.get("robustness")
    head = [
        "group",
        "median trials to sustained success (per seed)",
        "seeds with sustained success",
        "final success share, mean (per seed)",
    ]
    if robust:
        head += [
            f"final robustness: successful of {robust['trials']} (per seed)",
            f"seeds with >= {robust['pass']} of {robust['trials']}",
        ]
    head.append("median trials to a first successful mean policy (secondary)")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for g, d in groups.items():
        seeds = d["seeds"]
        n = len(seeds)
        sustained = ", ".join(_t(p["trials_to_sustained_success"]) for p in seeds)
        shares = [p["mean_policy_success_last10"] for p in seeds]
        share = d["final_success_share"]["mean"]
        cells = [
            g,
            f"**{_med(d['median_trials']['trials_to_sustained_success'], budget)}** ({sustained})",
            f"{d['seeds_with_sustained_success']} of {n}",
            ("n/a" if share is None else f"**{share:.2f}**")
            + " ("
            + ", ".join("n/a" if x is None else f"{x:.2f}" for x in shares)
            + ")",
        ]
        if robust:
            rob = ", ".join(
                "diverged" if p.get("final_robustness") is None else str(p["final_robustness"])
                for p in seeds
            )
            cells += [rob, f"{d.get('seeds_robust', 0)} of {n}"]
        first = ", ".join(_t(p["trials_to_mean_policy_success"]) for p in seeds)
        cells.append(
            f"{_med(d['median_trials']['trials_to_mean_policy_success'], budget)} ({first})"
        )
        lines.append("| " + " | ".join(cells) + " |")
    note = (
        "Sustained success: the trials the learner had seen when its mean policy began "
        f"{SUSTAINED_ITERATIONS} consecutive successful evaluations; the final success share: "
        f"of the last {FINAL_ITERATIONS} evaluations."
    )
    if robust:
        pert = ", ".join(
            f"{k.replace('_', ' ')} +-{v:g}" for k, v in robust["perturbation"].items()
        )
        note += (
            f" Final robustness: the final mean policy in {robust['trials']} trials with torque "
            f"noise {100 * robust['torque_noise']:g} % of each joint's limit and a perturbed "
            f"start ({pert}; seed {robust['seed']})."
        )
    return "\n".join(lines) + "\n\n" + note


def grid_report(out: Path, label: str | None = None) -> str:
    """Every table of the experiment in ``out`` (its ``metrics.json`` and runs), headed by
    ``label`` (default: the folder's path)."""
    m = json.loads((out / "metrics.json").read_text())
    cost = m.get("run_wall_seconds", {})
    parts = [
        f"### {label or out}: {m['experiment']} on the {m['task']} ({m.get('variant', 'mis')})",
        f"Budget {m['budget_trials']} trials per run; {cost.get('sum_over_runs', 0):.0f} s "
        f"of run time in total, median {cost.get('median_run', 0):.0f} s per run.",
    ]
    criteria = criteria_table(m)
    if criteria:
        parts.append(criteria)
    parts += [group_table(m)]
    extras = (
        ratio_table(m),
        tuning_table(m),
        shots_table(m),
        first_tell_table(out, m) if m["experiment"] == "basketball" else "",
        reuse_diagnostics(out),
        joint_spread_table(out),
        evaluations_table(out),
        all_runs_table(out, m["task"]) if m["experiment"] == "ablation" else "",
    )
    parts += [extra for extra in extras if extra]
    return "".join(p + "\n\n" for p in parts)
