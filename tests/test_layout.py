"""The layout: no import cycle anywhere in the package (imports inside functions included), the
rooms import only the rooms below them, and no folder of the package grows past a dozen modules.

The import graph is read from the source with :mod:`ast`, not by importing: every ``import`` and
``from ... import`` statement of every module, at module level or inside a function or class,
except those under ``if TYPE_CHECKING:`` (never executed). ``from pkg import name`` is an edge
to the submodule ``pkg.name`` when that is a module, else to ``pkg`` itself.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
import tomllib

REPO = Path(__file__).resolve().parents[1]


def _package_dirs() -> dict[str, Path]:
    """Package name -> folder, from pyproject's ``package-dir`` (the rooms are mapped)."""
    cfg = tomllib.loads((REPO / "pyproject.toml").read_text())
    mapping = cfg["tool"]["setuptools"]["package-dir"]
    return {name: REPO / folder for name, folder in mapping.items()}


def _modules() -> dict[str, Path]:
    """Every module of the package: dotted name -> file (``__init__.py`` for a package)."""
    mods: dict[str, Path] = {}
    dirs = _package_dirs()
    for pkg, folder in dirs.items():
        for path in folder.rglob("*.py"):
            rel = path.relative_to(folder).with_suffix("").parts
            # a file below a folder that is itself mapped belongs to that package
            name = ".".join((pkg, *rel))
            if rel[-1] == "__init__":
                name = ".".join((pkg, *rel[:-1]))
            owner = max((p for p, f in dirs.items() if path.is_relative_to(f)),
                        key=lambda p: len(str(dirs[p])))
            if owner == pkg:
                mods[name] = path
    return mods


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")


def _imports(tree: ast.AST) -> list[ast.Import | ast.ImportFrom]:
    """Every import statement of ``tree``, at any depth, except under ``if TYPE_CHECKING:``."""
    found: list[ast.Import | ast.ImportFrom] = []

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                for sub in child.orelse:
                    visit(sub)
                continue
            if isinstance(child, (ast.Import, ast.ImportFrom)):
                found.append(child)
            visit(child)

    visit(tree)
    return found


def import_graph() -> dict[str, set[str]]:
    """Module -> the package's modules it imports (see the module docstring)."""
    mods = _modules()
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for name, path in mods.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in _imports(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                if node.level:
                    base_parts = package.split(".")
                    base_parts = base_parts[: len(base_parts) - (node.level - 1)]
                    base = ".".join(base_parts + ([node.module] if node.module else []))
                else:
                    base = node.module or ""
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base
                           for a in node.names]
            for t in targets:
                # `import a.b.c` also runs a and a.b, but those are packages above: only the
                # named module is an edge
                if t in mods and t != name:
                    graph[name].add(t)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def strong(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    return out


def test_the_graph_sees_imports_inside_functions() -> None:
    """The walk is not blind to the imports a cycle would hide in: the CLI's subcommands import
    the library inside their functions, and those edges are in the graph."""
    g = import_graph()
    assert "hyperno.cli._common" in g["hyperno.cli._kernel"]
    # `from hyperno.verify import kernel_pde_residual` sits inside _cmd_kernel
    assert "hyperno.verify" in g["hyperno.cli._kernel"]
    assert len(g) > 60


def test_a_planted_cycle_is_found() -> None:
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycles(g) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle() -> None:
    cycles = _cycles(import_graph())
    assert cycles == [], "import cycles: " + "; ".join(" <-> ".join(c) for c in cycles)


# what each room may import from the package (DESIGN.md): the rooms below it, and the ground
# floor of the front door (the error types, the lazy-name helper and the output lock, which
# import nothing above them); learn also the front door's own names (``from hyperno import
# simulate``: resolved lazily, so no room is imported by it)
GROUND = ("hyperno._validation", "hyperno._lazy", "hyperno._filelock")
FRONT_DOOR = "hyperno"
ALLOWED = {
    "hyperno.symbolic": ("hyperno.symbolic", *GROUND),
    "hyperno.discretize": ("hyperno.symbolic", "hyperno.discretize", *GROUND),
    "hyperno.learn": ("hyperno.symbolic", "hyperno.discretize", "hyperno.learn",
                      "hyperno._scenarios", "hyperno._executor", *GROUND),
}


@pytest.mark.parametrize("room", sorted(ALLOWED))
def test_rooms_import_only_the_rooms_below(room: str) -> None:
    g = import_graph()
    bad = sorted((m, t) for m, ts in g.items() if m == room or m.startswith(room + ".")
                 for t in ts if not any(t == a or t.startswith(a + ".") for a in ALLOWED[room])
                 and not (room == "hyperno.learn" and t == FRONT_DOOR))
    assert bad == [], f"{room} imports outside its rooms: {bad}"


def test_no_folder_of_the_package_holds_more_than_a_dozen_modules() -> None:
    counts: dict[Path, int] = {}
    for path in _modules().values():
        if path.name != "__init__.py":
            counts[path.parent] = counts.get(path.parent, 0) + 1
    big = {str(p.relative_to(REPO)): n for p, n in counts.items() if n > 12}
    assert big == {}, big
