"""An invalid trial over ROS (a stalled or lost message) is run again with the same
parameters, so an iteration keeps its N valid trials; after the last try it is given up."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np
from rpgpe_learner.runner import make_task

from rpgpe_learner import ros_backend


def _backend(failures: dict[int, int]) -> tuple[Any, list[tuple[int, float, bool]], list[str]]:
    """A CartPoleOverRos whose trials fail the first ``failures[row]`` times."""
    be = object.__new__(ros_backend.CartPoleOverRos)
    finished: list[tuple[int, float, bool]] = []
    logs: list[str] = []
    ros_backend._OverRos.__init__(be, None, "/tmp", record=False, mode="lockstep", log=logs.append)
    be.task = make_task("cartpole", {"trials": 3})
    tries: dict[float, int] = {}

    def trial(w: np.ndarray, explorer: Any) -> tuple[Any, str | None, list[Any]]:
        key = float(w[0, 0])
        tries[key] = tries.get(key, 0) + 1
        ep = SimpleNamespace(
            returns=np.array([10.0 * key]), success=lambda: np.array([False]),
            components=lambda: {"pole": np.array([1.0]), "tracking": np.array([0.0])},
            max_abs_psi_window=np.array([0.1]), k=10,
        )  # fmt: skip
        stalled = tries[key] <= failures.get(int(key), 0)
        return ep, ("step 3: no joint_states within 5.0 s" if stalled else None), []

    be._trial = trial
    be._finish = lambda row, w, ret, ok, *rest, **kw: finished.append((row, ret, ok))
    return be, finished, logs


def test_a_stalled_trial_is_run_again_with_the_same_parameters() -> None:
    be, finished, logs = _backend({1: 1})
    params = np.arange(3, dtype=float)[:, None] * np.ones((3, 4))
    batch = be.run(0, params)
    assert batch.valid.tolist() == [True, True, True]
    assert batch.returns.tolist() == [0.0, 10.0, 20.0]
    assert [f[0] for f in finished] == [0, 1, 2]  # one record and bag per trial
    assert be.retried == 1 and be.last_invalid == []
    assert any("running it again with the same parameters (try 2 of 3)" in m for m in logs)


def test_a_trial_that_fails_every_try_is_given_up() -> None:
    be, _, _ = _backend({2: 99})
    params = np.arange(3, dtype=float)[:, None] * np.ones((3, 4))
    batch = be.run(0, params)
    assert batch.valid.tolist() == [True, True, False]
    assert np.isnan(batch.returns[2])
    assert be.retried == be.attempts - 1 and [t for t, _ in be.last_invalid] == [2]
