"""``rpgpe bench core``: one full R-IW-PGPE tell (L = 100, S = 100, N = 10, 240 parameters)
timed against its target."""

from __future__ import annotations

import copy
import time
from typing import Any

import numpy as np

from rpgpe_learner.learning.pgpe import RIWPGPE
from rpgpe_learner.learning.policies import FeedbackPolicy

#: Wall-clock target for one full R-IW-PGPE tell (L = 100, S = 100, N = 10, dim = 240).
CORE_TARGET_MS = 50.0
#: Robot time one iteration costs: N = 10 trials of 2 s (the cart-pole task).
ROBOT_SECONDS_PER_ITERATION = 20.0


def time_tells(repeats: int = 15) -> tuple[list[float], Any]:
    """Wall seconds of ``repeats`` full R-IW-PGPE tells at L = 100 (database full), S = 100,
    N = 10, dim = 240 (the cart-pole policy), each on a fresh copy of the same learner, and
    the last tell's info."""
    dim = FeedbackPolicy.cartpole(n_outputs=5).dim
    L, S, N = 100, 100, 10
    rng = np.random.default_rng(0)
    target = rng.standard_normal(dim)

    def returns(w: np.ndarray) -> np.ndarray:
        return -np.sum((w - target) ** 2, axis=1)

    # Fill the database with L + 1 data sets using cheap plain updates of rho, then time
    # full R-IW-PGPE tells (recursions=S) on fresh copies sharing that database.
    learner = RIWPGPE(np.zeros(dim), np.ones(dim), trials=N, reuse=L, recursions=0, seed=0)
    for _ in range(L + 1):
        learner.tell(returns(learner.ask()))
    learner.recursions = S
    samples = learner.ask()
    R = returns(samples)
    times = []
    info = None
    for _ in range(repeats):
        trial = copy.deepcopy(learner)
        t0 = time.perf_counter()
        info = trial.tell(R)
        times.append(time.perf_counter() - t0)
    return times, info


def bench_core(repeats: int = 15) -> int:
    """Time one full tell at L = 100 (database full), S = 100, N = 10, dim = 240.

    Returns 0 if the median meets ``CORE_TARGET_MS``, else 1.
    """
    L, S, N = 100, 100, 10
    dim = FeedbackPolicy.cartpole(n_outputs=5).dim
    times, info = time_tells(repeats)
    assert info is not None
    ms = np.array(times) * 1e3
    median = float(np.median(ms))
    p10, p90 = (float(x) for x in np.percentile(ms, [10, 90]))
    ok = median < CORE_TARGET_MS
    print("bench core: one R-IW-PGPE tell (Phase 2 + 3)")
    print(
        f"  L={L} (datasets stored: {info.n_datasets}, samples: {info.n_samples}), S={S} "
        f"(applications of H: {info.applications}), N={N}, dim={dim}, repeats={repeats}"
    )
    print(f"  median {median:.1f} ms   p10 {p10:.1f} ms   p90 {p90:.1f} ms")
    ratio = median / 1e3 / ROBOT_SECONDS_PER_ITERATION
    print(
        f"  ratio to robot time per iteration ({ROBOT_SECONDS_PER_ITERATION:.0f} s): "
        f"{ratio:.2e} ({ratio * 100:.3f} %)"
    )
    print(f"  target median < {CORE_TARGET_MS:.0f} ms: {'MET' if ok else 'NOT MET'}")
    return 0 if ok else 1
