"""rpgpe soak: a short soak over ROS reports memory, descriptors and time per trial with
nothing lost, and its check of the recordings finds a lost or a repeated message."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("rclpy")

from rpgpe_learner.benchmarks.soak import check_episode, soak
from rpgpe_learner.experience import messages, reader, store, writer

STEPS, DT_NS = 50, 2_000_000


@pytest.fixture(scope="module")
def soaked(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("soak") / "run"
    report = soak(out, trials=10, duration=STEPS * DT_NS / 1e9, interval=0.2, progress=None)
    return out, report


def test_a_short_soak_over_ros_reports_and_loses_nothing(soaked: tuple[Path, Any]) -> None:
    out, report = soaked
    assert report["trials"] == 10 and report["episodes_checked"] == 10
    assert report["episodes_with_lost_messages"] == [] and report["invalid_trials"] == 0
    assert set(report["rss_mib"]) == {"rpgpe", "sim_node", "bridge_node", "learner_node"}
    assert all(g["first"] > 10 for g in report["rss_mib"].values())  # MiB, read from /proc
    assert all(g["first"] >= 3 for g in report["open_fds"].values())
    assert len(report["seconds_per_trial_per_iteration"]) == 1
    assert (out / "soak.png").stat().st_size > 10_000
    assert json.loads((out / "soak.json").read_text())["trials"] == 10


def _rewrite(
    src: Path, dst: Path, drop: tuple[str, int] | None = None, dup: str | None = None
) -> Path:
    ep = reader.read_episode(src, raw=True)
    rows = sorted(
        ((t_ns, topic, data) for topic, msgs in ep.messages.items() for t_ns, data in msgs),
        key=lambda r: r[0],
    )
    with writer.EpisodeWriter(dst, topics={t: messages.TOPIC_TYPES[t] for t in ep.topics}) as bag:
        for t_ns, topic, data in rows:
            if drop is not None and (topic, t_ns) == drop:
                continue
            bag.write(topic, t_ns, data)
            if dup is not None and topic == dup and t_ns == 0:
                bag.write(topic, t_ns, data)
    return dst


def test_the_check_finds_a_lost_or_repeated_message(
    soaked: tuple[Path, Any], tmp_path: Path
) -> None:
    episode = store.list_episodes(soaked[0])[0]
    assert check_episode(episode, STEPS, DT_NS) is None
    lost = _rewrite(episode, tmp_path / "lost", drop=("/psmove/imu", 10 * DT_NS))
    assert check_episode(lost, STEPS, DT_NS) == (
        f"/psmove/imu: {STEPS} messages, expected {STEPS + 1} (1 missing, 0 extra)"
    )
    twice = _rewrite(episode, tmp_path / "twice", dup="/joint_states")
    assert check_episode(twice, STEPS, DT_NS) == (
        f"/joint_states: {STEPS + 2} messages, expected {STEPS + 1} (0 missing, 1 extra)"
    )
    assert check_episode(episode, STEPS + 1, DT_NS) is not None  # a step short
