"""Imports inside ocean_bench flow one way: from the CLI down to config and the leaves, with no circles.

The graph: one node per module of ocean_bench (a package is its ``__init__``); an edge A -> B for
every ``import ocean_bench.b`` / ``from ocean_bench.b import y`` in A, at module level or inside a
function (a lazy import is still a dependency), where ``from ocean_bench.x import y`` is the edge
to ``x.y`` when ``y`` is a submodule and to ``x`` otherwise. The parent package that Python runs
first (``ocean_bench.data`` when importing ``ocean_bench.data.tasks``) is not an edge of this graph
(a package's ``__init__`` that lazily imports its submodules would circle with each of them); it is
one of a second graph, what ``import`` runs (module-level imports and their parent packages), which
must be acyclic as well.

The layering, bottom up (an edge may only go to the same layer or below; within a layer the graph
must still be acyclic):

0. leaves: modules that import nothing of ocean_bench but the root package (``OceanBenchError`` and
   the atomic file writes, which import nothing of it): e.g. ``nn`` (the networks, the tanh-Gaussian
   actor included), ``store``, ``locks``, ``buffer``, ``data.tasks`` (names, envs, reference scores), ``data.dataset``.
1. ``config``: imports leaves only (it validates names against ``data.tasks`` and
   ``dynamics.uncertainty``), beside ``record`` and ``numerics`` (which installs the leaf ``openblas``).
2. ``data``, ``envs``, ``evaluate``, ``dynamics``, ``rollout``, ``profiles``, ``maze``: readers, generators,
   models; ``data`` never imports ``agents`` or anything above.
3. ``agents``; 4. ``behaviour_policy`` (trains SAC online to make the built-in behaviour policies), ``numerics_check``,
   ``train``; 5. ``suites``, ``estimate``, ``schedule``, ``report``, ``regress``; 6. ``cli`` (one module per
   command group, and ``cli.common``, which they share).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import ocean_bench

ROOT = Path(ocean_bench.__file__).resolve().parent

#: module-name prefixes per layer above the leaves, bottom up; a prefix covers its submodules
LAYERS = (
    ("ocean_bench.config", "ocean_bench.record", "ocean_bench.numerics"),
    ("ocean_bench.data", "ocean_bench.envs", "ocean_bench.evaluate", "ocean_bench.dynamics", "ocean_bench.rollout",
     "ocean_bench.profiles", "ocean_bench.buffer", "ocean_bench.population", "ocean_bench.maze"),
    ("ocean_bench.agents",),
    ("ocean_bench.behaviour_policy", "ocean_bench.train", "ocean_bench.plugin_check", "ocean_bench.numerics_check"),
    ("ocean_bench.suites", "ocean_bench.estimate", "ocean_bench.schedule", "ocean_bench.report",
     "ocean_bench.regress"),
    ("ocean_bench.cli",),
)


def module_name(path: Path, root: Path) -> str:
    """``<root>/data/tasks.py`` -> ``ocean_bench.data.tasks``; ``<root>/data/__init__.py`` -> ``ocean_bench.data``."""
    parts = [root.name, *path.relative_to(root).with_suffix("").parts]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(tree: ast.Module, lazy: bool):
    """The ``import`` / ``from ... import`` nodes of a module: all of them, or (``lazy=False``) those
    run when the module is imported (not inside a function body)."""
    todo = list(tree.body)
    while todo:
        node = todo.pop()
        if isinstance(node, ast.Import | ast.ImportFrom):
            yield node
        elif lazy or not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
            todo.extend(ast.iter_child_nodes(node))


def import_graph(root: Path, lazy: bool = True, parents: bool = False) -> dict[str, set[str]]:
    """{module: the modules of the package at ``root`` it imports} for every ``.py`` under ``root``.
    ``lazy``: function-level imports count; ``parents``: importing ``a.b.c`` is also an edge to the
    packages ``a.b`` and ``a`` that Python runs first (those that are not the importer's own)."""
    files = {module_name(p, root): p for p in sorted(root.rglob("*.py"))}
    graph: dict[str, set[str]] = {}
    for name, path in files.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        deps: set[str] = set()
        for node in _imports(ast.parse(path.read_text(), filename=str(path)), lazy):
            if isinstance(node, ast.Import):
                deps.update(a.name for a in node.names if a.name.split(".")[0] == root.name)
                continue
            if node.level:  # relative: from .x import y
                parts = package.split(".")
                target = ".".join(parts[: len(parts) - node.level + 1] + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] == root.name:
                deps.update(f"{target}.{a.name}" if f"{target}.{a.name}" in files else target for a in node.names)
        unknown = deps - files.keys()
        assert not unknown, f"{name} imports {sorted(unknown)}, which are not modules of {root.name}"
        if parents:
            own = {".".join(name.split(".")[:i]) for i in range(1, name.count(".") + 2)}
            deps |= {".".join(d.split(".")[:i]) for d in deps for i in range(1, d.count(".") + 1)} - own
        graph[name] = deps - {name}
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as [a, b, ..., a], or None when the graph is acyclic (iterative DFS)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    for start in sorted(graph):
        if state.get(start):
            continue
        path, stack = [start], [iter(sorted(graph[start]))]
        state[start] = 1
        while stack:
            nxt = next(stack[-1], None)
            if nxt is None:
                state[path.pop()] = 2
                stack.pop()
            elif state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            elif not state.get(nxt):
                state[nxt] = 1
                path.append(nxt)
                stack.append(iter(sorted(graph[nxt])))
    return None


def leaves(graph: dict[str, set[str]]) -> set[str]:
    """Modules that import nothing of the package but its (import-free) root."""
    root = next(m for m in graph if "." not in m)
    assert not graph[root], f"{root}/__init__.py must import nothing of {root}, imports {sorted(graph[root])}"
    return {m for m, deps in graph.items() if deps <= {root}}


def layer(name: str, graph: dict[str, set[str]]) -> int:
    """0 for the root and the leaves, else 1 + the index of the first LAYERS entry covering ``name``."""
    if name in leaves(graph):
        return 0
    for i, prefixes in enumerate(LAYERS, start=1):
        if any(name == p or name.startswith(p + ".") for p in prefixes):
            return i
    raise AssertionError(f"{name} is in no layer of tests/test_imports.py::LAYERS; add it where it belongs")


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    return import_graph(ROOT)


def test_graph_sees_lazy_and_from_imports(graph):
    # function-level imports count; `from ocean_bench.data import load_dataset` is the package,
    # `from ocean_bench.report import stats` the submodule
    assert "ocean_bench.train" in graph["ocean_bench.schedule"]  # lazy, inside execute_population()
    assert "ocean_bench.data" in graph["ocean_bench.train"]
    assert "ocean_bench.report.stats" in graph["ocean_bench.report.summary"]


def test_find_cycle_reports_the_circle():
    g = {"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": set()}
    assert find_cycle(g) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycles(graph):
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_no_import_time_cycles():
    """What ``import`` runs: module-level imports and the parent packages' ``__init__``."""
    cycle = find_cycle(import_graph(ROOT, lazy=False, parents=True))
    assert cycle is None, "import-time cycle: " + " -> ".join(cycle)


def test_import_time_graph_sees_parent_packages(tmp_path):
    # pkg.a's __init__ imports pkg.b, which imports pkg.a.c: importing pkg.a.c runs pkg.a first, a
    # circle at import time that the module-to-module edges alone (a -> b -> a.c) do not show
    (tmp_path / "pkg" / "a").mkdir(parents=True)
    (tmp_path / "pkg" / "__init__.py").write_text("")
    (tmp_path / "pkg" / "a" / "__init__.py").write_text("from pkg.b import x\n")
    (tmp_path / "pkg" / "a" / "c.py").write_text("y = 1\n")
    (tmp_path / "pkg" / "b.py").write_text("import os\n\ndef f():\n    import pkg\n\nfrom pkg.a.c import y\n")
    assert find_cycle(import_graph(tmp_path / "pkg")) is None
    assert find_cycle(import_graph(tmp_path / "pkg", lazy=False, parents=True)) == ["pkg.a", "pkg.b", "pkg.a"]
    assert import_graph(tmp_path / "pkg", lazy=False)["pkg.b"] == {"pkg.a.c"}  # f's import is lazy
    assert import_graph(tmp_path / "pkg")["pkg.b"] == {"pkg", "pkg.a.c"}


def test_layers(graph):
    """Every import goes to the same layer or below (see the module docstring)."""
    upward = [f"{a} (layer {layer(a, graph)}) -> {b} (layer {layer(b, graph)})"
              for a in sorted(graph) for b in sorted(graph[a]) if layer(b, graph) > layer(a, graph)]
    assert not upward, "imports that go up a layer:\n" + "\n".join(upward)


def test_config_imports_only_leaves(graph):
    """And ``numerics``, the numeric path, which imports only leaves (its products: ``openblas``)."""
    above = sorted(graph["ocean_bench.config"] - leaves(graph) - {"ocean_bench.numerics"})
    assert not above, f"ocean_bench.config imports non-leaf modules {above}"
    above = sorted(graph["ocean_bench.numerics"] - leaves(graph))
    assert not above, f"ocean_bench.numerics imports non-leaf modules {above}"


def test_store_tasks_and_nn_are_leaves(graph):
    # store: Parquet I/O only; data.tasks: names, envs, reference scores; nn: the networks
    assert {"ocean_bench.store", "ocean_bench.data.tasks", "ocean_bench.nn"} <= leaves(graph)


def test_data_does_not_import_agents_or_above(graph):
    banned = ("ocean_bench.agents", "ocean_bench.train", "ocean_bench.behaviour_policy", "ocean_bench.cli")
    data = [m for m in graph if m == "ocean_bench.data" or m.startswith("ocean_bench.data.")]
    bad = sorted(f"{a} -> {b}" for a in data for b in graph[a] if any(b == p or b.startswith(p + ".") for p in banned))
    assert not bad, f"ocean_bench.data imports above its layer: {bad}"
