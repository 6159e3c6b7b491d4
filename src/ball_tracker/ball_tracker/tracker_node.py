"""ROS node of the stereo ball tracker: image pairs in, ball positions and the crossing out.

A thin adapter around :class:`ball_tracker.stereo.BallTracker` (docs/ros_protocol.md):

* ``stereo/{left,right}/camera_info`` set the projection matrices, the latched
  ``stereo/left/pose`` (geometry_msgs/PoseStamped) the left optical frame in the world;
* each pair of ``stereo/{left,right}/image_raw`` with equal stamps: ``ball/position``
  (geometry_msgs/PointStamped, world frame) when the ball is seen, then ``ball/frame_ack``
  (std_msgs/Header, the pair's stamp) so that a lockstep simulator may go on;
* once per throw ``ball/crossing`` (PointStamped: x, y on the plane, z = plane height,
  stamp = crossing time); on ``sim/trial_done`` without a crossing it publishes the fit's
  extrapolation or NaN (no crossing found). ``ball/reset`` (std_srvs/Trigger) starts a throw.

Bad images (wrong encoding, size, data length) are dropped with a rate-limited log line
(and still acknowledged); ``ball/dropped`` (std_msgs/UInt32, latched) counts them.
"""

from __future__ import annotations

import functools
import math
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
import yaml
from geometry_msgs.msg import PointStamped, PoseStamped
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, LivelinessPolicy, QoSProfile
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Empty, Header, UInt32
from std_srvs.srv import Trigger

from ball_tracker.stereo import BallTracker

CONFIG_FILE = Path(__file__).resolve().parent / "config" / "tracker_node.yaml"


def core_defaults() -> dict[str, Any]:
    doc = yaml.safe_load(CONFIG_FILE.read_text())
    return dict(doc["tracker_node"]["ros__parameters"])


def stamp_s(stamp: Any) -> float:
    return int(stamp.sec) + 1e-9 * int(stamp.nanosec)


def pose_matrix(msg: PoseStamped) -> np.ndarray:
    p, q = msg.pose.position, msg.pose.orientation
    x, y, z, w = q.x, q.y, q.z, q.w
    T = np.eye(4)
    T[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    T[:3, 3] = [p.x, p.y, p.z]
    return T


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
#: declared ranges of the tracker's scalar keys (BallTracker checks them too)
CORE_BOUNDS: dict[str, tuple[float, float]] = {
    "min_area": (0, 10**8), "plane_height": (-_BIG, _BIG), "min_points": (3, 10**6),
    "outlier_threshold": (0.0, _BIG), "outlier_sigma": (0.0, _BIG),
    "max_epipolar_error": (0.0, _BIG), "points_below": (1, 10**6),
    "flight_tolerance": (0.0, _BIG),
}  # fmt: skip


#: s: liveliness lease of the node's ~/heartbeat (the learner's HEARTBEAT_LEASE is the same)
HEARTBEAT_LEASE = 1.0


class TrackerNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("tracker_node", **kwargs)
        defaults = {k: v for k, v in core_defaults().items() if not isinstance(v, dict)}
        notes = yaml_comments(CONFIG_FILE)
        for key, value in defaults.items():
            what = notes.get(key, "config/tracker_node.yaml")
            self.declare_parameter(key, value, read_only(what, value, CORE_BOUNDS.get(key)))
        for key, value, what in (  # node-level keys (docs/ros_protocol.md)
            [
                ("image_qos_depth", 200, "depth of the image topics (reliable)"),
                ("max_pending", 50, "unmatched left/right frames kept"),
            ]
        ):
            self.declare_parameter(f"ros.{key}", value, read_only(what))
        for key in ("image_qos_depth", "max_pending"):
            v = self.get_parameter(f"ros.{key}").value
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"ros.{key}: expected an integer >= 1, got {v!r}")
        params = {k: self.get_parameter(k).value for k in defaults}
        self.tracker = BallTracker.from_params(params)
        self.max_pending = int(self.get_parameter("ros.max_pending").value)
        img_qos = QoSProfile(depth=int(self.get_parameter("ros.image_qos_depth").value))
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.P: list[np.ndarray | None] = [None, None]
        self.size: tuple[int, int] | None = None
        self.pending: list[dict[int, Image]] = [{}, {}]
        for i, side in enumerate(("left", "right")):
            self.create_subscription(
                Image, f"stereo/{side}/image_raw", functools.partial(self.on_image, i), img_qos
            )
            self.create_subscription(
                CameraInfo,
                f"stereo/{side}/camera_info",
                functools.partial(self.on_info, i),
                img_qos,
            )
        self.create_subscription(PoseStamped, "stereo/left/pose", self.on_pose, latched)
        self.create_subscription(Header, "sim/trial_done", self.on_trial_done, latched)
        self.pub_pos = self.create_publisher(PointStamped, "ball/position", img_qos)
        self.pub_cross = self.create_publisher(PointStamped, "ball/crossing", latched)
        self.pub_ack = self.create_publisher(Header, "ball/frame_ack", img_qos)
        self.pub_dropped = self.create_publisher(UInt32, "ball/dropped", latched)
        self.create_service(Trigger, "ball/reset", self.on_reset)
        self.dropped = 0
        self.crossing_sent = False
        self.T_world_left: np.ndarray | None = None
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
        self.get_logger().info("tracker_node ready")

    def on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.tracker.reset()
        self.crossing_sent = False
        self.pending = [{}, {}]
        response.success = True
        response.message = "reset: waiting for a throw"
        return response

    def on_info(self, i: int, msg: CameraInfo) -> None:
        P = np.asarray(msg.p, dtype=float).reshape(3, 4)
        if not np.all(np.isfinite(P)) or P[2, 2] == 0:
            return self.drop(f"camera_info: expected a finite projection matrix, got {P.tolist()}")
        self.P[i] = P
        self.size = (int(msg.height), int(msg.width))
        if self.P[0] is not None and self.P[1] is not None:
            self.tracker.set_calibration(self.P[0], self.P[1], self.T_world_left)

    def on_pose(self, msg: PoseStamped) -> None:
        self.T_world_left = pose_matrix(msg)
        if self.P[0] is not None and self.P[1] is not None:
            self.tracker.set_calibration(self.P[0], self.P[1], self.T_world_left)

    def on_image(self, i: int, msg: Image) -> None:
        t = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
        self.pending[i][t] = msg
        other = self.pending[1 - i]
        if t not in other:
            for side in self.pending:  # bound the memory of unmatched frames
                while len(side) > self.max_pending:
                    side.pop(min(side))
            return
        pair = (self.pending[0].pop(t), self.pending[1].pop(t))
        try:
            self.process(pair)
        finally:
            self.pub_ack.publish(Header(stamp=msg.header.stamp, frame_id="ack"))

    def process(self, pair: tuple[Image, Image]) -> None:
        images = []
        for side, m in zip(("left", "right"), pair, strict=True):
            error = self.check(m)
            if error is not None:
                return self.drop(f"stereo/{side}/image_raw: {error}")
            images.append(np.frombuffer(bytes(m.data), np.uint8).reshape(m.height, m.width, 3))
        if self.tracker.P_left is None:
            return self.drop("stereo images: expected camera_info before the first image pair")
        stamp = pair[0].header.stamp
        try:
            xyz = self.tracker.add(stamp_s(stamp), images[0], images[1])
        except ValueError as exc:
            return self.drop(f"stereo images: {exc}")
        if xyz is not None:
            pt = PointStamped()
            pt.header.stamp, pt.header.frame_id = stamp, "world"
            pt.point.x, pt.point.y, pt.point.z = (float(v) for v in xyz)
            self.pub_pos.publish(pt)
        if self.tracker.complete:
            self.publish_crossing(extrapolate=False)

    def check(self, m: Image) -> str | None:
        if m.encoding != self.tracker.encoding:
            return f"expected encoding {self.tracker.encoding}, got {m.encoding!r}"
        if self.size is not None and (m.height, m.width) != self.size:
            return f"expected {self.size[1]}x{self.size[0]} (camera_info), got {m.width}x{m.height}"
        if m.step != 3 * m.width or len(m.data) != m.step * m.height:
            return f"expected {3 * m.width * m.height} bytes, got {len(m.data)} (step {m.step})"
        return None

    def on_trial_done(self, msg: Header) -> None:
        self.publish_crossing(extrapolate=True, force=True)

    def publish_crossing(self, extrapolate: bool, force: bool = False) -> None:
        if self.crossing_sent:
            return
        c = self.tracker.crossing(extrapolate=extrapolate)
        if c is None and not force:
            return
        x, y, t = c if c is not None else (math.nan, math.nan, 0.0)
        pt = PointStamped()
        pt.header.frame_id = "world"
        sec = int(t)
        pt.header.stamp.sec, pt.header.stamp.nanosec = (
            sec,
            min(round((t - sec) * 1e9), 999_999_999),
        )
        pt.point.x, pt.point.y, pt.point.z = float(x), float(y), self.tracker.plane_height
        self.pub_cross.publish(pt)
        self.crossing_sent = True

    def drop(self, why: str) -> None:
        self.dropped += 1
        self.pub_dropped.publish(UInt32(data=self.dropped))
        self.get_logger().warning(
            f"dropped message #{self.dropped}: {why}", throttle_duration_sec=1.0
        )


def main(args: list[str] | None = None) -> None:
    rclpy.init(args=args)
    from rclpy.experimental import EventsExecutor

    node = None
    code = 0
    try:
        try:
            node = TrackerNode()
        except (ValueError, TypeError, ParameterException) as exc:  # a bad parameter value
            print(f"tracker_node: error: {exc}", file=sys.stderr)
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
