"""learner_node reads task parameters as nested keys of a params file (`cartpole.trials: 3`),
under the JSON `overrides` (rpgpe learn --set), and refuses changes once running."""

from __future__ import annotations

from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.parameter import Parameter  # noqa: E402
from rpgpe_learner.ros.learner_node import LearnerNode  # noqa: E402


def _node(tmp_path: Path, *params: Parameter) -> tuple[LearnerNode, object]:
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=77)
    node = LearnerNode(
        context=ctx, parameter_overrides=[Parameter("run_dir", value=str(tmp_path)), *params]
    )
    return node, ctx


def test_nested_task_keys_reach_the_task_and_overrides_win(tmp_path: Path) -> None:
    node, ctx = _node(
        tmp_path,
        Parameter("cartpole.trials", value=3),
        Parameter("cartpole.duration", value=0.5),
        Parameter("basketball.trials", value=7),  # another task's: not used
        Parameter("overrides", value='{"duration": 0.3}'),
    )
    try:
        assert node.overrides == {"trials": 3, "duration": 0.3}
        desc = node.describe_parameter("cartpole.trials")
        assert desc.read_only and "task parameter trials" in desc.description
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def test_without_nested_keys_the_overrides_are_the_json_ones(tmp_path: Path) -> None:
    node, ctx = _node(tmp_path, Parameter("task", value="basketball"))
    try:
        assert node.overrides == {}
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
