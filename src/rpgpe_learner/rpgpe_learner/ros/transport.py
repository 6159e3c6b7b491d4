"""``rpgpe learn --transport ros``: the learning run as separate ROS 2 processes.

:func:`learn_over_ros` starts, from the colcon install space (``make build``) through
:class:`~rpgpe_learner.ros.bringup.Bringup`, on one ROS domain of its own:

* profile ``sim`` (default): ``sim_node`` (lockstep), ``bridge_node`` (cart-pole) or
  ``tracker_node`` (basketball), and ``learner_node``;
* profile ``hardware`` (``config/hardware.yaml``): no simulator; ``bridge_node`` or
  ``tracker_node`` and ``learner_node`` in real-time mode, against the robot, PS Move and
  stereo camera drivers, which must already run (the file lists their topics).

Which nodes, with which parameters and remappings, comes from the task's system launch
file, ``share/rpgpe_learner/launch/<task>.launch.xml`` (:func:`system_nodes`, read by
:mod:`rpgpe_learner.ros.launch_xml`), the file ``ros2 launch`` runs on a ROS 2 install; logs
are ``run_dir/logs/<node>.log``. The learner's progress lines are
shown through ``progress`` as it logs them. Every process is stopped (SIGINT, then SIGTERM,
then SIGKILL) on completion, on Ctrl-C, and when any of them dies (:class:`NodeDied` names
it). The summary is the learner's ``run_dir/summary.json`` (``"transport": "ros"``).

Resume (``rpgpe learn --resume DIR`` of a ROS run, :func:`resume_over_ros`) continues over
ROS: learner_node with ``resume:=true`` rebuilds rho and the database from the episode bags
(``resume.resume_run``) and runs only the missing trials.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml

from rpgpe_learner.config import CONFIG_DIR
from rpgpe_learner.learning import tasks
from rpgpe_learner.ros.bringup import Bringup, NodeDied
from rpgpe_learner.ros.launch_xml import NodeSpec
from rpgpe_learner.ros.workspace import format_param_value

PROFILES = ("sim", "hardware")
HARDWARE_FILE = CONFIG_DIR / "hardware.yaml"
_DEVICE_NODES = {
    "cartpole": ("psmove_bridge", "bridge_node"),
    "basketball": ("ball_tracker", "tracker_node"),
}


class RosTransportError(RuntimeError):
    """The ROS run could not be completed (a node died, nothing progressed, bad profile)."""


def hardware_profile(path: str | Path = HARDWARE_FILE) -> dict[str, Any]:
    """The ``hardware`` mapping of config/hardware.yaml (nodes, parameters, driver topics)."""
    doc = yaml.safe_load(Path(path).read_text())
    if not isinstance(doc, dict) or not isinstance(doc.get("hardware"), dict):
        raise ValueError(f"{path}: expected a top-level 'hardware:' mapping, got {doc!r}")
    return dict(doc["hardware"])


#: s without learner_node's pulse before ``rpgpe learn --transport ros`` calls it hung: far
#: above anything it does between two waits on ROS (a tell takes about 50 ms)
LEARNER_HANG_TIMEOUT = 30.0
#: The domains that are safe on Linux: for ROS_DOMAIN_ID > 101 the DDS ports can fall in
#: the ephemeral port range (32768-60999), as the ROS 2 documentation warns.
MAX_SAFE_DOMAIN_ID = 101
#: the largest domain ROS 2 accepts with Fast DDS's default port mapping (docs: 0..232)
MAX_DOMAIN_ID = 232
#: What a run records about its ROS set-up, beside summary.json (``--resume`` reads it).
ROS_RUN_FILE = "ros_run.json"


def default_domain_id() -> int:
    """A candidate ROS_DOMAIN_ID from the pid (1..101), so parallel runs do not meet."""
    return 1 + os.getpid() % MAX_SAFE_DOMAIN_ID


def domain_in_use(domain_id: int, wait: float = 1.0) -> list[str]:
    """The ROS nodes that answer discovery on ``domain_id`` within ``wait`` seconds (this
    host's discovery range); an empty list means the domain looks free."""
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(domain_id))
    try:
        node = rclpy.create_node("rpgpe_domain_probe", context=context)
        deadline = time.monotonic() + wait
        names: list[str] = []
        while time.monotonic() < deadline:
            names = [
                f"{ns.rstrip('/')}/{n}"
                for n, ns in node.get_node_names_and_namespaces()
                if n != "rpgpe_domain_probe"
            ]
            if names:
                break
            time.sleep(0.1)
        node.destroy_node()
        return names
    finally:
        rclpy.shutdown(context=context)


def choose_domain_id(
    explicit: int | None = None,
    *,
    probe: Callable[[int], list[str]] = domain_in_use,
    tries: int = 8,
) -> tuple[int, str]:
    """The run's ROS_DOMAIN_ID and where it came from: ``--domain-id``, else an exported
    ``ROS_DOMAIN_ID`` (honoured as the user's choice), else a free domain in 1..101, found by
    probing candidates from the pid for other nodes.

    Raises ValueError for a domain outside 0..101 given on the command line, or when no free
    domain was found.
    """
    if explicit is not None:
        if not 0 <= int(explicit) <= MAX_SAFE_DOMAIN_ID:
            raise ValueError(
                f"--domain-id: expected 0..{MAX_SAFE_DOMAIN_ID} (higher domains can collide "
                f"with Linux's ephemeral ports), got {explicit}"
            )
        return int(explicit), "--domain-id"
    exported = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if exported:
        try:
            value = int(exported)
        except ValueError:
            raise ValueError(f"ROS_DOMAIN_ID: expected an integer, got {exported!r}") from None
        if not 0 <= value <= MAX_DOMAIN_ID:
            raise ValueError(f"ROS_DOMAIN_ID: expected 0..{MAX_DOMAIN_ID}, got {value}")
        if value > MAX_SAFE_DOMAIN_ID:  # the user's choice, with the risk said
            return value, (
                f"ROS_DOMAIN_ID, above {MAX_SAFE_DOMAIN_ID}: its ports can collide with "
                "Linux's ephemeral ports"
            )
        return value, "ROS_DOMAIN_ID"
    first = default_domain_id()
    for k in range(tries):
        candidate = 1 + (first - 1 + 7 * k) % MAX_SAFE_DOMAIN_ID
        busy = probe(candidate)
        if not busy:
            return candidate, "free (probed)"
    raise ValueError(
        f"ROS_DOMAIN_ID: expected a free domain in 1..{MAX_SAFE_DOMAIN_ID}, found other nodes "
        f"on the {tries} tried (e.g. {busy[:3]}); pass --domain-id or export ROS_DOMAIN_ID"
    )


def learn_over_ros(
    *,
    task_name: str,
    method: str,
    iterations: int,
    seed: int,
    run_dir: str | Path,
    record: bool = True,
    overrides: dict[str, Any] | None = None,
    progress: Callable[[str], None] | None = print,
    profile: str = "sim",
    domain_id: int | None = None,
    install_dir: str | Path | None = None,
    resume: bool = False,
    ready_timeout: float = 60.0,
    on_started: Callable[[Bringup], None] | None = None,
    hang_timeout: float = LEARNER_HANG_TIMEOUT,
) -> dict[str, Any]:
    """Run the learning loop over ROS; returns the summary document (as ``runtime.loop.learn``).

    ``on_started`` (tests) is called with the Bringup once every node is ready.
    ``hang_timeout``: seconds without learner_node's pulse (``ros.link.PulsingExecutor``)
    after which it counts as hung and the run is stopped.

    Raises:
        ValueError: unknown task or profile.
        NodeDied: a node exited unexpectedly (its name, exit code and log tail).
        RosTransportError: the learner finished without a summary, or hung.
    """
    if task_name not in _DEVICE_NODES:
        raise ValueError(f"task: expected one of {sorted(_DEVICE_NODES)}, got {task_name!r}")
    if profile not in PROFILES:
        raise ValueError(f"profile: expected one of {PROFILES}, got {profile!r}")
    run = Path(run_dir).resolve()
    run.mkdir(parents=True, exist_ok=True)
    recorded = _recorded_domain(run) if resume else None
    if resume and domain_id is None and recorded is not None:
        domain, origin = recorded, f"recorded in {ROS_RUN_FILE}"
    else:
        domain, origin = choose_domain_id(domain_id)
    (run / ROS_RUN_FILE).write_text(
        json.dumps({"domain_id": domain, "domain_origin": origin, "profile": profile}) + "\n"
    )
    nodes = system_nodes(
        task_name,
        {
            "method": method,
            "iterations": int(iterations),
            "seed": int(seed),
            "run_dir": str(run),
            "record": bool(record),
            "overrides": json.dumps(overrides or {}),
            "resume": bool(resume),
            "sim": profile == "sim",
        },
        install_dir=install_dir,
    )
    if profile == "hardware":  # config/hardware.yaml's parameters win (after the file's)
        hw = hardware_profile()
        for spec in nodes:
            spec.params += [
                (k, format_param_value(v)) for k, v in hw.get(spec.name or "", {}).items()
            ]
    if progress is not None:
        where = "simulation, lockstep" if profile == "sim" else "hardware drivers, real time"
        progress(
            f"rpgpe: {task_name} / {method} / seed {seed}: {iterations} iterations over ROS "
            f"({where}, ROS_DOMAIN_ID {domain}: {origin}) -> {run}"
        )
    env = {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}  # headless rendering (cameras)
    # simulated runs are confined to this host at the transport (docs/security.md); a
    # hardware run must reach the drivers on the network
    confined = profile == "sim"
    with Bringup(run, domain, install_dir=install_dir, env=env, localhost_only=confined) as b:
        # the robot and device nodes first; the learner once they are ready
        for spec in [n for n in nodes if n.executable != "learner_node"]:
            b.start_spec(spec)
        b.wait_ready(timeout=ready_timeout)
        (learner_spec,) = [n for n in nodes if n.executable == "learner_node"]
        from rpgpe_learner.ros.link import PULSE_FILE

        pulse = b.log_dir / PULSE_FILE
        pulse.unlink(missing_ok=True)  # an earlier run's (a resume): its pulse has stopped
        learner = b.start_spec(learner_spec, may_exit=True)
        b.wait_ready("learner_node", timeout=ready_timeout)
        if on_started is not None:
            on_started(b)
        follower = _LogFollower(learner.log_path, progress)
        try:
            while not b.wait(exits="learner_node", timeout=0.2, poll=0.05):
                follower.poll()
                age = _pulse_age(pulse)
                if age is not None and age > hang_timeout:
                    raise RosTransportError(
                        f"learner_node has made no progress for {age:.0f} s (alive and not "
                        f"stopped: hung, a deadlock?); the run was stopped, nothing completed "
                        f"is lost; continue with rpgpe learn --resume {run}"
                    )
        except NodeDied as exc:
            follower.poll()
            from rpgpe_learner.ros.link import (
                EXIT_FOREIGN,
                EXIT_HUNG,
                EXIT_INCOMPLETE,
                EXIT_QOS,
                EXIT_RECORDING,
                EXIT_RESUME,
            )

            if exc.name == "learner_node" and exc.returncode == EXIT_QOS:
                raise RosTransportError(
                    f"a QoS mismatch stopped the run: {_logged(exc, 'incompatible qos: ')}; "
                    f"then continue with rpgpe learn --resume {run}"
                ) from None

            if exc.name == "learner_node" and exc.returncode == EXIT_INCOMPLETE:
                raise RosTransportError(_logged(exc, "incomplete iteration: ")) from None

            if exc.name == "learner_node" and exc.returncode == EXIT_RESUME:
                from rpgpe_learner.runtime.resume import ResumeError

                raise ResumeError(_logged(exc, "resume: ")) from None
            if exc.name == "learner_node" and exc.returncode == EXIT_RECORDING:
                raise RosTransportError(
                    f"recording stopped the run: {_logged(exc, 'recording: ')}"
                ) from None
            if exc.name == "learner_node" and exc.returncode == EXIT_HUNG:
                raise RosTransportError(
                    f"a node hung: {_logged(exc, 'hung node: ')}; continue with rpgpe learn "
                    f"--resume {run} once it is restarted"
                ) from None
            if exc.name == "learner_node" and exc.returncode == EXIT_FOREIGN:
                raise RosTransportError(
                    f"foreign publishers stopped the run (ROS_DOMAIN_ID {domain}): "
                    f"{_logged(exc, 'foreign publishers: ')}; then continue with "
                    f"rpgpe learn --resume {run}"
                ) from None
            if progress is not None:
                progress(f"rpgpe: node {exc.name!r} died ({exc.returncode}); stopping the others")
            raise
        follower.poll()
    summary_path = run / "summary.json"
    if not summary_path.is_file():
        raise RosTransportError(f"{summary_path}: expected the learner's summary, found none")
    return dict(json.loads(summary_path.read_text()))


def system_launch_file(task_name: str, install_dir: str | Path | None = None) -> Path:
    """``share/rpgpe_learner/launch/<task>.launch.xml`` of the install (what ``ros2 launch
    rpgpe_learner <task>.launch.xml`` runs)."""
    from rpgpe_learner.ros.launch_xml import share_directory

    return share_directory("rpgpe_learner", install_dir) / "launch" / f"{task_name}.launch.xml"


def system_nodes(
    task_name: str, arguments: dict[str, Any], *, install_dir: str | Path | None = None
) -> list[NodeSpec]:
    """The nodes of a task's system launch file with these launch arguments (``learner_node``
    among them; ``sim_node`` unless ``sim`` is false)."""
    from rpgpe_learner.ros.launch_xml import load, share_directory

    path = system_launch_file(task_name, install_dir)
    if not path.is_file():
        raise FileNotFoundError(
            f"{path}: expected the system launch file of an install of rpgpe_learner, found "
            "none; build the workspace (make build) or source one that has it"
        )
    nodes, _ = load(path, arguments, find_share=lambda p: share_directory(p, install_dir))
    if not any(n.executable == "learner_node" for n in nodes):
        raise RosTransportError(f"{path}: expected a learner_node, found none")
    return nodes


def resume_over_ros(
    run_dir: str | Path,
    *,
    iterations: int | None = None,
    record: bool = True,
    progress: Callable[[str], None] | None = print,
    **kwargs: Any,
) -> dict[str, Any]:
    """Continue a ROS run from its episode bags, over ROS (learner_node ``resume:=true``)."""
    from rpgpe_learner.runtime.resume import repair_summary, resumable_summary

    run = Path(run_dir)
    repair_summary(run, progress)
    summary = resumable_summary(run)
    total = iterations or int(summary.get("requested_iterations", len(summary["iterations"])))
    return learn_over_ros(
        task_name=summary["task"],
        method=summary["method"],
        iterations=total,
        seed=int(summary["seed"]),
        run_dir=run,
        record=record,
        overrides=tasks.recorded_overrides(summary),
        progress=progress,
        resume=True,
        **kwargs,
    )


def _pulse_age(path: Path) -> float | None:
    """Seconds since learner_node last marked itself alive; None before its first mark."""
    try:
        return time.time() - path.stat().st_mtime
    except OSError:
        return None


def _logged(exc: NodeDied, tag: str) -> str:
    """The text after ``tag`` in the last log line of a died node that has it."""
    return next(
        (ln.split(tag, 1)[1] for ln in reversed(exc.tail) if tag in ln), f"see {exc.log_path}"
    )


def _recorded_domain(run: Path) -> int | None:
    try:
        return int(json.loads((run / ROS_RUN_FILE).read_text())["domain_id"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


class _LogFollower:
    """Shows the ``progress: ...`` lines of a node's log as they are written."""

    MARK = "progress: "

    def __init__(self, path: Path, progress: Callable[[str], None] | None) -> None:
        self.path, self.progress, self.offset, self.rest = path, progress, 0, ""

    def poll(self) -> None:
        try:
            with open(self.path, encoding="utf-8", errors="replace") as f:
                f.seek(self.offset)
                text = f.read()
                self.offset = f.tell()
        except OSError:
            return
        lines = (self.rest + text).split("\n")
        self.rest = lines.pop()
        for line in lines:
            at = line.find(self.MARK)
            if at >= 0 and self.progress is not None:
                self.progress(line[at + len(self.MARK) :])
            elif "invalid:" in line and self.progress is not None:
                self.progress(line.split("]: ", 1)[-1])
