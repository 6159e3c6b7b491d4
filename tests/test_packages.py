"""The package manifests declare what the code imports (ROS message packages, and the
Python modules rosdep knows), so that ``rosdep install`` on a ROS machine brings them."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGES = ("rpgpe_learner", "robot_sim_bridge", "psmove_bridge", "ball_tracker", "rpgpe_common")
ROS_MODULES = {
    "rclpy", "std_msgs", "std_srvs", "sensor_msgs", "geometry_msgs", "trajectory_msgs",
    "rosgraph_msgs", "diagnostic_msgs", "ament_index_python", "rcl_interfaces",
    "builtin_interfaces",
}  # fmt: skip
#: Python modules with a rosdep key (rosdistro's python.yaml)
ROSDEP_KEYS = {"numpy": "python3-numpy", "yaml": "python3-yaml", "cv2": "python3-opencv",
               "matplotlib": "python3-matplotlib", "PIL": "python3-pil",
               "mujoco": "python3-mujoco-pip", "rosbags": "python3-rosbags-pip"}  # fmt: skip
#: imported Python modules that rosdistro has no key for (checked in rosdep/python.yaml):
#: each manifest says so in a comment, and requirements.txt pins them
NO_ROSDEP_KEY = {"mcap", "mcap_ros2", "zstandard", "cma", "foxglove", "imageio_ffmpeg",
                 "threadpoolctl", "ray"}  # fmt: skip


def _imports(pkg: str) -> set[str]:
    found: set[str] = set()
    for path in (SRC / pkg / pkg).rglob("*.py"):
        for m in re.finditer(r"^\s*(?:from|import)\s+([A-Za-z_][A-Za-z0-9_]*)", path.read_text(),
                             re.M):  # fmt: skip
            found.add(m.group(1))
    return found


@pytest.mark.parametrize("pkg", PACKAGES)
def test_manifest_declares_what_the_package_imports(pkg: str) -> None:
    root = ET.parse(SRC / pkg / "package.xml").getroot()
    deps = {e.text for e in root if e.tag in ("depend", "exec_depend")}
    used = _imports(pkg)
    missing = sorted(m for m in used & ROS_MODULES if m not in deps)
    missing += sorted(ROSDEP_KEYS[m] for m in used & set(ROSDEP_KEYS) if ROSDEP_KEYS[m] not in deps)
    others = {p for p in PACKAGES if p != pkg}
    missing += sorted(p for p in used & others if p not in deps)
    assert not missing, f"{pkg}/package.xml lacks <exec_depend> for {missing}"
    text = (SRC / pkg / "package.xml").read_text()
    unkeyed = sorted(m for m in used & NO_ROSDEP_KEY if m not in text)
    assert not unkeyed, f"{pkg}/package.xml: say that {unkeyed} come from pip (no rosdep key)"
