"""The colcon workspace as ``ros2 run`` sees it: where a package is installed, the executable
``ros2 run <pkg> <exe>`` resolves, the environment a sourced ``install/setup.bash`` gives, the
``--ros-args`` of a node, and the Fast DDS profile that confines simulated runs to this host."""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from rpgpe_learner.config import CONFIG_DIR, REPOSITORY_ROOT

#: The colcon install space of this repository (``make build``).
DEFAULT_INSTALL_DIR = REPOSITORY_ROOT / "ros2_ws" / "install"

_PY_SITE = f"lib/python{sys.version_info.major}.{sys.version_info.minor}/site-packages"


#: Fast DDS profile of simulated runs: loopback UDP and shared memory only
LOCALHOST_PROFILE = CONFIG_DIR / "fastdds_localhost.xml"
#: the variables Fast DDS 2.x (the Jazzy wheels: 2.14) and 3.x read the default profile from
FASTDDS_PROFILE_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


class BringupError(RuntimeError):
    """A node could not be started, did not become ready, or died."""


def format_param_value(value: Any) -> str:
    """The text of ``-p name:=<text>``: ROS parses it as YAML, so dump it as YAML.

    ``True -> true``, ``0.5 -> 0.5``, ``[1, 2] -> [1, 2]``, ``"1.0" -> '1.0'`` (a string
    stays a string). Raises ``ValueError`` for an empty list (its type cannot be inferred)
    or a value that is not a bool, int, float, str or a flat list of one of those.
    """
    import yaml

    if isinstance(value, list | tuple):
        if not value:
            raise ValueError("value: expected a non-empty list (ROS cannot type []), got []")
        if any(isinstance(v, list | tuple | dict) for v in value):
            raise ValueError(f"value: expected a flat list, got {value!r}")
        value = list(value)
    elif not isinstance(value, bool | int | float | str):
        raise ValueError(f"value: expected bool, int, float, str or a list, got {value!r}")
    text = yaml.safe_dump(value, default_flow_style=True, width=1 << 30).strip()
    if text.endswith("\n..."):
        text = text[: -len("\n...")]
    return text.removesuffix("...").strip()


def ros_arguments(
    *,
    node_name: str | None = None,
    namespace: str | None = None,
    params_file: str | Path | None = None,
    params: Mapping[str, Any] | None = None,
    remaps: Mapping[str, str] | None = None,
    log_level: str | None = None,
    params_files: Sequence[str | Path] = (),
    param_texts: Sequence[tuple[str, str]] = (),
) -> list[str]:
    """``--ros-args`` for a node: ``__node``/``__ns`` remaps, ``--params-file``, ``-p``, ``-r``.

    Later sources win in ROS: the params files first, then each ``-p`` override (those of
    ``param_texts``, ``(name, text)`` as a launch file gives them, before those of
    ``params``, values formatted by :func:`format_param_value`).
    """
    args = ["--ros-args"]
    if node_name:
        args += ["-r", f"__node:={node_name}"]
    if namespace:
        args += ["-r", f"__ns:={namespace}"]
    for f in [*([params_file] if params_file is not None else []), *params_files]:
        p = Path(f)
        if not p.is_file():
            raise FileNotFoundError(f"params_file: expected an existing YAML file, got {str(p)!r}")
        args += ["--params-file", str(p)]
    for key, text in param_texts:
        args += ["-p", f"{key}:={text}"]
    for key, value in (params or {}).items():
        args += ["-p", f"{key}:={format_param_value(value)}"]
    for src, dst in (remaps or {}).items():
        args += ["-r", f"{src}:={dst}"]
    if log_level:
        args += ["--log-level", log_level]
    return args


def package_prefix(package: str, install_dir: str | Path | None = None) -> Path:
    """The install prefix of ``package``: ``<install_dir>/<package>`` when an install space
    is given; else the prefix the ament index knows (a sourced workspace, or
    ``/opt/ros/jazzy`` on a machine with ROS installed: ``AMENT_PREFIX_PATH``), as ``ros2
    run`` finds it; else this repository's workspace (``make build``)."""
    if install_dir is not None:
        return Path(install_dir) / package
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_prefix
    except ImportError:
        return DEFAULT_INSTALL_DIR / package
    try:
        return Path(get_package_prefix(package))
    except (PackageNotFoundError, ValueError, LookupError, OSError):  # OSError: no index set
        return DEFAULT_INSTALL_DIR / package


def executable_path(prefix: str | Path, package: str, executable: str) -> Path:
    """``<prefix>/lib/<package>/<executable>``, what ``ros2 run`` resolves.

    Raises ``FileNotFoundError`` (run ``make build``) or ``PermissionError`` (not executable),
    and ``BringupError`` when the script's interpreter (its ``#!`` line) does not exist.
    """
    path = Path(prefix) / "lib" / package / executable
    if not path.is_file():
        raise FileNotFoundError(
            f"{package} {executable}: expected an executable at {path} (run `make build`, or "
            "source the workspace that installs it)"
        )
    if not os.access(path, os.X_OK):
        raise PermissionError(f"{package} {executable}: expected {path} to be executable")
    with open(path, "rb") as f:
        first = f.readline(4096)
    if first.startswith(b"#!"):
        interpreter = first[2:].strip().split(b" ")[0].decode(errors="replace")
        if interpreter and not Path(interpreter).exists():
            raise BringupError(
                f"{package} {executable}: expected the interpreter {interpreter!r} of {path} "
                "to exist (rebuild the workspace with this venv: `make build`)"
            )
    return path


def resolve_executable(install_dir: str | Path, package: str, executable: str) -> Path:
    """``<install_dir>/<package>/lib/<package>/<executable>`` (a colcon install space with a
    prefix per package); see :func:`executable_path`."""
    return executable_path(Path(install_dir) / package, package, executable)


def workspace_environment(
    install_dir: str | Path, base: Mapping[str, str] | None = None
) -> dict[str, str]:
    """``base`` (default ``os.environ``) plus what sourcing ``install/setup.bash`` would add
    for ament_python packages: each package prefix on ``AMENT_PREFIX_PATH`` and its
    site-packages on ``PYTHONPATH``; the venv prefix stays on ``AMENT_PREFIX_PATH`` (it holds
    the message packages' ament index)."""
    env = dict(os.environ if base is None else base)
    install = Path(install_dir)
    prefixes = sorted(
        p for p in install.iterdir() if p.is_dir() and (p / "share" / "ament_index").is_dir()
    ) if install.is_dir() else []  # fmt: skip
    venv = Path(sys.prefix)
    ament = [str(p) for p in prefixes]
    if (venv / "share" / "ament_index").is_dir():
        ament.append(str(venv))
    py = [str(p / _PY_SITE) for p in prefixes if (p / _PY_SITE).is_dir()]

    def join(new: list[str], old: str | None) -> str:
        parts = [*new, *(old.split(os.pathsep) if old else [])]
        return os.pathsep.join(dict.fromkeys(p for p in parts if p))

    env["AMENT_PREFIX_PATH"] = join(ament, env.get("AMENT_PREFIX_PATH"))
    env["PYTHONPATH"] = join(py, env.get("PYTHONPATH"))
    return env
