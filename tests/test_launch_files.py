"""The ROS 2 XML launch files: one description of each system, read by ``rpgpe learn
--transport ros`` (rpgpe_learner.ros.launch_xml) and by ``ros2 launch`` on a ROS 2 install.

The wheels have no ``launch`` package, so the files are checked here against the launch XML
vocabulary (elements, attributes, substitutions of the ``launch``/``launch_ros`` frontends),
against the install (every node's package and executable exist) and against the nodes
themselves (every default a file passes is the node's own default; the hardware arguments
give the parameters of config/hardware.yaml).
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml
from rpgpe_learner.ros.launch_xml import ATTRIBUTES, LaunchFileError, load
from rpgpe_learner.ros.workspace import DEFAULT_INSTALL_DIR, executable_path, package_prefix

ROOT = Path(__file__).resolve().parents[1]
FILES = sorted(ROOT.glob("src/*/launch/*.launch.xml"))
SRC_SHARE = {p.name: p / "launch" for p in (ROOT / "src").iterdir() if (p / "launch").is_dir()}


def from_source(package: str) -> Path:
    """$(find-pkg-share package) of the source tree (the launch files under test)."""
    return SRC_SHARE[package].parent


def _required_args(path: Path) -> dict[str, str]:
    root = ET.parse(path).getroot()
    return {
        a.get("name", ""): "/tmp/x" for a in root if a.tag == "arg" and "default" not in a.attrib
    }


def test_every_package_ships_its_node_and_the_systems_are_in_rpgpe_learner() -> None:
    names = {(p.parent.parent.name, p.name) for p in FILES}
    assert names == {
        ("robot_sim_bridge", "sim_node.launch.xml"),
        ("psmove_bridge", "bridge_node.launch.xml"),
        ("ball_tracker", "tracker_node.launch.xml"),
        ("rpgpe_learner", "learner_node.launch.xml"),
        ("rpgpe_learner", "cartpole.launch.xml"),
        ("rpgpe_learner", "basketball.launch.xml"),
    }


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name)
def test_each_file_uses_only_the_launch_vocabulary_and_real_executables(path: Path) -> None:
    for el in ET.parse(path).getroot().iter():
        assert el.tag in {k.split("/")[-1] for k in ATTRIBUTES}, el.tag
        for value in el.attrib.values():
            for sub in re.findall(r"\$\(([^()]*)\)", value):
                assert sub.split()[0] in ("var", "env", "find-pkg-share"), sub
    nodes, _ = load(path, _required_args(path), find_share=from_source)
    assert nodes
    for n in nodes:
        exe = executable_path(
            package_prefix(n.package, DEFAULT_INSTALL_DIR), n.package, n.executable
        )
        assert exe.is_file()
        assert n.name == n.executable  # the names the run's checks and logs use


def test_the_installed_files_are_the_source_files() -> None:
    """`make build` installs them (setup.py data_files): ros2 launch finds these."""
    for path in FILES:
        pkg = path.parent.parent.name
        installed = DEFAULT_INSTALL_DIR / pkg / "share" / pkg / "launch" / path.name
        assert installed.read_bytes() == path.read_bytes()


def _params(task: str, **args: object) -> dict[str, dict[str, object]]:
    path = SRC_SHARE["rpgpe_learner"] / f"{task}.launch.xml"
    nodes, _ = load(path, {"run_dir": "/tmp/run", **args}, find_share=from_source)
    return {n.name or "": {k: yaml.safe_load(v) for k, v in n.params} for n in nodes}


def test_the_systems_start_their_nodes_and_leave_sim_node_out_for_hardware() -> None:
    assert list(_params("cartpole")) == ["sim_node", "bridge_node", "learner_node"]
    assert list(_params("basketball")) == ["sim_node", "tracker_node", "learner_node"]
    assert list(_params("cartpole", sim=False)) == ["bridge_node", "learner_node"]
    for task in ("cartpole", "basketball"):  # lockstep: every node on sim_node's /clock
        assert all(n["use_sim_time"] is True for n in _params(task).values()), task
        drivers = _params(task, sim=False, mode="realtime", use_sim_time=False)
        assert all(n["use_sim_time"] is False for n in drivers.values()), task
    p = _params("basketball", overrides='{"trials": 3}', iterations=7, seed=4)
    assert p["sim_node"]["scene"] == "basketball" and p["sim_node"]["ros.qos_depth"] == 2000
    learner = p["learner_node"]
    assert learner["task"] == "basketball" and learner["overrides"] == '{"trials": 3}'
    assert (learner["iterations"], learner["seed"], learner["run_dir"]) == (7, 4, "/tmp/run")
    # a run directory that YAML would read as a number stays a string
    assert _params("cartpole", run_dir="2024")["learner_node"]["run_dir"] == "2024"


def test_the_learner_ends_the_launch_when_it_exits() -> None:
    """Under a real ``ros2 launch`` a run ends by itself (issue 22, item 6): the learner's
    node says ``on_exit="shutdown"`` (upstream launch then stops the others); no device
    node does: the learner notices a node that died and ends the run, and with it the
    launch."""
    for task in ("cartpole", "basketball"):
        for sim in (True, False):
            path = SRC_SHARE["rpgpe_learner"] / f"{task}.launch.xml"
            nodes, _ = load(path, {"run_dir": "/tmp/run", "sim": sim}, find_share=from_source)
            exits = {n.name: n.on_exit for n in nodes}
            assert exits.pop("learner_node") == "shutdown", (task, sim)
            assert set(exits.values()) == {None}, (task, sim, exits)


def test_defaults_passed_by_the_files_are_the_nodes_own() -> None:
    """A launch file that sets a parameter to a default must not change the node's."""
    from ball_tracker.tracker_node import ROS_PARAMETERS as TRACKER
    from psmove_bridge.bridge_node import ROS_PARAMETERS as BRIDGE
    from robot_sim_bridge.sim_node import ROS_PARAMETERS as SIM
    from rpgpe_learner.ros.learner_node import PARAMETERS as LEARNER

    learner_yaml = yaml.safe_load(
        (ROOT / "src/rpgpe_learner/rpgpe_learner/config/learner_node.yaml").read_text()
    )["learner_node"]["ros__parameters"]
    own = {
        "sim_node": {f"ros.{k}": v for k, v, *_ in SIM},
        "bridge_node": {f"ros.{k}": v for k, v, _ in BRIDGE},
        "tracker_node": {f"ros.{k}": v for k, v, _ in TRACKER},
        "learner_node": {**dict(LEARNER), **learner_yaml},
    }
    # every file on its own (a node's file alone, or a system), with its defaults
    deliberate = {("basketball.launch.xml", "sim_node", "ros.qos_depth")}  # 2000: the throw
    checked = 0
    for path in FILES:
        nodes, _ = load(path, _required_args(path), find_share=from_source)
        for n in nodes:
            for key, text in n.params:
                value = yaml.safe_load(text)
                if key in ("task", "run_dir", "scene") or (path.name, n.name, key) in deliberate:
                    continue
                if key == "use_sim_time":  # the systems' lockstep: every node on /clock
                    system = path.name in ("cartpole.launch.xml", "basketball.launch.xml")
                    assert value is system, (path.name, n.name)  # alone: ROS's default
                else:
                    assert key in own[n.name or ""], (path.name, n.name, key)
                    assert value == own[n.name or ""][key], (path.name, n.name, key)
                checked += 1
    assert checked >= 30


def test_the_hardware_arguments_give_the_hardware_profile() -> None:
    """The arguments the files document for the drivers set what config/hardware.yaml
    (which `rpgpe learn --profile hardware` applies) says, node by node."""
    from rpgpe_learner.ros.transport import hardware_profile

    hw = hardware_profile()
    args = dict(
        sim=False, mode="realtime", reset_sim=False, step_timeout=0.5, use_sim_time=False,
        home_speed=0.5,
    )  # fmt: skip
    best = {"sensor_reliability": "best_effort"}
    for task, extra in (("cartpole", {"bridge_qos_depth": 10, **best}), ("basketball", best)):
        params = _params(task, **args, **extra)
        assert "sim_node" not in params
        for node, values in params.items():
            for key, value in hw.get(node, {}).items():
                assert values[key] == value, (task, node, key)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ('<launch><node pkg="a" exec="b" respawn="true"/></launch>', "expected attributes among"),
        ('<launch><timer period="1"/></launch>', "expected children among"),
        ('<launch><node pkg="a"/></launch>', r"expected the attributes \['exec'\]"),
        ('<launch><let name="x" value="$(eval 1+1)"/></launch>', r"got \$\(eval 1\+1\)"),
        ('<launch><let name="x" value="$(var y)"/></launch>', r"\$\(var y\): expected a declared"),
        ('<launch><arg name="x"/></launch>', "launch argument 'x': expected a value"),
        ('<launch><group if="yes"><let name="a" value="b"/></group></launch>', "expected true"),
        ('<launch><node pkg="a" exec="b"><param name="p"/></node></launch>', "expected value"),
        (
            '<launch><node pkg="a" exec="b"><param name="p" value="1" type="double"/></node>'
            "</launch>",
            "expected type in",
        ),
        ("<roslaunch/>", "expected the root element <launch>"),
        ('<launch><node pkg="a" exec="b" on_exit="restart"/></launch>', "expected 'shutdown'"),
    ],
)
def test_anything_outside_the_subset_is_refused_with_what_was_expected(
    tmp_path: Path, text: str, match: str
) -> None:
    path = tmp_path / "x.launch.xml"
    path.write_text(text)
    with pytest.raises(LaunchFileError, match=match):
        load(path, find_share=from_source)


def test_arguments_conditions_groups_and_includes(tmp_path: Path) -> None:
    inner = tmp_path / "inner.launch.xml"
    inner.write_text(
        '<launch><arg name="n" default="inner_default"/>'
        '<node pkg="p" exec="e" name="$(var n)"><param name="k" value="$(env RPGPE_T dflt)"/>'
        '<remap from="/a" to="/b"/></node></launch>'
    )
    outer = tmp_path / "outer.launch.xml"
    outer.write_text(
        '<launch><arg name="on" default="true"/><arg name="name"/>'
        '<let name="x" value="from_let"/>'
        f'<include file="{inner}" if="$(var on)"><arg name="n" value="$(var name)"/></include>'
        f'<include file="{inner}" unless="$(var on)"/>'
        '<group scoped="true"><let name="x" value="scoped"/></group>'
        '<node pkg="p" exec="e2" name="$(var x)"/>'
        '<set_env name="RPGPE_SET" value="1"/></launch>'
    )
    nodes, env = load(outer, {"name": "given"}, find_share=from_source, environ={})
    assert [(n.name, n.params, n.remaps) for n in nodes] == [
        ("given", [("k", "dflt")], {"/a": "/b"}),
        ("from_let", [], {}),  # the scoped group's let stays in the group
    ]
    assert env == {"RPGPE_SET": "1"}
    nodes, _ = load(
        outer, {"name": "g", "on": "0"}, find_share=from_source, environ={"RPGPE_T": "7"}
    )
    assert [(n.name, n.params) for n in nodes] == [
        ("inner_default", [("k", "7")]),
        ("from_let", []),
    ]
    with pytest.raises(
        LaunchFileError, match=r"expected arguments among \['name', 'on'\], got \['typo'\]"
    ):
        load(outer, {"name": "g", "typo": "1"}, find_share=from_source)


def test_an_install_without_the_launch_files_says_what_to_do(tmp_path: Path) -> None:
    from rpgpe_learner.ros.transport import system_nodes

    with pytest.raises(FileNotFoundError, match=r"cartpole.launch.xml: expected .* \(make build\)"):
        system_nodes("cartpole", {"run_dir": "/tmp/x"}, install_dir=tmp_path)
