"""Benchmarks behind ``rpgpe bench <what>``; add entries to ``BENCHMARKS``."""

from __future__ import annotations

from collections.abc import Callable

from rpgpe_learner.benchmarks.core import bench_core


def bench_inprocess() -> int:
    from rpgpe_learner.benchmarks.inprocess import bench_inprocess as run

    return run()


def bench_sim() -> int:
    from robot_sim_bridge.bench import bench_sim as run

    run()
    return 0


def bench_tracker() -> int:
    from rpgpe_learner.benchmarks.inprocess import bench_tracker as run

    return run()


def bench_ros() -> int:
    from rpgpe_learner.benchmarks.ros import bench_ros as run

    return run()


def bench_model() -> int:
    from rpgpe_learner.benchmarks.model import bench_model as run

    return run()


BENCHMARKS: dict[str, Callable[[], int]] = {
    "core": bench_core,
    "sim": bench_sim,
    "inprocess": bench_inprocess,
    "tracker": bench_tracker,
    "ros": bench_ros,
    "model": bench_model,
}


def main(what: str) -> int:
    """Run one benchmark by name, or every registered one with ``"all"``."""
    if what == "all":
        codes = [fn() for fn in BENCHMARKS.values()]
        return max(codes) if codes else 0
    if what not in BENCHMARKS:
        raise ValueError(f"what: expected one of {['all', *BENCHMARKS]}, got {what!r}")
    return BENCHMARKS[what]()
