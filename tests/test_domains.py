"""Which ROS domain a run uses: the user's, or a free one, recorded and reused on resume."""

from __future__ import annotations

import pytest
from rpgpe_learner.ros.transport import MAX_SAFE_DOMAIN_ID, choose_domain_id, domain_in_use


def test_explicit_domain_wins_and_must_be_safe(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ROS_DOMAIN_ID", "7")
    assert choose_domain_id(12, probe=lambda d: ["x"]) == (12, "--domain-id")
    with pytest.raises(ValueError, match=r"--domain-id: expected 0\.\.101 .*ephemeral.*got 150"):
        choose_domain_id(150)


def test_exported_ros_domain_id_is_honoured(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ROS_DOMAIN_ID", "42")
    assert choose_domain_id(probe=lambda d: pytest.fail("no probing")) == (42, "ROS_DOMAIN_ID")
    monkeypatch.setenv("ROS_DOMAIN_ID", "forty")
    with pytest.raises(ValueError, match="ROS_DOMAIN_ID: expected an integer, got 'forty'"):
        choose_domain_id()
    monkeypatch.setenv("ROS_DOMAIN_ID", "150")  # honoured, with the risk said
    domain, origin = choose_domain_id(probe=lambda d: pytest.fail("no probing"))
    assert domain == 150 and "ephemeral ports" in origin
    for bad in ("233", "-1"):
        monkeypatch.setenv("ROS_DOMAIN_ID", bad)
        with pytest.raises(ValueError, match=f"ROS_DOMAIN_ID: expected 0..232, got {bad}"):
            choose_domain_id()


def test_busy_domains_are_skipped(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("ROS_DOMAIN_ID", raising=False)
    tried: list[int] = []

    def probe(d: int) -> list[str]:
        tried.append(d)
        return ["/someone_else"] if len(tried) < 3 else []

    domain, origin = choose_domain_id(probe=probe)
    assert domain == tried[-1] and len(tried) == 3 and origin == "free (probed)"
    assert all(1 <= d <= MAX_SAFE_DOMAIN_ID for d in tried) and len(set(tried)) == 3
    with pytest.raises(ValueError, match=r"expected a free domain.*someone_else"):
        choose_domain_id(probe=lambda d: ["/someone_else"], tries=3)


@pytest.mark.ros
def test_the_probe_sees_a_node_on_its_domain() -> None:
    rclpy = pytest.importorskip("rclpy")
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=86)
    try:
        node = rclpy.create_node("someone_else", context=context)
        assert "/someone_else" in domain_in_use(86, wait=3.0)
        assert domain_in_use(87, wait=0.5) == []
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def test_resume_reuses_the_recorded_domain(
    tmp_path: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A run records its ROS_DOMAIN_ID (ros_run.json); --resume without one runs on it."""
    import json
    from pathlib import Path

    from rpgpe_learner.ros.transport import ROS_RUN_FILE, learn_over_ros, resume_over_ros

    monkeypatch.delenv("ROS_DOMAIN_ID", raising=False)
    run = Path(str(tmp_path)) / "r"
    domain, _ = choose_domain_id()
    kw = {"task_name": "cartpole", "method": "riwpgpe", "seed": 3, "run_dir": run}
    learn_over_ros(
        iterations=1, overrides={"trials": 2, "duration": 0.2}, progress=None, domain_id=domain,
        **kw,
    )  # fmt: skip
    assert json.loads((run / ROS_RUN_FILE).read_text())["domain_id"] == domain
    lines: list[str] = []
    summary = resume_over_ros(run, iterations=2, progress=lines.append)
    assert any(f"ROS_DOMAIN_ID {domain}: recorded in {ROS_RUN_FILE}" in ln for ln in lines), lines
    assert [r["iteration"] for r in summary["iterations"]] == [0, 1]


def test_a_test_never_takes_a_domain_with_nodes_on_it() -> None:
    """The tests' own domains are probed when chosen (conftest.free_domain): a node of
    another process on this machine makes the domain busy, the next one is taken."""
    import subprocess
    import sys

    from conftest import free_domain

    lo = free_domain(81, 81)  # 81, 82: no test file's range
    script = (
        "import rclpy, time; rclpy.init(domain_id=81); n = rclpy.create_node('squatter');"
        "print('up', flush=True); time.sleep(30)"
    )
    squatter = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert squatter.stdout is not None and squatter.stdout.readline().strip() == "up"
        assert lo == 81
        assert free_domain(81, 82) == 82
    finally:
        squatter.kill()
        squatter.wait()
