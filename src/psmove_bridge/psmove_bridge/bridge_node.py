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
import re
import sys
from pathlib import Path
from typing import Any

import rclpy
import yaml
from builtin_interfaces.msg import Time
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, LivelinessPolicy, QoSProfile
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Bool, Empty, UInt32
from std_srvs.srv import Trigger

from psmove_bridge.cartpole import CartPole, CartPoleParams, force_from_gyro

CONFIG_FILE = Path(__file__).resolve().parent / "config" / "bridge_node.yaml"


def core_defaults() -> dict[str, Any]:
    """The core's keys of config/bridge_node.yaml (CartPoleParams fields)."""
    doc = yaml.safe_load(CONFIG_FILE.read_text())
    params = doc["bridge_node"]["ros__parameters"]
    return {k: v for k, v in params.items() if k in CartPoleParams.__dataclass_fields__}


def yaml_comments(path: Path) -> dict[str, str]:
    """The comment of each key of a params file (inline, else the block right above it;
    the first where a key repeats), used as the parameter's description."""
    out: dict[str, str] = {}
    above: list[str] = []  # a comment block right above a key describes it too
    for line in path.read_text().splitlines():
        text = line.strip()
        if text.startswith("#"):
            above.append(text.lstrip("# "))
            continue
        m = re.match(r"([A-Za-z_]\w*):[^#]*(?:#\s*(\S.*))?$", text)
        if m and (m.group(2) or above):
            out.setdefault(m.group(1), (m.group(2) or " ".join(above)).strip())
        above = []
    return out


def read_only(
    description: str, value: Any = None, bounds: tuple[float, float] | None = None
) -> ParameterDescriptor:
    """Every parameter is read once at start-up: set it with ``--ros-args -p`` or a params
    file; a change on the running node is refused (rclpy names the read-only parameter).
    ``bounds`` (inclusive) become the descriptor's range, which ``ros2 param describe``
    shows and rclpy enforces on the value given at start-up."""
    d = ParameterDescriptor(description=f"{description} (read at start-up)", read_only=True)
    if bounds is not None and isinstance(value, int) and not isinstance(value, bool):
        d.integer_range = [IntegerRange(from_value=int(bounds[0]), to_value=int(bounds[1]))]
    elif bounds is not None:
        d.floating_point_range = [
            FloatingPointRange(from_value=float(bounds[0]), to_value=float(bounds[1]))
        ]
    return d


_BIG = 1e9
#: declared ranges of the cart-pole's keys (CartPoleParams checks them too)
CORE_BOUNDS: dict[str, tuple[float, float]] = {
    "cart_mass": (1e-9, _BIG), "pole_mass": (1e-9, _BIG), "pole_length": (1e-9, _BIG),
    "gravity": (0.0, _BIG), "cart_friction": (0.0, _BIG), "pole_friction": (0.0, _BIG),
    "track_half_length": (1e-9, _BIG), "dt": (1e-9, 1.0), "force_limit": (0.0, _BIG),
    "gyro_gain": (-_BIG, _BIG), "gyro_axis": (0, 2),
}  # fmt: skip


#: s: liveliness lease of the node's ~/heartbeat (the learner's HEARTBEAT_LEASE is the same)
HEARTBEAT_LEASE = 1.0


#: bridge_node's node-level parameters ``ros.<key>``: (key, default, description)
#: (docs/ros_protocol.md; launch/bridge_node.launch.xml passes some of them)
ROS_PARAMETERS: tuple[tuple[str, Any, str], ...] = (
    ("qos_depth", 1000, "depth of psmove/imu and cartpole/joint_states (reliable)"),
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
        defaults = core_defaults()
        notes = yaml_comments(CONFIG_FILE)
        for key, value in defaults.items():
            what = notes.get(key, "config/bridge_node.yaml")
            self.declare_parameter(key, value, read_only(what, value, CORE_BOUNDS.get(key)))
        for key, value, what in ROS_PARAMETERS:
            self.declare_parameter(f"ros.{key}", value, read_only(what))
        for key in ("qos_depth", "max_gap", "max_angular_velocity", "max_future"):
            v = self.get_parameter(f"ros.{key}").value
            if isinstance(v, bool) or not isinstance(v, int | float) or not 0 < v < math.inf:
                raise ValueError(f"ros.{key}: expected a finite number > 0, got {v!r}")
        self.params = CartPoleParams.from_dict({k: self.get_parameter(k).value for k in defaults})
        self.max_rate = float(self.get_parameter("ros.max_angular_velocity").value)
        self.max_future_ns = round(float(self.get_parameter("ros.max_future").value) * 1e9)
        self.cartpole = CartPole(self.params)
        qos = QoSProfile(depth=int(self.get_parameter("ros.qos_depth").value))
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.pub = self.create_publisher(JointState, "cartpole/joint_states", qos)
        self.pub_dropped = self.create_publisher(UInt32, "cartpole/dropped", latched)
        self.create_subscription(Imu, "psmove/imu", self.on_imu, qos)
        # the robot's e-stop (its latched state): while engaged the virtual cart-pole holds
        # its state (no Imu is integrated; not counted as drops: nothing is wrong with them)
        self.estopped = False
        self.create_subscription(Bool, "/sim/estopped", self.on_estopped, latched)
        self.create_service(Trigger, "cartpole/reset", self.on_reset)
        self.msg = JointState(name=["cart", "pole"])
        self.dropped = 0
        self.last_ns = -1
        self.gaps = 0
        self.max_steps = max(
            1, round(float(self.get_parameter("ros.max_gap").value) / self.params.dt)
        )
        self.dt_ns = round(self.params.dt * 1e9)
        self.pub_gaps = self.create_publisher(UInt32, "cartpole/gaps", latched)
        self.pub_gaps.publish(UInt32(data=0))
        self.pub_dropped.publish(UInt32(data=0))
        # liveliness (docs/ros_protocol.md): a heartbeat on ~/heartbeat from this node's own
        # executor, MANUAL_BY_TOPIC with a HEARTBEAT_LEASE lease: a node whose callbacks hang
        # (a deadlock, a stop) loses its liveliness at the learner within the lease
        hb_qos = QoSProfile(
            depth=1,
            liveliness=LivelinessPolicy.MANUAL_BY_TOPIC,
            liveliness_lease_duration=Duration(seconds=HEARTBEAT_LEASE),
        )
        self.pub_heartbeat = self.create_publisher(Empty, "~/heartbeat", hb_qos)
        self.create_timer(
            HEARTBEAT_LEASE / 4,
            lambda: self.pub_heartbeat.publish(Empty()),
            clock=RosClock(clock_type=ClockType.STEADY_TIME),
        )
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
            self.gaps += 1
            self.pub_gaps.publish(UInt32(data=self.gaps))
            self.get_logger().warning(
                f"gap #{self.gaps}: psmove/imu stamped {(t_ns - self.last_ns) * 1e-6:.1f} ms "
                f"after the previous one (ros.max_gap {self.max_steps * self.params.dt} s); "
                f"integrating {self.max_steps * self.params.dt} s",
                throttle_duration_sec=1.0,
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

    def drop(self, why: str) -> None:
        self.dropped += 1
        self.pub_dropped.publish(UInt32(data=self.dropped))
        self.get_logger().warning(
            f"dropped message #{self.dropped}: {why}", throttle_duration_sec=1.0
        )


def main(args: list[str] | None = None) -> None:
    rclpy.init(args=args)
    from rclpy.experimental import EventsExecutor  # fastest here: tools/lockstep_probe.py

    node = None
    code = 0
    try:
        try:
            node = BridgeNode()
        except (ValueError, TypeError, ParameterException) as exc:  # a bad parameter value
            print(f"bridge_node: error: {exc}", file=sys.stderr)
            code = 2
            return
        executor = EventsExecutor()
        executor.add_node(node)
        while rclpy.ok():  # EventsExecutor.spin() does not return on SIGINT here
            executor.spin_once(timeout_sec=0.2)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        if code:
            sys.exit(code)


if __name__ == "__main__":
    main()
