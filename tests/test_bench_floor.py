"""The cart-pole floor of ``rpgpe bench inprocess``: what it measures and what it prints."""

from __future__ import annotations

import pytest
from rpgpe_learner.benchmarks import inprocess as bench_inprocess


def test_the_floor_times_the_physics_inside_the_batch_and_a_full_tell() -> None:
    f = bench_inprocess.cartpole_floor(repeats=1)
    assert f["steps"] == 1000 and f["robot_time"] == 20.0  # 10 trials x 2 s at 2 ms
    assert 0.0 < f["physics"] < f["batch"]
    assert f["tell"] > 0.0


def test_the_floor_line_leaves_the_budget_after_physics_and_tell(
    capsys: pytest.CaptureFixture[str],
) -> None:
    f = {"batch": 0.3, "physics": 0.1, "tell": 0.02, "steps": 1000.0, "robot_time": 20.0}
    bench_inprocess._report_floor(f, 100.0)
    line = capsys.readouterr().out
    # 20 s at 100x: 200 ms; minus 120 ms of physics and tell: 80 us per step; 200 us used
    assert "may take 200 ms" in line
    assert "leave 80 us per control step" in line
    assert "takes 200 us now" in line
