"""The package's shape, read from its source with ``ast``: ``errors`` is a leaf, the module-level
imports form no cycle, and modules stay small unless one subject needs the length."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = "motionnet_pl"
ROOT = Path(__file__).resolve().parents[1] / "src" / PACKAGE
MAX_LINES = 400
# Modules over MAX_LINES, each with the one subject that needs the length.
LONG_MODULES = {
    "motionnet_pl.config.schema": "the schemas of every config group and their one checker",
    "motionnet_pl.data.cache": "one clip file: its layout, atomic write and validated read",
    "motionnet_pl.data.nuscenes": "the nuScenes-format reader: tables, tokens, their checks",
    "motionnet_pl.data.synth.world": "the simulation of one synthetic scene",
    "motionnet_pl.data.synth.writer": "a simulated scene as the 13 nuScenes tables and sweeps",
    "motionnet_pl.losses.consistency": "the three consistency terms on one segment reduction",
}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in sorted(ROOT.rglob("*.py"))}


def imported(name: str, module_level: bool) -> set[str]:
    """The package's modules that ``name`` needs: all its imports (in functions too), or only
    those run at import time (module body, ``if``/``try`` blocks; not in a def or class).

    ``import a.b.c`` and ``from a.b.c import f`` need ``a.b.c``, and run ``a/__init__`` and
    ``a/b/__init__`` first: those count, except the importer's own parent packages (already
    started when it runs, as a package's ``__init__`` imports its modules). ``from a import x``
    needs ``a.x`` where that is a module, else ``a`` itself (its ``__init__`` defines ``x``)."""
    path = MODULES[name]
    tree = ast.parse(path.read_text(), str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    nodes: list[ast.AST] = []
    todo: list[ast.AST] = list(tree.body)
    while todo:
        node = todo.pop()
        if module_level and isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            continue
        nodes.append(node)
        todo.extend(ast.iter_child_nodes(node))
    needed: set[str] = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            needed.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: from the package, one level up per extra dot
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            for alias in node.names:
                submodule = f"{source}.{alias.name}"
                needed.add(submodule if submodule in MODULES else source)
    parts = name.split(".")
    own_parents = {".".join(parts[:k]) for k in range(1, len(parts))}
    found = set()
    for target in needed:
        if target not in MODULES:
            continue  # not of the package
        found.add(target)
        steps = target.split(".")
        found.update(".".join(steps[:k]) for k in range(1, len(steps)))
    found -= own_parents - needed
    found.discard(name)
    return found


def find_cycle(graph: dict[str, set[str]]) -> list[str]:
    """One cycle of ``graph`` as ``[a, b, ..., a]``, or [] when there is none."""
    state: dict[str, int] = {}  # 1 on the current path, 2 done
    path: list[str] = []

    def visit(node: str) -> list[str]:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return path[path.index(nxt) :] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        state[node] = 2
        path.pop()
        return []

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return []


def test_errors_is_a_leaf():
    """Every family imports ``errors``; it imports nothing of the package, not even lazily."""
    assert imported("motionnet_pl.errors", module_level=False) == set()
    # The __init__ it runs first installs only the old-path finder, itself a leaf.
    assert imported(PACKAGE, module_level=False) <= {
        "motionnet_pl.utils",
        "motionnet_pl.utils.moved",
    }
    assert imported("motionnet_pl.utils.moved", module_level=False) == set()


def test_the_module_level_imports_form_no_cycle():
    graph = {name: imported(name, module_level=True) for name in MODULES}
    cycle = find_cycle(graph)
    assert not cycle, "import cycle: " + " -> ".join(cycle)


def test_find_cycle_reports_the_modules_of_a_cycle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": set()}
    assert find_cycle(graph) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) == []


def test_imports_inside_functions_and_parents_count(tmp_path, monkeypatch):
    """The graph sees a lazy import, a relative one and the parent package of the importer."""
    source = (
        "from . import blocks\n"
        "def f():\n    from motionnet_pl.data.grid import Grid\n"
        "class C:\n    import motionnet_pl.losses.base\n"
    )
    path = ROOT / "models" / "_probe.py"
    monkeypatch.setitem(MODULES, "motionnet_pl.models._probe", path)
    monkeypatch.setattr(Path, "read_text", lambda self, *a, **k: source)
    everything = {
        "motionnet_pl.models.blocks",
        "motionnet_pl.data",
        "motionnet_pl.data.grid",
        "motionnet_pl.losses",
        "motionnet_pl.losses.base",
    }
    assert imported("motionnet_pl.models._probe", module_level=False) == everything
    assert imported("motionnet_pl.models._probe", module_level=True) == {
        "motionnet_pl.models.blocks"
    }


@pytest.mark.parametrize("name", sorted(MODULES))
def test_a_module_is_short_unless_its_subject_needs_the_length(name):
    lines = len(MODULES[name].read_text().splitlines())
    if name in LONG_MODULES:
        assert lines > MAX_LINES, f"{name}: {lines} lines; drop it from LONG_MODULES"
    else:
        assert lines <= MAX_LINES, f"{name}: {lines} lines > {MAX_LINES}; split it by subject"


def test_the_long_modules_exist():
    assert set(LONG_MODULES) <= set(MODULES)
