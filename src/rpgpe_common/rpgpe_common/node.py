"""The wiring every node of the project repeats, once: parameters, drop counter, heartbeat, main.

A node keeps its own logic (topics, validation, the core it adapts) and takes from here:

* :func:`declare_read_only`: a block of parameters ``(name, default, description[, bounds])``,
  each read once at start-up (:func:`read_only_descriptor`: read-only, with its range);
  :func:`config_rows` makes the rows of a node's params file, each described by the
  comment of its key (:func:`yaml_comments`).
* :class:`DropCounter`: what a node refuses, counted on a latched ``std_msgs/UInt32`` topic
  (``sim/dropped``, ``cartpole/dropped``, ``ball/dropped``) and logged, rate-limited.
* :func:`start_heartbeat`: the liveliness heartbeat on ``~/heartbeat`` that the learner
  watches (docs/ros_protocol.md).
* :func:`run_node`: ``main()``: ``rclpy.init``, the node, a bad parameter value as one line
  ``<node>: error: <message>`` on stderr and exit code 2, the executor, clean shutdown.
"""

from __future__ import annotations

import re
import signal
import sys
import threading
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.logging import get_logger
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Empty, UInt32

#: inclusive (low, high) of a numeric parameter
Bounds = tuple[float, float]
#: one parameter of a block: (name, default, description) or (..., bounds or None)
Row = tuple[str, Any, str] | tuple[str, Any, str, Bounds | None]

#: s: liveliness lease of every node's ~/heartbeat (the learner's HEARTBEAT_LEASE is the same)
HEARTBEAT_LEASE = 1.0

N = TypeVar("N", bound=Node)


# ---------------------------------------------------------------------- parameters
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


def read_only_descriptor(
    description: str, value: Any = None, bounds: Bounds | None = None
) -> ParameterDescriptor:
    """Every parameter is read once at start-up: set it with ``--ros-args -p`` or a params
    file; a change on the running node is refused (rclpy names the read-only parameter).
    ``bounds`` (inclusive) become the descriptor's range, an integer range for an ``int``
    ``value`` and a floating-point one otherwise, which ``ros2 param describe`` shows and
    rclpy enforces on the value given at start-up.

    Raises ``TypeError`` for bounds on a bool ``value``."""
    d = ParameterDescriptor(description=f"{description} (read at start-up)", read_only=True)
    if bounds is not None and isinstance(value, bool):
        raise TypeError("bounds: expected a numeric parameter, got a bool")
    if bounds is not None and isinstance(value, int):
        d.integer_range = [IntegerRange(from_value=int(bounds[0]), to_value=int(bounds[1]))]
    elif bounds is not None:
        d.floating_point_range = [
            FloatingPointRange(from_value=float(bounds[0]), to_value=float(bounds[1]))
        ]
    return d


def config_rows(
    defaults: Mapping[str, Any], path: Path, bounds: Mapping[str, Bounds] | None = None
) -> list[Row]:
    """Rows for :func:`declare_read_only` of the keys of a params file: ``defaults`` (the
    file's values), each described by its comment in ``path`` (else ``config/<file>``),
    with its ``bounds`` if it has some."""
    notes = yaml_comments(path)
    ranges = bounds or {}
    fallback = f"config/{path.name}"
    return [(k, v, notes.get(k, fallback), ranges.get(k)) for k, v in defaults.items()]


def declare_read_only(node: Node, rows: Iterable[Row], *, prefix: str = "") -> dict[str, Any]:
    """Declare each row's parameter ``prefix + name`` on ``node`` with its default and a
    :func:`read_only_descriptor`; return the values it was given, by full name.

    Raises what ``declare_parameter`` raises for a value it refuses (``ParameterException``:
    out of range, of another type), which :func:`run_node` reports as a bad parameter."""
    values: dict[str, Any] = {}
    for row in rows:
        name, value, description = row[0], row[1], row[2]
        bounds = row[3] if len(row) == 4 else None
        full = prefix + name
        node.declare_parameter(full, value, read_only_descriptor(description, value, bounds))
        values[full] = node.get_parameter(full).value
    return values


# ---------------------------------------------------------------------- topics
def latched_qos() -> QoSProfile:
    """Reliable, transient local, depth 1: a late subscriber still gets the last message."""
    return QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)


#: what a sensor input's ``ros.<topic>_reliability`` parameter may be
RELIABILITIES = ("reliable", "best_effort")


def sensor_qos(depth: int, reliability: object, parameter: str) -> QoSProfile:
    """A sensor input's subscription QoS: ``reliable`` (the default, the simulation's:
    in lockstep no message may be lost) or ``best_effort`` (what most sensor drivers
    publish, rclpy's sensor-data QoS; a best-effort subscription matches reliable and
    best-effort publishers alike, a reliable one only reliable publishers).

    Raises:
        ValueError: ``reliability`` is not one of :data:`RELIABILITIES` (``parameter``
        names it).
    """
    if reliability not in RELIABILITIES:
        raise ValueError(f"{parameter}: expected one of {list(RELIABILITIES)}, got {reliability!r}")
    policy = (
        ReliabilityPolicy.RELIABLE if reliability == "reliable" else (ReliabilityPolicy.BEST_EFFORT)
    )
    return QoSProfile(depth=depth, reliability=policy)


class DropCounter:
    """A count of what a node refused, latched on ``topic`` (std_msgs/UInt32, 0 from the
    start): each call adds one, publishes the count and logs ``<what> #<count>: <why>`` as a
    warning, at most one line a second.

    A node uses it as its ``drop`` method (``self.drop = DropCounter(self, "sim/dropped")``,
    then ``self.drop("joint_commands: ...")``); ``what`` names other counted events
    (``cartpole/gaps``: ``what="gap"``)."""

    def __init__(self, node: Node, topic: str, *, what: str = "dropped message") -> None:
        self.count = 0
        self.what = what
        self.publisher = node.create_publisher(UInt32, topic, latched_qos())
        # a logger of the node's name of its own: rclpy keeps the rate limit per logger
        # object and call site, so two counters of a node do not silence each other
        self._logger = get_logger(node.get_logger().name)
        self.publisher.publish(UInt32(data=0))

    def __call__(self, why: str) -> None:
        self.count += 1
        self.publisher.publish(UInt32(data=self.count))
        self._logger.warning(f"{self.what} #{self.count}: {why}", throttle_duration_sec=1.0)


def estop_answer(engage: bool) -> str:
    """The answer of a driver's ``sim/estop`` service (std_srvs/SetBool) once the e-stop is
    engaged (``engage``) or released: sim_node's and the stand-in driver's."""
    if engage:
        return "e-stop engaged: holding the posture, refusing every command"
    return "e-stop released: commands accepted again"


def subscribe_with_info(
    node: Node,
    msg_type: Any,
    topic: str,
    callback: Callable[[Any, dict[str, Any]], None],
    qos: QoSProfile,
    **kwargs: Any,
) -> Any:
    """A subscription whose ``callback(msg, info)`` also gets the message info (rmw's
    ``publication_sequence_number``, ``source_timestamp``, ...), on the EventsExecutor the
    nodes run on as on rclpy's other executors. rclpy's own way (a callback of two
    parameters) fails on Jazzy's EventsExecutor, which calls it with the one tuple
    ``(msg, info)`` (a ``SystemError`` ends the node); the others call it with two
    arguments. So the callback is declared with message info and takes either."""
    from rclpy.subscription import Subscription

    def taken(*args: Any) -> None:
        msg, info = args if len(args) == 2 else args[0]
        callback(msg, info)

    sub = node.create_subscription(msg_type, topic, taken, qos, **kwargs)
    sub._callback_type = Subscription.CallbackType.WithMessageInfo
    return sub


def start_heartbeat(node: Node) -> Publisher:
    """Liveliness (docs/ros_protocol.md): an empty message on ``~/heartbeat`` every
    ``HEARTBEAT_LEASE / 4`` s of steady time from the node's own executor, MANUAL_BY_TOPIC
    with a ``HEARTBEAT_LEASE`` lease: a node whose callbacks hang (a deadlock, a stop) loses
    its liveliness at the learner within the lease. Returns the publisher."""
    qos = QoSProfile(
        depth=1,
        liveliness=LivelinessPolicy.MANUAL_BY_TOPIC,
        liveliness_lease_duration=Duration(seconds=HEARTBEAT_LEASE),
    )
    pub = node.create_publisher(Empty, "~/heartbeat", qos)
    node.create_timer(
        HEARTBEAT_LEASE / 4,
        lambda: pub.publish(Empty()),
        clock=Clock(clock_type=ClockType.STEADY_TIME),
    )
    return pub


# ---------------------------------------------------------------------- main()
#: set by :func:`run_node`'s SIGINT handler: :func:`spin` returns at its next turn
_STOP = threading.Event()


def spin(node: Node, executor: Executor) -> int:
    """Run the node's callbacks until shutdown or SIGINT (within 0.2 s); exit code 0."""
    while rclpy.ok() and not _STOP.is_set():  # EventsExecutor.spin() ignores SIGINT here
        executor.spin_once(timeout_sec=0.2)
    return 0


def _stop_at_next_turn(signum: int, frame: object) -> None:
    """SIGINT for a node run by :func:`spin`: ask the loop to end instead of raising
    KeyboardInterrupt wherever the main thread is. Raised inside a callback (a real-time
    sim_node is nearly always in one), KeyboardInterrupt was logged by the executor as a
    FATAL "Exception in 'timers' callback" with a traceback, on every Ctrl-C."""
    _STOP.set()


def run_node(
    name: str,
    factory: Callable[[], N],
    args: list[str] | None = None,
    *,
    run: Callable[[N, Executor], int] = spin,
    interrupted: int = 0,
) -> None:
    """A node's ``main()``: ``rclpy.init(args=args)``, ``node = factory()``, then
    ``run(node, executor)`` (default :func:`spin`) on an EventsExecutor; the node is
    destroyed and rclpy shut down however it ends.

    Exit codes: a bad parameter value (``ValueError``, ``TypeError`` or
    ``ParameterException`` from ``factory``) prints one line ``<name>: error: <message>``
    on stderr and exits with 2; Ctrl-C or an external shutdown exits with ``interrupted``
    (with :func:`spin`, Ctrl-C ends the loop at its next turn: no traceback);
    otherwise the code ``run`` returns (0: a normal return). Any other exception keeps its
    traceback."""
    rclpy.init(args=args)
    if run is spin:  # after rclpy.init, which installs its own handler
        _STOP.clear()
        signal.signal(signal.SIGINT, _stop_at_next_turn)
    from rclpy.experimental import EventsExecutor  # fastest here: tools/lockstep_probe.py

    node: N | None = None
    code = 0
    try:
        try:
            node = factory()
        except (ValueError, TypeError, ParameterException) as exc:  # a bad parameter value
            print(f"{name}: error: {exc}", file=sys.stderr)
            code = 2
            return
        executor = EventsExecutor()
        executor.add_node(node)
        code = run(node, executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        # a second Ctrl-C (ros2 launch forwards one to a node the terminal already
        # interrupted) must not break the teardown with a KeyboardInterrupt traceback
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        code = interrupted
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        if code:
            sys.exit(code)
