"""Simulated CB-i upper body in MuJoCo: 500 Hz joint PD controller, PS Move, stereo cameras.

Importing the package chooses MuJoCo's headless EGL backend when nothing else was asked for
(``MUJOCO_GL`` unset) and there is no display, so that rendering works in a plain shell on a
headless machine; ``MUJOCO_GL`` set by the user always wins.
"""

import os as _os

if "MUJOCO_GL" not in _os.environ and not (
    _os.environ.get("DISPLAY") or _os.environ.get("WAYLAND_DISPLAY")
):
    _os.environ["MUJOCO_GL"] = "egl"
