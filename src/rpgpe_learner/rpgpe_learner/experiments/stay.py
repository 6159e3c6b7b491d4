"""``rpgpe reproduce stay``: which learner stays learned? (issue 25; docs/investigations/stay.md)

    .venv/bin/rpgpe reproduce stay --out results/stay [--workers 2]

Question: once the mean policy succeeds, does holding the mean within a small KL for the
next tell (``hold_kl``: after a successful evaluation of the mean policy, the tell's step of
the mean is bounded by that many nats) keep the cart-pole's mean policy succeeding, and is
R-IW-PGPE with it faster to sustained success than its equally tuned peers? Measured by the
criteria of :mod:`~rpgpe_learner.experiments.protocol` (sustained success, the final success
share, final robustness), fixed before these runs.

Protocol, written before the runs:

- every run: the cart-pole, N = 10, 100 iterations (1000 trials), the default estimator
  ("mis"), S = 100, epsilon 0.2, sigma bound 1.03 (R-IW-PGPE's, tuned in the ablation), the
  mean policy evaluated every iteration;
- tuning on the tuning seeds 100-104, each arm by :func:`metrics.choose
  <rpgpe_learner.experiments.metrics.choose>` with :data:`~rpgpe_learner.experiments.metrics.
  STAY_CRITERIA` (the highest mean final success share, then the median trials to sustained
  success, then to a first successful mean policy, then to return 300; set after a pilot
  on the tuning seeds, outside the project, in which the first streak alone favoured a bound
  under which the policy did not stay): R-IW-PGPE with hold for L = 100 and for L = 0
  separately, ``hold_kl`` in :data:`HOLD_KL`; PGPE (L = 0, S = 0), its learning rate on the
  ablation's grid (the ablation's own tuning runs, copied from ``RESULTS/ablation_cartpole``,
  chosen again by these criteria); CMA-ES (population 10), its initial step size
  (``initial_std``) in :data:`CMAES_STD`. The default R-IW-PGPE (no hold) is not tuned again;
- evaluation on seeds 0-9: the default, hold at its tuned bound with L = 100 and with L = 0,
  tuned PGPE, tuned CMA-ES; every final mean policy's robustness
  (``grid.add_robustness``).

Prediction, written before the runs: hold raises R-IW-PGPE's final success share (the
default's was 0.26-0.66 in the committed runs) above 0.8 and gives it sustained success in
more seeds than the default; final robustness stays low for every arm (the committed final
mean policies: 0-1 of 20 for the default, 0-10 for CMA-ES), because none trains from
perturbed starts, so issue 25's robustness target is not met. It changes no default.
"""

from __future__ import annotations

import itertools
import json
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from rpgpe_learner.experiments import ablation
from rpgpe_learner.experiments.engine import engine_options, require_complete, run_all
from rpgpe_learner.experiments.grid import add_robustness, keep_robustness
from rpgpe_learner.experiments.metrics import (
    HIGHER_IS_BETTER,
    STAY_CRITERIA,
    choose,
    collect,
    ratios,
    summarise,
)
from rpgpe_learner.experiments.protocol import (
    TUNING_SEEDS,
    Options,
    RunSpec,
    fixed_experiment,
)
from rpgpe_learner.experiments.tables import criteria_table

TASK = "cartpole"
ITERATIONS = 100
EVAL_SEEDS = range(10)
HOLD_KL = (0.1, 0.5, 2.0)
HOLD_REUSE = (100, 0)
CMAES_STD = (0.25, 0.5, 1.0)
#: ``make run``'s length: the mean policy's success after this many iterations, per arm
MAKE_RUN_ITERATIONS = 40


def _spec(name: str, method: str, seed: int, overrides: dict[str, Any], group: str) -> RunSpec:
    return RunSpec(f"{name}_seed{seed}", TASK, method, seed, ITERATIONS, overrides, group)


def _hold(h: float, reuse: int, seed: int, prefix: str = "") -> RunSpec:
    overrides = {"variant": "mis", "hold_kl": h, "reuse": reuse}
    return _spec(f"{prefix}hold{h:g}_L{reuse:03d}", "riwpgpe", seed, overrides, f"L={reuse}")


def tuning_specs() -> dict[str, list[RunSpec]]:
    """Per tuned arm, its tuning runs on the tuning seeds."""
    seeds = TUNING_SEEDS[TASK]
    out = {
        f"hold L={reuse}": [_hold(h, reuse, s, "tune_") for h in HOLD_KL for s in seeds]
        for reuse in HOLD_REUSE
    }
    out["pgpe"] = [
        s for s in ablation.plan(seeds=5, iterations=ITERATIONS, task=TASK) if s.method == "pgpe"
    ]
    out["cmaes"] = [
        _spec(f"tune_cmaes_std{v:g}", "cmaes", s, {"initial_std": v}, f"std={v:g}")
        for v in CMAES_STD
        for s in seeds
    ]
    return out


def evaluation_specs(chosen: dict[str, dict[str, Any]]) -> dict[str, list[RunSpec]]:
    """Per arm (its label), its runs on the evaluation seeds at the chosen settings."""
    lr = float(chosen["pgpe"]["learning_rate"])
    std = float(chosen["cmaes"]["initial_std"])
    arms: dict[str, list[RunSpec]] = {
        "default R-IW-PGPE (L=100, no hold)": [
            _spec("default", "riwpgpe", s, {"variant": "mis"}, "") for s in EVAL_SEEDS
        ],
    }
    for reuse in HOLD_REUSE:
        h = float(chosen[f"hold L={reuse}"]["hold_kl"])
        arms[f"R-IW-PGPE with hold, L={reuse} (hold_kl {h:g})"] = [
            _hold(h, reuse, s) for s in EVAL_SEEDS
        ]
    arms[f"PGPE tuned (lr {lr:g})"] = [
        _spec(f"pgpe_lr{lr:g}", "pgpe", s, {"variant": "mis", "learning_rate": lr}, "")
        for s in EVAL_SEEDS
    ]
    arms[f"CMA-ES tuned (initial_std {std:g})"] = [
        _spec(f"cmaes_std{std:g}", "cmaes", s, {"initial_std": std}, "") for s in EVAL_SEEDS
    ]
    return {
        label: [RunSpec(s.name, s.task, s.method, s.seed, s.iterations, s.overrides, label)
                for s in runs]
        for label, runs in arms.items()
    }  # fmt: skip


def _success_at(out: Path, spec: RunSpec, iterations: int) -> bool | None:
    """Whether the run's mean policy succeeded in the evaluation after ``iterations``
    iterations (the one before iteration ``iterations``, or the final one)."""
    doc = json.loads((out / "runs" / spec.name / "summary.json").read_text())
    rows = doc["iterations"]
    if iterations < len(rows):
        return rows[iterations].get("mean_policy_success")
    return doc.get("final_mean_policy", {}).get("success")


def _experiment(
    options: Options, run: bool, say: Callable[[str], None]
) -> tuple[dict[str, Any], list[str], Callable[[], Path] | None]:
    out = Path(options.out)
    t0 = time.perf_counter()
    engine = engine_options(options)
    tuning = tuning_specs()
    if run:
        (out / "runs").mkdir(parents=True, exist_ok=True)
        source = Path(options.results) / "ablation_cartpole" / "runs"
        for s in tuning["pgpe"]:  # the ablation's own tuning runs: not run again
            if (source / s.name).is_dir() and not (out / "runs" / s.name).exists():
                shutil.copytree(source / s.name, out / "runs" / s.name)
        run_all([s for runs in tuning.values() for s in runs], out, options.workers, t0, **engine)
    else:
        require_complete([s for runs in tuning.values() for s in runs], out, "stay")
    keys = {"pgpe": ("learning_rate",), "cmaes": ("initial_std",)}
    chosen = {
        arm: choose(out, runs, TASK, keys.get(arm, ("hold_kl",)), STAY_CRITERIA)
        for arm, runs in tuning.items()
    }
    for arm, c in chosen.items():
        say(f"stay: {arm}: chosen on the tuning seeds: {c['chosen']}")
    arms = evaluation_specs({arm: c["chosen"] for arm, c in chosen.items()})
    specs = [s for runs in arms.values() for s in runs]
    if run:
        run_all(specs, out, options.workers, t0, **engine)
    else:
        require_complete(specs, out, "stay")
    metrics = summarise("stay", TASK, specs, collect(out, specs), out)
    labels = list(arms)
    metrics["ratios_over_hold_L100"] = {
        label: ratios(metrics["groups"], label, labels[1]) for label in labels if label != labels[1]
    }
    if run:
        add_robustness(metrics, out, specs)
    else:  # what the run measured, from its metrics
        keep_robustness(metrics, out)
    metrics["how_final_policies_end"] = how_final_policies_end(out, arms, run)
    at = {
        label: [_success_at(out, s, MAKE_RUN_ITERATIONS) for s in runs]
        for label, runs in arms.items()
    }
    metrics["mean_policy_success_after_40_iterations"] = at
    metrics["tuning"] = chosen
    metrics["wall_seconds_this_invocation"] = round(time.perf_counter() - t0, 1)
    lines = [_tuning_table(chosen), "", criteria_table(metrics), ""]
    lines += [_after_table(at), "", _ratio_lines(metrics), ""]
    lines += [_ends_table(metrics["how_final_policies_end"]), ""]
    lines += [_return_bands_table(out, [s for runs in tuning.values() for s in runs] + specs)]
    return metrics, lines, lambda: plot(out, arms)


def _tuning_table(chosen: dict[str, dict[str, Any]]) -> str:
    """Per tuned arm and setting: the medians of the criteria on the tuning seeds."""
    head = ["arm", "setting", *(_criterion_name(c) for c in STAY_CRITERIA), "chosen"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for arm, c in chosen.items():
        pick = ", ".join(f"{k}={v:g}" for k, v in c["chosen"].items())
        for label, g in c["grid"].items():
            cells = [
                f"{-v:.2f}" if c in HIGHER_IS_BETTER
                else "never" if v is None or v == float("inf") else f"{v:g}"
                for c, v in g["median_trials"].items()
            ]  # fmt: skip
            mark = "**chosen**" if label == pick else ""
            lines.append(f"| {arm} | {label} | " + " | ".join(cells) + f" | {mark} |")
    return "\n".join(lines) + "\n\nTuning seeds 100-104."


def _criterion_name(c: str) -> str:
    if c == "mean_policy_success_last10":
        return "mean final success share"
    return "median trials to " + c.removeprefix("trials_to_").replace("_", " ")


def _after_table(at: dict[str, list[bool | None]]) -> str:
    lines = [
        f"| arm | the mean policy succeeds after {MAKE_RUN_ITERATIONS} iterations (make run's "
        "length), seeds 0-9 | seeds |",
        "|---|---|---|",
    ]
    for label, ok in at.items():
        marks = ", ".join("yes" if x else "no" for x in ok)
        lines.append(f"| {label} | {marks} | {sum(bool(x) for x in ok)} of {len(ok)} |")
    return "\n".join(lines)


def _ratio_lines(metrics: dict[str, Any]) -> str:
    keys = ("trials_to_sustained_success", "trials_to_mean_policy_success")
    lines = [
        "| median trials over seeds 0-9, each arm over hold L=100 | sustained success | "
        "first successful mean policy |",
        "|---|---|---|",
    ]
    for label, r in metrics["ratios_over_hold_L100"].items():
        cells = []
        for k in keys:
            v = r.get(k)
            cells.append(
                "n/a"
                if v is None
                else "inf"
                if v == "inf"
                else "0"
                if v == "b_never"
                else f"{v:.2f}"
            )
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def how_final_policies_end(
    out: Path, arms: dict[str, list[RunSpec]], run: bool
) -> dict[str, list[dict[str, Any]]]:
    """Per arm and evaluation seed, how the final mean policy ends (``evaluate.how_it_ends``:
    the track's end, the pole leaving the success angle, the same policy without track ends;
    added after the runs, when a look at the failed seeds showed carts at the track's end).
    Simulated when the experiment runs; ``--report`` reads them from ``metrics.json``."""
    if not run:
        saved = json.loads((out / "metrics.json").read_text())
        if "how_final_policies_end" in saved:
            return dict(saved["how_final_policies_end"])
    from rpgpe_learner.experiments.evaluate import how_it_ends

    return {
        label: [dict(how_it_ends(out / "runs" / s.name), seed=s.seed) for s in runs]
        for label, runs in arms.items()
    }


def _ends_table(ends: dict[str, list[dict[str, Any]]]) -> str:
    lines = [
        "| arm, final mean policies of seeds 0-9 | successful | the cart reaches the track's "
        "end | failed, the cart at the end while the pole was up (seeds) | failed, and "
        "successful on a track without ends | successful, and failing without the ends |",
        "|---|---|---|---|---|---|",
    ]
    for label, rows in ends.items():
        ok = [r for r in rows if r["success"]]
        failed = [r for r in rows if not r["success"]]
        first = [r for r in failed if r["at_end_first"]]
        seeds = ", ".join(f"{r['seed']} ({r['track_end_s']:.2f} s)" for r in first)
        lines.append(
            f"| {label} | {len(ok)} of {len(rows)} | "
            f"{sum(r['track_end_s'] is not None for r in rows)} of {len(rows)} | "
            f"{len(first)} of {len(failed)}" + (f": {seeds}" if seeds else "") + " | "
            f"{sum(r['succeeds_without_track_ends'] for r in failed)} of {len(failed)} | "
            f"{sum(not r['succeeds_without_track_ends'] for r in ok)} of {len(ok)} |"
        )
    return "\n".join(lines) + (
        "\n\nFrom the nominal start, no noise; the time is when the cart reached the end."
    )


#: bands of the mean policy's return for :func:`_return_bands_table`
RETURN_BANDS = (0.0, 350.0, 380.0, 390.0, 400.0, 405.0, 410.0, float("inf"))


def _return_bands_table(out: Path, specs: list[RunSpec]) -> str:
    """How often a mean policy of a given return succeeds, over every evaluation of the
    mean policy in the experiment's runs (tuning and evaluation, the final one included):
    does the return the learner climbs tell a swing-up that holds from one that does not?"""
    pairs = []
    for s in specs:
        doc = json.loads((out / "runs" / s.name / "summary.json").read_text())
        rows = [*doc["iterations"], doc.get("final_mean_policy") or {}]
        for r in rows:
            ret = r.get("mean_policy_return", r.get("return"))
            ok = r.get("mean_policy_success", r.get("success"))
            if ret is not None and ok is not None:
                pairs.append((float(ret), bool(ok)))
    returns = np.array([p[0] for p in pairs])
    ok = np.array([p[1] for p in pairs])
    lines = [
        "| mean policy's return | evaluations | of them successful |",
        "|---|---|---|",
    ]
    for lo, hi in itertools.pairwise(RETURN_BANDS):
        m = (returns >= lo) & (returns < hi)
        band = f">= {lo:g}" if hi == float("inf") else f"{lo:g} to {hi:g}"
        share = f"{np.mean(ok[m]):.2f}" if m.any() else "n/a"
        lines.append(f"| {band} | {int(m.sum())} | {share} |")
    lo_ok = float(returns[ok].min()) if ok.any() else float("nan")
    hi_fail = float(returns[~ok].max()) if (~ok).any() else float("nan")
    return "\n".join(lines) + (
        f"\n\n{len(pairs)} evaluations in {len(specs)} runs; the lowest successful return "
        f"{lo_ok:.1f}, the highest failed one {hi_fail:.1f}."
    )


def plot(out: Path, arms: dict[str, list[RunSpec]]) -> Path:
    """Per arm, per evaluation seed: the mean policy's success at each evaluation (a dark
    cell: it succeeds), so that a flicker and a hold can be seen at a glance."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(arms), 1, figsize=(9, 1.3 * len(arms) + 1), sharex=True)
    for ax, (label, runs) in zip(np.atleast_1d(axes), arms.items(), strict=True):
        grid = []
        for s in runs:
            doc = json.loads((out / "runs" / s.name / "summary.json").read_text())
            ok = [bool(r.get("mean_policy_success")) for r in doc["iterations"]]
            ok.append(bool(doc.get("final_mean_policy", {}).get("success")))
            grid.append(ok)
        ax.imshow(
            np.array(grid, dtype=float),
            aspect="auto",
            cmap="Greys",
            vmin=0,
            vmax=1,
            interpolation="nearest",
            extent=(0, ITERATIONS + 1, len(runs) - 0.5, -0.5),
        )
        ax.set_yticks(range(len(runs)), [str(s.seed) for s in runs], fontsize=6)
        ax.set_ylabel("seed", fontsize=7)
        ax.set_title(label, fontsize=9, loc="left")
    np.atleast_1d(axes)[-1].set_xlabel(
        "evaluation of the mean policy (before iteration; last: final)"
    )
    fig.suptitle("Does the mean policy stay learned? (cart-pole; dark: it succeeds)", fontsize=10)
    fig.tight_layout()
    png = out / "stay.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


EXPERIMENT = fixed_experiment(
    "stay",
    "which learner stays learned: R-IW-PGPE with hold (L = 100, L = 0) against the default, "
    "tuned PGPE and tuned CMA-ES, on issue 25's criteria (seeds 0-9)",
    _experiment,
)
