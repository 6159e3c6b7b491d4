"""Issue 25's criteria (``experiments.protocol``) on hand-made runs: sustained success, the
final success share, and how a table shows them; luck (one successful evaluation, or a
streak one short) must not pass."""

from __future__ import annotations

import json
from pathlib import Path

from rpgpe_learner.experiments import metrics, protocol, tables

N = 10


def _run(out: Path, name: str, successes: list[bool], final: bool) -> protocol.RunSpec:
    """A run whose mean policy's evaluation before iteration i succeeded as ``successes[i]``
    and whose final evaluation as ``final``."""
    its = [
        {
            "iteration": i,
            "trials_so_far": N * (i + 1),
            "valid": N,
            "mean_return": 100.0,
            "max_return": 100.0,
            "success_rate": 0.0,
            "mean_policy_return": 400.0 if ok else 200.0,
            "mean_policy_success": ok,
            "successes": [],
        }
        for i, ok in enumerate(successes)
    ]
    doc = {
        "iterations": its,
        "final_mean_policy": {"return": 400.0 if final else 200.0, "success": final},
    }
    (out / "runs" / name).mkdir(parents=True)
    (out / "runs" / name / "summary.json").write_text(json.dumps(doc))
    return protocol.RunSpec(name, "cartpole", "riwpgpe", len(out.name), len(successes), {}, "g")


def _metrics(out: Path, spec: protocol.RunSpec) -> dict[str, object]:
    return metrics.run_metrics(metrics.collect(out, [spec]), "cartpole")


def test_sustained_success_is_the_start_of_the_first_full_streak(tmp_path: Path) -> None:
    assert protocol.SUSTAINED_ITERATIONS == 5 and protocol.FINAL_ITERATIONS == 10
    F, T = False, True
    cases = {
        # evaluations before iterations 0..n-1, then the final one
        "lucky": ([F, T, F, F, F, F, F, F], F, None, 10),  # one success: first, not sustained
        "four": ([F, T, T, T, T, F, F, F], F, None, 10),  # a streak one short
        "late": ([F, T, F, T, T, T, T, T], F, 30, 10),  # the streak from iteration 3
        "final": ([F, F, F, F, T, T, T, T], T, 40, 40),  # the final evaluation completes it
    }
    for name, (succ, final, sustained, first) in cases.items():
        m = _metrics(tmp_path, _run(tmp_path, name, succ, final))
        assert m["trials_to_sustained_success"] == sustained, name
        assert m["trials_to_mean_policy_success"] == first, name
    m = _metrics(tmp_path, _run(tmp_path, "share", [F] * 5 + [T, F, T, T, T, T, T, F, T], T))
    # the last 10 evaluations: the last 9 iterations' and the final one
    assert m["mean_policy_success_last10"] == 0.8


def test_the_criteria_table_ranks_by_them_and_keeps_first_success_secondary(
    tmp_path: Path,
) -> None:
    F, T = False, True
    specs = [
        _run(tmp_path, "a", [F, T, T, T, T, T, T, T, T, T, T], T),
        _run(tmp_path, "b", [T, F, F, F, F, F, F, F, F, F, F], F),
    ]
    specs = [protocol.RunSpec(s.name, s.task, s.method, k, s.iterations, {}, "g") for k, s in
             enumerate(specs)]  # fmt: skip
    m = metrics.summarise("x", "cartpole", specs, metrics.collect(tmp_path, specs), tmp_path)
    g = m["groups"]["g"]
    assert g["seeds_with_sustained_success"] == 1
    assert g["final_success_share"]["mean"] == 0.5  # 1.0 and 0.0
    assert g["median_trials"]["trials_to_sustained_success"] == float("inf")  # 10 and never
    text = tables.criteria_table(m)
    head, _, row = text.splitlines()[:3]
    assert head.index("sustained success") < head.index("first successful")  # secondary last
    assert "**> 110** (10, never)" in row and "1 of 2" in row and "**0.50** (1.00, 0.00)" in row


def test_tuning_by_the_stay_criteria_prefers_the_setting_that_stays(tmp_path: Path) -> None:
    """A setting whose mean policy keeps succeeding beats one with an earlier streak that is
    lost again (metrics.STAY_CRITERIA: the final share first); the old criterion, first
    success alone, picks the other."""
    F, T = False, True
    stays = [F] * 6 + [T] * 14  # a streak from iteration 6, held to the end
    flickers = [F, T, T, T, T, T] + [F, T] * 7  # an early streak, then half the time
    specs = []
    for label, succ in (("a", stays), ("b", flickers)):
        for seed in (100, 101, 102):
            s = _run(tmp_path, f"{label}_seed{seed}", succ, succ[-1])
            bound = {"hold_kl": 0.5 if label == "a" else 0.1}
            specs.append(
                protocol.RunSpec(s.name, "cartpole", "riwpgpe", seed, len(succ), bound, label)
            )
    stay = metrics.choose(tmp_path, specs, "cartpole", ("hold_kl",), metrics.STAY_CRITERIA)
    assert stay["chosen"] == {"hold_kl": 0.5}
    assert stay["criterion"].startswith("the highest mean mean policy success last10")
    first = metrics.choose(tmp_path, specs, "cartpole", ("hold_kl",))
    assert first["chosen"] == {"hold_kl": 0.1}
