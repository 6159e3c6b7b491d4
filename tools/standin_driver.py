#!/usr/bin/env python3
"""A stand-in for the real robot driver and PS Move driver (the hardware contract,
docs/hardware.md; config/hardware.yaml lists its topics).

Speaks ONLY the drivers' topics and service: publishes ``/joint_states``
(sensor_msgs/JointState, 15 joints) and ``/psmove/imu`` (sensor_msgs/Imu, best effort) at
500 Hz by the wall clock, with wall-clock stamps, and ``/sim/estopped`` (latched); accepts
``/joint_commands`` (trajectory_msgs/JointTrajectory), ``/estop`` (std_msgs/Bool, any QoS)
and the ``/sim/estop`` service (std_srvs/SetBool). No rosout, no parameter services.

It implements the contract it stands in for, through the code sim_node executes commands
with (``rpgpe_common.trajectory``): a command is refused whole (logged, posture held) when a
name is unknown, a value is not finite, a position is outside its joint's range or a
commanded or implied joint speed is above the URDF's velocity limit (the segment from the
present posture to a trajectory's first point included); one point with time_from_start 0 is
the set-point now, and the next is due within ``--command-timeout`` s or the posture is
held with zero velocity (the watchdog); a trajectory (several points, or one due later)
is executed at its time_from_start from its header stamp (the wall clock; 0 or a past
stamp: now), linearly interpolated, from the posture at its reception, its final point
held after its end, and a new command replaces the rest of it; ``/estop`` true holds the
posture and refuses every command until a ``/sim/estop`` false call (``/estop`` false is
refused). Homing is the learner's (a trajectory to the home posture, docs/hardware.md).

Its physics is its own and trivial (no simulator): every joint follows its target with a
first-order lag, ``q' = qd_des + (q_des - q) / tau``, and the PS Move pitch rate is minus
the left shoulder-pitch plus elbow velocity (flexion pitches it down). Its joint limits come
from the robot's URDF, as a real driver's do (``--urdf``; default: the one sim_node
publishes, generated from the cart-pole scene's MJCF).

    .venv/bin/python tools/standin_driver.py [--rate 500] [--tau 0.05] [--urdf FILE]
        [--command-timeout 0.2] [--nan-after N]

``--nan-after N`` injects a driver fault for the tests: the joint state published after
the N-th command carries a NaN position (once); ``--joint-states-reliability best_effort``
another: /joint_states offered with a QoS the learner's reliable subscription cannot match.
"""

from __future__ import annotations

import argparse
import math
import time
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rpgpe_common.node import estop_answer, latched_qos, run_node
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Bool
from std_srvs.srv import SetBool
from trajectory_msgs.msg import JointTrajectory

from rpgpe_common import trajectory

JOINTS = [
    "torso_yaw",
    *(f"{side}_{j}" for side in "lr" for j in (
        "shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow",
        "wrist_yaw", "wrist_pitch", "wrist_roll")),
]  # fmt: skip
HOME = [0.0, 0.3, 0.1, 0.0, 1.3, 0.0, 0.0, 0.0, 0.18, -0.19, -0.12, 0.97, -1.33, 0.63, 0.0]
#: rad beyond a joint's range still accepted (sim_node's ros.joint_tolerance)
TOLERANCE = 1e-6
NS = 1_000_000_000


def urdf_limits(text: str) -> tuple[np.ndarray, np.ndarray, float]:
    """``(lower, upper, velocity)`` of :data:`JOINTS` from a URDF: each joint's ``<limit>``
    range and the smallest ``velocity`` limit among them."""
    root = ET.fromstring(text)
    limits = {}
    for joint in root.iter("joint"):
        lim = joint.find("limit")
        if lim is not None:
            limits[joint.get("name")] = lim
    missing = [j for j in JOINTS if j not in limits]
    if missing:
        raise ValueError(
            f"urdf: expected a <limit> for every joint of {JOINTS}, got none for {missing}"
        )
    lower = np.array([float(limits[j].get("lower")) for j in JOINTS])
    upper = np.array([float(limits[j].get("upper")) for j in JOINTS])
    return lower, upper, min(float(limits[j].get("velocity")) for j in JOINTS)


def default_urdf() -> str:
    """The URDF sim_node publishes on ``robot_description`` (the cart-pole scene's)."""
    from robot_sim_bridge.robot_model import load_model, model_path
    from robot_sim_bridge.urdf import urdf_from_model

    return urdf_from_model(load_model(model_path("cartpole")))


class StandinDriver(Node):
    def __init__(
        self,
        rate: float,
        tau: float,
        nan_after: int = 0,
        urdf: str = "",
        command_timeout: float = 0.2,
        joint_states_reliability: str = "reliable",
    ) -> None:
        super().__init__("standin_driver", enable_rosout=False, start_parameter_services=False)
        self.dt, self.tau = 1.0 / rate, tau
        self.dt_ns = round(NS / rate)
        lower, upper, self.max_velocity = urdf_limits(urdf or default_urdf())
        self.lower, self.upper = lower - TOLERANCE, upper + TOLERANCE
        self.timeout_ticks = round(command_timeout * rate) if command_timeout > 0 else math.inf
        self.q, self.qd = np.array(HOME), np.zeros(len(JOINTS))
        self.q_des, self.qd_des = np.array(HOME), np.zeros(len(JOINTS))
        self.index = {n: i for i, n in enumerate(JOINTS)}
        self.plan: JointTrajectory | None = None
        self.stale_at: float = math.inf  # tick at which the watchdog holds
        self.refused = 0
        qos = QoSProfile(depth=10)
        js_qos = QoSProfile(depth=10)
        if joint_states_reliability == "best_effort":  # a fault for the tests: the learner
            js_qos.reliability = ReliabilityPolicy.BEST_EFFORT  # requests reliable
        self.pub_js = self.create_publisher(JointState, "/joint_states", js_qos)
        # best effort, as most IMU drivers publish (sensor-data QoS): bridge_node's
        # hardware profile subscribes best effort (ros.imu_reliability), which matches it
        sensor = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
        self.pub_imu = self.create_publisher(Imu, "/psmove/imu", sensor)
        self.create_subscription(JointTrajectory, "/joint_commands", self.on_command, qos)
        # the e-stop as sim_node has it: any publisher matches (a latched subscription for
        # a latched publisher's last state, a volatile best-effort one for every other)
        self.estopped = False
        self.pub_estopped = self.create_publisher(Bool, "/sim/estopped", latched_qos())
        self.pub_estopped.publish(Bool(data=False))
        self.create_subscription(Bool, "/estop", self.on_estop, latched_qos())
        self.create_subscription(
            Bool,
            "/estop",
            self.on_estop,
            QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT),
        )
        self.create_service(SetBool, "/sim/estop", self.on_estop_service)
        self.js = JointState(name=list(JOINTS))
        self.imu = Imu()
        self.imu.header.frame_id = "psmove"
        self.imu.orientation_covariance[0] = -1.0
        self.imu.linear_acceleration_covariance[0] = -1.0
        self.ticks = 0
        self.commands, self.nan_after = 0, nan_after
        self.create_timer(self.dt, self.on_tick)
        print(
            f"standin_driver ready: {rate:g} Hz, tau {tau} s, max velocity "
            f"{self.max_velocity:g} rad/s, command timeout {command_timeout:g} s",
            flush=True,
        )

    def refuse(self, why: str) -> None:
        self.refused += 1
        self.get_logger().warning(
            f"refused command #{self.refused}: {why}; holding posture", throttle_duration_sec=1.0
        )

    # ------------------------------------------------------------------ e-stop
    def on_estop(self, msg: Bool) -> None:
        if msg.data:
            self.set_estop(True, "/estop true")
        elif self.estopped:
            self.get_logger().warning(
                "/estop false refused: the e-stop stays engaged; it is released only by a "
                "/sim/estop call",
                throttle_duration_sec=1.0,
            )

    def on_estop_service(self, request: SetBool.Request, response: SetBool.Response) -> Any:
        self.set_estop(bool(request.data), f"a /sim/estop {str(bool(request.data)).lower()} call")
        response.success = True
        response.message = estop_answer(bool(request.data))
        return response

    def set_estop(self, engage: bool, how: str) -> None:
        if engage == self.estopped:
            return
        self.estopped = engage
        if engage:
            self.hold_posture()
            self.get_logger().error(f"E-STOP engaged ({how}): holding the posture")
        else:
            self.get_logger().warning(f"e-stop released ({how})")
        self.pub_estopped.publish(Bool(data=engage))

    def hold_posture(self) -> None:
        self.plan = None
        self.stale_at = math.inf
        self.q_des, self.qd_des = self.q.copy(), np.zeros(len(JOINTS))

    # ------------------------------------------------------------------ commands
    def on_command(self, msg: JointTrajectory) -> None:
        self.commands += 1
        if self.estopped:
            self.refuse("e-stop engaged")
            return
        points = msg.points
        later = bool(points) and trajectory.stamp_ns(points[0].time_from_start) > 0
        planned = len(points) > 1 or later
        error = trajectory.check_command(
            msg.joint_names,
            points,
            index=self.index,
            lower=self.lower,
            upper=self.upper,
            max_velocity=self.max_velocity,
            q_now=self.q if planned else None,
        )
        if error is not None:
            self.refuse(error)
            return
        idx = [self.index[n] for n in msg.joint_names]
        if not planned:  # a set-point stream: the next one is due within the timeout
            self.plan = None
            self._set(idx, points[0].positions, points[0].velocities or None)
            self.stale_at = self.ticks + self.timeout_ticks
            return
        self.plan = msg
        self.plan_idx = idx
        self.plan_tfs = [trajectory.stamp_ns(p.time_from_start) for p in points]
        self.plan_start = self.ticks
        stamp = trajectory.stamp_ns(msg.header.stamp)
        self.plan_offset = max(0, stamp - time.time_ns()) if stamp > 0 else 0
        self.plan_q0 = self.q[idx].copy()
        self.plan_hold = self.q_des[idx].copy()  # the set-point until its start
        self.stale_at = math.inf

    def _set(self, idx: list[int], q: Any, qd: Any) -> None:
        self.q_des[idx] = np.asarray(q, dtype=float)
        self.qd_des[idx] = 0.0 if qd is None or not len(qd) else np.asarray(qd, dtype=float)

    def plan_step(self) -> None:
        assert self.plan is not None
        tau = (self.ticks - self.plan_start) * self.dt_ns - self.plan_offset
        idx = self.plan_idx
        if tau < 0:  # its start is still due: the set-point at reception, at rest
            self._set(idx, self.plan_hold, None)
        elif tau <= self.plan_tfs[-1]:
            self._set(idx, *trajectory.sample(self.plan.points, self.plan_tfs, self.plan_q0, tau))
        else:  # over: its final point stays the set-point (joint_trajectory_controller)
            self._set(idx, self.plan.points[-1].positions, None)
            self.plan = None

    def on_tick(self) -> None:
        if self.plan is not None:
            self.plan_step()
        elif self.ticks >= self.stale_at:  # the command watchdog: hold where it is
            self.hold_posture()
            self.get_logger().warning(
                "no command within the command timeout: holding the posture, zero velocity",
                throttle_duration_sec=5.0,
            )
        v = self.qd_des + (self.q_des - self.q) / self.tau
        self.qd = v
        self.q = self.q + self.dt * v
        self.ticks += 1
        sec, nsec = divmod(time.time_ns(), NS)
        pitch = -(self.qd[1] + self.qd[4])
        imu = self.imu
        imu.header.stamp.sec, imu.header.stamp.nanosec = sec, nsec
        imu.angular_velocity.x, imu.angular_velocity.y, imu.angular_velocity.z = 0.0, pitch, 0.0
        self.pub_imu.publish(imu)
        js = self.js
        js.header.stamp.sec, js.header.stamp.nanosec = sec, nsec
        js.position, js.velocity = self.q.tolist(), self.qd.tolist()
        js.effort = [0.0] * len(JOINTS)
        if self.nan_after and self.commands >= self.nan_after:
            self.nan_after = 0  # once
            js.position = [math.nan, *js.position[1:]]
        self.pub_js.publish(js)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rate", type=float, default=500.0, help="Hz (wall clock)")
    parser.add_argument("--tau", type=float, default=0.05, help="s, joint lag")
    parser.add_argument(
        "--urdf", type=Path, default=None, help="the robot's URDF (its joint limits)"
    )
    parser.add_argument(
        "--command-timeout", type=float, default=0.2,
        help="s without a new set-point before the posture is held (0: off)",
    )  # fmt: skip
    parser.add_argument(
        "--nan-after", type=int, default=0, help="fault: one NaN position after N commands"
    )
    parser.add_argument(
        "--joint-states-reliability", choices=["reliable", "best_effort"], default="reliable",
        help="fault: best_effort offers /joint_states with a QoS the learner cannot match",
    )  # fmt: skip
    args, ros_args = parser.parse_known_args()
    urdf = ""
    if args.urdf is not None:
        try:
            urdf = args.urdf.read_text()
        except OSError as exc:
            parser.error(f"--urdf: expected a readable URDF file, got {exc}")
    # rpgpe_common's main(): Ctrl-C ends the spin loop at its next turn (no traceback from
    # inside the 500 Hz timer callback), the node destroyed and rclpy shut down
    run_node(
        "standin_driver",
        lambda: StandinDriver(
            args.rate,
            args.tau,
            args.nan_after,
            urdf,
            args.command_timeout,
            args.joint_states_reliability,
        ),
        ros_args,
    )


if __name__ == "__main__":
    main()
