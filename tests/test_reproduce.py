"""Smoke versions of the paper's experiments (one seed, a few iterations) end to end."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import pytest
from rpgpe_learner.experiments import (
    ablation,
    bound,
    engine,
    fig4,
    fig5,
    metrics,
    plots,
    protocol,
    reproduce,
    trust,
)
from rpgpe_learner.learning import tasks
from rpgpe_learner.learning.tasks import CARTPOLE_JOINTS


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


def test_fig4_smoke_is_fair_and_complete(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    m = reproduce.run_experiment("fig4", tmp_path, seeds=1, iterations=2, workers=2)
    printed = capsys.readouterr().out
    # the run prints its tables; --report prints the same from its files and writes nothing
    files = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*")}
    tables = reproduce.report("fig4", tmp_path)
    assert tables and printed.endswith(tables)
    assert "| pgpe | **" in tables and "PGPE over R-IW-PGPE" in tables
    assert {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*")} == files
    rows = _rows(tmp_path / "fig4.csv")
    assert len(rows) == 4 * (2 + 1)  # two iterations and the final evaluation per run
    assert (tmp_path / "fig4.png").stat().st_size > 10_000
    first = {r["method"]: float(r["mean_return"]) for r in rows if r["iteration"] == "1"}
    assert protocol.RETURN_THRESHOLDS["cartpole"] == (250.0, 300.0)
    # same seed, same initial rho: the PGPE family samples the same first trials
    assert first["pgpe"] == first["iwpgpe"] == first["riwpgpe"]
    assert set(m["groups"]) == set(fig4.FIG4_METHODS)
    assert set(m["ratios_pgpe_over_riwpgpe"]) == {
        "trials_to_return_250",
        "trials_to_return_300",
        "trials_to_mean_policy_success",
        "trials_to_sustained_success",
    }
    # issue 25's criteria, final robustness included, in the metrics and the tables
    per_seed = m["groups"]["riwpgpe"]["seeds"][0]
    assert {"trials_to_sustained_success", "mean_policy_success_last10"} <= set(per_seed)
    assert isinstance(per_seed["final_robustness"], int)
    assert m["robustness"]["trials"] == protocol.ROBUSTNESS_TRIALS
    # every iteration evaluated the mean policy, and the run's final policy too
    evals = [r for r in rows if r["mean_policy_return"] != ""]
    assert len(evals) == 4 * 3
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["experiment"] == "fig4"
    # resumable: a second invocation finds every run complete and runs nothing
    again = reproduce.run_experiment("fig4", tmp_path, seeds=1, iterations=2, workers=2)
    assert again["groups"] == m["groups"]


@pytest.mark.slow
def test_fig5_smoke_covers_every_s(tmp_path: Path) -> None:
    reproduce.run_experiment("fig5", tmp_path, seeds=1, iterations=1, workers=2)
    rows = _rows(tmp_path / "fig5.csv")
    assert sorted({r["group"] for r in rows}) == sorted(f"S={s}" for s in fig5.FIG5_S)


@pytest.mark.slow
def test_basketball_smoke_with_test_shots(tmp_path: Path) -> None:
    m = reproduce.run_experiment(
        "basketball", tmp_path, seeds=1, iterations=1, workers=1, test_shots=2
    )
    shots = m["test_shots"]["riwpgpe_seed0"]
    assert shots["exact"]["trials"] == 1 and shots["with_noise"]["trials"] == 2
    assert shots["with_noise"]["torque_noise"] == 0.02
    assert (tmp_path / "trajectories_riwpgpe_seed0.png").exists()
    assert (tmp_path / "runs" / "riwpgpe_seed0" / "evaluation.json").exists()


def test_ablation_smoke_tunes_both_methods_on_seeds_it_never_evaluates(tmp_path: Path) -> None:
    m = reproduce.run_experiment(
        "ablation", tmp_path, seeds=1, iterations=1, workers=2, tuning_seeds=(100,)
    )
    tuning = m["tuning"]
    assert set(tuning) == {"pgpe", "riwpgpe"}
    for t in tuning.values():
        assert t["seeds"] == [100]  # never an evaluation seed (0)
    assert tuning["pgpe"]["chosen"]["learning_rate"] in ablation.PGPE_LEARNING_RATES["cartpole"]
    chosen = tuning["riwpgpe"]["chosen"]
    assert chosen["learning_rate"] in ablation.RIW_TUNING["cartpole"][0]
    assert chosen["max_std_shift"] in ablation.RIW_TUNING["cartpole"][1]
    assert len(tuning["riwpgpe"]["grid"]) == 4
    groups = set(m["groups"])
    assert {"L=0 S=0", "L=100 S=100", "CMA-ES", "paper variant (eq. 4-7)"} <= groups
    assert {"default without truncation", "default without the sigma bound"} <= groups
    assert any(g.startswith("PGPE tuned") for g in groups)
    assert set(m["reuse_ratio_L0_over_Lmax"]) == {"S=0", "S=10", "S=100"}
    # the grid runs use the step control chosen for R-IW-PGPE
    doc = json.loads((tmp_path / "runs" / next(
        p.name for p in (tmp_path / "runs").iterdir() if p.name.startswith("L100_S100")
    ) / "summary.json").read_text())  # fmt: skip
    assert doc["overrides"]["learning_rate"] == chosen["learning_rate"]
    assert (tmp_path / "ablation.png").stat().st_size > 10_000


def test_basketball_ablation_plan_tunes_pgpe_only_and_compares_reuse_at_s10():
    """The basketball's budgeted ablation: PGPE's grid on the tuning seeds, no R-IW-PGPE
    tuning runs (one setting), and L in {0, 10} at S=10 beside tuned PGPE and CMA-ES."""
    tune = reproduce.plan("ablation", seeds=5, iterations=3, task="basketball")
    assert {s.method for s in tune} == {"pgpe"}
    assert len(tune) == len(ablation.PGPE_LEARNING_RATES["basketball"]) * 3 >= 12
    assert not {s.seed for s in tune} & set(range(5))
    chosen = {
        "pgpe": {"learning_rate": 1.0},
        "riwpgpe": {"learning_rate": 0.2, "max_std_shift": 1.1},
    }
    ev = reproduce.plan("ablation", seeds=5, iterations=3, task="basketball", tuned=chosen)
    groups = {s.group for s in ev}
    assert groups == {"L=0 S=10", "L=10 S=10", "PGPE tuned (lr=1)", "CMA-ES"}
    assert len(ev) == 20


@pytest.mark.parametrize(
    ("experiment", "key", "label", "values"),
    [
        ("trust", "max_mean_kl", "KL<=", trust.TRUST_KL),
        ("bound", "bound_penalty", "lambda=", bound.BOUND_PENALTIES),
        ("dims", "joints", "joints=", (2.0, 5.0)),
        ("batch", "trials", "N=", (5.0, 20.0)),
    ],
)
def test_reuse_comparisons_differ_only_in_l(
    experiment: str, key: str, label: str, values: tuple[float, ...]
) -> None:
    specs = reproduce.plan(experiment, seeds=5, iterations=100)
    assert len(specs) == len(values) * 2 * 5
    for x in values:
        lo = [s for s in specs if s.group == f"{label}{x:g} L=0"]
        hi = [s for s in specs if s.group == f"{label}{x:g} L=100"]
        assert [s.seed for s in lo] == [s.seed for s in hi] == [0, 1, 2, 3, 4]
        for a, b in zip(lo, hi, strict=True):
            assert a.overrides["reuse"] == 0 and b.overrides["reuse"] == 100
            assert {**a.overrides, "reuse": 100} == b.overrides  # nothing else differs
            assert b.overrides["recursions"] == 100
            if key == "joints":  # x of the paper's five joints, the left shoulder pitch among them
                assert len(b.overrides[key]) == x
                assert set(b.overrides[key]) <= set(CARTPOLE_JOINTS)
                assert "l_shoulder_pitch" in b.overrides[key]
                task = tasks.make_task("cartpole", {"joints": b.overrides[key]})
                assert task.policy().dim == 48 * x
            elif key == "trials":  # N trials per iteration, the same budget of trials
                assert a.overrides[key] == b.overrides[key] == x
                assert a.iterations * x == b.iterations * x == 100 * 10
            else:
                assert b.overrides[key] == x
            assert a.method == b.method == "riwpgpe" and a.task == "cartpole"


def test_ray_engine_gives_the_local_results_and_resume_spans_engines(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The same runs on a local Ray instance (started by the test) as on the process pool:
    identical returns and rho; runs completed by one engine are skipped by the other."""
    import numpy as np

    local, on_ray = tmp_path / "local", tmp_path / "ray"
    reproduce.run_experiment("fig4", local, seeds=1, iterations=2, workers=2)
    names = sorted(p.name for p in (local / "runs").iterdir())
    assert len(names) == 4
    (on_ray / "runs").mkdir(parents=True)
    for name in names[:2]:  # half of the experiment done by the local engine
        shutil.copytree(local / "runs" / name, on_ray / "runs" / name)
    capsys.readouterr()
    m = reproduce.run_experiment("fig4", on_ray, seeds=1, iterations=2, workers=2, engine="ray")
    out = capsys.readouterr().out
    assert "4 runs, 2 already complete, 2 to run on Ray (local)" in out
    assert m["engine"] == "ray"
    assert sorted(p.name for p in (on_ray / "runs").iterdir()) == names  # no temp dirs left
    for name in names:
        a = json.loads((local / "runs" / name / "summary.json").read_text())
        b = json.loads((on_ray / "runs" / name / "summary.json").read_text())
        assert [r["returns"] for r in a["iterations"]] == [r["returns"] for r in b["iterations"]]
        assert a["final_mean_policy"]["return"] == b["final_mean_policy"]["return"]
        with (
            np.load(local / "runs" / name / "rho.npz") as ra,
            np.load(on_ray / "runs" / name / "rho.npz") as rb,
        ):
            assert all(np.array_equal(ra[k], rb[k]) for k in ra.files)
    again = reproduce.run_experiment("fig4", on_ray, seeds=1, iterations=2, workers=2)
    assert "4 already complete, 0 to run" in capsys.readouterr().out
    assert again["groups"] == m["groups"]


def test_a_run_whose_estimator_diverges_is_a_result_not_a_failure(tmp_path: Path) -> None:
    """The paper's estimator can diverge (it did on the basketball in iteration 1): the run
    is recorded as diverged with the iterations before, the experiment goes on, its tables
    count the run as never reaching a threshold, its plot draws the run apart, and resume
    does not run it again."""
    paper = {"variant": "paper", "learning_rate": protocol.PAPER_LEARNING_RATE}
    ok = protocol.RunSpec("ok", "cartpole", "riwpgpe", 0, 2, paper, "g")
    bad = protocol.RunSpec(
        "bad", "cartpole", "riwpgpe", 1, 2, {"variant": "paper", "learning_rate": 1e300}, "g"
    )
    specs = [ok, bad]
    engine.run_all(specs, tmp_path, 2, 0.0)
    doc = json.loads((tmp_path / "runs" / "bad" / "summary.json").read_text())
    assert doc["diverged"]["iteration"] == 0 and "finite rho" in doc["diverged"]["message"]
    assert doc["iterations"] == []
    assert engine.complete(tmp_path / "runs" / "bad", 2)
    assert engine.complete(tmp_path / "runs" / "ok", 2)
    rows = metrics.collect(tmp_path, specs)
    m = metrics.summarise("fig5", "cartpole", specs, rows, tmp_path)
    g = m["groups"]["g"]
    assert g["seeds_diverged"] == 1
    per = {p["seed"]: p for p in g["seeds"]}
    assert per[1]["diverged_in_iteration"] == 0 and "diverged_in_iteration" not in per[0]
    assert per[1]["trials_to_return_250"] is None and per[1]["final_mean_return_last10"] is None
    assert g["final_mean_return_last10"]["mean"] == per[0]["final_mean_return_last10"]
    png = plots.plot_experiment("fig5", fig5.TITLE, specs, rows, tmp_path / "p.png")
    assert png.stat().st_size > 10_000
    # resume: nothing left to run (the diverged run is not started again)
    stamp = (tmp_path / "runs" / "bad" / "summary.json").stat().st_mtime_ns
    engine.run_all(specs, tmp_path, 2, 0.0)
    assert (tmp_path / "runs" / "bad" / "summary.json").stat().st_mtime_ns == stamp


def test_record_writes_every_episode_and_changes_no_result(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``rpgpe reproduce --record``: the same runs as without (returns bit for bit), plus one
    bag per trial that the independent mcap reader reads; a disk that cannot take the bags
    is refused before anything runs."""
    from mcap.reader import make_reader
    from rpgpe_learner.experience import store

    spec = protocol.RunSpec("r", "cartpole", "riwpgpe", 3, 2, {}, "g")
    engine.run_all([spec], tmp_path / "plain", 1, 0.0)
    engine.run_all([spec], tmp_path / "rec", 1, 0.0, record=True)
    docs = [
        json.loads((tmp_path / d / "runs/r/summary.json").read_text()) for d in ("plain", "rec")
    ]
    assert [r["returns"] for r in docs[0]["iterations"]] == [
        r["returns"] for r in docs[1]["iterations"]
    ]
    assert not list((tmp_path / "plain/runs/r").rglob("*.mcap"))
    for it in range(2):
        for trial in range(10):
            bag = store.episode_path(tmp_path / "rec/runs/r", it, trial)
            with open(next(bag.glob("*.mcap")), "rb") as f:
                topics = {ch.topic for _, ch, _ in make_reader(f).iter_messages()}
            assert {"/joint_states", "/cartpole/joint_states", "/rpgpe/trials"} <= topics
    # 2 iterations x 10 trials need up to 20 MiB of bags: a disk with 50 MiB free is refused
    # (the reserve is 64 MiB), before any run starts
    usage = shutil.disk_usage(tmp_path)
    monkeypatch.setattr(engine.shutil, "disk_usage", lambda p: usage._replace(free=50 * 2**20))
    with pytest.raises(ValueError, match=r"--record: expected room for the bags of 1 runs"):
        engine.run_all([spec], tmp_path / "full", 1, 0.0, record=True)
    assert not (tmp_path / "full" / "runs").exists()


def test_fixed_protocols_refuse_what_they_fix_and_report_needs_a_complete_experiment(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from rpgpe_learner import cli

    for extra in (["--seeds", "3"], ["--iterations", "20"], ["--variant", "paper"]):
        code = cli.main(["reproduce", "wide_tuning", "--out", str(tmp_path / "w"), *extra])
        err = capsys.readouterr().err
        assert code == 2 and err.count("\n") == 1 and "fixed by its protocol" in err, err
        assert extra[0] in err
    assert not (tmp_path / "w").exists()  # refused before anything ran or was written
    code = cli.main(["reproduce", "fig5", "--out", str(tmp_path / "none"), "--report"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "metrics.json" not in err, err
    (tmp_path / "empty").mkdir()
    code = cli.main(["reproduce", "more_seeds", "--out", str(tmp_path / "empty"), "--report"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "missing or incomplete" in err, err
    assert list((tmp_path / "empty").iterdir()) == []


ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    ("experiment", "folder", "page"),
    [
        ("fig4", "fig4", "fig4"),
        ("fig5", "fig5_paper", "fig5"),
        ("dims", "dims", "dims"),
        ("batch", "batch", "batch"),
        ("wide_tuning", "wide_tuning", "wide_tuning"),
        ("more_seeds", "more_seeds", "more_seeds"),
        ("batch5_peers", "batch5_peers", "batch5_peers"),
        ("stay", "stay", "stay"),
        ("model", "model", "model"),
        ("model_choice", "model_choice", "model"),
        ("model_starts", "model_starts", "model"),
        ("model_more_starts", "model_more_starts", "model"),
    ],
)
def test_the_published_tables_are_what_the_committed_files_give(
    experiment: str, folder: str, page: str
) -> None:
    """Every table row that --report prints from results/<folder> is on its page of
    docs/investigations/ as printed: a changed result or a hand-edited number fails here."""
    tables = reproduce.report(experiment, ROOT / "results" / folder, results=ROOT / "results")
    text = (ROOT / "docs" / "investigations" / f"{page}.md").read_text()
    rows = [line for line in tables.splitlines() if line.startswith("| ")]
    assert rows, tables
    missing = [row for row in rows if row not in text]
    assert not missing, f"docs/investigations/{page}.md lacks rows of {folder}: {missing[:3]}"
