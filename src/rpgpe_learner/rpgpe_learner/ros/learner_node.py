"""ROS node of the learner: the R-IW-PGPE loop of ``runtime.loop.run_loop`` over topics.

The trials run through :mod:`rpgpe_learner.ros.backends` (docs/ros_protocol.md); the loop,
``summary.json`` and the progress lines are the in-process run's (``"transport": "ros"``).
The node exits with code 0 when the requested iterations are done. Parameters (one block):

    task, method, iterations, seed, run_dir, record   as ``rpgpe learn``
    overrides            JSON object of task parameters (``--set KEY=VALUE``)
    resume               continue the run in run_dir from its episode bags (resume.resume_run)
    ros.mode             lockstep (simulation) | realtime (hardware drivers)
    ros.reset_sim        call sim/reset before each trial (false: no simulator)
    ros.step_timeout     s without an awaited message before a trial is invalid (watchdog)
    ros.heartbeat_lease  s without a node's heartbeat before it is reported hung (>= 1)
    ros.home_speed       rad/s of the homing trajectory before each trial (0: none; the
                         hardware profile's 0.5: nothing else homes a real robot)
    ros.home_settle      s held at home before the trial
    ros.home_tolerance   rad from home after homing still accepted

Progress lines are logged as ``progress: <line>`` (``ros.transport`` shows them).
"""

from __future__ import annotations

import json
from dataclasses import fields
from pathlib import Path
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rpgpe_common.node import declare_read_only, run_node, sensor_qos

from rpgpe_learner.experience.store import RecordingError
from rpgpe_learner.learning import learners, tasks
from rpgpe_learner.learning.tasks import BasketballTask, CartPoleTask
from rpgpe_learner.ros.backends import BasketballOverRos, CartPoleOverRos
from rpgpe_learner.ros.link import (
    EXIT_FOREIGN,
    EXIT_HUNG,
    EXIT_INCOMPLETE,
    EXIT_QOS,
    EXIT_RECORDING,
    EXIT_RESUME,
    PULSE_FILE,
    ForeignPublishers,
    IncompatibleQos,
    NodeHung,
    PulsingExecutor,
)
from rpgpe_learner.runtime import loop
from rpgpe_learner.runtime.resume import ResumeError

PARAMETERS: tuple[tuple[str, Any], ...] = (
    ("task", "cartpole"),
    ("method", "riwpgpe"),
    ("iterations", 1),
    ("seed", 0),
    ("run_dir", ""),
    ("record", True),
    ("overrides", "{}"),
    ("resume", False),
    ("ros.mode", "lockstep"),
    ("ros.reset_sim", True),
    ("ros.step_timeout", 5.0),
    ("ros.sensor_reliability", "reliable"),
    ("ros.heartbeat_lease", 1.0),
    ("ros.home_speed", 0.0),
    ("ros.home_settle", 0.5),
    ("ros.home_tolerance", 0.05),
)
#: declared ranges (inclusive) of the learner's scalar keys: ros2 param describe shows them
#: and a value outside is refused at start-up (one line, exit 2); the task's own keys are
#: checked by the task (nested keys are dynamically typed, so they carry no range)
BOUNDS: dict[str, tuple[float, float]] = {
    "iterations": (1, 1_000_000),
    "seed": (0, 2**63 - 1),  # numpy's default_rng takes any non-negative integer
    "ros.step_timeout": (0.01, 3600.0),
    # at least the nodes' offered lease (rpgpe_common.node.HEARTBEAT_LEASE): a shorter one
    # would match no heartbeat, and then no hung node would be seen
    "ros.heartbeat_lease": (1.0, 3600.0),
    "ros.home_speed": (0.0, 20.0),
    "ros.home_settle": (0.0, 60.0),
    "ros.home_tolerance": (1e-6, 3.2),
}
#: descriptions of the parameters (ros2 param describe); all are read once at start-up
DESCRIPTIONS = {
    "task": "cartpole | basketball",
    "method": "reinforce | pgpe | iwpgpe | riwpgpe | cmaes | model",
    "iterations": "total iterations of N trials",
    "seed": "seed of the run (iteration k samples with default_rng([seed, k]))",
    "run_dir": "output directory (summary.json, episodes/)",
    "record": "write one rosbag2/MCAP bag per trial",
    "overrides": "JSON object of task parameters (rpgpe learn --set KEY=VALUE)",
    "resume": "continue the run in run_dir from its episode bags",
    "ros.mode": "lockstep (simulation) | realtime (hardware drivers)",
    "ros.reset_sim": "call sim/reset before each trial (false: no simulator)",
    "ros.step_timeout": "s without an awaited message before a trial is retried (watchdog)",
    "ros.heartbeat_lease": "s without a heartbeat of sim_node, bridge_node or tracker_node "
    "before the node is reported hung and the run stops (their liveliness lease; >= the 1 s "
    "they offer)",
    "ros.home_speed": "rad/s: before each trial bring every joint to the home posture with "
    "one trajectory no joint of which is faster than this (hardware: nothing else homes the "
    "robot); 0: no homing (the simulator's sim/reset restores it)",
    "ros.home_settle": "s of holding the home posture after the homing trajectory's end",
    "ros.home_tolerance": "rad: a joint further than this from home after homing makes the "
    "trial invalid (run again)",
    "ros.sensor_reliability": "how the sensor streams (psmove/imu, the stereo images and "
    "camera_info) are subscribed to for recording: reliable (simulation: no message may be "
    "lost) | best_effort (a sensor driver's sensor-data QoS; matches reliable ones too)",
}


def _plain(value: Any) -> Any:
    """A parameter value as JSON-able Python (rclpy gives arrays for list parameters)."""
    return list(value) if not isinstance(value, (str, bytes, bool, int, float)) else value


class LearnerNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("learner_node", **kwargs)
        declare_read_only(self, [(k, v, DESCRIPTIONS[k], BOUNDS.get(k)) for k, v in PARAMETERS])
        # task parameters as nested keys of a params file (cartpole.trials: 3); read-only,
        # no default (the task's own defaults apply); `overrides` (--set) wins over them
        nested: dict[str, dict[str, Any]] = {}
        for task_name, cls in (("cartpole", CartPoleTask), ("basketball", BasketballTask)):
            for f in fields(cls):
                name = f"{task_name}.{f.name}"
                self.declare_parameter(
                    name,
                    None,
                    ParameterDescriptor(
                        description=f"task parameter {f.name} of the {task_name} (read at "
                        "start-up; learner_node.yaml gives the defaults)",
                        read_only=True,
                        dynamic_typing=True,
                    ),
                )
                value = self.get_parameter(name).value
                if value is not None:
                    nested.setdefault(task_name, {})[f.name] = _plain(value)
        p = {key: self.get_parameter(key).value for key, _ in PARAMETERS}
        if not p["run_dir"]:
            raise ValueError("run_dir: expected a directory, got an empty string")
        sensor_qos(1, p["ros.sensor_reliability"], "ros.sensor_reliability")  # checked now
        try:
            overrides = json.loads(p["overrides"] or "{}")
        except json.JSONDecodeError as exc:
            raise ValueError(f"overrides: expected a JSON object, got {p['overrides']!r}") from exc
        if not isinstance(overrides, dict):
            raise ValueError(f"overrides: expected a JSON object, got {p['overrides']!r}")
        self.params = p
        self.overrides: dict[str, Any] = {**nested.get(p["task"], {}), **overrides}
        self.run_dir = Path(p["run_dir"]).resolve()
        if p["resume"]:  # the run's own task, method and seed
            summary_path = self.run_dir / "summary.json"
            try:
                summary = json.loads(summary_path.read_text())
            except (OSError, json.JSONDecodeError) as exc:
                raise ValueError(
                    f"resume: expected the summary of a run at {summary_path}: {exc}"
                ) from None
            self.task_name = summary["task"]
            self.overrides = tasks.recorded_overrides(summary)
        else:
            self.task_name = p["task"]
            if p["method"] not in learners.METHODS:
                raise ValueError(f"method: expected one of {learners.METHODS}, got {p['method']!r}")
        tasks.make_task(self.task_name, self.overrides)  # every value checked before a trial

    def backend(self, executor: Any) -> CartPoleOverRos | BasketballOverRos:
        task = tasks.make_task(self.task_name, self.overrides)
        logs = self.run_dir / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        executor = PulsingExecutor(executor, logs / PULSE_FILE)  # rpgpe sees a hang by it
        kwargs = dict(
            record=bool(self.params["record"]),
            mode=str(self.params["ros.mode"]),
            reset_sim=bool(self.params["ros.reset_sim"]),
            step_timeout=float(self.params["ros.step_timeout"]),
            sensor_reliability=str(self.params["ros.sensor_reliability"]),
            heartbeat_lease=float(self.params["ros.heartbeat_lease"]),
            log=self.get_logger().warning,
        )
        backend: CartPoleOverRos | BasketballOverRos
        if isinstance(task, tasks.CartPoleTask):
            backend = CartPoleOverRos(task, self, executor, self.run_dir, **kwargs)
        else:
            backend = BasketballOverRos(task, self, executor, self.run_dir, **kwargs)
        backend.home_speed = float(self.params["ros.home_speed"])
        backend.home_settle = float(self.params["ros.home_settle"])
        backend.home_tolerance = float(self.params["ros.home_tolerance"])
        backend.link.log = self.progress  # an e-stop pause is shown where rpgpe learn runs
        return backend

    def progress(self, line: str) -> None:
        self.get_logger().info(f"progress: {line}")

    def run(self, executor: Any) -> dict[str, Any]:
        backend = self.backend(executor)
        p = self.params
        self.get_logger().info(
            f"learner_node ready: {self.task_name} / {p['method']} / seed {p['seed']}, "
            f"{p['iterations']} iterations, mode {p['ros.mode']} -> {self.run_dir}"
        )
        if p["resume"]:
            from rpgpe_learner.runtime.resume import resume_run

            return resume_run(
                self.run_dir,
                iterations=int(p["iterations"]),
                record=bool(p["record"]),
                progress=self.progress,
                backend=backend,
            )
        return loop.learn(
            task_name=self.task_name,
            method=str(p["method"]),
            iterations=int(p["iterations"]),
            seed=int(p["seed"]),
            run_dir=self.run_dir,
            record=bool(p["record"]),
            overrides=self.overrides,
            backend=backend,
            progress=self.progress,
            transport="ros",
        )


def _run(node: LearnerNode, executor: Any) -> int:
    """The run, and its expected ends as exit codes (docs/ros_protocol.md), each logged."""
    try:
        summary = node.run(executor)
    except NodeHung as exc:
        node.get_logger().error(f"hung node: {exc}")
        return EXIT_HUNG
    except ForeignPublishers as exc:
        node.get_logger().error(f"foreign publishers: {exc}")
        return EXIT_FOREIGN
    except IncompatibleQos as exc:  # a driver no message of which would ever arrive
        node.get_logger().error(f"incompatible qos: {exc}")
        return EXIT_QOS
    except loop.IterationIncomplete as exc:  # a trial stayed invalid after its retries
        node.get_logger().error(f"incomplete iteration: {exc}")
        return EXIT_INCOMPLETE
    except RecordingError as exc:  # a bag could not be written, or the disk is nearly full
        node.get_logger().error(f"recording: {exc}")
        return EXIT_RECORDING
    except ResumeError as exc:  # the run directory cannot be resumed as it is
        node.get_logger().error(f"resume: {exc}")
        return EXIT_RESUME
    last = summary["iterations"][-1] if summary["iterations"] else {}
    node.get_logger().info(
        f"learner_node done: {last.get('trials_so_far', 0)} trials -> "
        f"{node.run_dir / 'summary.json'}"
    )
    return 0


def main(args: list[str] | None = None) -> None:
    run_node("learner_node", LearnerNode, args, run=_run, interrupted=130)


if __name__ == "__main__":
    main()
