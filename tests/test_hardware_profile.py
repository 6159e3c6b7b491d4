"""The hardware profile: learner_node and bridge_node in real time against stand-in drivers.

``tools/standin_driver.py`` speaks only the robot and PS Move drivers' topics of
config/hardware.yaml (joint_states and Imu at 500 Hz by the wall clock, joint_commands and
the e-stop in) with a trivial model of its own; no sim_node runs. tests/test_conformance.py
checks it against the contract.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rpgpe_learner.experience import reader, store
from rpgpe_learner.ros.workspace import DEFAULT_INSTALL_DIR, workspace_environment

pytestmark = pytest.mark.ros

rclpy = pytest.importorskip("rclpy")
if not (DEFAULT_INSTALL_DIR / "rpgpe_learner" / "lib" / "rpgpe_learner" / "learner_node").exists():
    pytest.skip("the workspace is not built (make build)", allow_module_level=True)

from robot_sim_bridge.robot_model import HOME_POSTURE, JOINT_NAMES  # noqa: E402
from rpgpe_learner.ros.transport import hardware_profile, learn_over_ros  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402

STANDIN = Path(__file__).resolve().parents[1] / "tools" / "standin_driver.py"
IGNORED = {"/rosout", "/parameter_events"}


def _hardware_run(run: Path, domain: int) -> dict:
    """One iteration of two 0.2 s cart-pole trials over the hardware profile."""
    return learn_over_ros(
        task_name="cartpole", method="riwpgpe", iterations=1, seed=0, run_dir=run,
        overrides={"trials": 2, "duration": 0.2}, progress=None, profile="hardware",
        domain_id=domain,
    )  # fmt: skip


def test_profile_documents_the_drivers_and_real_time_mode() -> None:
    hw = hardware_profile()
    learner = hw["learner_node"]
    assert learner["ros.mode"] == "realtime" and learner["ros.reset_sim"] is False
    assert learner["use_sim_time"] is False and learner["ros.step_timeout"] > 0
    drivers = hw["drivers"]
    assert drivers["robot_driver"]["publishes"] == {
        "/joint_states": "sensor_msgs/msg/JointState", "/sim/estopped": "std_msgs/msg/Bool"
    }  # fmt: skip
    assert drivers["robot_driver"]["subscribes"] == {
        "/joint_commands": "trajectory_msgs/msg/JointTrajectory", "/estop": "std_msgs/msg/Bool"
    }  # fmt: skip
    assert drivers["robot_driver"]["services"] == {"/sim/estop": "std_srvs/srv/SetBool"}
    assert learner["ros.home_speed"] > 0  # nothing else brings a real robot home
    assert drivers["psmove_driver"]["publishes"] == {"/psmove/imu": "sensor_msgs/msg/Imu"}
    assert "/stereo/left/image_raw" in drivers["stereo_driver"]["publishes"]


def test_the_driver_limits_of_the_profile_are_sim_nodes() -> None:
    """The limits hardware.yaml asks of a real robot driver are the ones sim_node enforces
    (its defaults), so the two contracts cannot drift apart."""
    from robot_sim_bridge.sim_node import ROS_PARAMETERS

    defaults = {key: value for key, value, _, _ in ROS_PARAMETERS}
    limits = hardware_profile()["drivers"]["robot_driver"]["limits"]
    assert set(limits) == {"max_velocity", "command_timeout"}
    assert {k: defaults[k] for k in limits} == limits


def test_learner_runs_against_standin_drivers(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    domain = 91 + os.getpid() % 10  # 91..100 (see test_ros_learning.new_domain)
    # a hardware run is not confined to this host; the stand-in driver is on it, so this
    # test (like a lab with its drivers on the learner's machine) keeps discovery local
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env = workspace_environment(DEFAULT_INSTALL_DIR)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    log = open(tmp_path / "standin.log", "wb")
    driver = subprocess.Popen(
        [sys.executable, str(STANDIN)], env=env, stdout=log, stderr=subprocess.STDOUT
    )
    from rclpy.qos import DurabilityPolicy, QoSProfile
    from std_msgs.msg import Float64MultiArray

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("hardware_test", context=ctx)
    records: list[Float64MultiArray] = []
    node.create_subscription(
        Float64MultiArray, "/rpgpe/trials", records.append,
        QoSProfile(depth=50, durability=DurabilityPolicy.TRANSIENT_LOCAL),
    )  # fmt: skip
    ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    try:
        # the stand-in speaks exactly the drivers' topics of the profile
        drivers = hardware_profile()["drivers"]
        deadline = time.monotonic() + 20
        pubs: dict[str, list[str]] = {}
        expected_pubs = {
            **drivers["robot_driver"]["publishes"], **drivers["psmove_driver"]["publishes"]
        }  # fmt: skip
        while time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.1)
            try:
                found = node.get_publisher_names_and_types_by_node("standin_driver", "/")
                subs = node.get_subscriber_names_and_types_by_node("standin_driver", "/")
                services = node.get_service_names_and_types_by_node("standin_driver", "/")
            except Exception:  # not discovered yet
                continue
            pubs = {t: types for t, types in found if t not in IGNORED}
            subs = [(t, v) for t, v in subs if t not in IGNORED]
            if len(pubs) == len(expected_pubs) and len(subs) == 2 and services:
                break
        assert {t: v[0] for t, v in pubs.items()} == expected_pubs
        assert {t: v[0] for t, v in subs if t not in IGNORED} == drivers["robot_driver"][
            "subscribes"
        ]
        own = "/standin_driver/"  # rclpy's per-node services (get_type_description)
        services = [(t, v) for t, v in services if not t.startswith(own)]
        assert {t: v[0] for t, v in services} == drivers["robot_driver"]["services"]
        # the arm away from home (0.4 rad at the elbow), as a trial leaves it: the learner
        # homes it before each trial (ros.home_speed), so both trials start at home
        away = node.create_publisher(JointTrajectory, "/joint_commands", 10)
        assert _spin_until(ex, lambda: away.get_subscription_count() > 0, 10.0)
        point = JointTrajectoryPoint(positions=[HOME_POSTURE[4] - 0.4])
        point.time_from_start.nanosec = 300_000_000
        away.publish(JointTrajectory(joint_names=["l_elbow"], points=[point]))
        _spin_until(ex, lambda: False, 0.8)
        node.destroy_publisher(away)  # one commander: the learner refuses to share the topic
        spin = {"stop": False}

        import threading

        def spinner() -> None:
            while not spin["stop"]:
                ex.spin_once(timeout_sec=0.05)

        th = threading.Thread(target=spinner, daemon=True)
        th.start()
        try:
            summary = _hardware_run(tmp_path / "run", domain)
            time.sleep(0.5)
        finally:
            spin["stop"] = True
            th.join(timeout=5)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        driver.terminate()
        driver.wait(timeout=10)
        log.close()
    run = tmp_path / "run"
    assert not (run / "logs" / "sim_node.log").exists()  # no simulator was started
    assert sorted(p.name for p in (run / "logs").iterdir()) == [
        "bridge_node.log", "learner_node.alive", "learner_node.log"
    ]  # fmt: skip
    row = summary["iterations"][0]
    assert row["valid"] == 2 and np.isfinite(row["mean_return"])
    assert len(records) == 2  # published on /rpgpe/trials
    paths = store.list_episodes(run)
    assert [p.name for p in paths] == ["iter0000_trial00", "iter0000_trial01"]
    ep = reader.read_episode(paths[1])
    assert "/clock" not in ep.topics
    assert ep.count("/joint_commands") == 100  # 0.2 s of 2 ms steps
    assert ep.count("/cartpole/joint_states") >= 100
    assert ep.count("/joint_states") >= 50 and ep.count("/psmove/imu") >= 50
    assert ep.trial_record.valid
    stamps = [t for t, _ in ep.messages["/joint_states"]]
    assert stamps[0] > 1_000_000_000 * 1_000_000  # wall-clock stamps (after 2001)
    for path in paths:  # every trial starts at home (ros.home_tolerance 0.05 rad)
        first = reader.read_episode(path).messages["/joint_states"][0][1]
        assert np.max(np.abs(np.array(first.position) - HOME_POSTURE)) < 0.05, path.name


def _spin_until(ex: object, cond: object, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():  # type: ignore[operator]
            return True
        ex.spin_once(timeout_sec=0.02)  # type: ignore[attr-defined]
    return bool(cond())  # type: ignore[operator]


def test_the_standin_home_is_the_robots() -> None:
    """The stand-in starts where the learner homes to (robot_model.HOME_POSTURE)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("standin_driver", STANDIN)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.HOME == HOME_POSTURE.tolist()
    assert module.JOINTS == list(JOINT_NAMES)


def test_a_nan_from_the_driver_reruns_the_trial_and_the_run_completes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A bad state over DDS from the real-time driver into the running learner: the joint
    state after the 150th command (in the second trial) has a NaN position. The learner
    refuses it (never used, counted), runs that trial again with the same parameters, and
    the run completes with every trial valid and finite."""
    domain = 91 + (os.getpid() + 5) % 10
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env = workspace_environment(DEFAULT_INSTALL_DIR)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    with open(tmp_path / "standin.log", "wb") as log:
        driver = subprocess.Popen(
            [sys.executable, str(STANDIN), "--nan-after", "150"],
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
        try:
            summary = _hardware_run(tmp_path / "run", domain)
        finally:
            driver.terminate()
            driver.wait(timeout=10)
    row = summary["iterations"][0]
    assert row["valid"] == 2 and np.isfinite(row["mean_return"]), row
    text = (tmp_path / "run" / "logs" / "learner_node.log").read_text()
    assert "trial 1 of iteration 0 invalid: /joint_states: input rejected: expected finite" in (
        text
    ), text[-2000:]
    assert "running it again with the same parameters" in text
    for path in store.list_episodes(tmp_path / "run"):
        ep = reader.read_episode(path)
        assert ep.trial_record.valid and np.isfinite(ep.trial_record.ret)
        for _, msg in ep.messages["/joint_states"]:
            assert np.all(np.isfinite(msg.position))  # the refused message is not recorded


def test_a_driver_with_a_qos_the_learner_cannot_match_stops_the_run_naming_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A driver offering /joint_states best effort (the learner requests reliable): no
    message of it can arrive. The run stops at once with one line naming the topic and
    the policy (it used to retry stalled trials until the run gave up, naming nothing)."""
    from rpgpe_learner.ros.transport import RosTransportError

    domain = 91 + (os.getpid() + 3) % 10
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env = workspace_environment(DEFAULT_INSTALL_DIR)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    args = [sys.executable, str(STANDIN), "--joint-states-reliability", "best_effort"]
    with open(tmp_path / "standin.log", "wb") as log:
        driver = subprocess.Popen(args, env=env, stdout=log, stderr=subprocess.STDOUT)
        t0 = time.monotonic()
        try:
            with pytest.raises(RosTransportError) as err:
                _hardware_run(tmp_path / "run", domain)
        finally:
            driver.terminate()
            driver.wait(timeout=10)
    text = str(err.value)
    assert "a QoS mismatch stopped the run: /joint_states: a publisher" in text, text
    assert "policy RELIABILITY; the learner requests reliability reliable" in text, text
    assert time.monotonic() - t0 < 60  # not a retry loop
    assert store.list_episodes(tmp_path / "run") == []  # nothing half-recorded
