"""``rpgpe reproduce fig4|fig5|basketball|ablation``: the paper's experiments, in-process.

Each experiment is a list of independent runs (task, method, seed, overrides), executed in
parallel worker processes (one per core by default). A run writes its own
``OUT/runs/<name>/summary.json``; a run whose summary already holds all its iterations is
skipped, so an interrupted experiment resumes by running the same command again (a run cut
short is run again from its start). Outputs per experiment in ``OUT``: ``<exp>.csv`` (raw
per-iteration data), ``<exp>.png`` (per seed and median over seeds per group),
``metrics.json``.

Every run evaluates its mean policy (rho's mean, no exploration) once per iteration
(``evaluate_every``), so the metrics count trials both to a return threshold of the
iteration's trials and to the first mean policy that succeeds.  Thresholds are fixed here,
before any run (:data:`RETURN_THRESHOLDS`).

Fairness: every method of a comparison uses the same task constants, seeds and budget of
trials; the PGPE family also shares the learning rate, except in the ablation, where PGPE's
learning rate is tuned on its own grid (:data:`PGPE_LEARNING_RATES`) on seeds that are never
used for evaluation (:data:`TUNING_SEEDS`).
"""

from __future__ import annotations

import csv
import json
import math
import multiprocessing as mp
import os
import shutil
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rpgpe_learner.learning.tasks import CARTPOLE_JOINTS

EXPERIMENTS = ("fig4", "fig5", "basketball", "ablation", "trust", "bound", "dims", "batch")
#: where the runs execute: a local process pool, or tasks on a Ray cluster
ENGINES = ("local", "ray")
FIG4_METHODS = ("reinforce", "pgpe", "iwpgpe", "riwpgpe")
FIG5_S = (0, 1, 2, 3, 4, 5, 10, 15, 20, 30, 40, 60, 80, 100)
#: the ablation's grid of reuse windows L and recursions S, per task
ABLATION_GRID = {
    "cartpole": ((0, 10, 100), (0, 10, 100)),
    # a basketball trial renders stereo pairs for the tracker (about 1 s per trial on the
    # 2-core machine), so its ablation is the paper's S=10 with and without reuse
    "basketball": ((0, 10), (10,)),
}
#: the trust-region experiment (cart-pole): the same per-tell bound on the mean's KL for
#: L = 0 and L = 100 at S = 100, at the default's epsilon and sigma bound; does reuse pay
#: when the step is bounded, so that a better estimate can only change its direction?
TRUST_KL = (0.5, 2.0, 8.0)
TRUST_REUSE = (0, 100)
#: the bound experiment (cart-pole): L = 0 and L = 100 at S = 100 with the recursion
#: stopped by the data (``bound_penalty``: P-POIS's bound on the recursion's path, the
#: default's epsilon and sigma bound otherwise); does more stored data let it go further?
BOUND_PENALTIES = (0.1, 0.3, 1.0)
BOUND_REUSE = (0, 100)
#: the dimension experiment (cart-pole): L = 0 and L = 100 at S = 100 with the default's
#: step control, the policy driving 2 of the paper's 5 joints (the PS Move's pitch comes
#: from the left shoulder pitch and the elbow: d = 2 x 12 x 4 = 96) or all 5 (d = 240); do
#: the importance weights of the stored trials keep more weight in fewer dimensions, so
#: that reuse pays where it does not at 240?
DIMS_JOINTS: dict[int, tuple[str, ...]] = {
    2: ("l_shoulder_pitch", "l_elbow"),
    5: CARTPOLE_JOINTS,
}
DIMS_REUSE = (0, 100)
#: the batch experiment (cart-pole): L = 0 and L = 100 at S = 100, the default's step
#: control, N = 5 or 20 trials per iteration instead of 10, for the same budget of trials
#: (``--iterations`` counts iterations of 10 trials); do stored trials pay more when each
#: iteration brings fewer new ones?
BATCH_TRIALS = (5.0, 20.0)
BATCH_REUSE = (0, 100)


@dataclass(frozen=True)
class ReuseComparison:
    """An experiment that runs L = 0 against L = 100 at S = 100 (the default's estimator),
    one column per value ``x`` of one task parameter; runs are named
    ``{prefix}{x:g}_L{L:03d}_seed{s}`` and grouped as ``{label}{x:g} L={L}``."""

    prefix: str  # run-name prefix
    key: str  # the task parameter the columns set
    label: str  # group-label prefix
    values: tuple[float, ...]  # one column each
    reuses: tuple[int, int]  # the two L
    column: str  # the plot's column title, "{}" standing for the value
    question: str  # the plot's title after "Reuse "

    def setting(self, x: float) -> dict[str, Any]:
        """The task parameters of column ``x`` (``joints``: the joints of
        :data:`DIMS_JOINTS` for ``x`` joints; ``trials``: N = ``x``)."""
        if self.key == "joints":
            return {"joints": list(DIMS_JOINTS[int(x)])}
        if self.key == "trials":
            return {"trials": int(x)}
        return {self.key: x}

    def iterations(self, x: float, iterations: int) -> int:
        """Iterations of a run of column ``x``: ``iterations`` of 10 trials, or as many
        trials at N = ``x`` for the batch experiment."""
        return iterations * 10 // int(x) if self.key == "trials" else iterations


#: the reuse comparisons, by experiment name
REUSE_COMPARISONS: dict[str, ReuseComparison] = {
    "trust": ReuseComparison(
        "kl", "max_mean_kl", "KL<=", TRUST_KL, TRUST_REUSE,
        "mean KL per tell <= {} nats, S = 100", "at the same trust region",
    ),
    "bound": ReuseComparison(
        "lam", "bound_penalty", "lambda=", BOUND_PENALTIES, BOUND_REUSE,
        "bound stops the recursion, lambda = {}", "with a data-driven recursion",
    ),
    "dims": ReuseComparison(
        "j", "joints", "joints=", tuple(float(n) for n in DIMS_JOINTS), DIMS_REUSE,
        "{} joints x 48 parameters, S = 100", "with fewer policy parameters",
    ),
    "batch": ReuseComparison(
        "n", "trials", "N=", BATCH_TRIALS, BATCH_REUSE,
        "N = {} trials per iteration, S = 100", "with 5 or 20 trials per iteration",
    ),
}  # fmt: skip

#: the ablation's tuning grids, run on seeds that are never evaluation seeds (those are
#: 0 .. seeds-1): PGPE's learning rate, and the default R-IW-PGPE's learning rate and sigma
#: bound (at the largest L and S); the same seeds and criterion for both (:func:`choose`)
PGPE_LEARNING_RATES = {
    "cartpole": (0.05, 0.2, 0.5, 1.0, 2.0, 4.0, 8.0),
    "basketball": (0.5, 1.0, 2.0, 4.0),
}
#: R-IW-PGPE's tuning grid per task: learning rates x sigma bounds; the basketball's is the
#: task default alone (not tuned, for budget: PGPE is tuned, the proposed method is not)
RIW_TUNING = {
    "cartpole": ((0.05, 0.2), (1.03, 1.1)),
    "basketball": ((0.2,), (1.1,)),
}
#: tasks whose ablation also removes each safeguard and runs the paper's estimator
SAFEGUARD_ABLATION_TASKS = ("cartpole",)
#: epsilon of the paper (both tasks), used with ``variant="paper"``
PAPER_LEARNING_RATE = 0.05
TUNING_SEEDS = {"cartpole": (100, 101, 102, 103, 104), "basketball": (100, 101, 102)}
#: mean return of an iteration's trials whose first reach is counted (in trials)
RETURN_THRESHOLDS = {"cartpole": (250.0, 300.0), "basketball": (50.0, 80.0)}
METHOD_LABEL = {
    "reinforce": "REINFORCE",
    "pgpe": "PGPE",
    "iwpgpe": "IW-PGPE",
    "riwpgpe": "R-IW-PGPE (proposed)",
    "cmaes": "CMA-ES",
}
METHOD_COLOUR = {
    "reinforce": "0.5",
    "pgpe": "tab:green",
    "iwpgpe": "tab:blue",
    "riwpgpe": "tab:red",
    "cmaes": "tab:purple",
}


@dataclass(frozen=True)
class RunSpec:
    name: str
    task: str
    method: str
    seed: int
    iterations: int
    overrides: dict[str, Any] = field(default_factory=dict)
    group: str = ""  # the curve this run belongs to (method, or S value)


def experiment_task(experiment: str, task: str | None) -> str:
    """The task an experiment runs on (fig4/fig5: cart-pole; basketball; ablation: either)."""
    if experiment == "basketball":
        return "basketball"
    if experiment in ("fig4", "fig5"):
        return "cartpole"
    if experiment == "ablation":
        return task or "cartpole"
    if experiment in REUSE_COMPARISONS:
        return "cartpole"
    raise ValueError(f"experiment: expected one of {EXPERIMENTS}, got {experiment!r}")


def plan(
    experiment: str,
    *,
    seeds: int,
    iterations: int,
    variant: str = "mis",
    task: str | None = None,
    tuned: dict[str, dict[str, float]] | None = None,
    tuning_seeds: Sequence[int] | None = None,
) -> list[RunSpec]:
    """The runs of an experiment.

    For the ablation without ``tuned`` these are the tuning runs (PGPE's and R-IW-PGPE's
    grids on the tuning seeds); with the chosen settings (``{"pgpe": {...}, "riwpgpe":
    {...}}``), the evaluation runs: the L x S grid at R-IW-PGPE's chosen step control, tuned
    PGPE, CMA-ES, the safeguards removed and the paper's estimator.
    """
    name = experiment_task(experiment, task)
    # the paper's estimator runs with the paper's epsilon; the default with its own
    v: dict[str, Any] = {"variant": variant}
    if variant == "paper":
        v["learning_rate"] = PAPER_LEARNING_RATE
    if experiment == "fig4":
        return [
            RunSpec(f"{m}_seed{s}", name, m, s, iterations, dict(v), group=m)
            for m in FIG4_METHODS
            for s in range(seeds)
        ]
    if experiment == "fig5":
        return [
            RunSpec(
                f"S{S:03d}_seed{s}",
                name,
                "riwpgpe",
                s,
                iterations,
                {**v, "recursions": S},
                group=f"S={S}",
            )
            for S in FIG5_S
            for s in range(seeds)
        ]
    if experiment == "basketball":
        return [
            RunSpec(f"riwpgpe_seed{s}", name, "riwpgpe", s, iterations, dict(v), group="riwpgpe")
            for s in range(seeds)
        ]
    if experiment in REUSE_COMPARISONS:
        c = REUSE_COMPARISONS[experiment]
        return [
            RunSpec(
                f"{c.prefix}{x:g}_L{L:03d}_seed{s}",
                name,
                "riwpgpe",
                s,
                c.iterations(x, iterations),
                {**v, "reuse": L, "recursions": 100, **c.setting(x)},
                group=f"{c.label}{x:g} L={L}",
            )
            for x in c.values
            for L in c.reuses
            for s in range(seeds)
        ]
    # ablation
    reuse, recursions = ABLATION_GRID[name]
    full = {"reuse": max(reuse), "recursions": max(recursions)}
    if tuned is None:  # the tuning runs
        t_seeds = TUNING_SEEDS[name] if tuning_seeds is None else tuple(tuning_seeds)
        specs = [
            RunSpec(
                f"tune_pgpe_lr{lr:g}_seed{s}",
                name,
                "pgpe",
                s,
                iterations,
                {**v, "learning_rate": lr},
                group=f"tune pgpe lr={lr:g}",
            )
            for lr in PGPE_LEARNING_RATES[name]
            for s in t_seeds
        ]
        specs += [
            RunSpec(
                f"tune_riwpgpe_lr{lr:g}_k{k:g}_seed{s}",
                name,
                "riwpgpe",
                s,
                iterations,
                {**v, **full, "learning_rate": lr, "max_std_shift": k},
                group=f"tune riwpgpe lr={lr:g} k={k:g}",
            )
            for lr in RIW_TUNING[name][0]
            for k in RIW_TUNING[name][1]
            for s in t_seeds
            if len(RIW_TUNING[name][0]) * len(RIW_TUNING[name][1]) > 1
        ]
        return specs
    riw = tuned["riwpgpe"]
    tag = f"lr{riw['learning_rate']:g}_k{riw['max_std_shift']:g}"
    specs = [
        RunSpec(
            f"L{L:03d}_S{S:03d}_{tag}_seed{s}",
            name,
            "riwpgpe",
            s,
            iterations,
            {**v, **riw, "reuse": L, "recursions": S},
            group=f"L={L} S={S}",
        )
        for L in reuse
        for S in recursions
        for s in range(seeds)
    ]
    lr_p = tuned["pgpe"]["learning_rate"]
    specs += [
        RunSpec(
            f"pgpe_tuned_lr{lr_p:g}_seed{s}",
            name,
            "pgpe",
            s,
            iterations,
            {**v, "learning_rate": lr_p},
            group=f"PGPE tuned (lr={lr_p:g})",
        )
        for s in range(seeds)
    ]
    specs += [
        RunSpec(f"cmaes_seed{s}", name, "cmaes", s, iterations, {}, group="CMA-ES")
        for s in range(seeds)
    ]
    # the default's safeguards, each removed on its own, and the paper's estimator (with its
    # own epsilon), at the largest L and S (1e12 stands for "no bound": JSON has no infinity)
    for label, name_tag, extra in (
        ()
        if name not in SAFEGUARD_ABLATION_TASKS
        else (
            ("default without truncation", f"no_truncation_{tag}", {**riw, "max_weight": 1e12}),
            (
                "default without the sigma bound",
                f"no_sigma_bound_{tag}",
                {**riw, "max_std_shift": 1e12},
            ),
            (
                "paper variant (eq. 4-7)",
                "paper",
                {"variant": "paper", "learning_rate": PAPER_LEARNING_RATE},
            ),
        )
    ):
        specs += [
            RunSpec(
                f"{name_tag}_seed{s}",
                name,
                "riwpgpe",
                s,
                iterations,
                {**v, **full, **extra},
                group=label,
            )
            for s in range(seeds)
        ]
    return specs


def _complete(run_dir: Path, iterations: int) -> bool:
    try:
        doc = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError):
        return False
    if "diverged" in doc:  # ended by its estimator: running it again ends the same way
        return True
    return len(doc.get("iterations", [])) >= iterations and "final_mean_policy" in doc


def _execute(args: tuple[RunSpec, str, bool]) -> tuple[str, float]:
    """Worker: run one spec (fresh run directory; every episode recorded to MCAP when the
    third item is true), return (name, wall seconds).

    A run whose update diverges (the learner refuses a non-finite rho: ``FloatingPointError``,
    which the paper's estimator can reach) is an outcome of the experiment, not a failure of
    it: its ``summary.json`` keeps the iterations before and gains ``diverged`` (the
    iteration whose update diverged, and the learner's message); the run counts as complete
    and as never reaching any threshold after that."""
    spec, out, record = args
    os.environ.setdefault("MUJOCO_GL", "egl")
    from rpgpe_learner import jsonio
    from rpgpe_learner.runtime import loop

    run_dir = Path(out) / "runs" / spec.name
    if run_dir.exists():
        shutil.rmtree(run_dir)
    t0 = time.perf_counter()

    def progress(line: str) -> None:
        it = int(line.split()[1].split("/")[0])
        if it % 10 == 0 or it == spec.iterations:
            print(f"  [{spec.name}] {line}", flush=True)

    try:
        loop.learn(
            task_name=spec.task,
            method=spec.method,
            iterations=spec.iterations,
            seed=spec.seed,
            run_dir=run_dir,
            record=record,
            overrides=dict(spec.overrides),
            progress=progress,
        )
    except FloatingPointError as exc:
        path = run_dir / "summary.json"
        doc = json.loads(path.read_text())
        doc["diverged"] = {"iteration": len(doc["iterations"]), "message": str(exc)}
        jsonio.write_json(path, doc)
        print(f"  [{spec.name}] diverged in iteration {len(doc['iterations'])}: {exc}", flush=True)
    return spec.name, time.perf_counter() - t0


def _execute_portable(spec: RunSpec, record: bool) -> tuple[str, float, dict[str, bytes]]:
    """Ray task: run one spec in a scratch directory of the worker's machine and return its
    files (summary.json, rho.npz, and its bags when ``record``), which the driver writes
    into its ``out``."""
    with tempfile.TemporaryDirectory(prefix="rpgpe-ray-") as tmp:
        name, wall = _execute((spec, tmp, record))
        run_dir = Path(tmp) / "runs" / spec.name
        files = {
            p.relative_to(run_dir).as_posix(): p.read_bytes()
            for p in sorted(run_dir.rglob("*"))
            if p.is_file()
        }
    return name, wall, files


def _store_run(out: Path, name: str, files: dict[str, bytes]) -> None:
    """Write a run's files under ``out/runs/name`` (complete or not at all: a temporary
    directory renamed into place, so resume never sees half a run)."""
    runs = out / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{name}.", dir=runs))
    for rel, data in files.items():
        target = tmp / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data)
    final = runs / name
    if final.exists():
        shutil.rmtree(final)
    os.rename(tmp, final)


def _run_on_ray(
    todo: list[RunSpec], out: Path, address: str | None, cpus: int, t0: float, record: bool
) -> int:
    """Each run as one Ray task (1 CPU) on the cluster at ``address`` (None: a local Ray
    instance with ``cpus`` CPUs, started here); results are written where this driver runs.
    Returns the number of CPUs the cluster offers."""
    try:
        import ray
    except ImportError:
        raise ImportError(
            "--engine ray: expected the 'ray' package (pip install ray==2.60.0 on the driver "
            "and on every worker), got none"
        ) from None
    started_here = not ray.is_initialized()
    if started_here:
        env = {
            "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
            "OPENBLAS_NUM_THREADS": "1",
            "OMP_NUM_THREADS": "1",
        }
        kwargs: dict[str, Any] = {
            "include_dashboard": False,
            "log_to_driver": True,
            "runtime_env": {"env_vars": env},
        }
        if address is None:
            kwargs["num_cpus"] = cpus
        ray.init(address=address, **kwargs)
    try:
        n_cpus = int(ray.cluster_resources().get("CPU", 1))
        print(
            f"rpgpe reproduce: Ray cluster at {address or 'local'} with {n_cpus} CPU(s)", flush=True
        )
        task = ray.remote(num_cpus=1, max_retries=2)(_execute_portable)
        pending = [task.remote(s, record) for s in todo]
        k = 0
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            name, wall, files = ray.get(done[0])
            _store_run(out, name, files)
            k += 1
            print(
                f"rpgpe reproduce: run {name} done in {wall:.0f} s on Ray ({k}/{len(todo)}, "
                f"elapsed {time.perf_counter() - t0:.0f} s)",
                flush=True,
            )
    finally:
        if started_here:
            ray.shutdown()
    return n_cpus


def _run_all(
    specs: list[RunSpec],
    out: Path,
    workers: int | None,
    t0: float,
    *,
    engine: str = "local",
    address: str | None = None,
    record: bool = False,
) -> int:
    """Run the specs whose runs are not complete yet (on either engine: the same check, so
    resume skips what either completed; ``record``: every episode of the runs it runs is
    written to MCAP, after a check that the disk can take them); returns the number of
    workers used."""
    if engine not in ENGINES:
        raise ValueError(f"engine: expected one of {ENGINES}, got {engine!r}")
    todo = [s for s in specs if not _complete(out / "runs" / s.name, s.iterations)]
    if record and todo:
        _check_room_for_bags(out, todo)
    n_workers = max(1, min(workers or os.cpu_count() or 1, len(todo) or 1))
    where = f"{n_workers} worker(s)" if engine == "local" else f"Ray ({address or 'local'})"
    print(
        f"rpgpe reproduce: {len(specs)} runs, {len(specs) - len(todo)} already complete, "
        f"{len(todo)} to run on {where} -> {out}",
        flush=True,
    )
    if todo and engine == "ray":
        return _run_on_ray(todo, out, address, workers or os.cpu_count() or 1, t0, record)
    if todo:
        # one BLAS thread per worker: the workers already fill the cores
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        ctx = mp.get_context("spawn")  # fresh interpreters: no inherited GL/DDS state
        with ctx.Pool(n_workers, maxtasksperchild=1) as pool:
            for k, (name, wall) in enumerate(
                pool.imap_unordered(_execute, [(s, str(out), record) for s in todo]), 1
            ):
                print(
                    f"rpgpe reproduce: run {name} done in {wall:.0f} s ({k}/{len(todo)}, "
                    f"elapsed {time.perf_counter() - t0:.0f} s)",
                    flush=True,
                )
    return n_workers


def _check_room_for_bags(out: Path, todo: list[RunSpec]) -> None:
    """Refuse ``--record`` up front when the disk of ``out`` cannot hold the bags of the
    runs to run (``runner.BAG_BYTES_PER_TRIAL``, an upper estimate, per trial of N per
    iteration; each run checks again before every iteration)."""
    from rpgpe_learner.experience import store
    from rpgpe_learner.runtime import loop

    trials = {s.name: int(s.overrides.get("trials", 10)) for s in todo}
    need = sum(
        loop.BAG_BYTES_PER_TRIAL.get(s.task, 2**20) * s.iterations * trials[s.name] for s in todo
    )
    out.mkdir(parents=True, exist_ok=True)
    free = shutil.disk_usage(out).free
    if free < need + store.FREE_SPACE_RESERVE:
        raise ValueError(
            f"--record: expected room for the bags of {len(todo)} runs (up to "
            f"{need / 2**30:.1f} GiB, {sum(s.iterations for s in todo)} iterations) on the disk "
            f"of {out}, got {free / 2**30:.1f} GiB free; record fewer runs (--seeds, "
            "--iterations) or run without --record"
        )


def run_experiment(
    experiment: str,
    out: str | Path,
    *,
    seeds: int = 5,
    iterations: int = 100,
    workers: int | None = None,
    test_shots: int = 50,
    test_noise: float = 0.02,
    variant: str = "mis",
    task: str | None = None,
    tuning_seeds: Sequence[int] | None = None,
    engine: str = "local",
    address: str | None = None,
    record: bool = False,
) -> dict[str, Any]:
    """Run (or resume) an experiment and write its CSV, plot and metrics into ``out``
    (``tuning_seeds``: the ablation's, default :data:`TUNING_SEEDS`; ``engine``: "local"
    process pool or "ray", on the cluster at ``address`` or a local Ray instance;
    ``record``: every episode of the runs it runs recorded to MCAP in their run
    directories, as ``rpgpe learn`` does)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    name = experiment_task(experiment, task)
    t0 = time.perf_counter()
    print(
        f"rpgpe reproduce {experiment}: task {name}, variant {variant}, {seeds} seed(s), "
        f"{iterations} iterations per run -> {out}",
        flush=True,
    )
    tuning: dict[str, Any] | None = None
    tuned = None
    if experiment == "ablation":
        tune = plan(
            experiment,
            seeds=seeds,
            iterations=iterations,
            variant=variant,
            task=name,
            tuning_seeds=tuning_seeds,
        )
        _run_all(tune, out, workers, t0, engine=engine, address=address, record=record)
        tuning = {
            m: choose(out, [s for s in tune if s.method == m], name)
            for m in ("pgpe", "riwpgpe")
            if any(s.method == m for s in tune)
        }
        if "riwpgpe" not in tuning:  # one setting: nothing to choose
            (lr,), (k,) = RIW_TUNING[name]
            tuning["riwpgpe"] = {
                "chosen": {"learning_rate": lr, "max_std_shift": k},
                "seeds": [],
                "criterion": "not tuned (one setting)",
                "grid": {},
            }
        tuned = {m: t["chosen"] for m, t in tuning.items()}
        print(f"rpgpe reproduce: chosen on seeds {tuning['pgpe']['seeds']}: {tuned}", flush=True)
    specs = plan(
        experiment,
        seeds=seeds,
        iterations=iterations,
        variant=variant,
        task=name,
        tuned=tuned,
    )
    n_workers = _run_all(specs, out, workers, t0, engine=engine, address=address, record=record)
    rows = collect(out, specs)
    write_csv(out / f"{experiment}.csv", rows)
    metrics = summarise(experiment, name, specs, rows, out)
    metrics["variant"] = variant
    if tuning is not None:
        metrics["tuning"] = tuning
    metrics["wall_seconds_this_invocation"] = round(time.perf_counter() - t0, 1)
    # sum of the run times over all invocations (each run's own wall time, as measured)
    metrics["run_wall_seconds"] = _run_times(out, specs)
    metrics["workers"] = n_workers
    metrics["engine"] = engine
    metrics["recorded"] = record
    if experiment == "basketball":
        metrics["test_shots"] = basketball_test_shots(out, specs, test_shots, test_noise)
    (out / "metrics.json").write_text(json.dumps(_clean(metrics), indent=1))
    if experiment == "ablation":
        png = plot_ablation(name, specs, rows, out / f"{experiment}.png")
    elif experiment in REUSE_COMPARISONS:
        png = plot_reuse_comparison(experiment, specs, rows, out / f"{experiment}.png")
    else:
        png = plot_experiment(experiment, name, specs, rows, out / f"{experiment}.png")
    print(f"rpgpe reproduce: {out / f'{experiment}.csv'}, {png}, {out / 'metrics.json'}")
    return metrics


def choose(
    out: Path,
    specs: list[RunSpec],
    task: str,
    tuned_keys: Sequence[str] = ("learning_rate", "max_std_shift"),
) -> dict[str, Any]:
    """Pick the settings of one method's tuning grid (the values of ``tuned_keys`` in the
    specs' overrides; a key a spec leaves out keeps the task's default): the smallest median
    (over the tuning seeds) of trials to the first successful mean policy; ties, and all
    never, broken by trials to the higher return threshold, then the lower (never counts as
    infinity), then by the order of the grid."""
    rows = collect(out, specs)
    configs: dict[tuple[Any, ...], list[RunSpec]] = {}
    for s in specs:
        key = tuple((k, s.overrides[k]) for k in tuned_keys if k in s.overrides)
        configs.setdefault(key, []).append(s)
    criteria = ("trials_to_mean_policy_success", *_threshold_keys(task)[::-1])
    grid: dict[str, Any] = {}
    scored = []
    for order, (key, runs) in enumerate(configs.items()):
        m = [_run_metrics([r for r in rows if r["run"] == s.name], task) for s in runs]
        score = tuple(_median_inf([x[k] for x in m]) for k in criteria)
        label = ", ".join(f"{k}={v:g}" for k, v in key) or "defaults"
        grid[label] = {"median_trials": dict(zip(criteria, score, strict=True)), "per_seed": m}
        scored.append((tuple(math.inf if v is None else v for v in score), order, key))
    best = min(scored)[2]
    return {
        "chosen": dict(best),
        "seeds": sorted({s.seed for s in specs}),
        "criterion": "median trials to mean-policy success, then to the return thresholds",
        "grid": grid,
    }


def _diverged(out: Path, spec: RunSpec) -> dict[str, Any] | None:
    """The ``diverged`` record of a run (:func:`_execute`), None for a run that did not."""
    doc = json.loads((out / "runs" / spec.name / "summary.json").read_text())
    stop = doc.get("diverged")
    return dict(stop) if stop is not None else None


def _run_times(out: Path, specs: list[RunSpec]) -> dict[str, float]:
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


def _threshold_keys(task: str) -> tuple[str, ...]:
    return tuple(f"trials_to_return_{t:g}" for t in RETURN_THRESHOLDS[task])


def _run_metrics(rs: list[dict[str, Any]], task: str) -> dict[str, Any]:
    """What one run reached and when (trials; None: not within the run)."""
    learn = [r for r in rs if r["mean_return"] is not None]
    evals = [r for r in rs if r["mean_policy_success"] is not None]
    out: dict[str, Any] = {}
    for thr, key in zip(RETURN_THRESHOLDS[task], _threshold_keys(task), strict=True):
        hit = next((r for r in learn if r["mean_return"] >= thr), None)
        out[key] = int(hit["trials"]) if hit else None
    first = next((r for r in evals if r["mean_policy_success"]), None)
    out["trials_to_mean_policy_success"] = int(first["trials_before"]) if first else None
    trial_success = next((r for r in learn if r["success_rate"] > 0), None)
    out["trials_to_first_successful_trial"] = (
        int(trial_success["trials"]) if trial_success else None
    )
    last = evals[-1] if evals else None
    out["final_mean_policy_success"] = bool(last["mean_policy_success"]) if last else None
    out["final_mean_policy_return"] = last["mean_policy_return"] if last else None
    recent = [bool(r["mean_policy_success"]) for r in evals[-10:]]
    out["mean_policy_success_last10"] = float(np.mean(recent)) if recent else None
    out["final_mean_return_last10"] = (
        float(np.mean([r["mean_return"] for r in learn[-10:]])) if learn else None
    )
    out["successful_trials"] = int(sum(sum(bool(x) for x in r["successes"]) for r in learn))
    return out


def summarise(
    experiment: str, task: str, specs: list[RunSpec], rows: list[dict[str, Any]], out: Path
) -> dict[str, Any]:
    """Per group: per-seed metrics (:func:`_run_metrics`) and their medians over seeds
    (a run that never got there counts as "more than the budget", infinity)."""
    groups: dict[str, dict[str, Any]] = {}
    for g in dict.fromkeys(s.group for s in specs):
        runs = [s for s in specs if s.group == g]
        per_seed = []
        diverged = 0
        for s in runs:
            m = _run_metrics([r for r in rows if r["run"] == s.name], task)
            per_seed.append({"seed": s.seed, **m})
            stop = _diverged(out, s)
            if stop is not None:
                per_seed[-1]["diverged_in_iteration"] = stop["iteration"]
                diverged += 1
        med = {
            k: _median_inf([p[k] for p in per_seed])
            for k in (*_threshold_keys(task), "trials_to_mean_policy_success")
        }
        groups[g] = {
            "seeds": per_seed,
            "median_trials": med,
            "seeds_with_mean_policy_success": sum(
                p["trials_to_mean_policy_success"] is not None for p in per_seed
            ),
            "seeds_ending_with_successful_mean_policy": sum(
                bool(p["final_mean_policy_success"]) for p in per_seed
            ),
            "final_mean_return_last10": _mean_std(
                [p["final_mean_return_last10"] for p in per_seed]
            ),
        }
        if diverged:
            groups[g]["seeds_diverged"] = diverged
    metrics: dict[str, Any] = {
        "experiment": experiment,
        "task": task,
        "groups": groups,
        "success_definition": _success_definition(task),
        "return_thresholds": list(RETURN_THRESHOLDS[task]),
        "budget_trials": max(int(r["trials"]) for r in rows),
    }
    if experiment == "fig4":
        metrics["ratios_pgpe_over_riwpgpe"] = _ratios(groups, "pgpe", "riwpgpe")
    if experiment in REUSE_COMPARISONS:
        c = REUSE_COMPARISONS[experiment]
        lo, hi = c.reuses
        metrics["reuse_ratio_L0_over_Lmax"] = {
            f"{c.label}{x:g}": _ratios(groups, f"{c.label}{x:g} L={lo}", f"{c.label}{x:g} L={hi}")
            for x in c.values
        }
    if experiment == "ablation":
        reuse, recursions = ABLATION_GRID[task]
        lo, hi = min(reuse), max(reuse)
        metrics["reuse_ratio_L0_over_Lmax"] = {
            f"S={S}": _ratios(groups, f"L={lo} S={S}", f"L={hi} S={S}") for S in recursions
        }
        best = f"L={hi} S={max(recursions)}"
        metrics["default_group"] = best
        for g in groups:
            if g.startswith("PGPE tuned"):
                metrics["ratio_pgpe_tuned_over_default"] = _ratios(groups, g, best)
        metrics["ratio_cmaes_over_default"] = _ratios(groups, "CMA-ES", best)
    return metrics


def _ratios(groups: dict[str, Any], a: str, b: str) -> dict[str, Any]:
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


def _success_definition(task: str) -> str:
    if task == "basketball":
        return "a shot whose tracked crossing of the goal plane is inside the ring radius"
    return "a trial whose pole stays within 0.3 rad of upright over the last 0.5 s"


def _mean_std(values: list[Any]) -> dict[str, float | None]:
    """Mean and std of the values that are not None (runs that diverged before learning
    have none); None where no value is left."""
    a = np.asarray([v for v in values if v is not None], dtype=float)
    if a.size == 0:
        return {"mean": None, "std": None}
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
    experiment: str, task: str, specs: list[RunSpec], rows: list[dict[str, Any]], png: Path
) -> Path:
    """Per group: the median over seeds of the iteration's mean return (thick) and each seed
    (thin) against trials; below, the mean policy's return per seed with its successes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    group_names = list(dict.fromkeys(s.group for s in specs))
    many = len(group_names) > 6
    fig, (ax, ax2) = plt.subplots(
        2, 1, figsize=(8, 7.5), sharex=True, gridspec_kw={"height_ratios": [1, 1]}
    )
    cmap = plt.get_cmap("turbo" if experiment == "fig5" else "tab10")
    for k, g in enumerate(group_names):
        runs = [s.name for s in specs if s.group == g]
        method = next(s.method for s in specs if s.group == g)
        if experiment == "fig5" or experiment == "ablation":
            colour: Any = cmap(k / max(1, len(group_names) - 1) if experiment == "fig5" else k)
            label = g
        else:
            colour = METHOD_COLOUR.get(method)
            label = METHOD_LABEL.get(method, g)
        curves, pol = [], []
        for n in runs:
            rs = [r for r in rows if r["run"] == n and r["mean_return"] is not None]
            curves.append(([r["trials"] for r in rs], [r["mean_return"] for r in rs]))
            ev = [r for r in rows if r["run"] == n and r["mean_policy_return"] is not None]
            pol.append(
                (
                    [r["trials_before"] for r in ev],
                    [r["mean_policy_return"] for r in ev],
                    [bool(r["mean_policy_success"]) for r in ev],
                )
            )
        # the median over the runs that went the whole way; a run that diverged (its
        # curve ends early) is drawn alone, ending in an x
        full = max(len(c[0]) for c in curves)
        whole = [c for c in curves if len(c[0]) == full]
        ended = len(curves) - len(whole)
        if ended:
            label += f" ({ended} of {len(curves)} diverged: x)"
        if full:
            x = np.asarray(whole[0][0], dtype=float)
            y = np.array([c[1] for c in whole], dtype=float)
            ax.plot(x, np.median(y, axis=0), color=colour, label=label, lw=1.8)
        for c in curves:
            if not many or len(c[0]) < full:
                ax.plot(c[0], c[1], color=colour, lw=0.5, alpha=0.35)
            if len(c[0]) < full and c[0]:
                ax.plot(c[0][-1:], c[1][-1:], "x", color=colour, ms=7)
        if not many:
            for xs, ys, ok in pol:
                ax2.plot(xs, ys, color=colour, lw=0.7, alpha=0.6)
                xs_a, ys_a = np.asarray(xs), np.asarray(ys, dtype=float)
                hit = np.asarray(ok, dtype=bool)
                ax2.plot(xs_a[hit], ys_a[hit], "o", color=colour, ms=2.5)
        else:
            n_ev = min(len(p[0]) for p in pol)
            if n_ev and not ended:
                yp = np.array([p[1][:n_ev] for p in pol], dtype=float)
                ax2.plot(pol[0][0][:n_ev], np.median(yp, axis=0), color=colour, lw=1.4)
    title = {
        "fig4": "Cart-pole swing-up: methods compared (cf. paper Fig. 4)",
        "fig5": "Cart-pole swing-up: number of recursions S (cf. paper Fig. 5)",
        "basketball": "Basketball shot, R-IW-PGPE N=10 L=10 S=10 (cf. paper Fig. 10)",
        "ablation": f"Ablation on the {task}: reuse window L x recursions S, and peers",
    }[experiment]
    if any(s.overrides.get("variant") == "paper" for s in specs):
        title += f"\nthe paper variant: eq. 4-7 as written, epsilon {PAPER_LEARNING_RATE:g}"
    n_seeds = len(specs) // len(group_names)
    ax.set_title(
        title + f"\nthick: median over {n_seeds} seeds" + ("" if many else "; thin: each seed"),
        fontsize=10,
    )
    ax.set_ylabel("mean return of the iteration's trials")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2 if many else 1, loc="lower right")
    ax2.set_ylabel(
        "return of the mean policy\n(dots: it succeeds)"
        if not many
        else "return of the mean policy\n(median over seeds)"
    )
    ax2.set_xlabel("trials")
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


def _curves(rows: list[dict[str, Any]], run: str) -> tuple[list[Any], ...]:
    """(trials, mean return) of the iterations and (trials before, return, success) of the
    mean-policy evaluations of one run."""
    rs = [r for r in rows if r["run"] == run and r["mean_return"] is not None]
    ev = [r for r in rows if r["run"] == run and r["mean_policy_return"] is not None]
    return (
        [r["trials"] for r in rs],
        [r["mean_return"] for r in rs],
        [r["trials_before"] for r in ev],
        [r["mean_policy_return"] for r in ev],
        [bool(r["mean_policy_success"]) for r in ev],
    )


def plot_ablation(task: str, specs: list[RunSpec], rows: list[dict[str, Any]], png: Path) -> Path:
    """One column per number of recursions S (a line per reuse window L) and one for the
    peers; top: the iteration's mean return, bottom: the mean policy's (dots: success).
    Thin lines are seeds, thick ones their median."""
    reuse, recursions = ABLATION_GRID[task]
    groups = list(dict.fromkeys(s.group for s in specs))
    peers = [g for g in groups if not g.startswith("L=")] + [f"L={max(reuse)} S={max(recursions)}"]
    columns = [[f"L={L} S={S}" for L in reuse] for S in recursions] + [peers]
    titles = [f"S = {S}" for S in recursions] + ["peers vs. the default"]
    n_seeds = len([s for s in specs if s.group == groups[0]])
    title = (
        f"Ablation on the {task}: reuse window L x recursions S, and peers "
        f"({n_seeds} seeds each: thin lines; thick: median)"
    )
    return _plot_columns(columns, titles, specs, rows, title, png)


def plot_reuse_comparison(
    experiment: str, specs: list[RunSpec], rows: list[dict[str, Any]], png: Path
) -> Path:
    """A reuse comparison (:data:`REUSE_COMPARISONS`): one column per setting, L = 0 against
    L = 100 in each; layout as :func:`plot_ablation`."""
    c = REUSE_COMPARISONS[experiment]
    columns = [[f"{c.label}{x:g} L={L}" for L in c.reuses] for x in c.values]
    titles = [c.column.format(f"{x:g}") for x in c.values]
    n_seeds = len({s.seed for s in specs})
    title = f"Reuse {c.question} (cart-pole; {n_seeds} seeds each: thin lines; thick: median)"
    return _plot_columns(columns, titles, specs, rows, title, png)


def _plot_columns(
    columns: list[list[str]],
    titles: list[str],
    specs: list[RunSpec],
    rows: list[dict[str, Any]],
    title: str,
    png: Path,
) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(
        2, len(columns), figsize=(4.2 * len(columns), 7), sharex=True, sharey="row", squeeze=False
    )
    palette = plt.get_cmap("tab10")
    for c, (names, col_title) in enumerate(zip(columns, titles, strict=True)):
        for k, g in enumerate(names):
            colour = palette(k)
            runs = [s.name for s in specs if s.group == g]
            curves = [_curves(rows, n) for n in runs]
            n_pts = min(len(cv[0]) for cv in curves)
            for cv in curves:
                axes[0, c].plot(cv[0], cv[1], color=colour, lw=0.5, alpha=0.35)
                axes[1, c].plot(cv[2], cv[3], color=colour, lw=0.5, alpha=0.35)
                hit = np.asarray(cv[4], dtype=bool)
                axes[1, c].plot(
                    np.asarray(cv[2])[hit],
                    np.asarray(cv[3], dtype=float)[hit],
                    "o",
                    color=colour,
                    ms=2,
                )
            y = np.array([cv[1][:n_pts] for cv in curves], dtype=float)
            axes[0, c].plot(curves[0][0][:n_pts], np.median(y, axis=0), color=colour, lw=2, label=g)
            n_ev = min(len(cv[2]) for cv in curves)
            yp = np.array([cv[3][:n_ev] for cv in curves], dtype=float)
            axes[1, c].plot(curves[0][2][:n_ev], np.median(yp, axis=0), color=colour, lw=2)
        axes[0, c].set_title(col_title, fontsize=10)
        axes[0, c].legend(fontsize=7, loc="lower right")
        axes[1, c].set_xlabel("trials")
        for ax in axes[:, c]:
            ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("mean return of the iteration's trials")
    axes[1, 0].set_ylabel("return of the mean policy (dots: success)")
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    plt.close(fig)
    return png


def basketball_test_shots(
    out: Path, specs: list[RunSpec], shots: int, noise: float
) -> dict[str, Any]:
    """``shots`` test shots with each run's final mean parameters, on the exact simulated
    robot and with torque noise, and a plot of the measured right-arm joint angles over the
    noisy ones (cf. Fig. 11)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from rpgpe_learner.experiments import evaluate

    keys = ("trials", "successes", "success_rate", "mean_return", "distance_m", "torque_noise")
    results: dict[str, Any] = {}
    for s in specs:
        stop = _diverged(out, s)
        if stop is not None:  # no final policy to shoot with
            results[s.name] = {"diverged_in_iteration": stop["iteration"]}
            continue
        exact = evaluate.evaluate_run(out / "runs" / s.name, trials=1, save=False)
        noisy = evaluate.evaluate_run(
            out / "runs" / s.name, trials=shots, torque_noise=noise, seed=s.seed, save=True
        )
        results[s.name] = {
            "exact": {k: exact[k] for k in keys},
            "with_noise": {k: noisy[k] for k in keys},
        }
        evaluate.plot_joint_spread(noisy, out / f"trajectories_{s.name}.png")
    return results
