"""The learner does not get worse at staying learned (issue 25, item 5).

Registered before the runs, and fixed since: the default cart-pole learner (learner_node.yaml,
in-process, nothing overridden) learns for 60 iterations on each of the seeds 301, 302 and
303, which no doc, experiment or other test uses; the measure is how many of the last 10
evaluations of the mean policy (those before iterations 51-59 and the final one) succeed,
summed over the three seeds (0-30). The test fails when that count falls below the committed
code's (``COMMITTED``): a change that makes the learner lose or miss the swing-up more often
on these seeds fails it, one that makes it better passes and should raise ``COMMITTED``
to the new count. Checked against mutants: with ``hold_kl`` off the count is 20, with
epsilon 0.1 instead of 0.2 it is 5 (the committed code: 23; about 45 s on 2 cores). The runs
are deterministic (a seed gives the same run on any machine these tests pass on), so there is
no tolerance: the count is exact.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

SEEDS = (301, 302, 303)
ITERATIONS = 60
LAST = 10
#: the committed code's count (of 30): see the module docstring
COMMITTED = 23


def _final_successes(args: tuple[int, str]) -> list[bool]:
    seed, run = args
    from rpgpe_learner.runtime import loop

    doc = loop.learn(
        task_name="cartpole", method="riwpgpe", iterations=ITERATIONS, seed=seed,
        run_dir=Path(run), record=False, overrides={}, progress=None,
    )  # fmt: skip
    rows = doc["iterations"]
    evals = [bool(r["mean_policy_success"]) for r in rows[ITERATIONS - LAST + 1 :]]
    return [*evals, bool(doc["final_mean_policy"]["success"])]


def final_success_count(tmp: Path) -> tuple[int, list[list[bool]]]:
    jobs = [(s, str(tmp / f"seed{s}")) for s in SEEDS]
    with ProcessPoolExecutor(max_workers=min(len(SEEDS), os.cpu_count() or 1)) as pool:
        per_seed = list(pool.map(_final_successes, jobs))
    assert all(len(x) == LAST for x in per_seed)
    return sum(sum(x) for x in per_seed), per_seed


def test_the_final_success_count_of_fixed_seeds_does_not_drop(tmp_path: Path) -> None:
    count, per_seed = final_success_count(tmp_path)
    assert COMMITTED is not None
    assert count >= COMMITTED, (
        f"the mean policy succeeds in {count} of the last {LAST} evaluations of seeds {SEEDS} "
        f"(per seed {[sum(x) for x in per_seed]}); the committed code: {COMMITTED}"
    )
