"""The README's quoted output of ``make run`` is what the committed code prints: its
in-process twin (the same seed, iterations and defaults; the transports give the same
returns bit for bit, tests/test_ros_learning.py) runs here and must print the quoted lines
(issue 24, item 2)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from rpgpe_learner import cli

ROOT = Path(__file__).resolve().parents[1]
MARK = "<!-- the output of make run: tests/test_readme.py checks it -->"


def _make_default(name: str) -> str:
    m = re.search(rf"^{name} \?= (\S+)$", (ROOT / "Makefile").read_text(), re.M)
    assert m, f"Makefile: expected '{name} ?= ...'"
    return m.group(1)


def test_the_quoted_make_run_output_is_the_committed_codes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    readme = (ROOT / "README.md").read_text()
    assert MARK in readme, "README.md: the quoted make run output lost its marker"
    block = readme.split(MARK, 1)[1].split("```", 2)[1]
    quoted = [line for line in block.splitlines() if line.startswith("rpgpe: ")]
    assert len(quoted) == 2, quoted
    seed, iterations = _make_default("SEED"), _make_default("ITERATIONS")
    args = ["learn", "--task", "cartpole", "--method", "riwpgpe", "--seed", seed,
            "--iterations", iterations, "--no-record", "--quiet", "--run-dir",
            str(tmp_path / "twin")]  # fmt: skip
    assert cli.main(args) == 0
    printed = capsys.readouterr().out.splitlines()
    for line in quoted:
        assert line in printed, f"README.md quotes {line!r}; the committed code prints {printed}"


def _quick_start() -> str:
    readme = (ROOT / "README.md").read_text()
    return readme.split("## Quick start", 1)[1].split("\n## ", 1)[0]


def test_the_quick_start_says_what_make_run_does_as_the_makefile_does_it() -> None:
    """Issue 24, item 5: the machine's needs, where the run goes, its seed and length, its
    time and disk, each as the Makefile and the committed code have them."""
    text = " ".join(_quick_start().split())
    for need in ("python3-venv", "package index", "1.3 GB", "2-core machine", "MB"):
        assert need in text, f"the quick start no longer says {need!r}"
    makefile = (ROOT / "Makefile").read_text()
    assert "RUN_DIR ?= runs/demo_$(shell date +%Y%m%d_%H%M%S)" in makefile
    assert "`runs/demo_<date>_<time>/`" in text
    assert f"for {_make_default('ITERATIONS')} iterations of 10 trials" in text
    assert f"seed {_make_default('SEED')} (the learner's own default)" in text
    from rpgpe_learner.learning import tasks

    assert int(_make_default("SEED")) == tasks.learner_defaults()["seed"]  # not a chosen one


def test_requirements_point_only_inside_the_repository() -> None:
    for line in (ROOT / "requirements.txt").read_text().splitlines():
        words = line.split("#", 1)[0].split()
        assert not words or "==" in words[0], f"requirements.txt: expected name==version: {line}"
        assert not words or not words[0].startswith(("-", "/", "file:", ".")), line


def test_the_last_lines_give_the_return_a_scale_that_the_tasks_have() -> None:
    """The scale the final lines print is the tasks' own: the cart-pole's largest return
    (reward 1 every step) and the basketball's terminal reward at the ring's edge."""
    import numpy as np
    from rpgpe_learner.learning import tasks

    from rpgpe_learner import commands

    cp = tasks.make_task("cartpole")
    best = float(np.sum(cp.gamma ** np.arange(cp.steps)))
    assert f"of at most {best:.0f}:" in commands.RETURN_SCALE["cartpole"]
    bb = tasks.make_task("basketball")
    edge = tasks.basketball_terminal_reward(
        np.array([bb.ring_radius]), np.array([bb.goal_y]),
        alpha0=bb.alpha0, alpha1=bb.alpha1, goal_y=bb.goal_y,
    )[0]  # fmt: skip
    scale = commands.RETURN_SCALE["basketball"]
    assert f"of at most {bb.alpha0:.0f}:" in scale and f"terminal reward is {edge:.0f})" in scale


def test_video_help_says_that_iterations_and_trials_count_from_0(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with pytest.raises(SystemExit):
        cli.main(["video", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "iterations count from 0" in out and "counting from 0" in out


def test_the_model_runs_figures_are_the_committed_runs_of_todays_defaults() -> None:
    """The README's paragraph on ``make run METHOD=model``: its seed-0 line is the committed
    in-process run (the transports agree bit for bit, tests/test_ros_learning.py), that run
    has today's defaults (so the command quoted gives it), and the over-seeds counts are
    rpgpe reproduce model_starts' metrics."""
    import json

    from rpgpe_learner.learning.tasks import make_task, recorded_overrides

    readme = " ".join((ROOT / "README.md").read_text().split())
    mark = "<!-- the model's make run: tests/test_readme.py checks these figures -->"
    assert mark in readme, "README.md: the model's paragraph lost its marker"
    text = readme.split(mark, 1)[1].split("\n## ", 1)[0][:900]
    assert "make run METHOD=model ITERATIONS=16 SET=trials=5" in readme
    run = ROOT / "results/model_starts/runs/starts_seed0/summary.json"
    doc = json.loads(run.read_text())
    assert (doc["seed"], len(doc["iterations"])) == (0, 16)
    final = doc["final_mean_policy"]
    verdict = "it holds the pole up" if final["success"] else "it does not hold the pole up"
    assert f'"return {final["return"]:.3f}; {verdict}"' in text, text
    # the experiments pin hold_kl (protocol.PINNED_OVERRIDES), which --method model never
    # reads (only the PGPE learners' tell does): the run is today's make run otherwise
    ran = make_task("cartpole", {**recorded_overrides(doc), "hold_kl": 1.0})
    assert ran == make_task("cartpole", {"trials": 5, "hold_kl": 1.0})
    metrics = json.loads((ROOT / "results/model_starts/metrics.json").read_text())
    seeds = [
        s
        for label, g in metrics["groups"].items()
        if "perturbed starts" in label
        for s in g["seeds"]
    ]
    assert sorted(s["seed"] for s in seeds) == list(range(15))
    held = sum(s["final_mean_policy_success"] for s in seeds)
    robust = sum(s["final_robustness"] >= 18 for s in seeds)
    sustained = [s["trials_to_sustained_success"] for s in seeds]
    reached = [t for t in sustained if t is not None]
    assert f"holds the pole in {held} of 15" in text, text
    assert f"in {robust} of 15" in text, text
    assert f"{len(reached)} of 15 reach sustained" in text, text
    assert f"after {min(reached)}-{max(reached)} trials" in text, text
