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
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from geometry_msgs.msg import PointStamped, PoseStamped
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
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Header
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


_BIG = 1e9
#: declared ranges of the tracker's scalar keys (BallTracker checks them too)
CORE_BOUNDS: dict[str, Bounds] = {
    "min_area": (0, 10**8), "plane_height": (-_BIG, _BIG), "min_points": (3, 10**6),
    "outlier_threshold": (0.0, _BIG), "outlier_sigma": (0.0, _BIG),
    "max_epipolar_error": (0.0, _BIG), "points_below": (1, 10**6),
    "flight_tolerance": (0.0, _BIG),
}  # fmt: skip

#: tracker_node's node-level parameters ``ros.<key>``: (key, default, description)
#: (docs/ros_protocol.md)
ROS_PARAMETERS: tuple[tuple[str, Any, str], ...] = (
    ("image_qos_depth", 200, "depth of the image topics"),
    (
        "image_reliability",
        "reliable",
        "the stereo images' and camera_info's subscriptions: reliable (lockstep simulation) "
        "or best_effort (a camera driver's sensor-data QoS; matches reliable publishers too)",
    ),
    ("max_pending", 50, "unmatched left/right frames kept"),
)


class TrackerNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("tracker_node", **kwargs)
        defaults = {k: v for k, v in core_defaults().items() if not isinstance(v, dict)}
        params = declare_read_only(self, config_rows(defaults, CONFIG_FILE, CORE_BOUNDS))
        declare_read_only(self, ROS_PARAMETERS, prefix="ros.")
        for key in ("image_qos_depth", "max_pending"):
            v = self.get_parameter(f"ros.{key}").value
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"ros.{key}: expected an integer >= 1, got {v!r}")
        self.tracker = BallTracker.from_params(params)
        self.max_pending = int(self.get_parameter("ros.max_pending").value)
        img_qos = QoSProfile(depth=int(self.get_parameter("ros.image_qos_depth").value))
        latched = latched_qos()
        self.P: list[np.ndarray | None] = [None, None]
        self.size: tuple[int, int] | None = None
        self.pending: list[dict[int, Image]] = [{}, {}]
        cam_qos = sensor_qos(
            img_qos.depth,
            self.get_parameter("ros.image_reliability").value,
            "ros.image_reliability",
        )
        for i, side in enumerate(("left", "right")):
            self.create_subscription(
                Image, f"stereo/{side}/image_raw", functools.partial(self.on_image, i), cam_qos
            )
            self.create_subscription(
                CameraInfo,
                f"stereo/{side}/camera_info",
                functools.partial(self.on_info, i),
                cam_qos,
            )
        self.create_subscription(PoseStamped, "stereo/left/pose", self.on_pose, latched)
        self.create_subscription(Header, "sim/trial_done", self.on_trial_done, latched)
        self.pub_pos = self.create_publisher(PointStamped, "ball/position", img_qos)
        self.pub_cross = self.create_publisher(PointStamped, "ball/crossing", latched)
        self.pub_ack = self.create_publisher(Header, "ball/frame_ack", img_qos)
        self.drop = DropCounter(self, "ball/dropped")
        self.create_service(Trigger, "ball/reset", self.on_reset)
        self.crossing_sent = False
        self.T_world_left: np.ndarray | None = None
        self.pub_heartbeat = start_heartbeat(self)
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


def main(args: list[str] | None = None) -> None:
    run_node("tracker_node", TrackerNode, args)


if __name__ == "__main__":
    main()
