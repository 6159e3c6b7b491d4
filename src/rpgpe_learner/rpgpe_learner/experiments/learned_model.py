"""``rpgpe reproduce model``: previous experiences as a learned simulation model (issue 26;
docs/investigations/model.md).

    .venv/bin/rpgpe reproduce model --out results/model [--workers 2]

Question: does ``--method model`` (``learning.model``: the arm and the PS Move learned from
the recorded episodes, the policy searched by CMA-ES in virtual trials on that model)
reach sustained success on the cart-pole within tens of robot trials, with a final policy
that passes the robustness check, and what do its parts buy?

Protocol, written before the runs:

- every run: the cart-pole, N = 5 trials per iteration, 16 iterations (80 robot trials:
  a streak of 5 successful mean-policy evaluations that begins at 60 trials can be seen),
  the mean policy evaluated every iteration, every episode recorded (the model learns
  from the bags); the model's settings are the defaults of ``config/learner_node.yaml``
  (4 members, 16 candidates, 30 generations per iteration, every iteration's data), set
  before any run of this experiment and not tuned (a pilot outside the project, on seeds 0
  and 1 with another random stream, tried them and a variant trained from perturbed starts,
  which learned more slowly and was dropped);
- arms: the model on evaluation seeds 0-9; the ablations on seeds 0-4, each without one
  part: without uncertainty (one model, ``model_members`` 1), without the data of older
  iterations (``model_history`` 1: the model learns from the last iteration's episodes
  only); R-IW-PGPE alone on the same seeds is the stay experiment's default (hold,
  L = 100, N = 10, 1000 trials), read from ``RESULTS/stay``, not run again;
- the criteria of :mod:`~rpgpe_learner.experiments.protocol` (issue 25's): sustained
  success, the final success share, final robustness (20 trials, torque noise and a
  perturbed start); and per iteration the learner's seconds (fit and search) and the held-
  out prediction error of the model.

Prediction, written before the runs: the model reaches sustained success within 60 robot
trials in at least 8 of 10 seeds (issue 26's target), its final policies are not robust
(at most 12 of 20, like the model-free pilots: nothing in it trains for perturbed starts),
the ablation without uncertainty is slower or fails more often, and the one without older
data fails more often. It changes no default.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from rpgpe_learner.experiments.engine import require_complete, run_all
from rpgpe_learner.experiments.grid import add_robustness, keep_robustness
from rpgpe_learner.experiments.metrics import collect, summarise
from rpgpe_learner.experiments.protocol import Options, RunSpec, fixed_experiment
from rpgpe_learner.experiments.tables import criteria_table

TASK = "cartpole"
ITERATIONS = 16
TRIALS = 5
EVAL_SEEDS = range(10)
ABLATION_SEEDS = range(5)
#: the model's defaults of the time of these runs, pinned below every arm's overrides
#: (``rpgpe reproduce model_choice`` and ``model_starts`` changed them since), so the command
#: still produces the committed runs
PINNED: dict[str, Any] = {"model_members": 4, "model_margin": 0.0, "model_starts": 0}
#: arm label -> (run-name prefix, overrides, seeds)
ARMS: dict[str, tuple[str, dict[str, Any], range]] = {
    "model (4 members, every iteration's data)": ("model", {}, EVAL_SEEDS),
    "model without uncertainty (1 member)": (
        "model_members1",
        {"model_members": 1},
        ABLATION_SEEDS,
    ),
    "model without older data (the last iteration's)": (
        "model_history1",
        {"model_history": 1},
        ABLATION_SEEDS,
    ),
}
#: R-IW-PGPE alone on the same seeds: the stay experiment's run of the default
REFERENCE = ("R-IW-PGPE alone (stay's default: hold, L=100, N=10)", "hold0.5_L100", 100)


def specs() -> dict[str, list[RunSpec]]:
    """Per arm, its runs."""
    return {
        label: [
            RunSpec(
                f"{prefix}_seed{s}",
                TASK,
                "model",
                s,
                ITERATIONS,
                {"trials": TRIALS, **PINNED, **ov},
                label,
            )
            for s in seeds
        ]
        for label, (prefix, ov, seeds) in ARMS.items()
    }


def _reference(results: Path) -> dict[str, Any]:
    """The stay experiment's default on seeds 0-9, its criteria and robustness as
    measured there."""
    label, prefix, iterations = REFERENCE
    out = results / "stay"
    runs = [
        RunSpec(f"{prefix}_seed{s}", TASK, "riwpgpe", s, iterations, {}, label) for s in EVAL_SEEDS
    ]
    require_complete(runs, out, "model (the stay experiment's runs)")
    metrics = summarise("model", TASK, runs, collect(out, runs), out)
    saved = json.loads((out / "metrics.json").read_text())
    stay_label = next(g for g in saved["groups"] if g.startswith("R-IW-PGPE with hold, L=100"))
    kept = {p["seed"]: p for p in saved["groups"][stay_label]["seeds"]}
    doc = metrics["groups"][label]
    for p in doc["seeds"]:
        p["final_robustness"] = kept[p["seed"]].get("final_robustness")
    doc["seeds_robust"] = saved["groups"][stay_label].get("seeds_robust", 0)
    doc["budget_trials"] = metrics["budget_trials"]
    return doc


def compute(out: Path, runs: list[RunSpec]) -> dict[str, Any]:
    """Per run: the learner's seconds per iteration (fit + search; max and median) and the
    model's held-out PS Move error per iteration (rad/s)."""
    doc: dict[str, Any] = {}
    for s in runs:
        rows = json.loads((out / "runs" / s.name / "summary.json").read_text())["iterations"]
        secs = [r["diagnostics"]["model_fit_s"] + r["diagnostics"]["model_search_s"] for r in rows]
        err = [r["diagnostics"].get("model_heldout_gyro_rmse") for r in rows]
        doc[s.name] = {
            "learner_s_max": max(secs),
            "learner_s_median": float(np.median(secs)),
            "heldout_gyro_rmse": err,
            "heldout_gyro_rms": [r["diagnostics"].get("model_heldout_gyro_rms") for r in rows],
        }
    return doc


def _experiment(
    options: Options, run: bool, say: Callable[[str], None]
) -> tuple[dict[str, Any], list[str], Callable[[], Path] | None]:
    out = Path(options.out)
    t0 = time.perf_counter()
    arms = specs()
    every = [s for runs in arms.values() for s in runs]
    if run:  # the model learns from the bags: always recorded
        run_all(every, out, options.workers, t0, engine=options.engine, address=options.address,
                record=True)  # fmt: skip
    else:
        require_complete(every, out, "model")
    metrics = summarise("model", TASK, every, collect(out, every), out)
    if run:
        add_robustness(metrics, out, every)
    else:
        keep_robustness(metrics, out)
    metrics["compute"] = compute(out, every)
    reference = _reference(Path(options.results))
    metrics["reference"] = {REFERENCE[0]: reference}
    metrics["wall_seconds_this_invocation"] = round(time.perf_counter() - t0, 1)
    both = dict(metrics, groups={**metrics["groups"], REFERENCE[0]: reference})
    lines = [criteria_table(both), "", _budget_note(metrics, reference), ""]
    lines += [compute_table(metrics, arms), "", error_table(metrics, arms)]
    return metrics, lines, lambda: plot(out, arms)


def _budget_note(metrics: dict[str, Any], reference: dict[str, Any]) -> str:
    return (
        f"Budgets: the model's arms {metrics['budget_trials']} robot trials (N = {TRIALS}, "
        f"{ITERATIONS} iterations); R-IW-PGPE alone {reference['budget_trials']} (N = 10, "
        f"{REFERENCE[2]} iterations), from results/stay. The final success share is over the "
        "last 10 evaluations of each run's mean policy, whatever its budget."
    )


def compute_table(metrics: dict[str, Any], arms: dict[str, list[RunSpec]]) -> str:
    lines = [
        "| arm | learner seconds per iteration (fit + search), median over iterations and "
        "seeds | the slowest iteration of any seed |",
        "|---|---|---|",
    ]
    for label, runs in arms.items():
        c = [metrics["compute"][s.name] for s in runs]
        med = float(np.median([x["learner_s_median"] for x in c]))
        lines.append(f"| {label} | {med:.1f} | {max(x['learner_s_max'] for x in c):.1f} |")
    return "\n".join(lines) + "\n\nOn this machine (2 cores), one run per core."


def error_table(metrics: dict[str, Any], arms: dict[str, list[RunSpec]]) -> str:
    """Median over seeds of the held-out PS Move error, per iteration."""
    its = [1, 2, 3, 4, 6, 8, 12, ITERATIONS - 1]
    lines = [
        "| arm | " + " | ".join(f"iteration {k}" for k in its) + " |",
        "|---|" + "---|" * len(its),
    ]
    for label, runs in arms.items():
        c = [metrics["compute"][s.name] for s in runs]
        cells = []
        for k in its:
            e = [x["heldout_gyro_rmse"][k] for x in c if x["heldout_gyro_rmse"][k] is not None]
            r = [x["heldout_gyro_rms"][k] for x in c if x["heldout_gyro_rms"][k] is not None]
            cells.append(f"{np.median(e):.2f} ({np.median(r):.2f})" if e else "n/a")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + (
        "\n\nThe PS Move's angular velocity predicted open loop over each episode of an "
        "iteration from its recorded commands, by the model fitted before that iteration: "
        "RMSE in rad/s, median over seeds (in brackets the recorded RMS, for scale)."
    )


def plot(out: Path, arms: dict[str, list[RunSpec]], name: str = "model.png") -> Path:
    """Per arm, per seed: the mean policy's success at each evaluation against the robot
    trials the learner had seen (dark: it succeeds)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(arms), 1, figsize=(8, 1.2 * len(arms) + 1.4), sharex=True)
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
            extent=(-TRIALS / 2, ITERATIONS * TRIALS + TRIALS / 2, len(runs) - 0.5, -0.5),
        )
        ax.set_yticks(range(len(runs)), [str(s.seed) for s in runs], fontsize=6)
        ax.set_ylabel("seed", fontsize=7)
        ax.set_title(label, fontsize=9, loc="left")
    np.atleast_1d(axes)[-1].set_xlabel("robot trials the learner had seen")
    fig.suptitle("--method model: the mean policy's success (cart-pole; dark: it succeeds)",
                 fontsize=10)  # fmt: skip
    fig.tight_layout()
    png = out / name
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


EXPERIMENT = fixed_experiment(
    "model",
    "the learned model (--method model) on issue 25's criteria, its ablations, against "
    "R-IW-PGPE alone (seeds 0-9)",
    _experiment,
    newline=True,
)
