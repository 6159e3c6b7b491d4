"""The process supervisor (rpgpe_learner.ros.bringup) on small real processes.

Fake "install spaces" under tmp_path hold Python scripts at ``<pkg>/lib/<pkg>/<exe>``, the
layout ``ros2 run`` resolves; they print a readiness line, record the signals they get and
exit the way each test needs. No ROS needed.
"""

from __future__ import annotations

import os
import signal
import sys
import textwrap
import time
from pathlib import Path

import pytest
from rpgpe_learner.ros.bringup import Bringup, NodeDied, NodeStopped, NotReady
from rpgpe_learner.ros.workspace import (
    BringupError,
    format_param_value,
    package_prefix,
    resolve_executable,
    ros_arguments,
    workspace_environment,
)

# A node that logs "ready", then runs until a signal; on SIGINT it writes a marker file
# and exits 0 (like an rclpy node shutting down cleanly).
NODE = """
import os, signal, sys, time
mode = os.environ.get("FAKE_MODE", "normal")
print("argv", sys.argv[1:], flush=True)
print("env ROS_DOMAIN_ID", os.environ.get("ROS_DOMAIN_ID"), flush=True)
def on_int(signum, frame):
    with open("got_sigint_" + os.path.basename(sys.argv[0]), "w") as f:
        f.write("1")
    print("got SIGINT, shutting down", flush=True)
    sys.exit(0)
if mode == "stubborn":
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
else:
    signal.signal(signal.SIGINT, on_int)
if mode == "slow_start":
    time.sleep(0.5)
print("[INFO] [0.0] [fake]: fake ready: up", flush=True)
if mode == "crash":
    time.sleep(0.3)
    print("something went badly wrong", flush=True)
    sys.exit(3)
if mode == "finish":
    time.sleep(0.3)
    sys.exit(0)
if mode == "never_ready":
    pass
while True:
    time.sleep(0.05)
"""


def make_exe(install: Path, pkg: str, exe: str, body: str = NODE) -> Path:
    path = install / pkg / "lib" / pkg / exe
    path.parent.mkdir(parents=True, exist_ok=True)
    (install / pkg / "share" / "ament_index").mkdir(parents=True, exist_ok=True)
    path.write_text(f"#!{sys.executable}\n" + textwrap.dedent(body))
    path.chmod(0o755)
    return path


@pytest.fixture
def install(tmp_path: Path) -> Path:
    inst = tmp_path / "install"
    make_exe(inst, "pkg_a", "node_a")
    make_exe(inst, "pkg_b", "node_b")
    return inst


def test_starts_logs_and_stops_cleanly_with_sigint(tmp_path: Path, install: Path) -> None:
    run = tmp_path / "run"
    params = tmp_path / "p.yaml"
    params.write_text("node_a:\n  ros__parameters:\n    x: 1\n")
    with Bringup(run, domain_id=17, install_dir=install) as b:
        a = b.start(
            "pkg_a", "node_a", params_file=params, params={"lockstep": True, "rate": 2.0},
            remaps={"/joint_states": "/robot/joint_states"},
        )  # fmt: skip
        b.start("pkg_b", "node_b", name="second")
        b.wait_ready(timeout=10)
        assert b.wait(timeout=0.2) is True  # supervising: nobody died
        assert a.alive
    codes = {n: p.returncode for n, p in b.nodes.items()}
    assert codes == {"node_a": 0, "second": 0}  # SIGINT handler ran, exit 0
    assert (run / "got_sigint_node_a").exists() and (run / "got_sigint_node_b").exists()
    log = (run / "logs" / "node_a.log").read_text()
    assert "fake ready" in log and "got SIGINT" in log
    assert "env ROS_DOMAIN_ID 17" in log
    assert f"'--params-file', '{params}'" in log
    assert "'-p', 'lockstep:=true'" in log and "'-p', 'rate:=2.0'" in log
    assert "'-r', '/joint_states:=/robot/joint_states'" in log
    assert (run / "logs" / "second.log").exists()
    assert b.stop() == codes  # idempotent


def test_death_is_detected_reported_and_the_rest_stopped(tmp_path: Path, install: Path) -> None:
    run = tmp_path / "run"
    with pytest.raises(NodeDied) as info, Bringup(run, install_dir=install) as b:
        b.start("pkg_a", "node_a", env={"FAKE_MODE": "crash"})
        survivor = b.start("pkg_b", "node_b")
        b.wait_ready(timeout=10)
        b.wait(timeout=10)
    err = info.value
    assert err.name == "node_a" and err.returncode == 3
    assert "something went badly wrong" in "\n".join(err.tail)
    assert "exit code 3" in str(err) and "something went badly wrong" in str(err)
    assert survivor.returncode == 0  # stopped with SIGINT by __exit__
    assert (run / "got_sigint_node_b").exists()


def test_death_during_wait_ready(tmp_path: Path, install: Path) -> None:
    make_exe(install, "pkg_c", "dies", "import sys\nprint('bad config', flush=True)\nsys.exit(2)\n")
    with pytest.raises(NodeDied, match="bad config"), Bringup(tmp_path, install_dir=install) as b:
        b.start("pkg_c", "dies")
        b.wait_ready(timeout=10)


def test_not_ready_times_out_with_the_log_tail(tmp_path: Path, install: Path) -> None:
    make_exe(
        install, "pkg_c", "mute", "import time\nprint('starting', flush=True)\ntime.sleep(60)\n"
    )
    t0 = time.monotonic()
    with pytest.raises(NotReady, match="starting"), Bringup(tmp_path, install_dir=install) as b:
        b.start("pkg_c", "mute")
        b.wait_ready(timeout=0.5)
    assert time.monotonic() - t0 < 10.0  # the SIGINT stopped it (default handler)
    assert b.nodes["mute"].returncode == -signal.SIGINT


def test_escalates_to_sigterm_then_sigkill(tmp_path: Path, install: Path) -> None:
    with Bringup(
        tmp_path, install_dir=install, sigint_timeout=0.3, sigterm_timeout=0.3, kill_timeout=5
    ) as b:
        p = b.start("pkg_a", "node_a", env={"FAKE_MODE": "stubborn"})
        b.wait_ready(timeout=10)
        t0 = time.monotonic()
    assert p.returncode == -signal.SIGKILL
    assert time.monotonic() - t0 < 5.0


def test_ctrl_c_is_forwarded_as_sigint(tmp_path: Path, install: Path) -> None:
    """A KeyboardInterrupt in the supervisor (what Ctrl-C raises) stops the nodes with SIGINT;
    the nodes run in their own session, so only the forwarded signal reaches them."""
    with pytest.raises(KeyboardInterrupt), Bringup(tmp_path, install_dir=install) as b:
        p = b.start("pkg_a", "node_a")
        b.wait_ready(timeout=10)
        assert os.getpgid(p.pid) != os.getpgid(0)
        os.kill(os.getpid(), signal.SIGINT)  # as the terminal would
        time.sleep(5)  # interrupted
    assert p.returncode == 0
    assert (tmp_path / "got_sigint_node_a").exists()


def test_supervisor_sigterm_stops_nodes(tmp_path: Path, install: Path) -> None:
    with pytest.raises(SystemExit), Bringup(tmp_path, install_dir=install) as b:
        p = b.start("pkg_a", "node_a")
        b.wait_ready(timeout=10)
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)
    assert p.returncode == 0
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # restored


def test_wait_for_a_finishing_node(tmp_path: Path, install: Path) -> None:
    with Bringup(tmp_path, install_dir=install) as b:
        b.start("pkg_a", "node_a", env={"FAKE_MODE": "finish"}, may_exit=True)
        other = b.start("pkg_b", "node_b")
        b.wait_ready(timeout=10)
        assert b.wait(exits="node_a", timeout=10) is True
        b.check_alive()  # a finished may_exit node is not a death
        assert other.alive
    assert other.returncode == 0


def test_wait_until_and_timeout(tmp_path: Path, install: Path) -> None:
    with Bringup(tmp_path, install_dir=install) as b:
        b.start("pkg_a", "node_a")
        t0 = time.monotonic()
        assert b.wait(until=lambda: time.monotonic() - t0 > 0.2, timeout=5) is True
        assert b.wait(until=lambda: False, timeout=0.2) is False


def test_missing_executable_and_bad_arguments(tmp_path: Path, install: Path) -> None:
    with pytest.raises(FileNotFoundError, match="make build"):
        resolve_executable(install, "pkg_a", "nope")
    bad = make_exe(install, "pkg_d", "badshebang")
    bad.write_text("#!/nonexistent/python\nprint(1)\n")
    with pytest.raises(BringupError, match="interpreter"):
        resolve_executable(install, "pkg_d", "badshebang")
    with Bringup(tmp_path, install_dir=install) as b:
        b.start("pkg_a", "node_a")
        with pytest.raises(ValueError, match="already started"):
            b.start("pkg_a", "node_a")
        with pytest.raises(FileNotFoundError, match="params_file"):
            b.start("pkg_b", "node_b", params_file=tmp_path / "missing.yaml")
    with pytest.raises(ValueError, match="domain_id"):
        Bringup(tmp_path, domain_id=500)
    with pytest.raises(BringupError, match="stopped"):
        b.start("pkg_b", "node_b")


def test_parameter_formatting() -> None:
    assert format_param_value(True) == "true"
    assert format_param_value(3) == "3"
    assert format_param_value(0.5) == "0.5"
    assert format_param_value("abc") == "abc"
    assert format_param_value("1.0") == "'1.0'"  # stays a string
    assert format_param_value([1.0, 2.0]) == "[1.0, 2.0]"
    assert format_param_value(["a", "b"]) == "[a, b]"
    with pytest.raises(ValueError, match="non-empty"):
        format_param_value([])
    with pytest.raises(ValueError, match="expected bool"):
        format_param_value({"a": 1})
    args = ros_arguments(node_name="sim", namespace="/r0", params={"a.b": 1})
    assert args == ["--ros-args", "-r", "__node:=sim", "-r", "__ns:=/r0", "-p", "a.b:=1"]


def test_workspace_environment(install: Path) -> None:
    site = (
        install / "pkg_a" / f"lib/python{sys.version_info[0]}.{sys.version_info[1]}/site-packages"
    )
    site.mkdir(parents=True)
    env = workspace_environment(install, base={"AMENT_PREFIX_PATH": "/opt/x", "PATH": "/bin"})
    ament = env["AMENT_PREFIX_PATH"].split(os.pathsep)
    assert ament[:2] == [str(install / "pkg_a"), str(install / "pkg_b")] and "/opt/x" in ament
    assert env["PYTHONPATH"].split(os.pathsep)[0] == str(site)


def test_executables_are_found_through_the_ament_index(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A merged prefix (``/opt/ros/jazzy``-like, or a plain ``colcon build --merge-install``)
    on AMENT_PREFIX_PATH is found by package name, as ``ros2 run`` finds it; a package the
    index does not know falls back to this repository's workspace."""
    prefix = tmp_path / "opt_ros"
    exe = prefix / "lib" / "pkg_c" / "node_c"
    exe.parent.mkdir(parents=True)
    exe.write_text(f"#!{sys.executable}\n" + textwrap.dedent(NODE))
    exe.chmod(0o755)
    marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / "pkg_c"
    marker.parent.mkdir(parents=True)
    marker.write_text("")
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(prefix))
    assert package_prefix("pkg_c") == prefix
    assert package_prefix("pkg_c", tmp_path / "ws") == tmp_path / "ws" / "pkg_c"  # explicit
    assert package_prefix("no_such_pkg").name == "no_such_pkg"  # the repository's workspace
    monkeypatch.delenv("AMENT_PREFIX_PATH")  # a plain shell: no index at all
    assert package_prefix("pkg_c").parent.name == "install"
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(prefix))
    run = tmp_path / "run"
    with Bringup(run) as b:
        node = b.start("pkg_c", "node_c")
        b.wait_ready(timeout=10.0)
        assert node.argv[0] == str(exe)


@pytest.mark.parametrize("stopped", [False, True])
def test_nodes_die_with_a_supervisor_killed_by_sigkill(
    tmp_path: Path, install: Path, stopped: bool
) -> None:
    """SIGKILL gives the supervisor no chance to stop its nodes; the kernel does it, also
    to a node stopped by SIGSTOP (issue 23, item 3: with SIGTERM as the parent-death signal
    it stayed, stopped, for as long as nobody continued it)."""
    import subprocess

    script = tmp_path / "supervisor.py"
    script.write_text(
        textwrap.dedent(f"""
        import sys, time
        from rpgpe_learner.ros.bringup import Bringup
        with Bringup({str(tmp_path / "run")!r}, install_dir={str(install)!r}) as b:
            node = b.start("pkg_a", "node_a")
            b.wait_ready(timeout=20.0)
            print(node.popen.pid, flush=True)
            time.sleep(60)
    """)
    )
    sup = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    assert sup.stdout is not None
    pid = int(sup.stdout.readline())
    os.kill(pid, 0)  # the node runs
    if stopped:
        os.kill(pid, signal.SIGSTOP)
    sup.kill()
    sup.wait(timeout=10)
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            break
        try:  # reap it if it became our zombie (it is not our child: init reaps it)
            os.waitpid(pid, os.WNOHANG)
        except ChildProcessError:
            pass
        time.sleep(0.05)
    else:
        os.kill(pid, signal.SIGKILL)
        pytest.fail("the node outlived its SIGKILLed supervisor")


def test_a_stopped_node_is_reported_and_everything_stops(tmp_path: Path, install: Path) -> None:
    """SIGSTOP leaves a node alive but useless: the supervisor names it after the grace
    period, and stopping the run continues it so that it ends on its SIGINT."""
    with pytest.raises(NodeStopped, match=r"node 'node_a' \(pid \d+\) has been stopped for"):
        with Bringup(tmp_path, install_dir=install, stopped_grace=0.5) as b:
            p = b.start("pkg_a", "node_a")
            other = b.start("pkg_b", "node_b")
            b.wait_ready(timeout=10)
            os.kill(p.pid, signal.SIGSTOP)  # shorter than the grace: not an error
            b.wait(timeout=0.2)
            os.kill(p.pid, signal.SIGCONT)
            b.wait(timeout=0.7)
            os.kill(p.pid, signal.SIGSTOP)
            t0 = time.monotonic()
            try:
                b.wait(timeout=10)
            finally:
                waited = time.monotonic() - t0
    assert 0.5 <= waited < 3.0
    assert p.returncode == 0 and other.returncode == 0  # both ended on SIGINT


def test_a_node_that_dies_says_why_in_the_first_line(tmp_path: Path, install: Path) -> None:
    """Issue 23, item 5: `rpgpe` prints NodeDied's first line; for a node that ends in a
    traceback (exit 1) it names the exception, where before it said only the exit code."""
    body = (
        "import sys\nprint('[INFO] [0.0] [x]: fake ready: up', flush=True)\n"
        "raise ValueError('expected contiguous iterations, iteration 1 is missing')\n"
    )
    make_exe(install, "pkg_d", "tb", body)
    with pytest.raises(NodeDied) as info, Bringup(tmp_path, install_dir=install) as b:
        b.start("pkg_d", "tb")
        b.wait(timeout=10)
    first = str(info.value).splitlines()[0]
    assert "exit code 1" in first, first
    assert "(ValueError: expected contiguous iterations, iteration 1 is missing)" in first, first
    from rpgpe_learner.ros.bringup import died_why

    assert died_why(["[ERROR] [1.0] [learner_node]: recording: disk full", "x"]) == (
        "recording: disk full"
    )
    assert died_why(["[INFO] [1.0] [n]: fine", "bye"]) == ""
