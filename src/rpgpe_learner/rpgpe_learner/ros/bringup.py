"""Start ROS 2 node executables as separate processes and stop them cleanly (no rclpy).

There is no ``ros2 launch`` here (docs/ros_protocol.md), so this is the launcher: it runs what
``ros2 run <pkg> <exe>`` would run, ``<install>/<pkg>/lib/<pkg>/<exe>`` of the colcon
workspace, with ``--ros-args`` built from a params file, parameter overrides and remappings,
one log file per node (``<run_dir>/logs/<name>.log``, stdout and stderr), and a supervisor
loop that notices a node that died::

    with Bringup(run_dir, domain_id=42) as b:
        b.start("robot_sim_bridge", "sim_node", params_file=cfg, params={"ros.lockstep": True})
        b.start("psmove_bridge", "bridge_node", remaps={"/psmove/imu": "/robot/imu"})
        b.wait_ready()                      # every node logged its readiness line
        b.wait(until=lambda: done(), timeout=60.0)   # raises NodeDied if a node dies
    # leaving the block (normally, on an exception or on Ctrl-C) stops every node:
    # SIGINT, then SIGTERM, then SIGKILL, each after a timeout

Readiness: a node is ready when its log contains a line matching :data:`READY_PATTERN` (the
nodes of this project log ``"<name> ready: ..."`` once their publishers, subscriptions and
services exist).

Processes get their own session (process group), so a Ctrl-C on the terminal reaches only
this supervisor, which forwards SIGINT to every node and waits for them (a node that is
still writing its bag or log gets to finish). The environment of a sourced workspace is
reproduced: ``AMENT_PREFIX_PATH`` and ``PYTHONPATH`` gain the install space's packages, and
``ROS_DOMAIN_ID`` is set per run.
"""

from __future__ import annotations

import logging
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType, TracebackType
from typing import IO, TYPE_CHECKING, Any

from rpgpe_learner.ros.workspace import (
    DEFAULT_INSTALL_DIR,
    FASTDDS_PROFILE_VARS,
    LOCALHOST_PROFILE,
    BringupError,
    executable_path,
    package_prefix,
    ros_arguments,
    workspace_environment,
)

if TYPE_CHECKING:
    from rpgpe_learner.ros.launch_xml import NodeSpec

_LOG = logging.getLogger("rpgpe.bringup")

#: What a node logs once it is up (matched with ``re.search`` against each log line).
READY_PATTERN = r"\bready\b"


class NodeDied(BringupError):
    """A node exited while it was expected to run (or to exit with code 0)."""

    def __init__(self, name: str, returncode: int, log_path: Path, tail: list[str]) -> None:
        self.name, self.returncode, self.log_path, self.tail = name, returncode, log_path, tail
        how = _describe_returncode(returncode)
        self.reason = died_why(tail)
        why = f" ({self.reason})" if self.reason else ""
        lines = "\n".join(f"    {ln}" for ln in tail) or "    (empty log)"
        # the first line is what `rpgpe` prints: it says why where the log does
        super().__init__(
            f"node {name!r} exited with {how}{why}; last lines of {log_path}:\n{lines}"
        )


#: the last line of a Python traceback: ``ValueError: ...``, ``module.Error: ...``
_EXCEPTION_LINE = re.compile(r"^([A-Za-z_][\w.]*(?:Error|Exception|Exit|Interrupt)):\s*(.*)$")


def died_why(tail: list[str]) -> str:
    """Why a node died, from the last lines of its log: the exception a traceback ends
    with, else the last ERROR log line's message; '' where the log says neither."""
    for line in reversed(tail):
        m = _EXCEPTION_LINE.match(line.strip())
        if m:
            return f"{m.group(1)}: {m.group(2)}".rstrip(": ")[:300]
    for line in reversed(tail):
        if "[ERROR]" in line:
            return line.split("]: ", 1)[-1].strip()[:300]
    return ""


class NodeStopped(BringupError):
    """A node's process has been stopped (SIGSTOP, SIGTSTP, a debugger) for too long: it
    is alive, so nothing else would notice, but every trial would wait for it in vain."""

    def __init__(self, name: str, pid: int, seconds: float, log_path: Path) -> None:
        self.name, self.pid, self.seconds, self.log_path = name, pid, seconds, log_path
        super().__init__(
            f"node {name!r} (pid {pid}) has been stopped for {seconds:.1f} s (state T: "
            f"SIGSTOP or a debugger); the run stops so that no trial waits for it "
            f"(`kill -CONT {pid}` would have continued it; resume with --resume); log: {log_path}"
        )


class NotReady(BringupError):
    """A node did not log its readiness line in time."""


def _describe_returncode(code: int) -> str:
    if code < 0:
        try:
            return f"signal {signal.Signals(-code).name} (returncode {code})"
        except ValueError:
            return f"signal {-code} (returncode {code})"
    return f"exit code {code}"


@dataclass
class NodeProcess:
    """One started node: its process, command line and log file."""

    name: str
    package: str
    executable: str
    argv: list[str]
    log_path: Path
    popen: subprocess.Popen[bytes]
    log_file: IO[bytes] = field(repr=False)
    may_exit: bool = False  # True: exiting with code 0 is completion, not death
    ready: bool = False
    started: float = field(default_factory=time.monotonic)
    stopped_since: float | None = None  # monotonic time it was first seen stopped

    def state(self) -> str | None:
        """The process state letter of ``/proc/PID/stat`` (``R``, ``S``, ``T`` stopped, ``t``
        traced, ...), or None where it cannot be read (exited, or no procfs)."""
        try:
            stat = Path(f"/proc/{self.popen.pid}/stat").read_text()
        except OSError:
            return None
        rest = stat.rpartition(")")[2].split()  # the name in (...) may hold spaces
        return rest[0] if rest else None

    @property
    def pid(self) -> int:
        return int(self.popen.pid)

    @property
    def returncode(self) -> int | None:
        """None while running, else the exit code (negative: killed by that signal)."""
        return self.popen.poll()

    @property
    def alive(self) -> bool:
        return self.popen.poll() is None

    def log_text(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def log_tail(self, n: int = 20) -> list[str]:
        """The last ``n`` lines of the node's log."""
        return self.log_text().splitlines()[-n:]

    def signal(self, sig: int) -> None:
        """Send ``sig`` to the node's process group (the node and anything it started)."""
        if self.popen.poll() is not None:
            return
        try:
            os.killpg(self.popen.pid, sig)
        except ProcessLookupError:
            pass
        except PermissionError:  # not a group leader any more: the process itself
            self.popen.send_signal(sig)


class Bringup:
    """Supervise a set of node processes; a context manager that always stops them.

    Parameters
    ----------
    run_dir : path
        Logs go to ``run_dir/logs/<name>.log`` (created).
    domain_id : int, optional
        ``ROS_DOMAIN_ID`` of every node (0..232); default: inherit the environment's.
    install_dir : path
        colcon install space (default: this repository's ``ros2_ws/install``).
    env : mapping, optional
        Extra environment variables for every node.
    localhost_only : bool
        Confine the nodes to this host: discovery (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``)
        and transport (:data:`LOCALHOST_PROFILE`: Fast DDS over loopback UDP and shared memory
        only, so a process elsewhere cannot reach them even with a static peer).
    sigint_timeout, sigterm_timeout, kill_timeout : float
        Seconds to wait after SIGINT before SIGTERM, after SIGTERM before SIGKILL, and
        after SIGKILL before giving up on a process.
    stopped_grace : float
        Seconds a node may stay stopped (process state ``T``) before the supervisor raises
        :class:`NodeStopped` (below the 5 s a trial waits for a message).
    """

    def __init__(
        self,
        run_dir: str | Path,
        domain_id: int | None = None,
        *,
        install_dir: str | Path | None = None,
        env: Mapping[str, str] | None = None,
        localhost_only: bool = True,
        sigint_timeout: float = 5.0,
        sigterm_timeout: float = 3.0,
        kill_timeout: float = 2.0,
        stopped_grace: float = 2.0,
    ) -> None:
        if domain_id is not None and not (0 <= int(domain_id) <= 232):
            raise ValueError(f"domain_id: expected an integer in 0..232, got {domain_id!r}")
        self.run_dir = Path(run_dir)
        self.log_dir = self.run_dir / "logs"
        self.domain_id = None if domain_id is None else int(domain_id)
        self.install_dir = None if install_dir is None else Path(install_dir)
        self.extra_env = dict(env or {})
        self.localhost_only = localhost_only
        self.timeouts = (float(sigint_timeout), float(sigterm_timeout), float(kill_timeout))
        self.stopped_grace = float(stopped_grace)
        self.nodes: dict[str, NodeProcess] = {}
        self._old_handlers: dict[int, Any] = {}
        self._stopped = False

    # ------------------------------------------------------------------ context manager
    def __enter__(self) -> Bringup:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self._install_signal_handlers()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        try:
            if exc_type is KeyboardInterrupt:
                _LOG.warning("interrupted: forwarding SIGINT to %d node(s)", len(self.running()))
            self.stop()
        finally:
            self._restore_signal_handlers()

    def _install_signal_handlers(self) -> None:
        """SIGTERM to the supervisor becomes ``SystemExit`` so that ``__exit__`` stops the nodes
        (SIGINT already raises ``KeyboardInterrupt``). Only possible in the main thread."""
        import threading

        if threading.current_thread() is not threading.main_thread():
            return

        def on_term(signum: int, frame: FrameType | None) -> None:
            raise SystemExit(128 + signum)

        self._old_handlers[signal.SIGTERM] = signal.signal(signal.SIGTERM, on_term)

    def _restore_signal_handlers(self) -> None:
        for sig, handler in self._old_handlers.items():
            signal.signal(sig, handler)
        self._old_handlers.clear()

    # ------------------------------------------------------------------ starting
    def environment(self) -> dict[str, str]:
        """The environment every node starts with."""
        env = workspace_environment(
            self.install_dir if self.install_dir is not None else DEFAULT_INSTALL_DIR
        )
        env.update(
            PYTHONUNBUFFERED="1",
            RCUTILS_COLORIZED_OUTPUT="0",
            RCUTILS_LOGGING_BUFFERED_STREAM="1",  # line-buffered: the readiness line shows up
        )
        if self.domain_id is not None:
            env["ROS_DOMAIN_ID"] = str(self.domain_id)
        if self.localhost_only:
            env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
            # confined at the transport: loopback UDP and shared memory only (a profile the
            # user exported is kept: theirs decides)
            for var in FASTDDS_PROFILE_VARS:
                env.setdefault(var, os.environ.get(var) or str(LOCALHOST_PROFILE))
        env.update(self.extra_env)
        return env

    def start_spec(self, spec: NodeSpec, *, may_exit: bool = False) -> NodeProcess:
        """Start a node of a launch file (:class:`rpgpe_learner.ros.launch_xml.NodeSpec`)."""
        return self.start(
            spec.package,
            spec.executable,
            node_name=spec.name,
            namespace=spec.namespace,
            params_files=spec.params_files,
            param_texts=spec.params,
            remaps=spec.remaps,
            args=spec.args,
            env=spec.env,
            may_exit=may_exit,
        )

    def start(
        self,
        package: str,
        executable: str,
        *,
        name: str | None = None,
        node_name: str | None = None,
        namespace: str | None = None,
        params_file: str | Path | None = None,
        params: Mapping[str, Any] | None = None,
        remaps: Mapping[str, str] | None = None,
        log_level: str | None = None,
        args: Iterable[str] = (),
        env: Mapping[str, str] | None = None,
        may_exit: bool = False,
        params_files: Sequence[str | Path] = (),
        param_texts: Sequence[tuple[str, str]] = (),
    ) -> NodeProcess:
        """Start ``<install>/<package>/lib/<package>/<executable>`` with ``--ros-args``.

        ``name`` (default: ``node_name`` or ``executable``) names the log file and the entry
        in :attr:`nodes`; ``node_name``/``namespace`` rename the ROS node (``__node``/``__ns``);
        ``args`` go before ``--ros-args``. ``may_exit=True`` marks a node that finishes by
        itself (a learner): exit code 0 is then completion, not death.

        Raises ``FileNotFoundError``/``BringupError`` if the executable or the params file is
        missing, ``ValueError`` for a duplicate name or a bad parameter value.
        """
        if self._stopped:
            raise BringupError("start: this Bringup has been stopped; create a new one")
        name = name or node_name or executable
        if not re.fullmatch(r"[A-Za-z0-9_.\-]+", name):
            raise ValueError(f"name: expected letters, digits, '_', '.', '-', got {name!r}")
        if name in self.nodes:
            raise ValueError(f"name: expected a new node name, got {name!r} (already started)")
        exe = executable_path(package_prefix(package, self.install_dir), package, executable)
        argv = [
            str(exe),
            *args,
            *ros_arguments(
                node_name=node_name,
                namespace=namespace,
                params_file=params_file,
                params=params,
                remaps=remaps,
                log_level=log_level,
                params_files=params_files,
                param_texts=param_texts,
            ),
        ]
        full_env = self.environment()
        full_env.update(env or {})
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log_path = self.log_dir / f"{name}.log"
        log_file = open(log_path, "wb")  # closed in stop()
        log_file.write(("$ " + " ".join(argv) + "\n").encode())
        log_file.flush()
        popen = subprocess.Popen(
            argv,
            stdin=subprocess.DEVNULL,
            stdout=log_file,
            stderr=subprocess.STDOUT,
            env=full_env,
            cwd=str(self.run_dir),
            start_new_session=True,  # Ctrl-C reaches us; we forward it (see module docstring)
            preexec_fn=_default_signals,
        )
        proc = NodeProcess(name, package, executable, argv, log_path, popen, log_file, may_exit)
        self.nodes[name] = proc
        _LOG.info("started %s (pid %d): %s", name, popen.pid, " ".join(argv))
        return proc

    # ------------------------------------------------------------------ supervising
    def running(self) -> list[NodeProcess]:
        return [p for p in self.nodes.values() if p.alive]

    def check_alive(self) -> None:
        """Raise :class:`NodeDied` for the first node that exited unexpectedly, and
        :class:`NodeStopped` for one stopped longer than ``stopped_grace`` seconds.

        A node started with ``may_exit=True`` that exited with code 0 is not an error.
        """
        now = time.monotonic()
        for p in self.nodes.values():
            code = p.returncode
            if code is None:
                if p.state() in ("T", "t"):
                    p.stopped_since = p.stopped_since or now
                    if now - p.stopped_since >= self.stopped_grace:
                        stopped = NodeStopped(p.name, p.pid, now - p.stopped_since, p.log_path)
                        _LOG.error("%s", stopped)
                        raise stopped
                else:
                    p.stopped_since = None
                continue
            if p.may_exit and code == 0:
                continue
            err = NodeDied(p.name, code, p.log_path, p.log_tail())
            _LOG.error("%s", err)
            raise err

    def wait_ready(
        self,
        *names: str,
        pattern: str = READY_PATTERN,
        timeout: float = 30.0,
        poll: float = 0.05,
    ) -> None:
        """Block until each named node (default: all) has logged a line matching ``pattern``.

        Raises :class:`NodeDied` if a node exits meanwhile, :class:`NotReady` on timeout.
        """
        targets = [self._get(n) for n in names] if names else list(self.nodes.values())
        regex = re.compile(pattern)
        deadline = time.monotonic() + timeout
        while True:
            for p in targets:
                if not p.ready:
                    lines = p.log_text().splitlines()[1:]  # line 0 is the command line
                    p.ready = any(regex.search(ln) for ln in lines)
            self.check_alive()
            waiting = [p.name for p in targets if not p.ready]
            if not waiting:
                return
            if time.monotonic() > deadline:
                tails = "\n".join(
                    f"  {p.name}: " + " | ".join(p.log_tail(5)) for p in targets if not p.ready
                )
                raise NotReady(
                    f"wait_ready: expected a line matching {pattern!r} within {timeout} s "
                    f"from {waiting}; their last lines:\n{tails}"
                )
            time.sleep(poll)

    def wait(
        self,
        *,
        until: Callable[[], bool] | None = None,
        exits: str | None = None,
        timeout: float | None = None,
        poll: float = 0.05,
    ) -> bool:
        """Supervise until ``until()`` is true or node ``exits`` has exited with code 0.

        Returns True when the condition was met, False on ``timeout`` (None: no limit). With
        neither condition it supervises for ``timeout`` seconds. Raises :class:`NodeDied` as
        soon as a node dies (for ``exits``: also when it exits with a non-zero code).
        """
        target = self._get(exits) if exits is not None else None
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            if target is not None and target.returncode is not None:
                if target.returncode != 0:
                    raise NodeDied(
                        target.name, target.returncode, target.log_path, target.log_tail()
                    )
                return True
            self.check_alive()
            if until is not None and until():
                return True
            if deadline is not None and time.monotonic() > deadline:
                return target is None and until is None
            time.sleep(poll)

    def _get(self, name: str) -> NodeProcess:
        try:
            return self.nodes[name]
        except KeyError:
            raise ValueError(
                f"name: expected one of the started nodes {sorted(self.nodes)}, got {name!r}"
            ) from None

    # ------------------------------------------------------------------ stopping
    def stop(self) -> dict[str, int | None]:
        """Stop every node: SIGINT, then SIGTERM, then SIGKILL, each after its timeout.

        Idempotent. Returns ``{name: returncode}`` (None only if even SIGKILL did not end
        a process within ``kill_timeout``).
        """
        steps = zip((signal.SIGINT, signal.SIGTERM, signal.SIGKILL), self.timeouts, strict=True)
        for sig, wait_s in steps:
            alive = self.running()
            if not alive:
                break
            if sig != signal.SIGINT:
                _LOG.warning("%s to %s (did not stop in time)", sig.name, [p.name for p in alive])
            for p in alive:
                p.signal(sig)
                if sig == signal.SIGINT and p.state() in ("T", "t"):
                    p.signal(signal.SIGCONT)  # a stopped node acts on SIGINT once continued
            deadline = time.monotonic() + wait_s
            while self.running() and time.monotonic() < deadline:
                time.sleep(0.02)
        for p in self.nodes.values():
            if not p.log_file.closed:
                p.log_file.close()
        self._stopped = True
        codes = {name: p.returncode for name, p in self.nodes.items()}
        _LOG.info("stopped: %s", codes)
        return codes


def _default_signals() -> None:
    """In the child before exec: default SIGINT/SIGTERM dispositions.

    An ignored signal stays ignored across exec, so a supervisor started with SIGINT ignored
    (nohup, some CI runners, a process whose rclpy replaced the handler) would otherwise
    start nodes that cannot be stopped with SIGINT.
    """
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _die_with_parent()


_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    """Linux: the kernel sends the child SIGKILL when the supervisor dies, however it dies
    (SIGKILL included), so no node outlives its ``rpgpe`` (``prctl(PR_SET_PDEATHSIG)``; kept
    across exec).  SIGKILL, not SIGTERM: a node stopped by SIGSTOP cannot act on SIGTERM
    and stayed, stopped, under init until someone continued it (issue 23, item 3). A node
    killed this way loses at most a bag being written, which ``--resume`` quarantines and
    runs again.  Elsewhere a no-op."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):
        return
    if os.getppid() == 1:  # the supervisor died between fork and prctl
        os._exit(1)
