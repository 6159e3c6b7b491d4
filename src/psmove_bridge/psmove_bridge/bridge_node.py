"""ROS node of the virtual cart-pole: PS Move Imu in, one cart-pole step, JointState out.

A thin adapter around :class:`psmove_bridge.cartpole.CartPole` (docs/ros_protocol.md): on
each ``psmove/imu`` message stamped t_{k+1}, ``F_k = force_from_gyro(gyro pitch)``, the
cart-pole is integrated from the previous message's stamp t_k to t_{k+1} with ``F_k`` held
(``round((t_{k+1} - t_k) / dt)`` RK4 steps of ``dt`` = 2 ms, at least one; the first message
after a reset takes one step), and ``cartpole/joint_states`` (names ``[cart, pole]``,
position ``[eta, psi]``, velocity ``[eta_dot, psi_dot]``, effort ``[F_k, 0]``) goes out with
the same stamp. In lockstep the stamps are 2 ms apart: one step per message. A gap longer
than ``ros.max_gap`` (a lost stream, a stalled driver) is integrated over ``ros.max_gap``
only, logged and counted on ``cartpole/gaps`` (std_msgs/UInt32, latched).

Bad Imu messages (NaN/inf, a rate beyond ``ros.max_angular_velocity``, a stamp that does not
increase) are dropped with one rate-limited log line, the cart-pole is not stepped, and
``cartpole/dropped`` (std_msgs/UInt32, latched) counts them.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import yaml
from builtin_interfaces.msg import Time
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rpgpe_common.node import (
    Bounds,
    DropCounter,
    config_rows,
    declare_read_only,
    latched_qos,
    run_node,
    sensor_qos,
    start_heartbeat,
)
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Bool
from std_srvs.srv import Trigger

from psmove_bridge.cartpole import CartPole, CartPoleParams, force_from_gyro

CONFIG_FILE = Path(__file__).resolve().parent / "config" / "bridge_node.yaml"


def core_defaults() -> dict[str, Any]:
    """The core's keys of config/bridge_node.yaml (CartPoleParams fields)."""
    doc = yaml.safe_load(CONFIG_FILE.read_text())
    params = doc["bridge_node"]["ros__parameters"]
    return {k: v for k, v in params.items() if k in CartPoleParams.__dataclass_fields__}


_BIG = 1e9
#: declared ranges of the cart-pole's keys (CartPoleParams checks them too)
CORE_BOUNDS: dict[str, Bounds] = {
    "cart_mass": (1e-9, _BIG), "pole_mass": (1e-9, _BIG), "pole_length": (1e-9, _BIG),
    "gravity": (0.0, _BIG), "cart_friction": (0.0, _BIG), "pole_friction": (0.0, _BIG),
    "track_half_length": (1e-9, _BIG), "dt": (1e-9, 1.0), "force_limit": (0.0, _BIG),
    "gyro_gain": (-_BIG, _BIG), "gyro_axis": (0, 2),
}  # fmt: skip


#: bridge_node's node-level parameters ``ros.<key>``: (key, default, description)
#: (docs/ros_protocol.md; launch/bridge_node.launch.xml passes some of them)
ROS_PARAMETERS: tuple[tuple[str, Any, str], ...] = (
    ("qos_depth", 1000, "depth of psmove/imu and cartpole/joint_states"),
    (
        "imu_reliability",
        "reliable",
        "psmove/imu's subscription: reliable (lockstep simulation: no message may be lost) "
        "or best_effort (a PS Move driver's sensor-data QoS; matches reliable publishers too)",
    ),
    ("max_gap", 0.05, "s: a longer gap between Imu stamps is counted and bounded"),
    ("max_angular_velocity", 35.0, "rad/s, the PS Move gyro range (2000 deg/s)"),
    (
        "max_future",
        1.0,
        "s: an Imu stamped further ahead of this node's clock is dropped (one forged "
        "future stamp would otherwise make every genuine message after it look stale)",
    ),
)


class BridgeNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("bridge_node", **kwargs)
        core = declare_read_only(self, config_rows(core_defaults(), CONFIG_FILE, CORE_BOUNDS))
        declare_read_only(self, ROS_PARAMETERS, prefix="ros.")
        for key in ("qos_depth", "max_gap", "max_angular_velocity", "max_future"):
            v = self.get_parameter(f"ros.{key}").value
            if isinstance(v, bool) or not isinstance(v, int | float) or not 0 < v < math.inf:
                raise ValueError(f"ros.{key}: expected a finite number > 0, got {v!r}")
        self.params = CartPoleParams.from_dict(core)
        self.max_rate = float(self.get_parameter("ros.max_angular_velocity").value)
        self.max_future_ns = round(float(self.get_parameter("ros.max_future").value) * 1e9)
        self.cartpole = CartPole(self.params)
        qos = QoSProfile(depth=int(self.get_parameter("ros.qos_depth").value))
        latched = latched_qos()
        self.pub = self.create_publisher(JointState, "cartpole/joint_states", qos)
        self.drop = DropCounter(self, "cartpole/dropped")
        imu_qos = sensor_qos(
            qos.depth, self.get_parameter("ros.imu_reliability").value, "ros.imu_reliability"
        )
        self.create_subscription(Imu, "psmove/imu", self.on_imu, imu_qos)
        # the robot's e-stop (its latched state): while engaged the virtual cart-pole holds
        # its state (no Imu is integrated; not counted as drops: nothing is wrong with them)
        self.estopped = False
        self.create_subscription(Bool, "/sim/estopped", self.on_estopped, latched)
        self.create_service(Trigger, "cartpole/reset", self.on_reset)
        self.msg = JointState(name=["cart", "pole"])
        self.last_ns = -1
        self.max_steps = max(
            1, round(float(self.get_parameter("ros.max_gap").value) / self.params.dt)
        )
        self.dt_ns = round(self.params.dt * 1e9)
        self.gap = DropCounter(self, "cartpole/gaps", what="gap")
        self.pub_heartbeat = start_heartbeat(self)
        self.get_logger().info(f"bridge_node ready: gyro axis {self.params.gyro_axis}")

    def on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.cartpole.reset()
        self.last_ns = -1
        self.publish(Time(), 0.0)
        response.success = True
        response.message = "reset: hanging at rest, t = 0"
        return response

    def on_estopped(self, msg: Bool) -> None:
        if bool(msg.data) != self.estopped:
            self.estopped = bool(msg.data)
            self.get_logger().warning(
                "e-stop engaged: the cart-pole holds, no Imu integrated"
                if self.estopped
                else "e-stop released: integrating the Imu again"
            )

    def on_imu(self, msg: Imu) -> None:
        if self.estopped:
            return
        av = msg.angular_velocity
        w = (av.x, av.y, av.z)
        t_ns = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
        if t_ns == 0:  # the state a sim/reset announces: there is no step F_k to take
            return
        if not all(math.isfinite(x) for x in w):
            return self.drop(f"psmove/imu: expected a finite angular velocity, got {w}")
        if max(abs(x) for x in w) > self.max_rate:
            return self.drop(
                f"psmove/imu: expected |angular velocity| <= {self.max_rate} rad/s, got {w}"
            )
        now_ns = self.get_clock().now().nanoseconds
        if t_ns > now_ns + self.max_future_ns:
            return self.drop(
                f"psmove/imu: expected a stamp at most {self.max_future_ns * 1e-9:g} s after "
                f"this node's clock ({now_ns * 1e-9:.3f} s), got {t_ns * 1e-9:.3f} s"
            )
        if t_ns <= self.last_ns:
            return self.drop(
                f"psmove/imu: expected a stamp after {self.last_ns * 1e-9:.3f} s, "
                f"got {t_ns * 1e-9:.3f} s"
            )
        steps = 1 if self.last_ns < 0 else max(1, round((t_ns - self.last_ns) / self.dt_ns))
        if steps > self.max_steps:
            self.gap(
                f"psmove/imu stamped {(t_ns - self.last_ns) * 1e-6:.1f} ms "
                f"after the previous one (ros.max_gap {self.max_steps * self.params.dt} s); "
                f"integrating {self.max_steps * self.params.dt} s"
            )
            steps = self.max_steps
        self.last_ns = t_ns
        p = self.params
        force = float(force_from_gyro(w[p.gyro_axis], p.gyro_gain, p.force_limit))
        for _ in range(steps):
            self.cartpole.step([force])
        self.publish(msg.header.stamp, force)

    def publish(self, stamp: Time, force: float) -> None:
        eta, eta_dot, psi, psi_dot = self.cartpole.state[0].tolist()
        m = self.msg
        m.header.stamp = stamp
        m.position = [eta, psi]
        m.velocity = [eta_dot, psi_dot]
        m.effort = [force, 0.0]
        self.pub.publish(m)


def main(args: list[str] | None = None) -> None:
    run_node("bridge_node", BridgeNode, args)


if __name__ == "__main__":
    main()
