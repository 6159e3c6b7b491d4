#!/usr/bin/env python3
"""The project's launch files under upstream ``ros2 launch`` (issue 22, item 6), as far as
it runs on these machines: no ROS install and no launch wheels, so the Jazzy sources of
ros2/launch (``launch``, ``launch_xml``, ``launch_yaml``) and ros2/launch_ros
(``launch_ros``, ``ros2launch``) are put on the path with osrf-pycommon, a stub
``composition_interfaces`` (composable nodes are not used), the frontends' entry points and
an ament prefix with launch's grammar (../shared/ENVIRONMENT.md), and each launch file is
run through ``ros2launch.api.launch_a_launch_file``, what ``ros2 launch`` calls.

    git clone -b jazzy https://github.com/ros2/launch.git /tmp/launch
    git clone -b jazzy https://github.com/ros2/launch_ros.git /tmp/launch_ros
    .venv/bin/python tools/upstream_launch.py --launch /tmp/launch --launch-ros /tmp/launch_ros

Cases (each on a free ROS domain, after ``make build``):

- ``cartpole``, ``basketball``: the system launch file, one iteration of two short trials;
  it must end by itself when the learner finishes (learner_node is ``on_exit="shutdown"``),
  with exit code 0, a summary of that iteration, and no traceback.
- ``cartpole-hardware``: the README's hardware command line (``sim:=false`` and the rest of
  config/hardware.yaml's values) against tools/standin_driver.py, one iteration of two
  short trials: it must end by itself as the simulated system does (the stand-in is
  stopped afterwards).
- ``cartpole-sigint``: the cart-pole system with sim_node in real time
  (``mode:=realtime``), a long run interrupted by SIGINT (Ctrl-C) after 8 s: every process
  must end, with no traceback and no FATAL line.

Prints one line per case and exits 1 if one fails.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PACKAGES = {  # (repository, path inside it) of each Python package put on the path
    "launch": ("launch", "launch/launch"),
    "launch_xml": ("launch", "launch_xml/launch_xml"),
    "launch_yaml": ("launch", "launch_yaml/launch_yaml"),
    "launch_ros": ("launch_ros", "launch_ros/launch_ros"),
    "ros2launch": ("launch_ros", "ros2launch/ros2launch"),
}
ENTRY_POINTS = {  # the frontends, as the packages' setup.py declare them
    "launch_xml": "[launch.frontend.parser]\nxml = launch_xml:Parser\n",
    "launch_ros": "[launch.frontend.launch_extension]\nlaunch_ros = launch_ros\n",
}
STUB = '''"""Stub: launch_ros imports LoadNode for composable nodes, which are not used here."""


class LoadNode:
    class Request:
        pass

    class Response:
        pass
'''
RUNNER = """
import sys
from ros2launch.api import launch_a_launch_file
sys.exit(launch_a_launch_file(launch_file_path=sys.argv[1], launch_file_arguments=sys.argv[2:],
                              noninteractive=True))
"""


def build_site(sources: dict[str, Path], work: Path, pycommon: Path | None) -> tuple[Path, Path]:
    """The site directory (packages, dist-info with entry points, stub) and the ament
    prefix (launch's grammar), under ``work``."""
    site, prefix = work / "site", work / "prefix"
    for name, (repo, sub) in PACKAGES.items():
        src = sources[repo] / sub
        if not (src / "__init__.py").is_file():
            raise SystemExit(f"upstream_launch: expected the package {name} at {src}, found none")
        shutil.copytree(src, site / name)
        info = site / f"{name}-0.dist-info"
        info.mkdir()
        (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0\n")
        if name in ENTRY_POINTS:
            (info / "entry_points.txt").write_text(ENTRY_POINTS[name])
    (site / "composition_interfaces" / "srv").mkdir(parents=True)
    (site / "composition_interfaces" / "__init__.py").write_text("")
    (site / "composition_interfaces" / "srv" / "__init__.py").write_text(STUB)
    grammar = sources["launch"] / "launch" / "share" / "launch" / "frontend" / "grammar.lark"
    (prefix / "share" / "launch" / "frontend").mkdir(parents=True)
    shutil.copy(grammar, prefix / "share" / "launch" / "frontend" / "grammar.lark")
    index = prefix / "share" / "ament_index" / "resource_index" / "packages"
    index.mkdir(parents=True)
    (index / "launch").write_text("")
    if pycommon is None:  # osrf-pycommon from the package index
        subprocess.run(
            [sys.executable, "-m", "pip", "install", "--quiet", "--target", str(site),
             "osrf-pycommon"],
            check=True,
        )  # fmt: skip
    else:
        shutil.copytree(pycommon, site, dirs_exist_ok=True)
    return site, prefix


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--launch", type=Path, required=True, help="ros2/launch (jazzy)")
    parser.add_argument("--launch-ros", type=Path, required=True, help="ros2/launch_ros (jazzy)")
    parser.add_argument("--pycommon", type=Path, help="an osrf-pycommon install (else pip)")
    args = parser.parse_args()
    from rpgpe_learner.ros.transport import domain_in_use
    from rpgpe_learner.ros.workspace import DEFAULT_INSTALL_DIR, workspace_environment

    share = DEFAULT_INSTALL_DIR / "rpgpe_learner" / "share" / "rpgpe_learner" / "launch"
    if not share.is_dir():
        raise SystemExit(f"upstream_launch: expected the built workspace at {share} (make build)")
    failed = 0
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        site, prefix = build_site(
            {"launch": args.launch, "launch_ros": args.launch_ros}, work, args.pycommon
        )
        env = workspace_environment(DEFAULT_INSTALL_DIR)
        env["PYTHONPATH"] = os.pathsep.join([str(site), env.get("PYTHONPATH", "")])
        env["AMENT_PREFIX_PATH"] = os.pathsep.join([str(prefix), env["AMENT_PREFIX_PATH"]])
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        env["ROS_LOG_DIR"] = str(work / "ros_log")
        env.pop("PYTHONUNBUFFERED", None)
        short = 'overrides:={"trials": 2, "duration": 0.2}'
        hardware = [
            "sim:=false", "mode:=realtime", "use_sim_time:=false", "reset_sim:=false",
            "step_timeout:=0.5", "bridge_qos_depth:=10", "sensor_reliability:=best_effort",
            "home_speed:=0.5",
        ]  # fmt: skip
        cases = [
            ("cartpole", "cartpole.launch.xml", ["iterations:=1", short], None),
            ("cartpole-hardware", "cartpole.launch.xml", ["iterations:=1", short, *hardware],
             None),
            ("basketball", "basketball.launch.xml", ["iterations:=1", 'overrides:={"trials": 2}'],
             None),
            ("cartpole-sigint", "cartpole.launch.xml", ["iterations:=50", "mode:=realtime"], 8.0),
        ]  # fmt: skip
        for name, file, extra, interrupt in cases:
            domain = next(d for d in range(71, 81) if not domain_in_use(d, wait=1.0))
            run = work / name
            cmd = [sys.executable, "-c", RUNNER, str(share / file), f"run_dir:={run}", *extra]
            t0 = time.monotonic()
            driver = None
            if name.endswith("-hardware"):
                standin = Path(__file__).resolve().parent / "standin_driver.py"
                driver = subprocess.Popen(
                    [sys.executable, str(standin)], env={**env, "ROS_DOMAIN_ID": str(domain)},
                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                )  # fmt: skip
            with open(work / f"{name}.log", "wb") as log:
                proc = subprocess.Popen(
                    cmd, env={**env, "ROS_DOMAIN_ID": str(domain)}, stdout=log,
                    stderr=subprocess.STDOUT, start_new_session=True,
                )  # fmt: skip
                try:
                    if interrupt is not None:
                        time.sleep(interrupt)
                        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C reaches the whole group
                    code = proc.wait(timeout=180)
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, signal.SIGKILL)
                    code = None
                finally:
                    if driver is not None:
                        driver.terminate()
                        driver.wait(timeout=10)
            seconds = time.monotonic() - t0
            text = (work / f"{name}.log").read_text(errors="replace")
            problems = []
            if code is None:
                problems.append("did not end within 180 s")
            elif interrupt is None and code != 0:
                problems.append(f"exit code {code}")
            if "Traceback" in text or "FATAL" in text:
                problems.append("a traceback or FATAL line")
            if interrupt is None and not (run / "summary.json").is_file():
                problems.append("no summary")
            left = subprocess.run(
                ["pgrep", "-f", f"run_dir:={run}|{run}/"], capture_output=True, text=True
            ).stdout.split()
            if left:
                problems.append(f"processes left: {left}")
            verdict = "ok" if not problems else "FAILED: " + "; ".join(problems)
            print(f"{name}: {verdict} (exit {code}, {seconds:.1f} s); the log ends:")
            for line in text.splitlines()[-(40 if problems else 4) :]:
                print(f"    {line}")
            failed += bool(problems)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
