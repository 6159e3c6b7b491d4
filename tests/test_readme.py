"""The README's quoted output of ``make run`` is what the committed code prints (issue 24,
item 2). ``make run`` (the learned model, 16 iterations of 5 trials) is quoted from its
committed in-process run, and the committed code must still make that run: its first
iterations run here and must give the committed returns bit for bit (the transports give
the same returns, tests/test_ros_learning.py). ``make run METHOD=riwpgpe`` likewise, from
rpgpe reproduce stay's run of the same settings."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from rpgpe_learner import cli

ROOT = Path(__file__).resolve().parents[1]
MARK = "<!-- the output of make run: tests/test_readme.py checks it -->"
MARK_PAPER = "<!-- the output of make run METHOD=riwpgpe: tests/test_readme.py checks it -->"
#: make run's committed in-process twin (rpgpe reproduce model_more_starts, seed 0)
TWIN = ROOT / "results/model_more_starts/runs/starts8_seed0/summary.json"


def _make_defaults(name: str) -> list[str]:
    """Every ``name ?= value`` of the Makefile, in order (make run's METHOD=model branch
    first, then the other methods')."""
    found = re.findall(rf"^{name} \?= ?(\S*)$", (ROOT / "Makefile").read_text(), re.M)
    assert found, f"Makefile: expected '{name} ?= ...'"
    return found


def _make_default(name: str) -> str:
    return _make_defaults(name)[0]


def _set_overrides(value: str) -> dict[str, int]:
    pairs = [item.split("=", 1) for item in value.split()]
    return {k: int(v) for k, v in pairs}


def _final_lines(summary: dict[str, object]) -> list[str]:
    """The two lines ``rpgpe learn`` ends with, made from a summary as commands.py makes
    them (the quoted lines are checked against these, so a changed format fails too)."""
    from rpgpe_learner import commands

    assert "rpgpe: done: " in Path(commands.__file__).read_text()
    last = summary["iterations"][-1]  # type: ignore[index]
    final = summary["final_mean_policy"]  # type: ignore[index]
    verdict = "it holds the pole up" if final["success"] else "it does not hold the pole up yet"
    return [
        f"rpgpe: done: {last['trials_so_far']} trials, last mean return "
        f"{last['mean_return']:.3f}{commands.RETURN_SCALE['cartpole']}, success "
        f"{100 * last['success_rate']:.0f}%",
        f"rpgpe: mean policy (no exploration) after {final['after_trials']} trials: return "
        f"{final['return']:.3f}; {verdict}",
    ]


def test_the_quoted_make_run_output_is_the_committed_run_that_the_code_makes(
    tmp_path: Path,
) -> None:
    import json

    from rpgpe_learner.runtime import loop

    readme = (ROOT / "README.md").read_text()
    assert MARK in readme, "README.md: the quoted make run output lost its marker"
    block = readme.split(MARK, 1)[1].split("```", 2)[1]
    quoted = [line for line in block.splitlines() if line.startswith("rpgpe: ")]
    doc = json.loads(TWIN.read_text())
    assert quoted == _final_lines(doc), (
        f"README.md quotes {quoted}; {TWIN} gives {_final_lines(doc)}"
    )
    # the twin is make run's: its method, seed, iterations and trials
    method, seed = _make_default("METHOD"), int(_make_default("SEED"))
    its, overrides = int(_make_default("ITERATIONS")), _set_overrides(_make_default("SET"))
    assert (doc["method"], doc["seed"], len(doc["iterations"])) == (method, seed, its)
    assert doc["task_parameters"]["trials"] == overrides["trials"]
    # and the committed code makes it: its first iterations, here, bit for bit
    first = 2
    summary = loop.learn(task_name="cartpole", method=method, iterations=first, seed=seed,
                         run_dir=tmp_path / "twin", overrides=overrides, progress=None)  # fmt: skip
    for k in range(first):
        got, want = summary["iterations"][k]["returns"], doc["iterations"][k]["returns"]
        assert got == want, f"iteration {k + 1}: the committed code gives {got}, {TWIN} {want}"


def test_the_papers_make_run_output_is_the_committed_codes(tmp_path: Path) -> None:
    """``make run METHOD=riwpgpe`` (the Makefile's iterations for a method other than
    model, the seed): the README's figures are its committed in-process twin's, the
    iteration of rpgpe reproduce stay's default run at which make run ends (that run has
    today's defaults), and the committed code makes that run: its first iterations, here,
    bit for bit."""
    import json

    from rpgpe_learner.learning.tasks import make_task, recorded_overrides
    from rpgpe_learner.runtime import loop

    readme = " ".join((ROOT / "README.md").read_text().split())
    assert MARK_PAPER in readme, "README.md: the paper's make run output lost its marker"
    text = readme.split(MARK_PAPER, 1)[1][:600]
    seed, its = int(_make_default("SEED")), int(_make_defaults("ITERATIONS")[1])
    assert _make_defaults("SET")[1] == ""  # no --set for the other methods
    assert f"{its} iterations of 10 trials" in readme
    twin = ROOT / f"results/stay/runs/hold0.5_L100_seed{seed}/summary.json"
    doc = json.loads(twin.read_text())
    assert (doc["method"], doc["seed"]) == ("riwpgpe", seed)
    # the same task but for the learned model's own fields (model_*), which R-IW-PGPE never
    # reads (the run predates some of them)
    ran, now = (
        vars(t) for t in (make_task("cartpole", recorded_overrides(doc)), make_task("cartpole"))
    )
    assert {k: v for k, v in ran.items() if not k.startswith("model_")} == {
        k: v for k, v in now.items() if not k.startswith("model_")
    }
    rows = doc["iterations"]
    ends = rows[its]  # the mean policy after `its` iterations, as make run's last line
    verdict = (
        "it holds the pole up"
        if ends["mean_policy_success"]
        else ("it does not hold the pole up yet")
    )
    said = f'"return {ends["mean_policy_return"]:.3f}; {verdict}"'
    assert said in text, f"README.md: expected {said} after its marker ({twin})"
    last = f"{rows[its - 1]['mean_return']:.3f} in the last"
    assert last in text, f"README.md: expected the last mean return: {last}"
    first = 3
    summary = loop.learn(task_name="cartpole", method="riwpgpe", iterations=first, seed=seed,
                         run_dir=tmp_path / "twin", record=False, progress=None)  # fmt: skip
    for k in range(first):
        got, want = summary["iterations"][k]["returns"], rows[k]["returns"]
        assert got == want, f"iteration {k + 1}: the committed code gives {got}, {twin} {want}"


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
    trials = _set_overrides(_make_default("SET"))["trials"]
    assert _make_default("METHOD") == "model" and "with the learned model" in text
    assert f"for {_make_default('ITERATIONS')} iterations of {trials} trials" in text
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
    """The README's figures on ``make run``'s learned model: its twin has today's defaults
    (so make run gives it), and the over-seeds counts are rpgpe reproduce
    model_more_starts' metrics of its 8-start arm, over every seed it ran."""
    import json

    from rpgpe_learner.learning.tasks import make_task, recorded_overrides

    readme = " ".join((ROOT / "README.md").read_text().split())
    mark = "<!-- the model's make run: tests/test_readme.py checks these figures -->"
    assert mark in readme, "README.md: the model's paragraph lost its marker"
    text = readme.split(mark, 1)[1].split("\n## ", 1)[0][:900]
    doc = json.loads(TWIN.read_text())
    # the experiments pin hold_kl (protocol.PINNED_OVERRIDES), which --method model never
    # reads (only the PGPE learners' tell does): the run is today's make run otherwise
    ran = make_task("cartpole", {**recorded_overrides(doc), "hold_kl": 1.0})
    assert ran == make_task("cartpole", {"trials": 5, "hold_kl": 1.0})
    metrics = json.loads((ROOT / "results/model_more_starts/metrics.json").read_text())
    seeds = [
        s
        for label, g in metrics["groups"].items()
        if "8 perturbed starts" in label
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
