"""Episode player: publishes recorded episode bags onto their topics, with /clock.

    episode_player DIR/episodes/iter0003_trial07            # one episode, recorded pace
    episode_player DIR --rate 0                             # every episode of a run, flat out
    episode_player BAG --rate 2 --topics /joint_states /psmove/imu --remap /psmove/imu:=/imu
    episode_player BAG --handshake /ball/frame_ack:/stereo/right/image_raw   # into tracker_node

Messages are published as the recorded CDR bytes (rclpy ``Publisher.publish(bytes)``),
with publishers of the recorded types. The recorded timestamps drive the pace
(``--rate 1`` recorded pace, ``--rate 2`` twice as fast, ``--rate 0`` as fast as possible)
and ``/clock``: before the first message of each new timestamp a
``rosgraph_msgs/msg/Clock`` with that time is published, replacing any recorded
``/clock`` (``--no-clock`` publishes none and replays a recorded ``/clock`` as is).
Episodes of a run are played one after the other, each with its own timestamps.

DDS does not order messages across topics, so messages of one timestamp may arrive in any
order. ``--handshake`` restores the order a lockstep simulator keeps: after each message of
one topic the player waits for its acknowledgement (for the basketball: the tracker's
``/ball/frame_ack`` of each pair, so that ``/sim/trial_done``, recorded with the last pair's
stamp, arrives after it).
"""

from __future__ import annotations

import argparse
import importlib
import re
import struct
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from rpgpe_learner.experience.reader import EpisodeReader
from rpgpe_learner.experience.store import RecordingError, list_episodes

_MSGTYPE_RE = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)/msg/([A-Za-z][A-Za-z0-9_]*)$")
CLOCK_TOPIC = "/clock"


def message_class(msgtype: str) -> Any:
    """The rclpy message class of a ROS 2 type name: ``sensor_msgs/msg/Imu`` -> ``Imu``.

    Raises:
        ValueError: the name is not ``pkg/msg/Name`` or the class cannot be imported.
    """
    match = _MSGTYPE_RE.match(msgtype)
    if match is None:
        raise ValueError(f"msgtype: expected 'pkg/msg/Name', got {msgtype!r}")
    package, name = match.groups()
    try:
        return getattr(importlib.import_module(f"{package}.msg"), name)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"msgtype: no Python message class for {msgtype!r} ({exc})") from exc


def parse_handshake(item: str) -> tuple[str, str]:
    """``"/ack:/after"`` -> ``("/ack", "/after")``.

    Raises:
        ValueError: not two absolute topic names joined by ``:``.
    """
    ack, sep, after = item.partition(":")
    if not sep or not ack.startswith("/") or not after.startswith("/") or ":" in after:
        raise ValueError(f"--handshake: expected '/ack_topic:/after_topic', got {item!r}")
    return ack, after


def parse_remaps(items: Sequence[str]) -> dict[str, str]:
    """``["old:=new", ...]`` -> ``{"old": "new"}``.

    Raises:
        ValueError: an item is not ``/old:=/new`` with absolute topic names.
    """
    remaps = {}
    for item in items:
        old, sep, new = item.partition(":=")
        if not sep or not old.startswith("/") or not new.startswith("/"):
            raise ValueError(f"--remap: expected '/old:=/new', got {item!r}")
        remaps[old] = new
    return remaps


def playback_qos(offered: Sequence[Any] | None, depth: int) -> tuple[bool, bool, int]:
    """``(reliable, transient_local, depth)`` to offer for a topic whose recorded publishers
    offered ``offered`` (rosbag2 ``Qos`` entries of ``offered_qos_profiles``).

    As ``ros2 bag play`` does (rosbag2_transport ``adapt_offer_to_recorded_offers``): when
    every recorded publisher offered the same reliability and durability, the player offers
    them too, so best-effort sensor data stays best effort and a latched topic (the camera
    pose, a ball crossing) reaches subscribers that join after it was played, keeping the
    recorded depth; with no record, or publishers that disagreed, it offers reliable and
    volatile. The keep-last depth of a volatile topic is the player's own ``depth``
    (``--qos-depth``, default 1000 where rosbag2 uses 10: played flat out, a burst must not
    overwrite messages a subscriber has not taken yet).
    """
    from rosbags.interfaces import QosDurability, QosReliability

    if not offered:
        return True, False, depth
    first = offered[0]
    if any(o.reliability != first.reliability or o.durability != first.durability for o in offered):
        return True, False, depth
    reliable = first.reliability != QosReliability.BEST_EFFORT
    latched = first.durability == QosDurability.TRANSIENT_LOCAL
    return reliable, latched, max(1, max(int(o.depth) for o in offered)) if latched else depth


def collect_bags(paths: Sequence[str | Path]) -> list[Path]:
    """Expand each path: a bag directory (has metadata.yaml) or a run directory.

    Raises:
        ValueError: a path is neither, or a run directory has no complete episode.
    """
    bags: list[Path] = []
    for raw in paths:
        path = Path(raw)
        if (path / "metadata.yaml").is_file():
            bags.append(path)
        elif path.is_dir() and (episodes := list_episodes(path)):
            bags.extend(episodes)
        else:
            raise ValueError(
                f"bag: expected an episode bag or a run directory with episodes, got {str(path)!r}"
            )
    return bags


class EpisodePlayer:
    """Publishes bags through one rclpy node (publishers are created on first use)."""

    def __init__(
        self,
        node: Any,
        *,
        rate: float = 1.0,
        topics: Sequence[str] | None = None,
        remap: dict[str, str] | None = None,
        publish_clock: bool = True,
        qos_depth: int = 1000,
        handshake: tuple[str, str] | None = None,
        ack_timeout: float = 2.0,
    ) -> None:
        """Wrap ``node``; ``rate`` 0 plays as fast as possible.

        ``handshake = (ack_topic, after_topic)`` plays as a lockstep simulator does: after
        each message of the bag's ``after_topic`` (a message that starts with a
        std_msgs/Header, e.g. ``/stereo/right/image_raw``) the player waits until a
        std_msgs/Header on ``ack_topic`` (e.g. ``/ball/frame_ack``) acknowledges a stamp at
        or after that message's, at most ``ack_timeout`` seconds (then it goes on and
        counts the miss in ``ack_misses``).

        Raises:
            ValueError: ``rate`` < 0, ``qos_depth`` < 1 or ``ack_timeout`` <= 0.
        """
        if not rate >= 0.0:
            raise ValueError(f"rate: expected >= 0 (0: as fast as possible), got {rate}")
        if qos_depth < 1:
            raise ValueError(f"qos_depth: expected >= 1, got {qos_depth}")
        if not ack_timeout > 0.0:
            raise ValueError(f"ack_timeout: expected seconds > 0, got {ack_timeout}")
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock

        self.node = node
        self.rate = float(rate)
        self.topics = None if topics is None else set(topics)
        self.remap = dict(remap or {})
        self.publish_clock = publish_clock
        self._qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=qos_depth, reliability=ReliabilityPolicy.RELIABLE
        )
        self._clock_cls = Clock
        self._publishers: dict[str, tuple[str, Any]] = {}
        self._clock_pub = (
            node.create_publisher(Clock, CLOCK_TOPIC, self._qos) if publish_clock else None
        )
        self.ack_timeout = float(ack_timeout)
        self.ack_misses = 0
        self.acknowledged = 0  # messages of the handshake's topic acknowledged in time
        self._acked_ns = -1
        self._after_topic: str | None = None
        self._ack_topic: str | None = None
        self._executor: Any = None
        if handshake is not None:
            from rclpy.executors import SingleThreadedExecutor
            from std_msgs.msg import Header

            self._ack_topic, self._after_topic = handshake
            node.create_subscription(Header, self._ack_topic, self._on_ack, self._qos)
            self._executor = SingleThreadedExecutor(context=node.context)
            self._executor.add_node(node)

    def _on_ack(self, msg: Any) -> None:
        ns = int(msg.stamp.sec) * 1_000_000_000 + int(msg.stamp.nanosec)
        self._acked_ns = max(self._acked_ns, ns)

    def _wait_for_ack(self, topic: str, data: bytes) -> None:
        """Wait until the stamp of ``data`` (a CDR message that starts with a Header) is
        acknowledged, or ``ack_timeout`` passes."""
        if len(data) < 12 or data[:2] != b"\x00\x01":
            raise ValueError(
                f"{topic}: expected a little-endian CDR message starting with a std_msgs/Header "
                f"to wait for its acknowledgement, got {len(data)} bytes starting {data[:4]!r}"
            )
        sec, nanosec = struct.unpack_from("<iI", data, 4)
        stamp = sec * 1_000_000_000 + nanosec
        deadline = time.monotonic() + self.ack_timeout
        while self._acked_ns < stamp:
            left = deadline - time.monotonic()
            if left <= 0.0:
                self.ack_misses += 1
                if self.ack_misses == 1:
                    self.node.get_logger().warning(
                        f"no acknowledgement of {topic} at {stamp / 1e9:.3f} s within "
                        f"{self.ack_timeout:g} s; going on (misses are counted)"
                    )
                return
            self._executor.spin_once(timeout_sec=min(left, 0.01))
        if self._acked_ns >= stamp:
            self.acknowledged += 1

    def _selected(self, topic: str) -> bool:
        if self.publish_clock and topic == CLOCK_TOPIC:
            return False  # replaced by the clock generated from the timestamps
        return self.topics is None or topic in self.topics

    def prepare(self, bag: Path) -> list[str]:
        """Create the publishers for a bag's selected topics; return their output names.

        Raises:
            RecordingError: the bag cannot be opened.
            ValueError: a type has no rclpy class, or a topic was seen with another type.
        """
        with EpisodeReader(bag) as reader:
            offered = reader.qos
            for topic, msgtype in reader.topics.items():
                if self._selected(topic):
                    self._publisher(topic, msgtype, offered.get(topic))
        return [self.remap.get(t, t) for t in self._publishers]

    def _publisher(self, topic: str, msgtype: str, offered: list[Any] | None = None) -> Any:
        known = self._publishers.get(topic)
        if known is not None:
            if known[0] != msgtype:
                raise ValueError(f"{topic}: expected type {known[0]} as before, got {msgtype}")
            return known[1]
        publisher = self.node.create_publisher(
            message_class(msgtype), self.remap.get(topic, topic), self._qos_for(offered)
        )
        self._publishers[topic] = (msgtype, publisher)
        return publisher

    def _qos_for(self, offered: list[Any] | None) -> Any:
        """The QoS this player offers for a topic recorded with ``offered`` (see
        :func:`playback_qos`), as an rclpy profile."""
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        reliable, latched, depth = playback_qos(offered, self._qos.depth)
        return QoSProfile(
            history=self._qos.history,
            depth=depth,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
        )

    def wait_for_subscribers(self, count: int, timeout_s: float) -> bool:
        """Wait until every publisher (and /clock) has ``count`` subscribers, and, with a
        handshake, the acknowledgements' topic a publisher."""
        publishers = [p for _, p in self._publishers.values()]
        if self._clock_pub is not None:
            publishers.append(self._clock_pub)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            acks = self._ack_topic is None or self.node.count_publishers(self._ack_topic) > 0
            if acks and all(p.get_subscription_count() >= count for p in publishers):
                return True
            time.sleep(0.02)
        return False

    def play(self, bag: Path, *, should_stop: Callable[[], bool] = lambda: False) -> int:
        """Publish one bag in timestamp order at the player's rate; return messages sent.

        Raises:
            RecordingError: the bag cannot be opened or read completely.
            ValueError: see :meth:`prepare`.
        """
        sent = 0
        self._acked_ns = -1  # each episode has its own timestamps, starting again
        last_clock: int | None = None
        t_first: int | None = None
        wall_first = time.monotonic()
        with EpisodeReader(bag) as reader:
            for topic, msgtype, t_ns, data in reader.messages(raw=True):
                if should_stop():
                    break
                if not self._selected(topic):
                    continue
                if t_first is None:
                    t_first, wall_first = t_ns, time.monotonic()
                if self.rate > 0.0:
                    due = wall_first + (t_ns - t_first) * 1e-9 / self.rate
                    while (delay := due - time.monotonic()) > 0.0 and not should_stop():
                        time.sleep(min(delay, 0.1))  # stay responsive to shutdown
                    if should_stop():
                        break
                if self._clock_pub is not None and t_ns != last_clock:
                    clock = self._clock_cls()
                    clock.clock.sec, clock.clock.nanosec = divmod(t_ns, 1_000_000_000)
                    self._clock_pub.publish(clock)
                    last_clock = t_ns
                self._publisher(topic, msgtype).publish(bytes(data))
                sent += 1
                if topic == self._after_topic:
                    self._wait_for_ack(topic, bytes(data))
        return sent

    def flush(self, timeout_s: float = 1.0) -> None:
        """Wait (at most ``timeout_s`` in all) for reliable subscribers' acknowledgements.

        Fast DDS acknowledges on its heartbeat period (seconds), so this usually runs to
        the timeout even when everything has arrived; it only matters for retransmissions.
        """
        from rclpy.duration import Duration

        publishers = [p for _, p in self._publishers.values()]
        if self._clock_pub is not None:
            publishers.append(self._clock_pub)
        deadline = time.monotonic() + timeout_s
        for publisher in publishers:
            left = deadline - time.monotonic()
            if left <= 0.0 or not publisher.wait_for_all_acked(Duration(seconds=left)):
                break


def build_parser(prog: str = "episode_player") -> argparse.ArgumentParser:
    """The command-line interface of ``episode_player`` (``rpgpe replay``: ``prog``)."""
    parser = argparse.ArgumentParser(
        prog=prog, description="Replay recorded episode bags onto their topics."
    )
    parser.add_argument("bags", nargs="+", help="episode bag directories or run directories")
    parser.add_argument(
        "--rate", type=float, default=1.0, help="pace factor; 1 recorded pace, 0 flat out"
    )
    parser.add_argument("--topics", nargs="+", default=None, help="replay only these topics")
    parser.add_argument(
        "--remap", action="append", default=[], metavar="OLD:=NEW", help="publish OLD on NEW"
    )
    parser.add_argument("--no-clock", action="store_true", help="do not publish /clock")
    parser.add_argument(
        "--wait-for-subscribers",
        type=int,
        default=0,
        metavar="N",
        help="before playing, wait until every topic has N subscribers",
    )
    parser.add_argument("--wait-timeout", type=float, default=10.0, help="seconds (default 10)")
    parser.add_argument("--delay", type=float, default=0.0, help="seconds to wait before playing")
    parser.add_argument(
        "--flush-timeout",
        type=float,
        default=1.0,
        help="seconds to wait for acknowledgements before exiting (default 1)",
    )
    parser.add_argument(
        "--handshake",
        metavar="ACK_TOPIC:AFTER_TOPIC",
        default=None,
        help="play as a lockstep simulator: after each message of AFTER_TOPIC wait for a "
        "std_msgs/Header on ACK_TOPIC with its stamp (e.g. /ball/frame_ack:/stereo/right/"
        "image_raw for tracker_node)",
    )
    parser.add_argument(
        "--ack-timeout", type=float, default=2.0, help="seconds per acknowledgement (default 2)"
    )
    parser.add_argument(
        "--qos-depth",
        type=int,
        default=1000,
        help="keep-last depth of volatile topics (default 1000)",
    )
    return parser


def split_ros_args(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """Split ``argv`` into the player's arguments and the ROS ones (``--ros-args ... [--]``).

    ``rclpy.utilities.remove_ros_args`` is not used for the player's own arguments: rcl
    treats a bare ``old:=new`` outside ``--ros-args`` as a (deprecated) ROS remapping and
    strips it, which would swallow the value of ``--remap old:=new``.
    """
    own: list[str] = []
    ros: list[str] = []
    in_ros = False
    for arg in argv:
        if arg == "--ros-args":
            in_ros = True
            ros.append(arg)
        elif in_ros and arg == "--":
            in_ros = False
        elif in_ros:
            ros.append(arg)
        else:
            own.append(arg)
    return own, ros


def main(argv: Sequence[str] | None = None, prog: str = "episode_player") -> int:
    """Run the player; arguments between ``--ros-args`` and ``--`` go to rclpy.

    Returns the exit status: 0 on success or Ctrl-C, 1 if a bag cannot be played;
    bad arguments exit with status 2 (argparse).
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException

    own, ros = split_ros_args(sys.argv[1:] if argv is None else argv)
    parser = build_parser(prog)
    args = parser.parse_args(own)
    try:
        remap = parse_remaps(args.remap)
        bags = collect_bags(args.bags)
        if args.rate < 0:
            raise ValueError(f"--rate: expected >= 0, got {args.rate}")
        handshake = parse_handshake(args.handshake) if args.handshake else None
        if not args.ack_timeout > 0:
            raise ValueError(f"--ack-timeout: expected seconds > 0, got {args.ack_timeout}")
    except ValueError as exc:
        parser.error(str(exc))

    try:
        rclpy.init(args=["episode_player", *ros])
    except Exception as exc:  # rclpy's UnknownROSArgsError, RCLError
        parser.error(f"--ros-args: {type(exc).__name__}: {exc}")
    node = rclpy.create_node("episode_player")
    status = 0
    try:
        player = EpisodePlayer(
            node,
            rate=args.rate,
            topics=args.topics,
            remap=remap,
            publish_clock=not args.no_clock,
            qos_depth=args.qos_depth,
            handshake=handshake,
            ack_timeout=args.ack_timeout,
        )
        for bag in bags:
            player.prepare(bag)
        if args.wait_for_subscribers > 0 and not player.wait_for_subscribers(
            args.wait_for_subscribers, args.wait_timeout
        ):
            node.get_logger().warning("not every topic has its subscribers; playing anyway")
        if args.delay > 0:
            time.sleep(args.delay)
        for bag in bags:
            sent = player.play(bag, should_stop=lambda: not rclpy.ok())
            if not rclpy.ok():
                break  # SIGINT/SIGTERM shut the context down
            acked = f" ({player.acknowledged} acknowledged in all)" if handshake else ""
            node.get_logger().info(f"played {sent} messages from {bag}{acked}")
        if player.ack_misses:
            node.get_logger().warning(f"{player.ack_misses} acknowledgements did not come")
        if rclpy.ok():
            player.flush(args.flush_timeout)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (RecordingError, ValueError) as exc:
        node.get_logger().error(str(exc))
        status = 1
    except Exception:
        if rclpy.ok():
            raise
        # a signal shut the context down between the check and a publish: not an error
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == "__main__":
    sys.exit(main())
