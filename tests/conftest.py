"""Shared test set-up: headless rendering and the environment every test expects."""

import os
import signal

import pytest

# MuJoCo picks its GL backend at import: EGL (Mesa llvmpipe) is the one that works headless here.
os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture(autouse=True)
def _default_sigint_handler():  # type: ignore[no-untyped-def]
    """Every test starts with Python's own SIGINT handler (rclpy.init in an earlier test
    installs its own), so tests of Ctrl-C handling do not depend on the order of tests."""
    signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, signal.default_int_handler)


def free_domain(lo: int, hi: int, salt: int = 0) -> int:
    """A ROS domain in ``lo..hi`` with no node on it at the time of the call (probed), the
    first from a pid- and ``salt``-based start: another ROS process on this machine (a second
    test run, a user's nodes) may be on any domain (issue 24, item 7)."""
    from rpgpe_learner.ros.transport import domain_in_use

    n = hi - lo + 1
    start = (os.getpid() * 7 + salt) % n
    busy = []
    for k in range(n):
        candidate = lo + (start + k) % n
        if not domain_in_use(candidate, wait=1.0):
            return candidate
        busy.append(candidate)
    raise RuntimeError(f"no free ROS domain in {lo}..{hi}: nodes on all of {busy}")
