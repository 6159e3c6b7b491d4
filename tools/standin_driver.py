#!/usr/bin/env python3
"""A stand-in for the real robot driver and PS Move driver (config/hardware.yaml).

Speaks ONLY the drivers' topics: publishes ``/joint_states`` (sensor_msgs/JointState, 15
joints) and ``/psmove/imu`` (sensor_msgs/Imu) at 500 Hz by the wall clock, with wall-clock
stamps, and accepts ``/joint_commands`` (trajectory_msgs/JointTrajectory, one point: hold
it; several: execute them one per 2 ms tick). No rosout, no parameter services.

Its model is its own and trivial (it does not import the simulator): every joint follows
its target with a first-order lag, ``q' = qd_des + (q_des - q) / tau``, and the PS Move
pitch rate is minus the left shoulder-pitch plus elbow velocity (flexion pitches it down).

    .venv/bin/python tools/standin_driver.py [--rate 500] [--tau 0.05] [--nan-after N]

``--nan-after N`` injects a driver fault for the tests: the joint state published after
the N-th command carries a NaN position (once).
"""

from __future__ import annotations

import argparse
import math
import time

from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rpgpe_common.node import run_node
from sensor_msgs.msg import Imu, JointState
from trajectory_msgs.msg import JointTrajectory

JOINTS = [
    "torso_yaw",
    *(f"{side}_{j}" for side in "lr" for j in (
        "shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow",
        "wrist_yaw", "wrist_pitch", "wrist_roll")),
]  # fmt: skip
HOME = [0.0, 0.3, 0.1, 0.0, 1.3, 0.0, 0.0, 0.0, 0.18, -0.19, -0.12, 0.97, -1.33, 0.63, 0.0]


class StandinDriver(Node):
    def __init__(self, rate: float, tau: float, nan_after: int = 0) -> None:
        super().__init__("standin_driver", enable_rosout=False, start_parameter_services=False)
        self.dt, self.tau = 1.0 / rate, tau
        self.q, self.qd = list(HOME), [0.0] * len(JOINTS)
        self.q_des, self.qd_des = list(HOME), [0.0] * len(JOINTS)
        self.index = {n: i for i, n in enumerate(JOINTS)}
        self.plan: list[tuple[list[int], list[float], list[float]]] = []
        qos = QoSProfile(depth=10)
        self.pub_js = self.create_publisher(JointState, "/joint_states", qos)
        # best effort, as most IMU drivers publish (sensor-data QoS): bridge_node's
        # hardware profile subscribes best effort (ros.imu_reliability), which matches it
        sensor = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
        self.pub_imu = self.create_publisher(Imu, "/psmove/imu", sensor)
        self.create_subscription(JointTrajectory, "/joint_commands", self.on_command, qos)
        self.js = JointState(name=list(JOINTS))
        self.imu = Imu()
        self.imu.header.frame_id = "psmove"
        self.imu.orientation_covariance[0] = -1.0
        self.imu.linear_acceleration_covariance[0] = -1.0
        self.ticks = 0
        self.commands, self.nan_after = 0, nan_after
        self.create_timer(self.dt, self.on_tick)
        print(f"standin_driver ready: {rate:g} Hz, tau {tau} s", flush=True)

    def on_command(self, msg: JointTrajectory) -> None:
        self.commands += 1
        idx = [self.index[n] for n in msg.joint_names if n in self.index]
        if len(idx) != len(msg.joint_names) or not msg.points:
            return
        pts = [(idx, list(p.positions), list(p.velocities)) for p in msg.points]
        if len(pts) == 1:
            self._set(*pts[0])
        else:
            self.plan = pts

    def _set(self, idx: list[int], q: list[float], qd: list[float]) -> None:
        for j, i in enumerate(idx):
            self.q_des[i] = q[j]
            self.qd_des[i] = qd[j] if qd else 0.0

    def on_tick(self) -> None:
        if self.plan:
            self._set(*self.plan.pop(0))
        dt, tau = self.dt, self.tau
        for i in range(len(JOINTS)):
            v = self.qd_des[i] + (self.q_des[i] - self.q[i]) / tau
            self.qd[i] = v
            self.q[i] += dt * v
        sec, nsec = divmod(time.time_ns(), 1_000_000_000)
        pitch = -(self.qd[1] + self.qd[4])
        imu = self.imu
        imu.header.stamp.sec, imu.header.stamp.nanosec = sec, nsec
        imu.angular_velocity.x, imu.angular_velocity.y, imu.angular_velocity.z = 0.0, pitch, 0.0
        self.pub_imu.publish(imu)
        js = self.js
        js.header.stamp.sec, js.header.stamp.nanosec = sec, nsec
        js.position, js.velocity, js.effort = self.q, self.qd, [0.0] * len(JOINTS)
        if self.nan_after and self.commands >= self.nan_after:
            self.nan_after = 0  # once
            js.position = [math.nan, *self.q[1:]]
        self.pub_js.publish(js)
        self.ticks += 1


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rate", type=float, default=500.0, help="Hz (wall clock)")
    parser.add_argument("--tau", type=float, default=0.05, help="s, joint lag")
    parser.add_argument(
        "--nan-after", type=int, default=0, help="fault: one NaN position after N commands"
    )
    args, ros_args = parser.parse_known_args()
    # rpgpe_common's main(): Ctrl-C ends the spin loop at its next turn (no traceback from
    # inside the 500 Hz timer callback), the node destroyed and rclpy shut down
    run_node("standin_driver", lambda: StandinDriver(args.rate, args.tau, args.nan_after), ros_args)


if __name__ == "__main__":
    main()
