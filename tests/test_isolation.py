"""Isolation of simulated runs at the transport, and what the wheels offer for access control.

A confined run (``Bringup(localhost_only=True)``: loopback UDP and shared memory only,
``config/fastdds_localhost.xml``) must be unreachable from another network namespace even
for a peer that names this host as a static peer, while an unconfined node on the same host
is reachable from there (the control: the test can tell the two apart).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from rpgpe_learner.ros.bringup import Bringup
from rpgpe_learner.ros.workspace import DEFAULT_INSTALL_DIR, LOCALHOST_PROFILE

pytestmark = pytest.mark.ros

pytest.importorskip("rclpy")

PEER = textwrap.dedent("""
    import json, sys, time
    import rclpy
    rclpy.init()
    node = rclpy.create_node("foreign_peer")
    deadline = time.monotonic() + float(sys.argv[1])
    seen = set()
    while time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.1)
        seen |= set(node.get_node_names())
    print(json.dumps(sorted(seen)), flush=True)
""")

TALKER = textwrap.dedent("""
    import time
    import rclpy
    rclpy.init()
    node = rclpy.create_node("control_talker")
    print("ready", flush=True)
    while True:
        rclpy.spin_once(node, timeout_sec=0.1)
""")

HOST_IP, PEER_IP = "10.231.7.1", "10.231.7.2"


def _can_make_netns() -> str | None:
    """None if this machine lets us create a network namespace with a veth pair."""
    if shutil.which("ip") is None:
        return "no `ip` command"
    probe = subprocess.run(["ip", "netns", "add", "rpgpe_probe"], capture_output=True, text=True)
    if probe.returncode != 0:
        return f"cannot create a network namespace: {probe.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", "rpgpe_probe"], capture_output=True)
    return None


@pytest.fixture
def netns() -> Iterator[str]:
    why = _can_make_netns()
    if why is not None:
        pytest.skip(f"needs CAP_NET_ADMIN for a second network namespace ({why})")
    name, host_if, peer_if = (
        f"rpgpe{os.getpid()}",
        f"rh{os.getpid() % 100000}",
        f"rp{os.getpid() % 100000}",
    )
    cmds = [
        ["ip", "netns", "add", name],
        ["ip", "link", "add", host_if, "type", "veth", "peer", "name", peer_if],
        ["ip", "link", "set", peer_if, "netns", name],
        ["ip", "addr", "add", f"{HOST_IP}/24", "dev", host_if],
        ["ip", "link", "set", host_if, "up"],
        ["ip", "netns", "exec", name, "ip", "addr", "add", f"{PEER_IP}/24", "dev", peer_if],
        ["ip", "netns", "exec", name, "ip", "link", "set", peer_if, "up"],
        ["ip", "netns", "exec", name, "ip", "link", "set", "lo", "up"],
    ]
    try:
        for cmd in cmds:
            subprocess.run(cmd, check=True, capture_output=True)
        yield name
    finally:
        subprocess.run(["ip", "link", "del", host_if], capture_output=True)
        subprocess.run(["ip", "netns", "del", name], capture_output=True)


def _peer_sees(netns: str, domain: int, seconds: float = 8.0) -> list[str]:
    env = {k: v for k, v in os.environ.items() if "PROFILES_FILE" not in k}
    env.update(ROS_DOMAIN_ID=str(domain), ROS_STATIC_PEERS=HOST_IP)
    env.pop("ROS_AUTOMATIC_DISCOVERY_RANGE", None)
    out = subprocess.run(
        ["ip", "netns", "exec", netns, sys.executable, "-c", PEER, str(seconds)],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    return list(json.loads(out.stdout.strip().splitlines()[-1]))


@pytest.mark.skipif(
    not (
        DEFAULT_INSTALL_DIR / "robot_sim_bridge" / "lib" / "robot_sim_bridge" / "sim_node"
    ).exists(),
    reason="the workspace is not built (make build)",
)
def test_a_peer_in_another_network_namespace_cannot_reach_a_confined_run(
    tmp_path: Path, netns: str
) -> None:
    domain = 88 + os.getpid() % 3  # 88..90: apart from the other test files' domains
    env = {k: v for k, v in os.environ.items() if "PROFILES_FILE" not in k}
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    control = subprocess.Popen(  # the old set-up: discovery range LOCALHOST only
        [sys.executable, "-c", TALKER], env=env, stdout=subprocess.PIPE, text=True
    )
    try:
        assert control.stdout is not None and control.stdout.readline().strip() == "ready"
        with Bringup(tmp_path, domain) as b:
            assert b.environment()["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(LOCALHOST_PROFILE)
            b.start("robot_sim_bridge", "sim_node")
            b.wait_ready(timeout=40)
            time.sleep(1.0)
            seen = _peer_sees(netns, domain)
            b.check_alive()
    finally:
        control.kill()
        control.wait(timeout=10)
    assert "control_talker" in seen, f"the control was not reached: {seen}"
    assert "sim_node" not in seen, f"the confined sim_node was discovered from outside: {seen}"


def test_the_wheels_have_no_dds_security() -> None:
    """The finding docs/security.md reports: SROS2 enclaves cannot be used with the Fast DDS
    of the Jazzy PyPI wheels; enabling them fails (loudly, not silently insecure)."""
    keystore = Path(os.environ.get("TMPDIR", "/tmp")) / f"rpgpe_keystore_{os.getpid()}"
    enclave = keystore / "enclaves" / "rpgpe"
    enclave.mkdir(parents=True, exist_ok=True)
    try:
        for f in (
            "identity_ca.cert.pem",
            "cert.pem",
            "key.pem",
            "permissions_ca.cert.pem",
            "governance.p7s",
            "permissions.p7s",
        ):
            (enclave / f).write_text("placeholder: never read without the security plugins\n")
        env = dict(
            os.environ,
            ROS_DOMAIN_ID="97",
            ROS_SECURITY_KEYSTORE=str(keystore),
            ROS_SECURITY_ENABLE="true",
            ROS_SECURITY_STRATEGY="Enforce",
            ROS_SECURITY_ENCLAVE_OVERRIDE="/rpgpe",
        )
        code = "import rclpy; rclpy.init(); rclpy.create_node('secure_probe'); print('created')"
        out = subprocess.run(
            [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60
        )
    finally:
        shutil.rmtree(keystore, ignore_errors=True)
    assert out.returncode != 0 and "created" not in out.stdout
    assert "doesn't have the security libraries" in out.stderr, out.stderr[-500:]
