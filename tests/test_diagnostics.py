"""What a tell reports about its recursion (issue 25): the ESS at the first and the last
application of H, the KL of the whole step, the weight share by the stored sets' age; in
summary.json and in ``rpgpe plot``."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from rpgpe_learner.learning import learners, tasks
from rpgpe_learner.learning.trials import TrialBatch
from rpgpe_learner.runtime import loop

from rpgpe_learner import cli

os.environ.setdefault("MUJOCO_GL", "egl")


def test_share_by_age_sums_the_sets_by_their_age() -> None:
    oldest_first = np.arange(1.0, 13.0)  # 12 sets; the newest (age 0) carries 12
    shares = learners.share_by_age(oldest_first / oldest_first.sum())
    got = {k: v * oldest_first.sum() for k, v in shares.items()}
    assert got == pytest.approx(
        {"0": 12, "1": 11, "2": 10, "3": 9, "4": 8, "5-9": 7 + 6 + 5 + 4 + 3, "10+": 2 + 1}
    )
    assert learners.share_by_age(np.array([1.0])) == {
        "0": 1.0, "1": 0.0, "2": 0.0, "3": 0.0, "4": 0.0, "5-9": 0.0, "10+": 0.0,
    }  # fmt: skip


def test_a_tells_diagnostics_are_its_update_info() -> None:
    task = tasks.make_task("cartpole", {"trials": 4, "reuse": 3, "recursions": 4})
    learner = learners.make_learner("riwpgpe", task, 9)
    assert isinstance(learner, learners.PGPELearner)
    rng = np.random.default_rng(12345)
    for it in range(4):
        params, _ = learner.ask()
        returns = rng.normal(100.0, 30.0, params.shape[0])
        n = params.shape[0]
        batch = TrialBatch(returns, np.ones(n, bool), np.zeros(n, bool))
        diag = learner.tell(batch)
        info = learner.opt.last_update
        assert info is not None
        assert diag["ess_total"] == info.ess_total_first
        assert diag["ess_total_last"] == info.ess_total_last
        assert diag["kl"] == info.kl
        first, last = diag["share_by_age_first"], diag["share_by_age_last"]
        assert sum(first.values()) == pytest.approx(1.0)
        assert sum(last.values()) == pytest.approx(1.0)
        for age in range(it + 1):  # the sets stored so far, newest first
            assert first[str(age)] == pytest.approx(info.weight_share_first[::-1][age])
            assert last[str(age)] == pytest.approx(info.weight_share_last[::-1][age])
        assert all(first[str(age)] == 0.0 for age in range(it + 1, 5))
    assert diag["ess_total_last"] != diag["ess_total"]  # the recursion moved rho


def test_rpgpe_plot_shows_the_recursion_per_tell(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "r"
    overrides = {"trials": 4, "reuse": 2, "recursions": 3, "duration": 0.2}
    loop.learn(
        task_name="cartpole", method="riwpgpe", iterations=3, seed=4, run_dir=run,
        record=False, overrides=overrides, progress=None,
    )  # fmt: skip
    rows = json.loads((run / "summary.json").read_text())["iterations"]
    assert all("ess_total_last" in r["diagnostics"] for r in rows)
    assert rows[0]["diagnostics"]["share_by_age_first"]["0"] == 1.0
    assert cli.main(["plot", str(run)]) == 0
    png = Path(capsys.readouterr().out.strip())
    with Image.open(png) as img:  # four panels: returns, success, ESS and KL, share by age
        assert img.height > 1.5 * img.width
    cma = tmp_path / "cma"  # a method without a recursion: the two panels of before
    loop.learn(
        task_name="cartpole", method="cmaes", iterations=2, seed=4, run_dir=cma,
        record=False, overrides={"trials": 4, "duration": 0.2}, progress=None,
    )  # fmt: skip
    assert cli.main(["plot", str(cma)]) == 0
    with Image.open(Path(capsys.readouterr().out.strip())) as img:
        assert img.height < img.width
