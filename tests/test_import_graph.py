"""No import cycle between the project's modules (envsim, actors, learner, evaluation, runtime).

Every ``import`` statement counts, at module level or inside a function or an ``if`` (a
function-local import only postpones a circle to the first call). The nodes are modules
(``pkg`` stands for ``pkg/__init__.py``); the edges:

- ``import a.b.c`` -> ``a.b.c``; ``from a.b import c`` -> ``a.b.c`` when ``c`` is a submodule
  (a file or a package), else -> ``a.b``; relative imports resolve against the importer's
  package;
- the parent packages Python initialises on the way (``a`` and ``a.b`` for ``import a.b.c``)
  are not edges: a package being initialised is already in ``sys.modules``, so a submodule
  that imports a sibling through the package's name never re-enters the package's
  ``__init__``. A circle through a package needs an edge to the package itself (``import a``,
  ``from a import name`` where ``name`` is no submodule): ``a/__init__`` importing ``a.b``
  while ``a.b`` imports a name of ``a`` is one (``a.b`` would see a half-made ``a``);
- a module importing itself (``from a.b import main`` inside ``a/b.py``) is a circle of one;
- imports outside the project (the standard library, numpy, torch) are not nodes.

An import that names a project package but no module of it fails the test too: after a move,
a stale path is found here and not at the first call of a function-local import.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("envsim", "actors", "learner", "evaluation", "runtime")


def project_modules(root: Path, packages: tuple[str, ...]) -> dict[str, Path]:
    """``{"pkg.sub": path}`` of every ``.py`` file under the named top-level packages."""
    mods: dict[str, Path] = {}
    for pkg in packages:
        for path in sorted((root / pkg).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            mods[".".join(parts)] = path
    return mods


def _resolve(name: str, mods: dict[str, Path]) -> str | None:
    """The longest prefix of the dotted ``name`` that is a project module."""
    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        if ".".join(parts[:i]) in mods:
            return ".".join(parts[:i])
    return None


def import_graph(root: Path, packages: tuple[str, ...] = PACKAGES
                 ) -> tuple[dict[str, set[str]], list[str]]:
    """``(graph, stale)``: each project module's set of imported project modules (the rules
    of the module docstring), and the imports that name a project package but no module."""
    mods = project_modules(root, packages)
    graph: dict[str, set[str]] = {m: set() for m in mods}
    stale: list[str] = []

    def edge(src: str, target: str, where: str) -> None:
        hit = _resolve(target, mods)
        if hit is None or hit != target:
            stale.append(f"{where}: {target}")
        if hit is not None:
            graph[src].add(hit)

    for mod, path in mods.items():
        is_pkg = path.name == "__init__.py"
        tree = ast.parse(path.read_text(), str(path))
        for node in ast.walk(tree):
            where = f"{path.relative_to(root)}:{getattr(node, 'lineno', 0)}"
            if isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name.split(".")[0] in packages:
                        edge(mod, alias.name, where)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    here = mod.split(".") if is_pkg else mod.split(".")[:-1]
                    base = here[:len(here) - node.level + 1]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                if target.split(".")[0] not in packages:
                    continue
                plain = False  # a name that is no submodule: the edge goes to `target`
                for alias in node.names:
                    sub = f"{target}.{alias.name}"
                    if sub in mods:
                        graph[mod].add(sub)
                    else:
                        plain = True
                if plain:
                    edge(mod, target, where)
    return graph, stale


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The modules of each circle: every strongly connected component with a cycle, sorted
    (Tarjan's algorithm, iterative), a module that imports itself included."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    comps: list[list[str]] = []
    counter = 0
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1 or v in graph[v]:
                    comps.append(sorted(comp))
    return sorted(comps)


def a_cycle(graph: dict[str, set[str]], comp: list[str]) -> list[str]:
    """A shortest import path from the first module of a circle back to it (breadth first);
    in a circle of several modules, one through another module."""
    start = comp[0]
    prev: dict[str, str] = {}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph[v] & set(comp)):
                if w == start and (v != start or len(comp) == 1):
                    path = [v]
                    while path[-1] != start:
                        path.append(prev[path[-1]])
                    return [start, *reversed(path[:-1]), start] if v != start else [start, start]
                if w not in prev:
                    prev[w] = v
                    nxt.append(w)
        frontier = nxt
    raise AssertionError(f"no cycle through {start} in {sorted(comp)}")


def write_tree(root: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return root


# --------------------------------------------------------------------------- the project


def test_the_graph_covers_the_project():
    graph, _ = import_graph(ROOT)
    assert {"envsim", "actors.worker", "learner.trainer", "evaluation.core", "evaluation.suite",
            "runtime.policy"} <= set(graph)
    assert "evaluation.core" in graph["evaluation.suite"]
    assert "evaluation.core" in graph["evaluation.closed_loop"]
    assert "runtime" in graph["evaluation.closed_loop"]  # a function-local `import runtime`


def test_no_import_cycle_in_the_project():
    graph, _ = import_graph(ROOT)
    found = circles(graph)
    assert not found, "import circles:\n" + "\n".join(
        f"{', '.join(c)}: {' -> '.join(a_cycle(graph, c))}" for c in found)


def test_every_project_import_names_a_module():
    _, stale = import_graph(ROOT)
    assert not stale, "imports of project modules that do not exist:\n" + "\n".join(stale)


# --------------------------------------------------------------------------- the rules


def test_a_circle_hidden_in_function_local_imports_is_found(tmp_path):
    """The shape evaluation had inside learner/: the suite imports the evaluator at module
    level, the evaluator imports the suite and the runtime loop inside functions, the runtime
    loop imports the evaluator inside a function, and a ``__main__`` block imports itself."""
    write_tree(tmp_path, {
        "pkg/__init__.py": "",
        "pkg/evaluate.py": "import numpy\n"
                           "def main():\n    from pkg.suite import run_suite\n"
                           "def resolve():\n    from pkg.runtime_eval import load\n"
                           "if __name__ == '__main__':\n    from pkg.evaluate import main\n",
        "pkg/suite.py": "from pkg.evaluate import main\n",
        "pkg/runtime_eval.py": "def load():\n    from pkg import evaluate as E\n",
    })
    graph, stale = import_graph(tmp_path, ("pkg",))
    assert not stale
    assert graph["pkg.runtime_eval"] == {"pkg.evaluate"}  # `from pkg import <submodule>`
    assert circles(graph) == [["pkg.evaluate", "pkg.runtime_eval", "pkg.suite"]]
    assert a_cycle(graph, circles(graph)[0]) == ["pkg.evaluate", "pkg.runtime_eval",
                                                 "pkg.evaluate"]


def test_a_self_import_is_a_circle_of_one(tmp_path):
    write_tree(tmp_path, {"pkg/__init__.py": "",
                          "pkg/cli.py": "if __name__ == '__main__':\n"
                                        "    from pkg.cli import main\n"})
    graph, _ = import_graph(tmp_path, ("pkg",))
    assert circles(graph) == [["pkg.cli"]]
    assert a_cycle(graph, ["pkg.cli"]) == ["pkg.cli", "pkg.cli"]


def test_a_sibling_through_the_package_name_is_no_circle(tmp_path):
    """``pkg/__init__`` re-exports ``pkg.b``; ``pkg.c`` imports ``pkg.b`` (Python initialises
    ``pkg`` first, which is fine): no circle, and ``pkg.b`` importing ``pkg.c`` neither."""
    write_tree(tmp_path, {"pkg/__init__.py": "from pkg.b import f\n",
                          "pkg/b.py": "def f():\n    from pkg.c import g\n",
                          "pkg/c.py": "import pkg.d\nfrom pkg import d\n",
                          "pkg/d.py": "from . import e\nfrom .e import h\n",
                          "pkg/e.py": "h = 1\n"})
    graph, stale = import_graph(tmp_path, ("pkg",))
    assert not stale
    assert graph == {"pkg": {"pkg.b"}, "pkg.b": {"pkg.c"}, "pkg.c": {"pkg.d"},
                     "pkg.d": {"pkg.e"}, "pkg.e": set()}
    assert circles(graph) == []


def test_a_name_of_the_package_that_re_exports_the_importer_is_a_circle(tmp_path):
    write_tree(tmp_path, {"pkg/__init__.py": "from pkg.b import f\nVERSION = 1\n",
                          "pkg/b.py": "from pkg import VERSION\n"})
    graph, _ = import_graph(tmp_path, ("pkg",))
    assert circles(graph) == [["pkg", "pkg.b"]]
    assert a_cycle(graph, ["pkg", "pkg.b"]) == ["pkg", "pkg.b", "pkg"]


def test_relative_imports_and_stale_paths(tmp_path):
    write_tree(tmp_path, {"pkg/__init__.py": "",
                          "pkg/sub/__init__.py": "from .. import a\n",
                          "pkg/sub/x.py": "from ..a import f\nfrom . import y\n",
                          "pkg/sub/y.py": "",
                          "pkg/a.py": "def f():\n    from pkg.gone import g\n"})
    graph, stale = import_graph(tmp_path, ("pkg",))
    assert graph["pkg.sub"] == {"pkg.a"}
    assert graph["pkg.sub.x"] == {"pkg.a", "pkg.sub.y"}
    assert stale == ["pkg/a.py:2: pkg.gone"]


@pytest.mark.parametrize("edges,want", [
    ({"a": {"b"}, "b": {"c"}, "c": set()}, []),
    ({"a": {"b", "c"}, "b": {"c"}, "c": set()}, []),
    ({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}, [["a", "b", "c"]]),
    ({"a": {"b"}, "b": {"a"}, "c": {"d"}, "d": {"c", "e"}, "e": {"e"}},
     [["a", "b"], ["c", "d"], ["e"]]),
])
def test_circles(edges, want):
    assert circles(edges) == want
    for comp in want:
        cyc = a_cycle(edges, comp)
        assert cyc[0] == cyc[-1] == comp[0]
        assert all(b in edges[a] for a, b in zip(cyc, cyc[1:], strict=False))
