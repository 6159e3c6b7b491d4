"""Smoke versions of the paper's experiments (one seed, a few iterations) end to end."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from rpgpe_learner import reproduce


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


def test_fig4_smoke_is_fair_and_complete(tmp_path: Path) -> None:
    m = reproduce.run_experiment("fig4", tmp_path, seeds=1, iterations=2, workers=2)
    rows = _rows(tmp_path / "fig4.csv")
    assert len(rows) == 4 * 2
    assert (tmp_path / "fig4.png").stat().st_size > 10_000
    first = {r["method"]: float(r["mean_return"]) for r in rows if r["iteration"] == "1"}
    # same seed, same initial rho: the PGPE family samples the same first trials
    assert first["pgpe"] == first["iwpgpe"] == first["riwpgpe"]
    assert set(m["groups"]) == set(reproduce.FIG4_METHODS)
    assert "trials_ratio_pgpe_over_riwpgpe" in m
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["experiment"] == "fig4"
    # resumable: a second invocation finds every run complete and runs nothing
    again = reproduce.run_experiment("fig4", tmp_path, seeds=1, iterations=2, workers=2)
    assert again["groups"] == m["groups"]


@pytest.mark.slow
def test_fig5_smoke_covers_every_s(tmp_path: Path) -> None:
    reproduce.run_experiment("fig5", tmp_path, seeds=1, iterations=1, workers=2)
    rows = _rows(tmp_path / "fig5.csv")
    assert sorted({r["group"] for r in rows}) == sorted(f"S={s}" for s in reproduce.FIG5_S)


@pytest.mark.slow
def test_basketball_smoke_with_test_shots(tmp_path: Path) -> None:
    m = reproduce.run_experiment(
        "basketball", tmp_path, seeds=1, iterations=1, workers=1, test_shots=2
    )
    shots = m["test_shots"]["riwpgpe_seed0"]
    assert shots["mean_parameters"]["shots"] == 2
    assert (tmp_path / "trajectories_riwpgpe_seed0.png").exists()
