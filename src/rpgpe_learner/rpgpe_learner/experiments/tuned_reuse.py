"""``rpgpe reproduce tuned_reuse``: R-IW-PGPE with its step tuned like its peers, at N = 5,
with and without reuse (cart-pole; docs/investigations/tuned_reuse.md).

    .venv/bin/rpgpe reproduce tuned_reuse --out results/tuned_reuse [--workers 2]

The question: does the proposed method pay for its stored trials once its own step control
is tuned as carefully as PGPE's learning rate was? `rpgpe reproduce trust` found that reuse
pays only under a per-tell bound on the mean's KL (and that bounded runs were slower), and
`rpgpe reproduce batch5_peers` found N = 5 faster than N = 10 for every method; neither tuned the
bound. This tunes it, at N = 5, the same way the peers were tuned (fixed before the runs):

- every run: N = 5, 200 iterations (1000 trials), S = 100, the default estimator ("mis"),
  epsilon 0.2 and sigma bound 1.03, the mean policy evaluated every iteration;
- tuning, on the tuning seeds 100-104: L in {0, 100} x the bound in {0.5, 2, 8 nats,
  unbounded} (`max_mean_kl`; unbounded is the default); for each L separately the bound
  with the best :func:`metrics.choose` criterion (median trials to a successful mean
  policy, then to return 300, then 250);
- evaluation, on seeds 0-9: L = 100 at its chosen bound; L = 0 at the same bound (the
  issue's "at the same S and step control"); L = 0 at its own chosen bound; and, read from
  ``RESULTS/batch5_peers`` (not rerun), PGPE with its learning rate tuned at N = 5
  and CMA-ES with population 5 on the same seeds and budget. Unbounded runs at N = 5 on
  seeds 0-9 are those of results/batch and results/batch5_peers (the same specification)
  and are read, not rerun.

Prediction, written before the runs: tuning picks a finite bound for L = 100 and the
unbounded step for L = 0; L = 100 at its bound is faster than L = 0 at that bound, by less
than 2x at the return thresholds, and slower than L = 0 unbounded to a successful mean
policy (so reuse still does not make the method the fastest). It changes no default.

Second stage, added after the tuning runs (both L chose the unbounded default, and on the
tuning seeds L = 100 was faster than L = 0 at every bound) and before any evaluation run:
the bound where reuse paid most on the tuning seeds (:func:`reuse_bound`: the largest
smallest ratio L = 0 over L = 100 of the three criteria), evaluated on seeds 0-9 for L = 0
and L = 100. Prediction, written before those runs: at that bound the ratio stays below 2
at both return thresholds (the trust experiment at N = 10 gave 1.84 / 1.50 at 0.5 nats), L = 0
reaches a successful mean policy in at most 2 of 10 seeds, and L = 100 there is slower to a
successful mean policy than L = 0 unbounded.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rpgpe_learner.experiments.engine import engine_options, require_complete, run_all
from rpgpe_learner.experiments.metrics import (
    choose,
    collect,
    median_inf,
    run_metrics,
    run_times,
)
from rpgpe_learner.experiments.plots import plot_columns
from rpgpe_learner.experiments.protocol import TUNING_SEEDS, Options, RunSpec, fixed_experiment
from rpgpe_learner.experiments.tables import KEYS, arm_table

TASK = "cartpole"
N = 5
ITERATIONS = 1000 // N
BOUNDS = (0.5, 2.0, 8.0, math.inf)  # nats of the mean's KL per tell; inf: the default
REUSE = (0, 100)
EVAL_SEEDS = range(10)
SHOWN_SEEDS = list(range(5))
#: where the unbounded N = 5 runs of the evaluation seeds are (batch5_peers asserts that its
#: seeds 0-4, read from results/batch, have its specification)
UNBOUNDED_SOURCES = ("batch", "batch5_peers")
PEER_ARMS = ("PGPE tuned at N=5 (lr 2)", "CMA-ES, population 5")


def _kl_label(bound: float) -> str:
    return "unbounded" if math.isinf(bound) else f"kl{bound:g}"


def spec(prefix: str, reuse: int, bound: float, seed: int) -> RunSpec:
    """One R-IW-PGPE run at N = 5; unbounded runs keep the name and overrides of
    `rpgpe reproduce batch` / `batch5_peers` (``n5_L000_seed0``)."""
    overrides: dict[str, Any] = {"variant": "mis", "trials": N, "reuse": reuse, "recursions": 100}
    name = f"{prefix}n{N}_L{reuse:03d}"
    if not math.isinf(bound):
        overrides["max_mean_kl"] = bound
        name += f"_{_kl_label(bound)}"
    group = f"L={reuse} {_kl_label(bound)}"
    return RunSpec(f"{name}_seed{seed}", TASK, "riwpgpe", seed, ITERATIONS, overrides, group)


def _bound_of(choice: dict[str, Any]) -> float:
    return float(choice["chosen"].get("max_mean_kl", math.inf))


def _ratio(a: float | None, b: float | None) -> str:
    if a is None or b is None or math.isinf(b):
        return "n/a"
    return "inf" if math.isinf(a) else f"{a / b:.2f}"


def _tuning_table(chosen: dict[int, dict[str, Any]]) -> list[str]:
    """Markdown rows of the tuning grid: per L and bound, the medians over the tuning seeds
    (the criterion's keys, in its order) and each seed's trials to a successful mean policy."""
    keys = ("trials_to_mean_policy_success", "trials_to_return_300", "trials_to_return_250")
    names = [k.replace("trials_to_", "").replace("_", " ") for k in keys]
    lines = [
        "| L | bound | " + " | ".join(f"median trials to {n}" for n in names)
        + " | trials to mean policy success per seed | chosen |",
        "|---" * (len(keys) + 4) + "|",
    ]  # fmt: skip
    for reuse, c in chosen.items():
        picked = _bound_of(c)
        # the grid keeps the order of the specs, which is BOUNDS'
        for bound, row in zip(BOUNDS, c["grid"].values(), strict=True):
            meds = [row["median_trials"][k] for k in keys]
            cells = ["never" if v is None or math.isinf(v) else f"{v:g}" for v in meds]
            seeds = ", ".join(
                "never" if m[keys[0]] is None else str(m[keys[0]]) for m in row["per_seed"]
            )
            mark = "**chosen**" if bound == picked else ""
            label = "unbounded" if math.isinf(bound) else f"{bound:g}"
            lines.append(f"| {reuse} | {label} | " + " | ".join(cells) + f" | {seeds} | {mark} |")
    lines += [
        "",
        "| tuning seeds, L = 0 over L = 100 at the same bound | " + " | ".join(names) + " |",
    ]
    lines.append("|---" * (len(keys) + 1) + "|")
    for bound, ratios in tuning_reuse_ratios(chosen).items():
        cells = ["n/a" if r is None else "inf" if math.isinf(r) else f"{r:.2f}" for r in ratios]
        label = "unbounded" if math.isinf(bound) else f"{bound:g} nats"
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return lines


def tuning_reuse_ratios(chosen: dict[int, dict[str, Any]]) -> dict[float, list[float | None]]:
    """Per bound, L = 0 over L = 100 on the tuning seeds: the ratios of the medians of the
    criterion's keys (to mean-policy success, return 300, return 250); inf: only L = 100
    got there in the median, None: neither did."""
    rows = {r: list(c["grid"].values()) for r, c in chosen.items()}
    out: dict[float, list[float | None]] = {}
    for i, bound in enumerate(BOUNDS):
        a, b = (rows[r][i]["median_trials"] for r in REUSE)
        out[bound] = []
        for k in a:
            x, y = _inf(a[k]), _inf(b[k])
            out[bound].append(None if x is None or y is None or math.isinf(y) else x / y)
    return out


def reuse_bound(chosen: dict[int, dict[str, Any]]) -> float:
    """The bound where reuse paid most on the tuning seeds: the largest smallest ratio of
    :func:`tuning_reuse_ratios` (None counts as 0; ties: the first in BOUNDS)."""
    ratios = tuning_reuse_ratios(chosen)
    return max(BOUNDS, key=lambda b: min(0.0 if r is None else r for r in ratios[b]))


def _inf(v: float | str | None) -> float | None:
    """A median as :func:`metrics.choose <rpgpe_learner.experiments.metrics.choose>` stores it
    (``"inf"``: never in the median)."""
    return math.inf if v == "inf" else (None if v is None else float(v))


def plot(
    out: Path,
    peers: Path,
    specs: dict[str, list[RunSpec]],
    where: dict[str, Path],
    paid: float,
    bound: dict[int, float],
) -> Path:
    """The evaluation seeds' curves (the layout of :func:`plots.plot_columns
    <rpgpe_learner.experiments.plots.plot_columns>`): reuse at the bound where it paid most
    when tuning, reuse at the tuned bounds, and the fastest arm against the peers (tuned PGPE
    and CMA-ES read from ``peers``)."""
    pgpe = float(
        json.loads((peers / "metrics.json").read_text())["pgpe_tuning"]["chosen"]["learning_rate"]
    )
    peer_specs = [
        RunSpec(f"{name}_seed{s}", TASK, method, s, ITERATIONS, {}, group)
        for name, method, group in (
            (f"pgpe_n{N}_lr{pgpe:g}", "pgpe", f"PGPE lr {pgpe:g}"),
            (f"cmaes_n{N}", "cmaes", "CMA-ES"),
        )
        for s in EVAL_SEEDS
    ]
    runs = list({s.name: s for r in specs.values() for s in r}.values())
    rows = [r for s in runs for r in collect(where[s.name], [s])]
    rows += [r for s in peer_specs for r in collect(peers, [s])]
    group = {L: f"L={L} {_kl_label(bound[L])}" for L in REUSE}
    columns = [
        [f"L={L} {_kl_label(paid)}" for L in (100, 0)],
        [group[100], group[0]],
        [group[0], f"PGPE lr {pgpe:g}", "CMA-ES"],
    ]
    titles = [
        f"{paid:g} nats per tell: where reuse paid most when tuning",
        "the bounds tuned for L = 100 and L = 0",
        "tuned L = 0 against the tuned peers",
    ]
    title = (
        f"R-IW-PGPE's step tuned at N = {N} (cart-pole; seeds 0-{max(EVAL_SEEDS)}: "
        "thin lines; thick: median)"
    )
    return Path(
        plot_columns(columns, titles, [*runs, *peer_specs], rows, title, out / "tuned_reuse.png")
    )


def _experiment(
    options: Options, run: bool, say: Callable[[str], None]
) -> tuple[dict[str, Any], list[str], Callable[[], Path] | None]:
    """Its metrics, its table lines and a function drawing its figure; ``run``: run what is
    missing (else only read)."""
    out, results = Path(options.out), Path(options.results)
    peers_dir = results / "batch5_peers"
    peers = json.loads((peers_dir / "metrics.json").read_text())
    t0 = time.perf_counter()
    tuning = {
        reuse: [spec("tune_", reuse, b, s) for b in BOUNDS for s in TUNING_SEEDS[TASK]]
        for reuse in REUSE
    }
    if run:
        run_all([s for runs in tuning.values() for s in runs], out, options.workers, t0)
    else:
        require_complete([s for runs in tuning.values() for s in runs], out, "tuned_reuse")
    chosen = {r: choose(out, runs, TASK, ("max_mean_kl",)) for r, runs in tuning.items()}
    bound = {reuse: _bound_of(c) for reuse, c in chosen.items()}
    for reuse in REUSE:
        say(f"tuned_reuse: L = {reuse}: chosen on the tuning seeds: {_kl_label(bound[reuse])}")
    paid = reuse_bound(chosen)
    say(f"tuned_reuse: where reuse paid most on the tuning seeds: {_kl_label(paid)}")
    arms = {
        f"R-IW-PGPE L=100, {_kl_label(bound[100])} (tuned for L=100)": (100, bound[100]),
        f"R-IW-PGPE L=0, {_kl_label(bound[100])} (the same step control)": (0, bound[100]),
        f"R-IW-PGPE L=0, {_kl_label(bound[0])} (tuned for L=0)": (0, bound[0]),
        f"R-IW-PGPE L=100, {_kl_label(paid)} (where reuse paid most when tuning)": (100, paid),
        f"R-IW-PGPE L=0, {_kl_label(paid)} (where reuse paid most when tuning)": (0, paid),
    }
    specs = {
        label: [spec("", reuse, b, s) for s in EVAL_SEEDS] for label, (reuse, b) in arms.items()
    }
    where: dict[str, Path] = {}
    for runs in specs.values():
        for s in runs:
            if "max_mean_kl" in s.overrides:
                where[s.name] = out
                continue
            found = [
                results / d for d in UNBOUNDED_SOURCES if (results / d / "runs" / s.name).exists()
            ]
            if not found:
                raise ValueError(
                    f"tuned_reuse: expected the unbounded run {s.name} under "
                    f"{results}/{{{','.join(UNBOUNDED_SOURCES)}}}, found none"
                )
            where[s.name] = found[0]
    todo = list(
        {s.name: s for runs in specs.values() for s in runs if where[s.name] == out}.values()
    )
    if run:
        run_all(todo, out, options.workers, t0, **engine_options(options))
    else:
        require_complete(todo, out, "tuned_reuse")
    per_arm: dict[str, dict[int, dict[str, Any]]] = {}
    for label, runs in specs.items():
        per_arm[label] = {s.seed: run_metrics(collect(where[s.name], [s]), TASK) for s in runs}
    for label in PEER_ARMS:
        per_arm[label] = {int(k): v for k, v in peers["arms"][label].items()}
    lines = [*_tuning_table(chosen), "", *arm_table(per_arm, "0-4", SHOWN_SEEDS)]
    med = {
        label: [median_inf([m[k] for m in per_seed.values()]) for k in KEYS]
        for label, per_seed in per_arm.items()
    }
    labels = list(per_arm)
    pairs = [
        ("reuse at the same step control: L = 0 over L = 100", labels[1], labels[0]),
        ("L = 0 tuned over L = 100 tuned", labels[2], labels[0]),
        ("tuned PGPE over L = 100 tuned", labels[5], labels[0]),
        ("CMA-ES over L = 100 tuned", labels[6], labels[0]),
        ("tuned PGPE over L = 0 tuned", labels[5], labels[2]),
        (
            f"reuse where it paid most when tuning ({_kl_label(paid)}): L = 0 over L = 100",
            labels[4],
            labels[3],
        ),
        (f"L = 0 tuned over L = 100 at {_kl_label(paid)}", labels[2], labels[3]),
    ]
    lines += ["", "| median trials over seeds 0-9, ratio | " + " | ".join(
        k.replace("trials_to_", "").replace("_", " ") for k in KEYS) + " |",
        "|---" * (len(KEYS) + 1) + "|"]  # fmt: skip
    ratios = {}
    for name, a, b in pairs:
        cells = [_ratio(x, y) for x, y in zip(med[a], med[b], strict=True)]
        ratios[name] = cells
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    doc = {
        "tuning": {f"L={r}": c for r, c in chosen.items()},
        "arms": {label: {str(k): v for k, v in ps.items()} for label, ps in per_arm.items()},
        "medians": med,
        "ratios": ratios,
        "sources": {name: str(p) for name, p in sorted(where.items())},
        "tuning_run_wall_seconds": run_times(out, [s for r in tuning.values() for s in r]),
        "wall_seconds_this_invocation": round(time.perf_counter() - t0, 1),
    }
    return doc, lines, lambda: plot(out, peers_dir, specs, where, paid, bound)


EXPERIMENT = fixed_experiment(
    "tuned_reuse",
    "R-IW-PGPE's per-tell KL bound tuned at N = 5 for L = 0 and L = 100, evaluated on seeds 0-9",
    _experiment,
)
