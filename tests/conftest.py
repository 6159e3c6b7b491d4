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
