"""A front door for ``rpgpe live`` that also admits clients of the older Foxglove WebSocket
subprotocol name (issue 22, item 8).

foxglove-sdk's server, like foxglove_bridge 3.x on Jazzy, accepts only the subprotocol
``foxglove.sdk.v1`` and refuses a client offering only ``foxglove.websocket.v1`` with HTTP
400 (older Foxglove apps, Lichtblick, roslibjs-foxglove). The two are the same protocol
under two names (Foxglove's stance: github.com/orgs/foxglove/discussions/1131), so this
relay listens on the user's port, rewrites such a client's handshake request to offer
``foxglove.sdk.v1``, the server's answer back to ``foxglove.websocket.v1`` (a client must get
a subprotocol it offered; the accept key does not depend on it), and then copies bytes both
ways unchanged. Every other client passes through untouched.
"""

from __future__ import annotations

import re
import socket
import threading
from typing import Any

SDK = b"foxglove.sdk.v1"
LEGACY = b"foxglove.websocket.v1"
#: the most a handshake head may take (a browser's is well under 2 kB)
MAX_HEAD = 65536
_PROTOCOL = re.compile(rb"^(sec-websocket-protocol:[ \t]*)(.*?)\r$", re.IGNORECASE | re.MULTILINE)


def rewrite_request(head: bytes) -> tuple[bytes, bool]:
    """``(head, legacy)``: a request offering ``foxglove.websocket.v1`` but not
    ``foxglove.sdk.v1`` offers ``foxglove.sdk.v1`` instead (legacy True); else unchanged."""
    offered = [
        p.strip() for m in _PROTOCOL.finditer(head) for p in m.group(2).split(b",") if p.strip()
    ]
    if LEGACY not in offered or SDK in offered:
        return head, False
    return _PROTOCOL.sub(lambda m: m.group(1) + SDK + b"\r", head), True


def rewrite_response(head: bytes) -> bytes:
    """The server's handshake answer with ``foxglove.sdk.v1`` named back as the client's
    ``foxglove.websocket.v1``."""
    return _PROTOCOL.sub(
        lambda m: m.group(1) + (LEGACY if m.group(2).strip() == SDK else m.group(2)) + b"\r",
        head,
    )


def _read_head(sock: socket.socket) -> tuple[bytes, bytes]:
    """``(head, rest)``: the bytes up to and including the blank line, and what followed."""
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = sock.recv(4096)
        if not chunk or len(data) > MAX_HEAD:
            raise ConnectionError("no complete HTTP head")
        data += chunk
    end = data.index(b"\r\n\r\n") + 4
    return data[:end], data[end:]


def _pipe(src: socket.socket, dst: socket.socket) -> None:
    try:
        while chunk := src.recv(65536):
            dst.sendall(chunk)
    except OSError:
        pass
    finally:
        for s in (src, dst):
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass


class SubprotocolRelay:
    """Listens on ``host:port`` (0: any free port; :attr:`port` says which) and relays every
    connection to the server at ``127.0.0.1:upstream`` (see the module docstring).

    Raises:
        OSError: the port cannot be bound (taken, or not allowed).
    """

    def __init__(self, host: str, port: int, upstream: int) -> None:
        self.upstream = upstream
        self._listener = socket.create_server((host, port))
        self.port = int(self._listener.getsockname()[1])
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._accept = threading.Thread(target=self._serve, name="rpgpe-live-relay", daemon=True)
        self._accept.start()

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                client, _ = self._listener.accept()
            except OSError:  # closed
                return
            t = threading.Thread(target=self._relay, args=(client,), daemon=True)
            t.start()
            self._threads = [x for x in self._threads if x.is_alive()] + [t]

    def _relay(self, client: socket.socket) -> None:
        server: Any = None
        try:
            head, rest = _read_head(client)
            head, legacy = rewrite_request(head)
            server = socket.create_connection(("127.0.0.1", self.upstream))
            server.sendall(head + rest)
            answer, more = _read_head(server)
            client.sendall((rewrite_response(answer) if legacy else answer) + more)
        except OSError:
            for s in (client, server):
                if s is not None:
                    s.close()
            return
        back = threading.Thread(target=_pipe, args=(server, client), daemon=True)
        back.start()
        _pipe(client, server)
        back.join()
        client.close()
        server.close()

    def close(self) -> None:
        self._stop.set()
        try:
            self._listener.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self._listener.close()
        self._accept.join(timeout=2)
