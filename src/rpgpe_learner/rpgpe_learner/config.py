"""The one place defaults come from: each package's ``config/<node>.yaml``.

The files are ROS 2 parameter files (``<node>: ros__parameters: {...}``) installed under
``share/<pkg>/config``; the nodes read them with ``--params-file`` and the in-process runtime
reads the same files through :func:`node_parameters`.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Any

import yaml

#: this package's own files beside its parameter file: the hardware profile, the Fast DDS
#: profile of simulated runs, the Foxglove layouts
CONFIG_DIR = Path(__file__).resolve().parent / "config"
#: the repository this package runs from (its colcon workspace and committed results)
REPOSITORY_ROOT = Path(__file__).resolve().parents[3]


class ConfigError(ValueError):
    """A parameter file is missing or malformed."""


def config_path(package: str, node: str) -> Path:
    """Path of ``<package>/config/<node>.yaml`` inside the installed Python package."""
    path = Path(str(resources.files(package))) / "config" / f"{node}.yaml"
    if not path.is_file():
        raise ConfigError(f"{package}: expected a parameter file at {path}, found none")
    return path


def load_parameter_file(path: str | Path, node: str) -> dict[str, Any]:
    """The ``ros__parameters`` mapping of ``node`` in a ROS 2 parameter file.

    Raises :class:`ConfigError` naming the file when it is unreadable or lacks the node.
    """
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read parameter file ({exc})") from exc
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: expected YAML, got a parse error: {exc}") from exc
    if not isinstance(doc, dict):
        raise ConfigError(f"{path}: expected a mapping at top level, got {type(doc).__name__}")
    entry = doc.get(node, doc.get("/**"))
    if not isinstance(entry, dict) or not isinstance(entry.get("ros__parameters"), dict):
        raise ConfigError(
            f"{path}: expected '{node}: ros__parameters: {{...}}', got top-level keys {list(doc)}"
        )
    return dict(entry["ros__parameters"])


def node_parameters(package: str, node: str) -> dict[str, Any]:
    """Default parameters of ``node`` shipped by ``package``."""
    return load_parameter_file(config_path(package, node), node)


def flatten(params: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested mappings to ROS dotted names: ``{"a": {"b": 1}} -> {"a.b": 1}``."""
    out: dict[str, Any] = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def pick(params: dict[str, Any], keys: list[str] | tuple[str, ...]) -> dict[str, Any]:
    """The entries of ``params`` whose names are in ``keys`` (for core constructors)."""
    return {k: params[k] for k in keys if k in params}
