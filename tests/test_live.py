"""``rpgpe live``: a Foxglove WebSocket client in the suite follows a run, and the layouts.

The client speaks the Foxglove WebSocket protocol itself (``websockets``; subprotocol
``foxglove.sdk.v1``): it reads ``advertise``, subscribes to every channel and decodes the
binary message frames (opcode 1, subscription id, log time, payload).
"""

from __future__ import annotations

import json
import socket
import struct
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from rpgpe_learner.experience import messages, store
from rpgpe_learner.runtime import loop
from rpgpe_learner.views import live
from websockets.sync.client import connect

from rpgpe_learner import cli

CONFIG = live.LAYOUT_DIR


@pytest.fixture(scope="module")
def learned(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One short recorded run, shared by the tests that only read it."""
    return _run(tmp_path_factory.mktemp("live"))


def _run(tmp_path: Path) -> Path:
    run = tmp_path / "cp"
    loop.learn(
        task_name="cartpole",
        method="riwpgpe",
        iterations=2,
        seed=13,
        run_dir=run,
        record=True,
        overrides={"trials": 3, "recursions": 0},
        progress=None,
    )
    return run


class _Client:
    """A minimal Foxglove WebSocket client: subscribes to every advertised channel."""

    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self.channels: dict[int, dict[str, Any]] = {}
        self.subs: dict[int, int] = {}  # subscription id -> channel id
        self.got: dict[str, list[bytes]] = {}
        self.server_info: dict[str, Any] | None = None

    def pump(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                frame = self.ws.recv(timeout=0.05)
            except TimeoutError:
                continue
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg["op"] == "serverInfo":
                    self.server_info = msg
                elif msg["op"] == "advertise":
                    new = []
                    for ch in msg["channels"]:
                        self.channels[ch["id"]] = ch
                        sub = len(self.subs) + 1
                        self.subs[sub] = ch["id"]
                        new.append({"id": sub, "channelId": ch["id"]})
                    self.ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
            elif frame[0] == 1:  # message data
                sub, _log_time = struct.unpack_from("<IQ", frame, 1)
                topic = self.channels[self.subs[sub]]["topic"]
                self.got.setdefault(topic, []).append(bytes(frame[13:]))


def test_a_foxglove_client_sees_progress_curve_robot_and_the_best_episode(
    learned: Path,
) -> None:
    run = learned
    summary = json.loads((run / "summary.json").read_text())
    rows = summary["iterations"]
    view = live.LiveView(run, port=0, rate=1.0, republish_s=0.2, loop=False)
    stop = threading.Event()
    server = threading.Thread(target=view.serve, kwargs={"should_stop": stop.is_set})
    url = f"ws://127.0.0.1:{view.port}"
    try:
        ws = connect(url, subprotocols=["foxglove.sdk.v1"]).__enter__()
        client = _Client(ws)
        client.pump(0.5)  # serverInfo, the advertised JSON and description channels
        assert client.server_info is not None
        topics = {c["topic"]: c for c in client.channels.values()}
        assert topics[live.PROGRESS_TOPIC]["encoding"] == "json"
        assert topics[live.DESCRIPTION_TOPIC]["schemaName"] == "std_msgs/msg/String"
        server.start()
        client.pump(4.0)  # the 2 s episode at its recorded pace, and the republished curve
        ws.close()
    finally:
        stop.set()
        if server.is_alive():
            server.join(timeout=10)
        view.close()
    # one progress message per iteration, with the summary's values
    progress = [json.loads(b) for b in client.got[live.PROGRESS_TOPIC]]
    assert len(progress) == len(rows)
    for msg, row in zip(progress, rows, strict=True):
        for key in ("iteration", "trials_so_far", "mean_return", "max_return", "success_rate"):
            assert msg[key] == row[key], key
    # the whole curve, sent again for late clients
    curves = [json.loads(b) for b in client.got[live.CURVE_TOPIC]]
    assert len(curves) >= 2
    assert curves[-1]["mean_return"] == [r["mean_return"] for r in rows]
    assert curves[-1]["iteration"] == [0, 1] and curves[-1]["task"] == "cartpole"
    # the robot description: CDR of std_msgs/String with the model's joints
    desc = messages.TYPESTORE.deserialize_cdr(
        client.got[live.DESCRIPTION_TOPIC][-1], "std_msgs/msg/String"
    ).data
    assert desc.startswith("<") and 'name="r_elbow"' in desc and 'name="l_wrist_roll"' in desc
    # the last iteration's best trial, replayed with its recorded bytes, in order
    best = int(np.argmax(rows[-1]["returns"]))
    path = store.episode_path(run, 1, best)
    with open(next(path.glob("*.mcap")), "rb") as f:
        recorded = [
            bytes(m.data)
            for _, ch, m in make_reader(f).iter_messages(log_time_order=True)
            if ch.topic == "/cartpole/joint_states"
        ]
    seen = client.got["/cartpole/joint_states"]
    assert len(seen) >= 0.8 * len(recorded)  # all but those before the client subscribed
    assert seen == recorded[len(recorded) - len(seen) :]
    assert "/joint_states" in client.got and "/psmove/imu" in client.got


@pytest.mark.parametrize("loop", [True, False])
def test_a_viewer_who_connects_late_still_sees_the_robot_move(learned: Path, loop: bool) -> None:
    """Issue 22, item 8: a client connecting 10 s after the start got no robot message at
    all (each iteration's best episode was replayed once). With the loop (the default) the
    latest episode is replayed again until the next iteration's, so a late client gets the
    robot's messages, the recorded ones in their order; without it (--no-loop) nothing."""
    run = learned
    rows = json.loads((run / "summary.json").read_text())["iterations"]
    best = int(np.argmax(rows[-1]["returns"]))
    with open(next(store.episode_path(run, 1, best).glob("*.mcap")), "rb") as f:
        recorded = [
            bytes(m.data)
            for _, ch, m in make_reader(f).iter_messages(log_time_order=True)
            if ch.topic == "/cartpole/joint_states"
        ]
    view = live.LiveView(run, port=0, rate=4.0, republish_s=0.2, loop=loop, loop_gap_s=0.2)
    stop = threading.Event()
    server = threading.Thread(target=view.serve, kwargs={"should_stop": stop.is_set})
    server.start()
    try:
        deadline = time.monotonic() + 10
        while view.replays < 1 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.8)  # the episode (0.5 s at 4x) is over before the viewer comes
        ws = connect(f"ws://127.0.0.1:{view.port}", subprotocols=["foxglove.sdk.v1"]).__enter__()
        client = _Client(ws)
        client.pump(3.0)
        ws.close()
    finally:
        stop.set()
        server.join(timeout=10)
        view.close()
    seen = client.got.get("/cartpole/joint_states", [])
    assert json.loads(client.got[live.CURVE_TOPIC][-1])["iteration"] == [0, 1]  # the history
    if not loop:
        assert seen == [] and view.replays == 1
        return
    assert view.replays >= 2 and len(seen) > 0.5 * len(recorded)  # a loaded machine: slower
    start = recorded.index(seen[0])  # where the client came in, then the loop's order
    assert seen == [recorded[(start + i) % len(recorded)] for i in range(len(seen))]


def test_clients_of_either_subprotocol_name_are_served(learned: Path) -> None:
    """Issue 22, item 8: a client that offers only the older foxglove.websocket.v1 (older
    Foxglove apps, Lichtblick) was refused with HTTP 400 by foxglove-sdk's server; the relay
    in front of it (views.subprotocol) admits it under that name, and it gets the same
    protocol (serverInfo, the channels). One offering foxglove.sdk.v1 gets it as before."""
    view = live.LiveView(learned, port=0, episodes=False)
    url = f"ws://127.0.0.1:{view.port}"
    try:
        for offered, expected in (
            (["foxglove.websocket.v1"], "foxglove.websocket.v1"),
            (["foxglove.sdk.v1"], "foxglove.sdk.v1"),
            (["foxglove.websocket.v1", "foxglove.sdk.v1"], "foxglove.sdk.v1"),
        ):
            with connect(url, subprotocols=offered) as ws:
                assert ws.subprotocol == expected, offered
                client = _Client(ws)
                client.pump(0.5)
                assert client.server_info is not None, offered
                topics = {c["topic"] for c in client.channels.values()}
                assert live.PROGRESS_TOPIC in topics, offered
    finally:
        view.close()


def test_the_subprotocol_rewrite_touches_only_legacy_handshakes() -> None:
    from rpgpe_learner.views import subprotocol as sp

    head = (
        b"GET / HTTP/1.1\r\nHost: x\r\nSec-WebSocket-Protocol: foxglove.websocket.v1\r\n"
        b"Sec-WebSocket-Key: abc\r\n\r\n"
    )
    out, legacy = sp.rewrite_request(head)
    assert legacy and b"Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n" in out
    assert out.replace(b"foxglove.sdk.v1", b"foxglove.websocket.v1") == head
    both = head.replace(b"foxglove.websocket.v1", b"foxglove.websocket.v1, foxglove.sdk.v1")
    assert sp.rewrite_request(both) == (both, False)
    answer = b"HTTP/1.1 101 Switching Protocols\r\nsec-websocket-protocol: foxglove.sdk.v1\r\n\r\n"
    assert sp.rewrite_response(answer) == answer.replace(b"sdk.v1", b"websocket.v1")


def test_layouts_are_the_generated_ones_and_name_only_topics_the_system_has() -> None:
    published = set(messages.TOPIC_TYPES) | {
        live.PROGRESS_TOPIC,
        live.CURVE_TOPIC,
        live.DESCRIPTION_TOPIC,
    }
    for task in ("cartpole", "basketball"):
        path = CONFIG / f"foxglove_{task}.json"
        assert path.read_text() == live.layout_json(task), (
            f"{path} is stale: python -m rpgpe_learner.views.live writes it"
        )
        text = path.read_text()
        named = set()
        for value in _strings(json.loads(text)):
            if value.startswith("/"):
                named.add(value.split(".")[0])
        assert named, task
        assert named <= published, sorted(named - published)
    # the task's own state
    assert "/cartpole/joint_states.position[1]" in live.layout_json("cartpole")
    assert "/stereo/left/image_raw" in live.layout_json("basketball")


def _strings(x: Any) -> list[str]:
    if isinstance(x, str):
        return [x]
    if isinstance(x, dict):
        return [s for v in x.values() for s in _strings(v)]
    if isinstance(x, list):
        return [s for v in x for s in _strings(v)]
    return []


def test_a_taken_port_and_bad_arguments_are_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(live.LiveViewError, match=f"cannot serve on 127.0.0.1:{port}"):
            live.LiveView(tmp_path, port=port)
    with pytest.raises(SystemExit) as exc:
        cli.main(["live", str(tmp_path), "--port", "70000"])
    assert exc.value.code == 2
    assert "expected a TCP port 0-65535, got 70000" in capsys.readouterr().err
    with pytest.raises(live.LiveViewError, match="replay speed > 0"):
        live.LiveView(tmp_path, port=0, rate=0.0)


def test_rpgpe_learn_live_serves_while_it_learns(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "r"
    argv = [
        "learn",
        "--no-media",
        "--iterations",
        "1",
        "--set",
        "trials=2",
        "--no-record",
        "--quiet",
    ]
    assert cli.main([*argv, "--run-dir", str(run), "--live", "0"]) == 0
    out = capsys.readouterr().out
    assert f"rpgpe: live view of {run} on ws://127.0.0.1:" in out
    port = int(out.split("ws://127.0.0.1:")[1].split()[0])
    assert port > 0
    with socket.socket() as s:  # the server stopped with the run
        assert s.connect_ex(("127.0.0.1", port)) != 0
