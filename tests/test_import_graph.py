"""The library's import graph, read from the source (nothing is imported): no circles, and no layer reaching up.

Function-level imports count too: they hide a circle from Python's import machinery, not from a reader.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

from lego_min.paths import REPO_ROOT

PACKAGE = REPO_ROOT / "lego_min"
CORE = ("lego_min.toys", "lego_min.sim", "lego_min.vision", "lego_min.policy", "lego_min.deploy", "lego_min.export")
# (lower layer, what it must never import)
NEVER = [
    ("lego_min.toys", ("lego_min.sim", "lego_min.vision", "lego_min.policy", "lego_min.deploy")),
    ("lego_min.sim", ("lego_min.vision", "lego_min.policy", "lego_min.deploy")),
    ("lego_min.vision", ("lego_min.policy", "lego_min.deploy")),
    ("lego_min.policy", ("lego_min.deploy",)),
    *[(core, ("lego_min.experiments", "lego_min.studies", "lego_min.pipeline", "lego_min.course")) for core in CORE],
]


def module_names() -> dict[str, Path]:
    names = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(REPO_ROOT).with_suffix("").parts
        names[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return names


def import_graph(modules: dict[str, Path]) -> dict[str, set[str]]:
    """module -> the lego_min modules it imports anywhere in its source (`from a import b` counts a.b or a)."""

    def known(name: str) -> str:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name

    graph: dict[str, set[str]] = defaultdict(set)
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(parts + ([base] if base else []))
                targets = [f"{base}.{alias.name}" for alias in node.names]
            else:
                continue
            for target in targets:
                resolved = known(target)
                if resolved.startswith("lego_min") and resolved != name:
                    graph[name].add(resolved)
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for other in graph.get(node, ()):
            if other not in index:
                visit(other)
                low[node] = min(low[node], low[other])
            elif other in on_stack:
                low[node] = min(low[node], index[other])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in list(graph):
        if node not in index:
            visit(node)
    return found


def test_the_circle_finder_finds_a_circle():
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert circles({"a": {"b"}, "b": set()}) == []


def test_the_library_has_no_import_circle():
    graph = import_graph(module_names())
    assert len(graph) > 50  # the graph was read (the package has ~100 modules)
    assert circles(graph) == []


def test_no_layer_imports_a_higher_one():
    graph = import_graph(module_names())
    reaching_up = [(module, imported) for module, imports in graph.items() for imported in imports
                   for lower, forbidden in NEVER
                   if (module == lower or module.startswith(lower + ".")) and imported.startswith(forbidden)]
    assert reaching_up == []
