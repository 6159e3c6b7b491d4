"""The nodes' shared wiring (rpgpe_common.node): parameter descriptions from a params file's
comments, read-only parameters with their ranges, the latched drop counter, and main()'s
exit codes (2 and one stderr line for a bad parameter, 0 on Ctrl-C, run's own code)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

pytestmark = pytest.mark.ros

rclpy = pytest.importorskip("rclpy")

from rclpy.exceptions import ParameterException  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile  # noqa: E402
from rpgpe_common.node import (  # noqa: E402
    DropCounter,
    config_rows,
    declare_read_only,
    read_only_descriptor,
    yaml_comments,
)
from std_msgs.msg import UInt32  # noqa: E402

#: 88: this file's in-process nodes, 89: its node processes (test_ros_learning.new_domain)
DOMAIN, PROCESS_DOMAIN = 88, 89

PARAMS_FILE = """\
demo_node:
  ros__parameters:
    # the mass of the cart,
    # in kg
    mass: 1.5
    length: 0.3  # m, of the pole
    # a comment with a blank line after it describes nothing

    plain: 7
    repeated: 1  # the first one
    nested:
      repeated: 2  # the second one
"""


def test_yaml_comments_take_the_inline_comment_else_the_block_above(tmp_path: Path) -> None:
    path = tmp_path / "demo_node.yaml"
    path.write_text(PARAMS_FILE)
    assert yaml_comments(path) == {
        "mass": "the mass of the cart, in kg",
        "length": "m, of the pole",
        "repeated": "the first one",
    }


def test_the_descriptor_is_read_only_with_the_range_of_the_value_type() -> None:
    d = read_only_descriptor("m, of the pole", 0.3, (0.0, 2.0))
    assert d.read_only and d.description == "m, of the pole (read at start-up)"
    assert not d.integer_range and len(d.floating_point_range) == 1
    r = d.floating_point_range[0]
    assert (r.from_value, r.to_value) == (0.0, 2.0)
    d = read_only_descriptor("frames", 50, (1, 100))
    assert not d.floating_point_range and len(d.integer_range) == 1
    assert (d.integer_range[0].from_value, d.integer_range[0].to_value) == (1, 100)
    d = read_only_descriptor("lockstep | realtime", "lockstep")
    assert not d.integer_range and not d.floating_point_range
    with pytest.raises(TypeError, match="bool"):
        read_only_descriptor("a switch", True, (0, 1))


@pytest.fixture(scope="module")
def context() -> Iterator[Any]:
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=DOMAIN)
    yield ctx
    ctx.try_shutdown()


def test_a_block_is_declared_read_only_and_its_values_returned(
    context: Any, tmp_path: Path
) -> None:
    from rclpy.parameter import Parameter

    path = tmp_path / "demo_node.yaml"
    path.write_text(PARAMS_FILE)
    rows = config_rows({"mass": 1.5, "plain": 7}, path, {"mass": (0.1, 10.0)})
    assert rows == [
        ("mass", 1.5, "the mass of the cart, in kg", (0.1, 10.0)),
        ("plain", 7, "config/demo_node.yaml", None),  # no comment: the file is named
    ]
    node = rclpy.create_node(
        "demo_node", context=context, parameter_overrides=[Parameter("mass", value=2.5)]
    )
    try:
        assert declare_read_only(node, rows) == {"mass": 2.5, "plain": 7}
        ros = [("mode", "lockstep", "lockstep | realtime"), ("depth", 10, "depth", (1, 100))]
        assert declare_read_only(node, ros, prefix="ros.") == {
            "ros.mode": "lockstep",
            "ros.depth": 10,
        }
        d = node.describe_parameter("mass")
        assert d.read_only and d.description == "the mass of the cart, in kg (read at start-up)"
        assert d.floating_point_range[0].to_value == 10.0
        d = node.describe_parameter("ros.depth")
        assert d.read_only and d.integer_range[0].to_value == 100
        result = node.set_parameters([Parameter("ros.mode", value="realtime")])[0]
        assert not result.successful and "read-only" in result.reason
    finally:
        node.destroy_node()
    node = rclpy.create_node(
        "demo_node", context=context, parameter_overrides=[Parameter("mass", value=20.0)]
    )
    try:
        with pytest.raises(ParameterException, match="mass"):  # outside the declared range
            declare_read_only(node, rows)
    finally:
        node.destroy_node()


def test_the_drop_counter_latches_its_count_and_logs_each_counter(
    context: Any, capfd: pytest.CaptureFixture[str]
) -> None:
    node = rclpy.create_node("drop_demo", context=context)
    listener = rclpy.create_node("drop_listener", context=context)
    try:
        drop = DropCounter(node, "demo/dropped")
        gap = DropCounter(node, "demo/gaps", what="gap")
        drop("demo/in: expected a finite value, got nan")
        drop("demo/in: expected a finite value, got inf")  # within the second: not logged
        gap("demo/in stamped 80 ms after the previous one")
        assert (drop.count, gap.count) == (2, 1)
        got: dict[str, list[int]] = {"/demo/dropped": [], "/demo/gaps": []}
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        for topic, seen in got.items():  # subscribed after the drops: latched, the last count
            listener.create_subscription(
                UInt32, topic, lambda m, seen=seen: seen.append(m.data), latched
            )
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(listener)
        deadline = time.monotonic() + 10.0
        while (not got["/demo/dropped"] or not got["/demo/gaps"]) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        executor.shutdown()
        assert got == {"/demo/dropped": [2], "/demo/gaps": [1]}
        err = capfd.readouterr().err
        lines = [ln for ln in err.splitlines() if "[drop_demo]" in ln]
        assert len(lines) == 2, err  # the second drop is rate-limited; the gap is not by it
        assert lines[0].endswith("dropped message #1: demo/in: expected a finite value, got nan")
        assert lines[1].endswith("gap #1: demo/in stamped 80 ms after the previous one")
        assert all(ln.startswith("[WARN]") for ln in lines), lines
    finally:
        listener.destroy_node()
        node.destroy_node()


# ---------------------------------------------------------------------- main(): run_node
DEMO_NODE = textwrap.dedent("""
    import os
    import signal
    import sys
    from rclpy.node import Node
    from std_msgs.msg import UInt32
    from rpgpe_common.node import declare_read_only, run_node

    class DemoNode(Node):
        def __init__(self):
            super().__init__("demo_node")
            p = declare_read_only(self, [("depth", 10, "depth", (1, 100)), ("mode", "a", "a | b")])
            if p["mode"] not in ("a", "b"):
                raise ValueError(f"mode: expected 'a' or 'b', got {p['mode']!r}")
            self.get_logger().info("demo_node ready")
            if "--busy" in sys.argv:  # Ctrl-C inside a timer callback, which then goes on
                self.ticks = 0
                self.pub = self.create_publisher(UInt32, "demo/busy", 10)
                self.create_timer(0.01, self.tick)

        def tick(self):
            self.ticks += 1
            if self.ticks == 5:
                os.kill(os.getpid(), signal.SIGINT)
            for _ in range(100):
                self.pub.publish(UInt32(data=self.ticks))

    def finish(node, executor):
        executor.spin_once(timeout_sec=0.01)
        return 5

    run_node("demo_node", DemoNode, sys.argv, **({"run": finish} if "--finish" in sys.argv else {}))
""")


def _demo(tmp_path: Path, *args: str, **kwargs: Any) -> subprocess.Popen[str]:
    script = tmp_path / "demo_node.py"
    script.write_text(DEMO_NODE)
    env = {**os.environ, "ROS_DOMAIN_ID": str(PROCESS_DOMAIN), "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(
        [sys.executable, str(script), *args],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kwargs,
    )


@pytest.mark.parametrize(
    ("override", "expected"),
    [
        ("depth:=0", "depth"),  # outside the declared range: rclpy's ParameterException
        ("depth:=ten", "depth"),  # of another type
        ("mode:=c", "mode: expected 'a' or 'b', got 'c'"),  # the node's own ValueError
    ],
)
def test_a_bad_parameter_is_one_stderr_line_and_exit_code_2(
    tmp_path: Path, override: str, expected: str
) -> None:
    proc = _demo(tmp_path, "--ros-args", "-p", override)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2, err[-800:]
    assert "Traceback" not in err
    errors = [ln for ln in err.splitlines() if ln.startswith("demo_node: error:")]
    assert len(errors) == 1 and expected in errors[0], err[-800:]
    assert "demo_node ready" not in out + err


def test_main_exits_with_the_code_of_run_and_0_on_ctrl_c(tmp_path: Path) -> None:
    proc = _demo(tmp_path, "--finish")
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 5, err[-800:]
    proc = _demo(tmp_path, start_new_session=True)  # spins until SIGINT
    assert proc.stderr is not None
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline and "demo_node ready" not in proc.stderr.readline():
        pass
    time.sleep(1.0)
    assert proc.poll() is None, "the node ended before Ctrl-C"
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err[-800:]
    assert time.monotonic() - t0 < 5.0  # the spin loop returns on SIGINT
    assert "Traceback" not in err


def test_ctrl_c_inside_a_callback_ends_the_node_without_a_traceback(tmp_path: Path) -> None:
    """A real-time sim_node is nearly always inside its timer callback: Ctrl-C there raised
    KeyboardInterrupt in the callback, logged as FATAL "Exception in 'timers' callback" with
    a traceback (issue 22, item 6). Now the loop ends at its next turn, exit code 0."""
    proc = _demo(tmp_path, "--busy")
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err[-800:]
    assert "Exception in" not in err and "Error occurred at" not in err, err[-800:]
