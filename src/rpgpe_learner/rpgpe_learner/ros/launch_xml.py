"""The systems as ROS 2 XML launch files, read here without ``launch``/``launch_ros``.

Each package ships its node's launch file under ``share/<package>/launch`` and
``rpgpe_learner`` the two systems (``cartpole.launch.xml``, ``basketball.launch.xml``) that
include them. On a ROS 2 install ``ros2 launch rpgpe_learner cartpole.launch.xml
run_dir:=/tmp/run`` starts them; ``rpgpe learn --transport ros`` reads the same files with
:func:`load` and starts the nodes under its own supervisor (:mod:`rpgpe_learner.ros.bringup`),
so the two cannot drift apart. The wheels here have no ``launch`` package, so this module
reads the subset of the launch XML format that the files use, strictly: an element,
attribute or substitution outside it is refused with the file and what was expected, never
skipped, so a file that reads here does not mean something else to ``ros2 launch``.

The subset (the names of the XML frontends of ``launch`` and ``launch_ros``, Jazzy):

* ``<launch>``, the root; ``<arg name default description>`` (a value given by the caller
  wins over ``default``; without either the file refuses to load); ``<let name value>``;
  ``<group scoped>``; ``<include file>`` with ``<arg name value>`` children (the included
  file sees only those, and its own defaults); ``<set_env name value>``;
* ``<node pkg exec name namespace output args>`` with ``<param name value type>`` (or
  ``<param from>``: a parameters file), ``<remap from to>`` and ``<env name value>``;
* ``if`` / ``unless`` on ``node``, ``include``, ``group``, ``let``, ``set_env``: after
  substitution ``true``/``1`` or ``false``/``0`` (case-insensitive), else an error;
* substitutions ``$(var NAME)``, ``$(env NAME [DEFAULT])``, ``$(find-pkg-share PACKAGE)``.

Parameter values stay text: ``ros2 launch`` and ``-p name:=text`` both read them with YAML
rules (``5`` an integer, ``true`` a bool), and ``type="str"`` keeps a text a string.
"""

from __future__ import annotations

import os
import re
import xml.etree.ElementTree as ET
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

#: attributes allowed per element (``launch`` / ``launch_ros`` XML frontends); children
#: allowed per element in :data:`_CHILDREN`
ATTRIBUTES: dict[str, frozenset[str]] = {
    "launch": frozenset({"version"}),
    "arg": frozenset({"name", "default", "description"}),
    "let": frozenset({"name", "value", "if", "unless"}),
    "group": frozenset({"scoped", "if", "unless"}),
    "include": frozenset({"file", "if", "unless"}),
    "include/arg": frozenset({"name", "value"}),
    "set_env": frozenset({"name", "value", "if", "unless"}),
    "node": frozenset(
        {"pkg", "exec", "name", "namespace", "output", "args", "if", "unless", "on_exit"}
    ),
    "param": frozenset({"name", "value", "type", "from"}),
    "remap": frozenset({"from", "to"}),
    "env": frozenset({"name", "value"}),
}
_REQUIRED: dict[str, tuple[str, ...]] = {
    "arg": ("name",),
    "let": ("name", "value"),
    "include": ("file",),
    "include/arg": ("name", "value"),
    "set_env": ("name", "value"),
    "node": ("pkg", "exec"),
    "remap": ("from", "to"),
    "env": ("name", "value"),
}
_ACTIONS = frozenset({"arg", "let", "group", "include", "set_env", "node"})
_CHILDREN: dict[str, frozenset[str]] = {
    "launch": _ACTIONS,
    "group": _ACTIONS - {"arg"},
    "include": frozenset({"arg"}),
    "node": frozenset({"param", "remap", "env"}),
}
PARAM_TYPES = ("str", "int", "float", "bool")
_SUBST = re.compile(r"\$\(([^()]*)\)")


class LaunchFileError(ValueError):
    """A launch file outside the subset read here, or one that cannot be evaluated."""


@dataclass
class NodeSpec:
    """One ``<node>`` after substitution: what ``ros2 run`` and ``--ros-args`` need."""

    package: str
    executable: str
    name: str | None = None
    namespace: str | None = None
    #: ``(name, text)`` in file order; the text is what ``-p name:=text`` takes
    params: list[tuple[str, str]] = field(default_factory=list)
    params_files: list[str] = field(default_factory=list)
    remaps: dict[str, str] = field(default_factory=dict)
    env: dict[str, str] = field(default_factory=dict)
    args: list[str] = field(default_factory=list)
    source: str = ""  # file of the <node>
    #: ``on_exit="shutdown"`` (the only value upstream launch takes): when this node exits,
    #: the launch ends and stops the others (the learner's, so that a run ends by itself)
    on_exit: str | None = None


def share_directory(package: str, install_dir: str | Path | None = None) -> Path:
    """``$(find-pkg-share package)``: ``<prefix>/share/<package>`` (ament index, else this
    repository's install space, as :func:`rpgpe_learner.ros.workspace.package_prefix`)."""
    from rpgpe_learner.ros.workspace import package_prefix

    return package_prefix(package, install_dir) / "share" / package


def load(
    path: str | Path,
    arguments: Mapping[str, object] | None = None,
    *,
    find_share: Callable[[str], Path] = share_directory,
    environ: Mapping[str, str] | None = None,
) -> tuple[list[NodeSpec], dict[str, str]]:
    """The nodes a launch file starts with ``arguments`` (``name:=value`` of ``ros2
    launch``), and the environment its ``<set_env>`` sets.

    Raises :class:`LaunchFileError` for an unknown element, attribute, substitution or
    argument, a missing required one, or a condition that is not true/false.
    """
    reader = _Reader(find_share, dict(os.environ if environ is None else environ))
    given = {k: _text(v) for k, v in (arguments or {}).items()}
    reader.file(Path(path), given, top=True)
    return reader.nodes, reader.set_env


def _text(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


class _Reader:
    def __init__(self, find_share: Callable[[str], Path], environ: dict[str, str]) -> None:
        self.find_share = find_share
        self.environ = environ
        self.nodes: list[NodeSpec] = []
        self.set_env: dict[str, str] = {}
        self.stack: list[Path] = []

    # ------------------------------------------------------------------ files
    def file(self, path: Path, given: dict[str, str], *, top: bool = False) -> None:
        if path in self.stack:
            raise LaunchFileError(f"{path}: expected no include cycle, got {self.stack}")
        if not path.is_file():
            where = f" (included from {self.stack[-1]})" if self.stack else ""
            raise LaunchFileError(f"{path}: expected a launch file, found none{where}")
        try:
            root = ET.parse(path).getroot()
        except ET.ParseError as exc:
            raise LaunchFileError(f"{path}: expected well-formed XML, got {exc}") from None
        if root.tag != "launch":
            raise LaunchFileError(f"{path}: expected the root element <launch>, got <{root.tag}>")
        self._check(path, root, "launch")
        self.stack.append(path)
        scope: dict[str, str] = {}
        declared = {a.get("name") for a in root if a.tag == "arg"}
        unknown = sorted(set(given) - declared)
        if unknown:
            raise LaunchFileError(
                f"{path}: expected arguments among {sorted(n for n in declared if n)}, got "
                f"{unknown}"
            )
        self.actions(path, root, scope, given)
        self.stack.pop()

    def actions(
        self, path: Path, parent: ET.Element, scope: dict[str, str], given: dict[str, str]
    ) -> None:
        for el in parent:
            kind = el.tag
            self._check(path, el, kind)
            if kind == "arg":
                name = el.attrib["name"]
                if name in given:
                    scope[name] = given[name]
                elif "default" in el.attrib:
                    scope[name] = self.subst(path, el.attrib["default"], scope)
                else:
                    raise LaunchFileError(
                        f"{path}: launch argument {name!r}: expected a value ({name}:=...), "
                        "got none and the file gives no default"
                    )
                continue
            if not self.condition(path, el, scope):
                continue
            if kind == "let":
                scope[el.attrib["name"]] = self.subst(path, el.attrib["value"], scope)
            elif kind == "set_env":
                self.set_env[el.attrib["name"]] = self.subst(path, el.attrib["value"], scope)
            elif kind == "group":
                scoped = self.subst(path, el.get("scoped", "true"), scope).lower()
                if scoped not in ("true", "false"):
                    raise LaunchFileError(f"{path}: <group scoped>: expected true or false")
                self.actions(path, el, dict(scope) if scoped == "true" else scope, given)
            elif kind == "include":
                for child in el:
                    self._check(path, child, "include/arg")
                args = {c.attrib["name"]: self.subst(path, c.attrib["value"], scope) for c in el}
                target = Path(self.subst(path, el.attrib["file"], scope))
                if not target.is_absolute():
                    target = path.parent / target
                self.file(target, args)
            elif kind == "node":
                self.nodes.append(self.node(path, el, scope))

    def node(self, path: Path, el: ET.Element, scope: dict[str, str]) -> NodeSpec:
        a = {k: self.subst(path, v, scope) for k, v in el.attrib.items()}
        spec = NodeSpec(
            package=a["pkg"],
            executable=a["exec"],
            name=a.get("name"),
            namespace=a.get("namespace"),
            args=a.get("args", "").split(),
            source=str(path),
            on_exit=a.get("on_exit"),
        )
        if spec.on_exit not in (None, "shutdown"):
            raise LaunchFileError(
                f"{path}: <node on_exit>: expected 'shutdown' (upstream launch takes no other "
                f"action), got {spec.on_exit!r}"
            )
        for child in el:
            self._check(path, child, child.tag)
            c = {k: self.subst(path, v, scope) for k, v in child.attrib.items()}
            if child.tag == "param":
                if ("from" in c) == ("name" in c):
                    raise LaunchFileError(
                        f"{path}: <param>: expected either name (with value) or from, got "
                        f"{sorted(c)}"
                    )
                if "from" in c:
                    if set(c) != {"from"}:
                        raise LaunchFileError(f"{path}: <param from>: expected from alone")
                    spec.params_files.append(c["from"])
                    continue
                if "value" not in c:
                    raise LaunchFileError(f"{path}: <param name={c['name']!r}>: expected value")
                kind = c.get("type")
                if kind is not None and kind not in PARAM_TYPES:
                    raise LaunchFileError(
                        f"{path}: <param name={c['name']!r}>: expected type in {PARAM_TYPES}, "
                        f"got {kind!r}"
                    )
                text = c["value"]
                if kind == "str":
                    from rpgpe_learner.ros.workspace import format_param_value

                    text = format_param_value(text)
                spec.params.append((c["name"], text))
            elif child.tag == "remap":
                spec.remaps[c["from"]] = c["to"]
            elif child.tag == "env":
                spec.env[c["name"]] = c["value"]
        return spec

    # ------------------------------------------------------------------ helpers
    def _check(self, path: Path, el: ET.Element, kind: str) -> None:
        tag = kind.split("/")[-1]
        if el.tag != tag or kind not in ATTRIBUTES:
            raise LaunchFileError(f"{path}: unexpected element <{el.tag}>")
        extra = sorted(set(el.attrib) - ATTRIBUTES[kind])
        if extra:
            raise LaunchFileError(
                f"{path}: <{el.tag}>: expected attributes among {sorted(ATTRIBUTES[kind])}, "
                f"got {extra}"
            )
        missing = [k for k in _REQUIRED.get(kind, ()) if k not in el.attrib]
        if missing:
            raise LaunchFileError(f"{path}: <{el.tag}>: expected the attributes {missing}")
        allowed = _CHILDREN.get(kind, frozenset())
        for child in el:
            if child.tag not in allowed:
                raise LaunchFileError(
                    f"{path}: <{el.tag}>: expected children among {sorted(allowed)}, got "
                    f"<{child.tag}>"
                )

    def condition(self, path: Path, el: ET.Element, scope: dict[str, str]) -> bool:
        result = True
        for key, want in (("if", True), ("unless", False)):
            if key in el.attrib:
                value = self.subst(path, el.attrib[key], scope).strip().lower()
                if value not in ("true", "1", "false", "0"):
                    raise LaunchFileError(
                        f"{path}: <{el.tag} {key}>: expected true, false, 1 or 0, got {value!r}"
                    )
                result = result and ((value in ("true", "1")) == want)
        return result

    def subst(self, path: Path, text: str, scope: dict[str, str]) -> str:
        def one(m: re.Match[str]) -> str:
            parts = m.group(1).split()
            if not parts:
                raise LaunchFileError(f"{path}: empty substitution in {text!r}")
            kind, rest = parts[0], parts[1:]
            if kind == "var" and len(rest) == 1:
                if rest[0] not in scope:
                    raise LaunchFileError(
                        f"{path}: $(var {rest[0]}): expected a declared argument or let, got "
                        f"none (known: {sorted(scope)})"
                    )
                return scope[rest[0]]
            if kind == "env" and len(rest) in (1, 2):
                if rest[0] in self.environ:
                    return self.environ[rest[0]]
                if len(rest) == 2:
                    return rest[1]
                raise LaunchFileError(f"{path}: $(env {rest[0]}): not set and no default")
            if kind == "find-pkg-share" and len(rest) == 1:
                return str(self.find_share(rest[0]))
            raise LaunchFileError(
                f"{path}: expected $(var NAME), $(env NAME [DEFAULT]) or $(find-pkg-share "
                f"PACKAGE), got $({m.group(1)})"
            )

        return _SUBST.sub(one, text)
