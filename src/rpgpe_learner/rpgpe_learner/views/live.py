"""``rpgpe live RUN_DIR``: a Foxglove view of a running (or finished) run, and its layouts.

A Foxglove WebSocket server (``foxglove-sdk``) that follows a run directory, whichever
transport writes it (in-process or over ROS), from another process or from ``rpgpe learn
--live PORT``:

- ``/rpgpe/progress`` (JSON): one message per completed iteration (mean and best return,
  success rate, the mean policy's return and success, trials so far);
- ``/rpgpe/learning_curve`` (JSON): the whole curve so far as arrays, sent again every
  ``republish_s`` so that a client that connects late sees all of it;
- ``/robot_description`` (``std_msgs/msg/String``, CDR): the URDF generated from the MJCF,
  sent again every ``republish_s``, so that Foxglove's 3D panel draws the arm;
- the episode of each new iteration's best trial, replayed from its bag at its recorded
  pace on the bag's own topics, schemas and CDR bytes (``/joint_states``,
  ``/cartpole/joint_states``, ``/psmove/imu``, the stereo images, ...): the robot moves in
  the 3D panel as it moved in that trial. When the learner runs faster than real time,
  iterations whose episode could not be shown in time are skipped (their progress is not).
  Until the next iteration's is due, the latest episode is replayed again in a loop
  (``loop``; every ``loop_gap_s``), so a viewer who connects late, or to a finished run,
  still sees the robot move (issue 22, item 8: one connecting 10 s late saw nothing); the
  progress so far is in ``/rpgpe/learning_curve``.

:func:`layout` builds the matching Foxglove layout (``foxglove.layouts``); the files
``config/foxglove_<task>.json`` are written by :func:`write_layouts` and imported in
Foxglove with *Layouts > Import from file*. They work with the live view, with
``foxglove_bridge`` on a ROS graph of this system, and with the episode bags opened as
files.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rpgpe_learner.config import CONFIG_DIR

#: JSON topics of the live view
PROGRESS_TOPIC = "/rpgpe/progress"
CURVE_TOPIC = "/rpgpe/learning_curve"
DESCRIPTION_TOPIC = "/robot_description"
#: where the layouts are installed with the package
LAYOUT_DIR = CONFIG_DIR

_NUM = {"type": ["number", "null"]}
_FIELDS: dict[str, dict[str, Any]] = {
    "iteration": {"type": "integer", "description": "0-based iteration"},
    "trials_so_far": {"type": "integer", "description": "valid trials up to this one"},
    "mean_return": dict(_NUM, description="mean return of the iteration's trials"),
    "max_return": dict(_NUM, description="best return of the iteration's trials"),
    "success_rate": dict(_NUM, description="fraction of successful trials"),
    "mean_policy_return": dict(_NUM, description="return of rho's mean, no exploration"),
    "mean_policy_success": {"type": ["boolean", "null"]},
    "elapsed_s": dict(_NUM, description="wall time of the run so far"),
}
PROGRESS_SCHEMA: dict[str, Any] = {
    "title": "rpgpe.Progress",
    "type": "object",
    "properties": _FIELDS,
}
CURVE_SCHEMA: dict[str, Any] = {
    "title": "rpgpe.LearningCurve",
    "type": "object",
    "properties": {
        "task": {"type": "string"},
        "method": {"type": "string"},
        "requested_iterations": {"type": "integer"},
        **{k: {"type": "array", "items": v} for k, v in _FIELDS.items()},
    },
}
_STRING_MSG = b"string data\n"  # std_msgs/msg/String as ros2msg


class LiveViewError(ValueError):
    """The live view cannot start (what was expected and what was found)."""


def progress_message(row: dict[str, Any]) -> dict[str, Any]:
    """The ``/rpgpe/progress`` message of one ``summary.json`` iteration row."""
    return {k: row.get(k) for k in _FIELDS}


def curve_message(summary: dict[str, Any]) -> dict[str, Any]:
    """The ``/rpgpe/learning_curve`` message of a ``summary.json`` document."""
    rows = summary.get("iterations") or []
    return {
        "task": str(summary.get("task")),
        "method": str(summary.get("method")),
        "requested_iterations": int(summary.get("requested_iterations") or 0),
        **{k: [r.get(k) for r in rows] for k in _FIELDS},
    }


def _read_summary(run: Path) -> dict[str, Any] | None:
    try:
        doc: dict[str, Any] = json.loads((run / "summary.json").read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None  # not started yet (the learner replaces the file atomically)
    return doc


class LiveView:
    """The Foxglove WebSocket server of one run directory; see the module docstring.

    ``rate``: episode replay speed (1: as recorded; ``math.inf``: at once).
    """

    def __init__(
        self,
        run_dir: str | Path,
        *,
        host: str = "127.0.0.1",
        port: int = 8765,
        episodes: bool = True,
        rate: float = 1.0,
        republish_s: float = 1.0,
        loop: bool = True,
        loop_gap_s: float = 1.0,
    ) -> None:
        import foxglove

        if not (rate > 0):
            raise LiveViewError(f"rate: expected a replay speed > 0, got {rate}")
        if not (0 <= port <= 65535):
            raise LiveViewError(f"port: expected 0-65535 (0: any free port), got {port}")
        self.run = Path(run_dir)
        self.episodes, self.rate, self.republish_s = episodes, rate, republish_s
        self.loop, self.loop_gap_s = loop, loop_gap_s
        self._latest: Path | None = None  # the episode replayed last, and when it ended
        self._latest_end = -math.inf
        #: episodes replayed so far (a loop's replays included)
        self.replays = 0
        self._fg = foxglove
        self._ctx = foxglove.Context()
        self._progress = foxglove.Channel(
            PROGRESS_TOPIC, schema=PROGRESS_SCHEMA, message_encoding="json", context=self._ctx
        )
        self._curve = foxglove.Channel(
            CURVE_TOPIC, schema=CURVE_SCHEMA, message_encoding="json", context=self._ctx
        )
        self._description = foxglove.Channel(
            DESCRIPTION_TOPIC,
            schema=foxglove.Schema(
                name="std_msgs/msg/String", encoding="ros2msg", data=_STRING_MSG
            ),
            message_encoding="cdr",
            context=self._ctx,
        )
        self._channels: dict[str, Any] = {}
        self._urdf_cdr: bytes | None = None
        self._task: str | None = None
        self._sent = 0  # iteration rows published
        self._shown: set[int] = set()  # iterations whose best episode was replayed
        self._last_republish = -math.inf
        self.summary: dict[str, Any] | None = None
        from rpgpe_learner.views.subprotocol import SubprotocolRelay

        # foxglove-sdk's server on a free local port, and in front of it, on the user's
        # port, the relay that also admits foxglove.websocket.v1 clients (views.subprotocol)
        try:
            self.server = foxglove.start_server(
                name=f"rpgpe live {self.run}", host="127.0.0.1", port=0, context=self._ctx
            )
        except Exception as exc:  # one line
            raise LiveViewError(f"cannot start the Foxglove server: {exc}") from None
        try:
            self.relay = SubprotocolRelay(host, port, int(self.server.port))
        except OSError as exc:  # e.g. the port is taken: one line
            self.server.stop()
            raise LiveViewError(f"cannot serve on {host}:{port}: {exc}") from None

    @property
    def port(self) -> int:
        return self.relay.port

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}"

    # ------------------------------------------------------------------ publishing
    def _republish(self, now: float) -> None:
        if self.summary is None or now - self._last_republish < self.republish_s:
            return
        self._last_republish = now
        self._curve.log(curve_message(self.summary))
        if self._urdf_cdr is None and self._task in ("cartpole", "basketball"):
            self._urdf_cdr = _urdf_cdr(self._task)
        if self._urdf_cdr is not None:
            self._description.log(self._urdf_cdr)

    def poll(self) -> int:
        """Publish what is new in the run directory; returns the new iteration rows."""
        doc = _read_summary(self.run)
        if doc is None:
            return 0
        self.summary, self._task = doc, doc.get("task")
        rows = doc.get("iterations") or []
        new = rows[self._sent :]
        for row in new:
            self._progress.log(progress_message(row))
        self._sent = len(rows)
        if new:
            self._last_republish = -math.inf  # the curve changed: send it now
        self._republish(time.monotonic())
        if self.episodes and rows and not self._replay_latest(rows):
            self._replay_again()
        return len(new)

    def _replay_again(self) -> None:
        """The loop: the latest episode again, once ``loop_gap_s`` has passed since it ended."""
        if not self.loop or self._latest is None:
            return
        if time.monotonic() - self._latest_end >= self.loop_gap_s:
            self._play(self._latest)

    def _replay_latest(self, rows: list[dict[str, Any]]) -> bool:
        """Replay the best trial of the latest iteration whose bag is complete, if it was not
        shown yet; whether one was."""
        from rpgpe_learner.experience import store

        for row in reversed(rows[-3:]):  # the newest few: older ones are history
            it = int(row["iteration"])
            if it in self._shown:
                return False
            returns = row.get("returns") or []
            scored = [(r, j) for j, r in enumerate(returns) if r is not None]
            if not scored:
                continue
            best = max(scored)[1]
            bag = store.episode_path(self.run, it, best)
            files = sorted(bag.glob("*.mcap")) if bag.is_dir() else []
            if files:
                self._shown.add(it)
                self._play(files[0])
                return True
        return False

    def _play(self, mcap_file: Path) -> None:
        self.replay(mcap_file)
        self._latest, self._latest_end = mcap_file, time.monotonic()
        self.replays += 1

    def replay(self, mcap_file: Path) -> int:
        """Publish every message of one episode file on its own topic (CDR as recorded),
        paced by its log times at ``rate``; returns the messages sent."""
        from mcap.reader import make_reader

        sent = 0
        start_wall = time.monotonic()
        first: int | None = None
        with open(mcap_file, "rb") as f:
            for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
                if schema is None:
                    continue
                if first is None:
                    first = message.log_time
                if math.isfinite(self.rate):
                    due = start_wall + (message.log_time - first) * 1e-9 / self.rate
                    wait = due - time.monotonic()
                    if wait > 0:
                        time.sleep(wait)
                key = f"{channel.topic} {schema.name}"
                if key not in self._channels:
                    self._channels[key] = self._fg.Channel(
                        channel.topic,
                        schema=self._fg.Schema(
                            name=schema.name, encoding=schema.encoding, data=schema.data
                        ),
                        message_encoding=channel.message_encoding,
                        context=self._ctx,
                    )
                self._channels[key].log(message.data)
                sent += 1
                if sent % 200 == 0:
                    self._republish(time.monotonic())
        return sent

    # ------------------------------------------------------------------ loop
    def done(self) -> bool:
        """The run has all its requested iterations, and they were published."""
        s = self.summary
        return (
            s is not None
            and len(s.get("iterations") or []) >= int(s.get("requested_iterations") or 0) > 0
            and self._sent == len(s["iterations"])
        )

    def serve(
        self,
        *,
        poll_s: float = 0.5,
        until_done: bool = False,
        should_stop: Callable[[], bool] = lambda: False,
        progress: Callable[[str], None] | None = None,
    ) -> None:
        """Poll the run until ``should_stop()`` (or, with ``until_done``, until it is done)."""
        while not should_stop():
            n = self.poll()
            if n and progress is not None and self.summary is not None:
                rows = self.summary["iterations"]
                progress(f"rpgpe live: iteration {rows[-1]['iteration'] + 1} published")
            if until_done and self.done():
                return
            time.sleep(poll_s)

    def close(self) -> None:
        self.relay.close()
        self.server.stop()


def _urdf_cdr(task: str) -> bytes:
    from robot_sim_bridge.urdf import urdf_from_model

    from robot_sim_bridge import sim
    from rpgpe_learner.experience import messages

    urdf = urdf_from_model(sim.load_model(sim.model_path(task)))
    msg = messages.TYPESTORE.types["std_msgs/msg/String"](data=urdf)
    return bytes(messages.TYPESTORE.serialize_cdr(msg, "std_msgs/msg/String"))


def start_in_thread(run_dir: str | Path, port: int, **kw: Any) -> tuple[LiveView, threading.Event]:
    """A :class:`LiveView` serving from a daemon thread (``rpgpe learn --live``); set the
    event to stop it."""
    view = LiveView(run_dir, port=port, **kw)
    stop = threading.Event()
    threading.Thread(
        target=view.serve, kwargs={"should_stop": stop.is_set}, daemon=True, name="rpgpe-live"
    ).start()
    return view, stop


# ------------------------------------------------------------------------ layouts


def layout(task: str) -> Any:
    """The Foxglove layout of a task: the arm in 3D (URDF from ``/robot_description``,
    moved by ``/joint_states``), the task's own state, and the learning curve."""
    import foxglove.layouts as fl

    if task not in ("cartpole", "basketball"):
        raise LiveViewError(f"task: expected cartpole or basketball, got {task!r}")
    robot = fl.ThreeDeePanel(
        title="CB-i (URDF from /robot_description, joints from /joint_states)",
        config=fl.ThreeDeeConfig(
            follow_tf="world",
            layers={
                "grid": fl.BaseRendererGridLayerSettings(layer_id="foxglove.Grid"),
                "cbi": fl.BaseRendererUrdfLayerSettings(
                    layer_id="foxglove.Urdf",
                    label="CB-i",
                    source_type="topic",
                    topic=DESCRIPTION_TOPIC,
                    control_mode="jointStates",
                    joint_states_topic="/joint_states",
                ),
            },
        ),
    )
    curve = fl.PlotPanel(
        title="learning curve (rpgpe live): return per iteration",
        config=fl.PlotConfig(
            x_axis_val="currentCustom",
            x_axis_path=fl.PlotXAxisPath(value=f"{CURVE_TOPIC}.iteration[:]"),
            x_axis_label="iteration",
            paths=[
                fl.PlotSeries(value=f"{CURVE_TOPIC}.mean_return[:]", label="mean return"),
                fl.PlotSeries(value=f"{CURVE_TOPIC}.max_return[:]", label="best return"),
                fl.PlotSeries(
                    value=f"{CURVE_TOPIC}.mean_policy_return[:]", label="mean policy return"
                ),
            ],
            show_legend=True,
        ),
    )
    progress = fl.RawMessagesPanel(
        title="latest iteration", config=fl.RawMessagesConfig(topic_path=PROGRESS_TOPIC)
    )
    if task == "cartpole":
        state: Any = fl.PlotPanel(
            title="virtual cart-pole (/cartpole/joint_states)",
            config=fl.PlotConfig(
                paths=[
                    fl.PlotSeries(
                        value="/cartpole/joint_states.position[0]", label="cart position (m)"
                    ),
                    fl.PlotSeries(
                        value="/cartpole/joint_states.position[1]",
                        label="pole angle (rad, 0 upright)",
                    ),
                    fl.PlotSeries(
                        value="/psmove/imu.angular_velocity.y", label="PS Move pitch rate (rad/s)"
                    ),
                ],
                show_legend=True,
            ),
        )
    else:
        state = fl.ImagePanel(
            title="left camera (/stereo/left/image_raw)",
            config=fl.ImageConfig(
                image_mode=fl.ImageModeConfig(
                    image_topic="/stereo/left/image_raw",
                    calibration_topic="/stereo/left/camera_info",
                )
            ),
        )
    return fl.Layout(
        content=fl.SplitContainer(
            direction="column",
            items=[
                fl.SplitItem(
                    proportion=3,
                    content=fl.SplitContainer(
                        direction="row",
                        items=[fl.SplitItem(content=robot), fl.SplitItem(content=state)],
                    ),
                ),
                fl.SplitItem(
                    proportion=2,
                    content=fl.SplitContainer(
                        direction="row",
                        items=[
                            fl.SplitItem(proportion=2, content=curve),
                            fl.SplitItem(content=progress),
                        ],
                    ),
                ),
            ],
        )
    )


def layout_json(task: str) -> str:
    """:func:`layout` as the JSON a Foxglove client imports (indented, stable)."""
    return json.dumps(json.loads(layout(task).to_json()), indent=1, sort_keys=True) + "\n"


def write_layouts(directory: str | Path = LAYOUT_DIR) -> list[Path]:
    """Write ``foxglove_cartpole.json`` and ``foxglove_basketball.json`` to ``directory``."""
    out = []
    for task in ("cartpole", "basketball"):
        path = Path(directory) / f"foxglove_{task}.json"
        path.write_text(layout_json(task))
        out.append(path)
    return out


if __name__ == "__main__":
    for p in write_layouts():
        print(p)
