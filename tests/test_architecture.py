"""The package map of docs/architecture.md, kept true: rpgpe_learner's subpackages by concern,
dependencies that point one way (no import cycles, no import of a higher layer), modules that
fit in one sitting. Every import counts, also one inside a function."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PKG = SRC / "rpgpe_learner" / "rpgpe_learner"
#: rpgpe_learner's layers, bottom first: a module imports only its own subpackage and lower
#: layers (docs/architecture.md)
LAYERS: tuple[tuple[str, ...], ...] = (
    ("config", "jsonio"),
    ("learning",),
    ("experience",),
    ("runtime",),
    ("ros",),
    ("experiments", "benchmarks", "views"),
    ("commands",),
    ("cli",),
)
MAX_TOP_LEVEL_MODULES = 6
#: "about 700 lines" (issue 21): a module past this has more than one role
MAX_LINES = 720


def _modules(pkg_dir: Path, pkg: str) -> dict[str, Path]:
    out = {}
    for path in pkg_dir.rglob("*.py"):
        parts = path.relative_to(pkg_dir).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join((pkg, *parts))] = path
    return out


def _imports(path: Path, modules: dict[str, Path], pkg: str) -> set[str]:
    """The package's modules ``path`` imports (``from pkg.a import b``: pkg.a.b if that is a
    module, else pkg.a)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module == pkg or node.module.startswith(pkg + "."):
                for alias in node.names:
                    sub = f"{node.module}.{alias.name}"
                    found.add(sub if sub in modules else node.module)
        elif isinstance(node, ast.ImportFrom) and node.level > 0:
            found.add("relative import")  # the package uses absolute imports only
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith(pkg + ".")}
    return found


def import_graph(pkg_dir: Path = PKG, pkg: str = "rpgpe_learner") -> dict[str, set[str]]:
    modules = _modules(pkg_dir, pkg)
    return {m: _imports(p, modules, pkg) - {m} for m, p in modules.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in graph:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def _layer(module: str) -> tuple[int, str]:
    top = module.split(".")[1] if "." in module else ""
    for rank, names in enumerate(LAYERS):
        if top in names:
            return rank, top
    return -1, top  # the package's own __init__


def test_no_import_cycles() -> None:
    found = cycles(import_graph())
    assert not found, f"modules that import each other (directly or round a loop): {found}"


def test_dependencies_point_down_the_layers() -> None:
    wrong = []
    for module, deps in import_graph().items():
        rank, top = _layer(module)
        for dep in deps:
            if dep == "relative import":
                wrong.append(f"{module} uses a relative import")
                continue
            dep_rank, dep_top = _layer(dep)
            if dep_top != top and dep_rank >= rank:
                wrong.append(f"{module} (layer {top}) imports {dep} (layer {dep_top})")
    assert not wrong, "imports against the layers of docs/architecture.md:\n" + "\n".join(wrong)


def test_the_folder_listing_is_the_architecture() -> None:
    top = sorted(p.name for p in PKG.glob("*.py"))
    assert len(top) <= MAX_TOP_LEVEL_MODULES, f"top-level modules: {top}"
    subpackages = {p.parent.name for p in PKG.glob("*/__init__.py")}
    assert subpackages == {
        n for names in LAYERS for n in names if n not in ("config", "jsonio", "cli", "commands")
    }


@pytest.mark.parametrize(
    "package", sorted(p.name for p in SRC.iterdir() if (p / "package.xml").is_file())
)
def test_no_module_is_longer_than_a_sitting(package: str) -> None:
    long = {
        str(p.relative_to(SRC)): n
        for p in (SRC / package).rglob("*.py")
        if (n := len(p.read_text().splitlines())) > MAX_LINES
    }
    assert not long, f"modules over {MAX_LINES} lines (split them by role): {long}"


def test_the_cycle_finder_finds_a_cycle() -> None:
    """The checks above would pass on any graph if the finder saw nothing."""
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(graph) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


DOC = Path(__file__).resolve().parents[1] / "docs" / "architecture.md"


def test_docs_architecture_shows_these_layers_and_every_module() -> None:
    text = DOC.read_text()
    block = text.split("<!-- layers: top first; tests/test_architecture.py reads this block -->")
    assert len(block) == 2, "docs/architecture.md lost its layers block"
    lines = block[1].split("```")[1].strip().splitlines()
    assert tuple(tuple(line.split()) for line in reversed(lines)) == LAYERS
    unnamed = sorted(
        str(p.relative_to(PKG))
        for p in PKG.rglob("*.py")
        if p.name != "__init__.py" and f"`{p.name}`" not in text
    )
    assert not unnamed, f"modules docs/architecture.md does not name: {unnamed}"
