"""Where the runs of an experiment execute: a local process pool (one fresh interpreter per
run) or one Ray task per run on a cluster, the results written where the command runs. A
run whose summary already holds all its iterations is skipped, on either engine, so an
interrupted experiment resumes by running the same command again."""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

from rpgpe_learner.experiments.protocol import Options, RunSpec, pinned

#: where the runs execute: a local process pool, or tasks on a Ray cluster
ENGINES = ("local", "ray")


def complete(run_dir: Path, iterations: int) -> bool:
    try:
        doc = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError):
        return False
    if "diverged" in doc:  # ended by its estimator: running it again ends the same way
        return True
    return len(doc.get("iterations", [])) >= iterations and "final_mean_policy" in doc


def execute(args: tuple[RunSpec, str, bool]) -> tuple[str, float]:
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
            overrides=pinned(spec.task, dict(spec.overrides)),
            progress=progress,
        )
    except FloatingPointError as exc:
        path = run_dir / "summary.json"
        doc = json.loads(path.read_text())
        doc["diverged"] = {"iteration": len(doc["iterations"]), "message": str(exc)}
        jsonio.write_json(path, doc)
        print(f"  [{spec.name}] diverged in iteration {len(doc['iterations'])}: {exc}", flush=True)
    return spec.name, time.perf_counter() - t0


def execute_portable(spec: RunSpec, record: bool) -> tuple[str, float, dict[str, bytes]]:
    """Ray task: run one spec in a scratch directory of the worker's machine and return its
    files (summary.json, rho.npz, and its bags when ``record``), which the driver writes
    into its ``out``."""
    with tempfile.TemporaryDirectory(prefix="rpgpe-ray-") as tmp:
        name, wall = execute((spec, tmp, record))
        run_dir = Path(tmp) / "runs" / spec.name
        files = {
            p.relative_to(run_dir).as_posix(): p.read_bytes()
            for p in sorted(run_dir.rglob("*"))
            if p.is_file()
        }
    return name, wall, files


def store_run(out: Path, name: str, files: dict[str, bytes]) -> None:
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


def run_on_ray(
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
        task = ray.remote(num_cpus=1, max_retries=2)(execute_portable)
        pending = [task.remote(s, record) for s in todo]
        k = 0
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            name, wall, files = ray.get(done[0])
            store_run(out, name, files)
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


def run_all(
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
    todo = [s for s in specs if not complete(out / "runs" / s.name, s.iterations)]
    if record and todo:
        check_room_for_bags(out, todo)
    n_workers = max(1, min(workers or os.cpu_count() or 1, len(todo) or 1))
    where = f"{n_workers} worker(s)" if engine == "local" else f"Ray ({address or 'local'})"
    print(
        f"rpgpe reproduce: {len(specs)} runs, {len(specs) - len(todo)} already complete, "
        f"{len(todo)} to run on {where} -> {out}",
        flush=True,
    )
    if todo and engine == "ray":
        return run_on_ray(todo, out, address, workers or os.cpu_count() or 1, t0, record)
    if todo:
        # one BLAS thread per worker: the workers already fill the cores
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        ctx = mp.get_context("spawn")  # fresh interpreters: no inherited GL/DDS state
        with ctx.Pool(n_workers, maxtasksperchild=1) as pool:
            for k, (name, wall) in enumerate(
                pool.imap_unordered(execute, [(s, str(out), record) for s in todo]), 1
            ):
                print(
                    f"rpgpe reproduce: run {name} done in {wall:.0f} s ({k}/{len(todo)}, "
                    f"elapsed {time.perf_counter() - t0:.0f} s)",
                    flush=True,
                )
    return n_workers


def check_room_for_bags(out: Path, todo: list[RunSpec]) -> None:
    """Refuse ``--record`` up front when the disk of ``out`` cannot hold the bags of the
    runs to run (``runtime.loop.BAG_BYTES_PER_TRIAL``, an upper estimate, per trial of N per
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


def engine_options(options: Options) -> dict[str, Any]:
    """The keywords of :func:`run_all` that say where and how the runs execute."""
    return {"engine": options.engine, "address": options.address, "record": options.record}


def require_complete(specs: list[RunSpec], out: Path, experiment: str) -> None:
    """Raise ``ValueError`` naming the runs of ``specs`` that are not complete in ``out``
    (``--report`` reads an experiment's files, it runs nothing)."""
    missing = [s.name for s in specs if not complete(out / "runs" / s.name, s.iterations)]
    if missing:
        raise ValueError(
            f"{experiment} --report: expected the complete runs of the experiment in {out}, "
            f"got {len(missing)} of {len(specs)} missing or incomplete (e.g. {missing[0]}); "
            f"run it without --report first"
        )
