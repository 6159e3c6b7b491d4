"""Shared test set-up: headless rendering and the environment every test expects."""

import os

# MuJoCo picks its GL backend at import: EGL (Mesa llvmpipe) is the one that works headless here.
os.environ.setdefault("MUJOCO_GL", "egl")
