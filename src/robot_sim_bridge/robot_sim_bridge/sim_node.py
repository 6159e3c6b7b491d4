"""ROS node of the simulated CB-i: JointTrajectory in, MuJoCo step, JointState/Imu/images out.

A thin adapter around :class:`robot_sim_bridge.sim.CBiSim`; the protocol (topics, stamps,
lockstep handshake, real-time mode, validation) is docs/ros_protocol.md.

* lockstep (``ros.mode: lockstep``): a one-point ``joint_commands`` message stamped with the
  current sim time t_k advances exactly one 2 ms step; a multi-point message (the basketball
  throw) is executed by itself, followed by the ball flight, with every camera frame held
  until the tracker acknowledged it on ``ball/frame_ack``.
* real time (``ros.mode: realtime``): a 500 Hz wall timer steps with the last command.

Bad commands are dropped with one rate-limited log line; the robot holds its posture and
``sim/dropped`` (std_msgs/UInt32, latched) counts them.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from rpgpe_common.node import (
    Bounds,
    DropCounter,
    config_rows,
    declare_read_only,
    estop_answer,
    latched_qos,
    run_node,
    start_heartbeat,
    subscribe_with_info,
)
from sensor_msgs.msg import CameraInfo, Image, Imu, JointState
from std_msgs.msg import Bool, Header, String
from std_srvs.srv import SetBool, Trigger
from trajectory_msgs.msg import JointTrajectory

from robot_sim_bridge import sim as core
from robot_sim_bridge.cameras import rotation_to_quaternion
from robot_sim_bridge.robot_model import MAX_VELOCITY
from robot_sim_bridge.urdf import urdf_from_model
from rpgpe_common import trajectory

NS = 1_000_000_000
DT_NS = round(core.CONTROL_PERIOD * NS)


def to_time(ns: int) -> Time:
    return Time(sec=ns // NS, nanosec=ns % NS)


def to_ns(stamp: Time) -> int:
    return int(stamp.sec) * NS + int(stamp.nanosec)


_BIG = 1e9
#: declared ranges of the simulator's scalar keys (CBiSim checks them too)
CORE_BOUNDS: dict[str, Bounds] = {
    "settle_time": (0.0, _BIG), "camera_width": (1, 8192), "camera_height": (1, 8192),
    "camera_rate_hz": (1e-9, 10000.0),
}  # fmt: skip
#: sim_node's node-level parameters ``ros.<key>``: (key, default, description, bounds)
#: (docs/ros_protocol.md; launch/sim_node.launch.xml passes some of them)
ROS_PARAMETERS: tuple[tuple[str, Any, str, Bounds | None], ...] = (
    ("mode", "lockstep", "lockstep | realtime", None),
    ("qos_depth", 1, "depth of the per-step topics (reliable)", (1, 100000)),
    ("image_qos_depth", 200, "depth of the image topics (reliable)", (1, 100000)),
    (
        "clock_every",
        1,
        "publish /clock every N steps (sim time granularity)",
        (1, 100000),
    ),
    ("flight_timeout", 2.5, "s after the trajectory end, basketball", (0.0, _BIG)),
    (
        "plane_height",
        1.0,
        "m, the flight ends once the ball is below it, falling",
        (-_BIG, _BIG),
    ),
    (
        "ack_timeout",
        5.0,
        "s of wall time to wait for a frame ack (lockstep)",
        (0.0, _BIG),
    ),
    ("joint_tolerance", 1e-6, "rad beyond the joint range still accepted", (0.0, 1.0)),
    (
        "command_timeout",
        0.2,
        "s (real time): no new command this long after the last set-point, and the posture "
        "is held with zero velocity until the next one (a trajectory's final point stays "
        "the set-point after its end); 0: off",
        (0.0, _BIG),
    ),
    (
        "max_velocity",
        MAX_VELOCITY,
        "rad/s: commanded or implied joint speeds above it "
        "are refused (the learner clips at 4 and 12)",
        (1e-9, _BIG),
    ),
)


#: s: how old sim_node's count of the publishers on joint_commands may be when a command
#: comes (a graph query per command would be wasted at 500 Hz; a reset always reads it afresh)
COMMANDERS_MAX_AGE = 0.2


def _node_label(info: Any) -> str:
    """``/namespace/name`` of an endpoint's node; the graph can list an endpoint before its
    node's name has arrived (rclpy then gives ``_NODE_NAME_UNKNOWN_``)."""
    if info.node_name == "_NODE_NAME_UNKNOWN_":
        return "(a node not yet named in the graph)"
    return f"{info.node_namespace.rstrip('/')}/{info.node_name}"


class SimNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("sim_node", **kwargs)
        # the core's keys, defaults from config/, then the node's own
        p = declare_read_only(self, config_rows(core.load_params(), core.CONFIG_FILE, CORE_BOUNDS))
        declare_read_only(self, ROS_PARAMETERS, prefix="ros.")
        self.mode = self.get_parameter("ros.mode").value
        if self.mode not in ("lockstep", "realtime"):
            raise ValueError(f"ros.mode: expected 'lockstep' or 'realtime', got {self.mode!r}")
        self.clock_every = max(1, int(self.get_parameter("ros.clock_every").value))
        self.flight_timeout = float(self.get_parameter("ros.flight_timeout").value)
        self.plane_height = float(self.get_parameter("ros.plane_height").value)
        self.ack_timeout = float(self.get_parameter("ros.ack_timeout").value)
        timeout = float(self.get_parameter("ros.command_timeout").value)
        #: control steps without a command before the watchdog holds (real time only)
        self.timeout_steps = round(timeout / core.CONTROL_PERIOD) if timeout > 0 else math.inf
        self.tol = float(self.get_parameter("ros.joint_tolerance").value)
        self.max_velocity = float(self.get_parameter("ros.max_velocity").value)
        if not self.max_velocity > 0:
            raise ValueError(f"ros.max_velocity: expected > 0 rad/s, got {self.max_velocity}")
        self.sim = core.CBiSim(**p)
        self.index = {n: i for i, n in enumerate(core.JOINT_NAMES)}

        qos = QoSProfile(depth=int(self.get_parameter("ros.qos_depth").value))
        img_qos = QoSProfile(depth=int(self.get_parameter("ros.image_qos_depth").value))
        latched = latched_qos()
        self.pub_js = self.create_publisher(JointState, "joint_states", qos)
        self.pub_imu = self.create_publisher(Imu, "psmove/imu", qos)
        self.pub_clock = self.create_publisher(Clock, "/clock", qos)
        self.drop = DropCounter(self, "sim/dropped")
        self.pub_done = self.create_publisher(Header, "sim/trial_done", latched)
        self.sub_cmd = subscribe_with_info(
            self, JointTrajectory, "joint_commands", self.on_command, qos
        )
        # one commander only: rclpy tells a subscriber nothing about a message's sender, so
        # while a second node publishes on joint_commands every command is refused (the
        # posture held) and a reset fails, naming them
        self._commanders: list[str] = []
        self._commanders_checked = -math.inf
        # ... and a commander that lives 60 ms is over before the graph shows it: one
        # publisher numbers its messages 1, 2, 3, ... (publication_sequence_number), so within
        # a trial a command numbered not above the last accepted is another publisher's: it
        # is refused, and so is every command after it until the next reset (the trial is
        # spoiled; a later command of the intruder could be numbered above the commander's).
        # The first command after a reset may restart the count (a learner run again against
        # this node), which is logged (issue 23, item 1)
        self.cmd_seq: int | None = None
        self.cmd_since_reset = False
        self.cmd_spoiled = ""
        self.create_service(Trigger, "sim/reset", self.on_reset)
        # emergency stop: /estop true (from anyone: stopping is the safe direction) holds
        # the posture and refuses every command until a sim/estop false call (a message
        # anyone may publish does not release it); the state is latched on sim/estopped,
        # which the learner watches (docs/ros_protocol.md)
        self.estopped = False
        self.pub_estopped = self.create_publisher(Bool, "sim/estopped", latched)
        self.pub_estopped.publish(Bool(data=False))
        # two subscriptions, so that any publisher stops the robot: the latched one gives a
        # sim_node that starts late the last state of a latched publisher (rpgpe estop); a
        # transient-local subscription matches no volatile publisher, which is what a
        # safety monitor or a script with default QoS offers, so a volatile best-effort one
        # matches every publisher (volatile or latched, reliable or best effort). A message
        # both deliver is applied once (on_estop acts on a change only).
        self.create_subscription(Bool, "/estop", self.on_estop, latched)
        self.create_subscription(
            Bool,
            "/estop",
            self.on_estop,
            QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT),
        )
        # the same as a std_srvs service (ros2 service call /sim/estop std_srvs/srv/SetBool
        # "{data: true}"): answered once the posture is held
        self.create_service(SetBool, "sim/estop", self.on_estop_service)
        # the robot description, generated from the MJCF: robot_state_publisher (its
        # robot_description parameter) + RViz or Foxglove draw the arm from joint_states
        self.create_publisher(String, "robot_description", latched).publish(
            String(data=urdf_from_model(self.sim.batch.model, velocity_limit=self.max_velocity))
        )
        self.rig = None
        if self.sim.batch.has_ball:
            self.rig = self.sim.stereo_rig()
            self._init_cameras(img_qos, latched)
            self.create_subscription(Header, "ball/frame_ack", self.on_ack, img_qos)
        self.plan: JointTrajectory | None = None  # a multi-point trajectory being executed
        self.js = JointState(name=list(core.JOINT_NAMES))
        self.imu = Imu(header=Header(frame_id="psmove"))
        self.imu.orientation_covariance[0] = -1.0  # no orientation estimate
        self.imu.linear_acceleration_covariance[0] = -1.0
        self._reset_state()
        # both timers run on the steady wall clock whatever use_sim_time says: the real-time
        # tick is where sim time comes from (on /clock, published by this node), and the ack
        # watchdog measures wall time; on the node clock with use_sim_time:=true the tick
        # would wait for a /clock that only it publishes
        steady = RosClock(clock_type=ClockType.STEADY_TIME)
        if self.mode == "realtime":
            self.create_timer(core.CONTROL_PERIOD, self.on_tick, clock=steady)
        elif self.rig is not None:
            self.create_timer(0.1, self.on_ack_watchdog, clock=steady)
        self.pub_heartbeat = start_heartbeat(self)
        self.get_logger().info(
            f"sim_node ready: scene {p['scene']}, mode {self.mode}, "
            f"{'cameras' if self.rig else 'no cameras'}"
        )

    # ---------------------------------------------------------------- set-up
    def _init_cameras(self, img_qos: QoSProfile, latched: QoSProfile) -> None:
        assert self.rig is not None
        calib = self.rig.calibration()
        P_l, P_r = calib.projection_matrices()
        self.infos = []
        for P in (P_l, P_r):
            info = CameraInfo(width=self.rig.width, height=self.rig.height)
            info.header.frame_id = "stereo_left_optical"
            info.distortion_model = "plumb_bob"
            info.d = [0.0] * 5
            info.k = calib.left.K.reshape(-1).tolist()
            info.r = np.eye(3).reshape(-1).tolist()
            info.p = P.reshape(-1).tolist()
            self.infos.append(info)
        self.pub_img = [
            self.create_publisher(Image, f"stereo/{s}/image_raw", img_qos)
            for s in ("left", "right")
        ]
        self.pub_info = [
            self.create_publisher(CameraInfo, f"stereo/{s}/camera_info", img_qos)
            for s in ("left", "right")
        ]
        T = calib.T_world_left()
        pose = PoseStamped()
        pose.header.frame_id = "world"
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = T[:3, 3].tolist()
        q = rotation_to_quaternion(T[:3, :3])
        o = pose.pose.orientation
        o.x, o.y, o.z, o.w = q
        self.create_publisher(PoseStamped, "stereo/left/pose", latched).publish(pose)

    def _reset_state(self) -> None:
        self.sim.reset()
        if self.rig is not None:
            self.rig.reset()
        self.k = 0
        self.plan = None
        self.stale_at: float = math.inf  # step at which the command watchdog holds
        self.flight_start = 0
        self.acked_ns = -1
        self.last_frame_ns = -1  # stamp of the last stereo pair published since the reset
        self.waiting_frame_ns: int | None = None
        self.waiting_since = 0.0

    # ---------------------------------------------------------------- callbacks
    def foreign_commanders(self, max_age: float = COMMANDERS_MAX_AGE) -> list[str]:
        """The publishers on joint_commands when there is more than one (else ``[]``); the
        graph is read again when the last reading is older than ``max_age`` s. On the change
        to more than one the posture is held and the commanders logged."""
        now = time.monotonic()
        if now - self._commanders_checked < max_age:
            return self._commanders
        self._commanders_checked = now
        infos = self.get_publishers_info_by_topic(self.sub_cmd.topic_name)
        found = sorted(_node_label(i) for i in infos) if len(infos) > 1 else []
        if found and found != self._commanders:  # again when the graph names a node later
            if not self._commanders:
                self.hold_posture()
            self.get_logger().error(
                f"{len(found)} publishers on {self.sub_cmd.topic_name} ({', '.join(found)}): "
                "holding the posture and refusing every command until one is left"
            )
        elif self._commanders and not found:
            self.get_logger().warning(
                f"one publisher on {self.sub_cmd.topic_name} again: commands accepted"
            )
        self._commanders = found
        return found

    def check_sequence(self, info: dict[str, Any] | None) -> str | None:
        """None if a command comes from the commander of the trial (see ``cmd_seq``), else
        why not; a command whose middleware does not number it passes (the graph check
        alone protects it then)."""
        if self.cmd_spoiled:
            return (
                f"a second publisher commanded in this trial ({self.cmd_spoiled}); every "
                "command is refused until the next reset"
            )
        seq = None if info is None else info.get("publication_sequence_number")
        if seq is None:
            return None
        last, first = self.cmd_seq, not self.cmd_since_reset
        if last is not None and seq <= last:
            publishers = self.get_publishers_info_by_topic(self.sub_cmd.topic_name)
            names = ", ".join(sorted(_node_label(i) for i in publishers)) or "none"
            if not first:
                self.cmd_spoiled = f"sequence number {seq} after {last}"
                self.hold_posture()
                self.get_logger().error(
                    f"{self.sub_cmd.topic_name}: a command from a second publisher (its "
                    f"publication sequence number {seq} is not after {last}, the trial's "
                    f"commander's last; publishers now: {names}): holding the posture and "
                    "refusing every command until the next reset"
                )
                return (
                    f"from a second publisher (its publication sequence number {seq} is not "
                    f"after {last}, the trial's commander's last; publishers now: {names})"
                )
            self.get_logger().warning(
                f"{self.sub_cmd.topic_name}: a new commander after the reset (its publication "
                f"sequence number {seq} is not after {last}: another publisher, or the "
                f"learner started again; publishers now: {names}): accepted"
            )
        self.cmd_seq, self.cmd_since_reset = int(seq), True
        return None

    def on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        commanders = self.foreign_commanders(max_age=0.0)
        if commanders:
            response.success = False
            response.message = (
                f"refused: expected one publisher on {self.sub_cmd.topic_name}, got "
                f"{len(commanders)} ({', '.join(commanders)})"
            )
            return response
        self._reset_state()
        self.cmd_since_reset, self.cmd_spoiled = False, ""
        self.publish_state()
        response.success = True
        response.message = f"reset: t = 0, home posture, {self.drop.count} dropped so far"
        return response

    def on_estop(self, msg: Bool) -> None:
        """``/estop``: true engages the e-stop (from anyone: stopping is the safe direction);
        false does not release it (issue 23, item 4: a stray ``/estop false`` released it
        with no warning): it is refused and logged with the topic's publishers, and the
        release is the ``sim/estop`` service's (``rpgpe estop --release``), a deliberate call."""
        if bool(msg.data):
            self.set_estop(True, "/estop true")
        elif self.estopped:
            infos = self.get_publishers_info_by_topic("/estop")
            names = ", ".join(sorted({_node_label(i) for i in infos})) or "none now"
            self.get_logger().warning(
                f"/estop false refused: the e-stop stays engaged; it is released only by a "
                f"sim/estop call (rpgpe estop --release); publishers of /estop: {names}",
                throttle_duration_sec=1.0,
            )

    def set_estop(self, engage: bool, how: str) -> None:
        if engage == self.estopped:
            return
        self.estopped = engage
        if engage:
            self.hold_posture()  # a trajectory being executed stops where it is
            self.get_logger().error(
                f"E-STOP engaged ({how}): holding the posture, refusing every command "
                "until a sim/estop release"
            )
        else:
            self.get_logger().warning(f"e-stop released ({how}): commands accepted again")
        self.pub_estopped.publish(Bool(data=engage))

    def hold_posture(self) -> None:
        """Stop where the robot is: a trajectory being executed is dropped and every joint
        holds its present position with zero velocity."""
        self.plan = None
        self.stale_at = math.inf
        q = self.sim.qpos()
        self.sim.command(q, np.zeros_like(q), list(core.JOINT_NAMES))

    def on_estop_service(
        self, request: SetBool.Request, response: SetBool.Response
    ) -> SetBool.Response:
        self.set_estop(bool(request.data), f"a sim/estop {str(bool(request.data)).lower()} call")
        response.success = True
        response.message = estop_answer(bool(request.data))
        return response

    def on_command(self, msg: JointTrajectory, info: dict[str, Any] | None) -> None:
        if self.estopped:
            self.drop("joint_commands: e-stop engaged; holding posture")
            return
        why = self.check_sequence(info)
        if why is not None:
            self.drop(f"joint_commands: {why}; holding posture")
            return
        commanders = self.foreign_commanders()
        if commanders:
            self.drop(
                f"joint_commands: {len(commanders)} publishers ({', '.join(commanders)}), "
                "expected one; holding posture"
            )
            return
        error = self.validate(msg)
        if error is not None:
            self.drop(f"joint_commands: {error}; holding posture")
            return
        # joint_trajectory_controller: a new command replaces the rest of a trajectory being
        # executed, from the posture at its reception; one point due later than now
        # (time_from_start > 0) is reached at its time_from_start, like a trajectory, in
        # both modes (lockstep ignored it: issue 22, item 4); one due now is a set-point
        later = to_ns(msg.points[0].time_from_start) > 0
        if len(msg.points) == 1 and not later:
            self.plan = None
            pt = msg.points[0]
            if self.mode == "lockstep" and to_ns(msg.header.stamp) != self.k * DT_NS:
                self.drop(
                    f"joint_commands: expected a command stamped with the sim time "
                    f"{self.k * DT_NS / NS:.3f} s, got {to_ns(msg.header.stamp) / NS:.3f} s"
                )
                return
            self.sim.command(pt.positions, pt.velocities or None, msg.joint_names)
            if self.mode == "lockstep":
                self.advance()
            else:  # a set-point stream: the next one is due within ros.command_timeout
                self.stale_at = self.k + self.timeout_steps
        else:  # a whole trajectory: its points at their time_from_start (plan_step)
            self.plan = msg
            self.plan_start = self.k
            self.plan_tfs = [to_ns(pt.time_from_start) for pt in msg.points]
            # it starts at its header stamp if that is later than now, as in
            # joint_trajectory_controller (0 or a past stamp: now); lockstep: against the
            # sim time; real time: against this node's clock (the wall clock, or /clock
            # with use_sim_time), which a future stamp was ignored by (issue 22, item 4)
            stamp = to_ns(msg.header.stamp)
            if self.mode == "lockstep":
                self.plan_offset = max(0, stamp - self.k * DT_NS)
            else:
                now = self.get_clock().now().nanoseconds
                self.plan_offset = max(0, stamp - now) if stamp > 0 else 0
            idx = [self.index[n] for n in msg.joint_names]
            self.plan_q0 = self.sim.qpos()[idx]
            self.plan_hold = self.sim.targets()[0][idx]  # the set-point until its start
            self.plan_past_end = False
            self.flight_start = 0
            if self.mode == "lockstep":
                self.run_plan()

    def on_ack(self, msg: Header) -> None:
        t_ns = to_ns(msg.stamp)
        if t_ns > self.last_frame_ns:  # no such frame yet: a forged or corrupted ack
            self.drop(
                f"ball/frame_ack: expected the stamp of a published frame (at most "
                f"{max(self.last_frame_ns, 0) / NS:.3f} s), got {t_ns / NS:.3f} s"
            )
            return
        self.acked_ns = max(self.acked_ns, t_ns)
        if self.mode == "lockstep" and self.plan is not None:
            self.run_plan()

    def on_tick(self) -> None:  # real time: 500 Hz by the wall clock
        if self.plan is not None:
            # a trajectory that is over leaves its final point as the held set-point, as
            # joint_trajectory_controller does: no motion is commanded any more, so the
            # watchdog is not armed (it re-targeted the posture the arm had sagged to under
            # gravity, doubling the steady error; issue 22, item 4)
            self.plan_step()
            return
        if self.k >= self.stale_at:  # the command watchdog (joint_trajectory_controller's
            self.hold_posture()  # cmd_timeout): commands stopped, hold where it is
            self.get_logger().warning(
                f"no command for {self.timeout_steps * core.CONTROL_PERIOD:.3f} s "
                "(ros.command_timeout): holding the posture, zero velocity, until the next",
                throttle_duration_sec=5.0,
            )
        self.advance()

    # ---------------------------------------------------------------- stepping
    def advance(self) -> int | None:
        """One 2 ms step with the current targets; publish; return a frame's stamp if one
        was published."""
        self.sim.step()
        self.k += 1
        return self.publish_state()

    def run_plan(self) -> None:
        """Lockstep: execute the trajectory (then the flight) until a frame awaits its ack."""
        while self.plan is not None:
            if self.waiting_frame_ns is not None:
                if self.acked_ns < self.waiting_frame_ns:
                    return  # resumed by on_ack
                self.waiting_frame_ns = None
            frame = self.plan_step()
            if frame is not None:
                self.waiting_frame_ns = frame
                self.waiting_since = time.monotonic()

    def on_ack_watchdog(self) -> None:
        """Lockstep: a frame not acknowledged within ``ros.ack_timeout`` s is given up on."""
        if self.waiting_frame_ns is None or self.plan is None:
            return
        if time.monotonic() - self.waiting_since > self.ack_timeout:
            self.drop(
                f"ball/frame_ack: no ack of frame {self.waiting_frame_ns / NS:.3f} s "
                f"within {self.ack_timeout} s; going on without the tracker"
            )
            self.acked_ns = self.waiting_frame_ns
            self.run_plan()

    def sample_plan(self, tau_ns: int) -> tuple[Any, Any]:
        """Targets of the trajectory at ``tau_ns`` after its start (``rpgpe_common.
        trajectory.sample``: linear, as joint_trajectory_controller samples it)."""
        assert self.plan is not None
        return trajectory.sample(self.plan.points, self.plan_tfs, self.plan_q0, tau_ns)

    def plan_step(self) -> int | None:
        assert self.plan is not None
        pts = self.plan.points
        tau = (self.k - self.plan_start) * DT_NS - self.plan_offset
        past_end = tau > self.plan_tfs[-1]
        if tau < 0:  # its start is still due: the set-point at reception, at rest (the first
            # segment's velocity was commanded meanwhile, and the arm drifted; the measured
            # posture as the set-point would sag it by the PD's steady error again)
            self.sim.command(self.plan_hold, np.zeros(len(self.plan_hold)), self.plan.joint_names)
        elif not past_end:
            q, qd = self.sample_plan(tau)
            self.sim.command(q, qd, self.plan.joint_names)
        elif not self.plan_past_end:  # hold the final posture (during the flight)
            self.sim.command(pts[-1].positions, None, self.plan.joint_names)
            self.flight_start = self.k
            self.plan_past_end = True
        frame = self.advance()
        if past_end and self.sim.batch.has_ball:
            z, vz = self.sim.ball_position()[2], self.sim.ball_velocity()[2]
            elapsed = (self.k - self.flight_start) * core.CONTROL_PERIOD
            reason = "descended" if (z < self.plane_height and vz < 0) else None
            if reason is None and elapsed >= self.flight_timeout:
                reason = "timeout"
            if reason is not None:
                self.pub_done.publish(Header(stamp=to_time(self.k * DT_NS), frame_id=reason))
                self.plan = None
        elif past_end:
            self.plan = None
        return frame

    def publish_state(self) -> int | None:
        t_ns = self.k * DT_NS
        stamp = to_time(t_ns)
        self.imu.header.stamp = stamp
        w = self.sim.psmove_angular_velocity()
        av = self.imu.angular_velocity
        av.x, av.y, av.z = float(w[0]), float(w[1]), float(w[2])
        self.pub_imu.publish(self.imu)  # first: the bridge is on the critical path
        js = self.js
        js.header.stamp = stamp
        js.position = self.sim.qpos().tolist()
        js.velocity = self.sim.qvel().tolist()
        js.effort = self.sim.torques().tolist()
        self.pub_js.publish(js)
        if self.k % self.clock_every == 0:
            self.pub_clock.publish(Clock(clock=stamp))
        if self.rig is None or not self.rig.frame_due(self.sim.time):
            return None
        images = self.rig.render_if_due(self.sim.data)
        if images is None:
            return None
        for img, pub, info, pinfo in zip(
            images, self.pub_img, self.infos, self.pub_info, strict=True
        ):
            msg = Image(
                height=img.shape[0], width=img.shape[1], encoding="rgb8", step=img.shape[1] * 3
            )
            msg.header.stamp = stamp
            msg.header.frame_id = "stereo_left_optical"
            msg.data = img.tobytes()
            info.header.stamp = stamp
            pinfo.publish(info)  # first: the tracker needs the calibration before a pair
            pub.publish(msg)
        self.last_frame_ns = t_ns
        return t_ns

    # ---------------------------------------------------------------- validation
    def validate(self, msg: JointTrajectory) -> str | None:
        """None if ``msg`` is a usable command, else what is wrong with it
        (``rpgpe_common.trajectory.check_command``, the contract's one implementation)."""
        # a trajectory (what on_command executes as a plan) starts from the posture at its
        # reception: the segment to its first point counts too
        points = msg.points
        planned = len(points) > 1 or (
            self.mode == "realtime" and bool(points) and to_ns(points[0].time_from_start) > 0
        )
        return trajectory.check_command(
            msg.joint_names,
            points,
            index=self.index,
            lower=self.sim.batch.q_min - self.tol,
            upper=self.sim.batch.q_max + self.tol,
            max_velocity=self.max_velocity,
            q_now=self.sim.qpos() if planned else None,
            busy=self.plan is not None and self.mode == "lockstep",
        )


def main(args: list[str] | None = None) -> None:
    run_node("sim_node", SimNode, args)


if __name__ == "__main__":
    main()
