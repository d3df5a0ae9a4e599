"""The project's modules import each other one way: no cycle, not even through a function body.

A function-local import can hide a cycle that a top-level one would break at start-up; this walks
the `ast` of every module of the project's packages, collects every import (top level and inside
functions, relative ones resolved), and looks for a cycle in the graph of project modules.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# package name -> the folder that holds it
PACKAGES = {
    "slotvla": ROOT / "slotvla",
    "slotvla_server": ROOT / "server" / "slotvla_server",
    "slotvla_client": ROOT / "client" / "slotvla_client",
    "slotvla_eval": ROOT / "eval_harness" / "slotvla_eval",
    "slotvla_bench": ROOT / "slotvla_bench",
}
GENERATED = {"slotvla_client._proto"}


def project_modules() -> dict[str, Path]:
    """Every module of the project's packages, by dotted name (a package is its `__init__`)."""
    modules: dict[str, Path] = {}
    for package, folder in PACKAGES.items():
        if not folder.is_dir():
            continue
        for path in sorted(folder.rglob("*.py")):
            parts = [package, *path.relative_to(folder).with_suffix("").parts]
            if parts[-1] == "__init__":
                parts = parts[:-1]
            name = ".".join(parts)
            if not any(name == g or name.startswith(g + ".") for g in GENERATED):
                modules[name] = path
    return modules


def imports_of(name: str, path: Path) -> set[tuple[str, str | None]]:
    """(module, name) for every `from module import name`, (module, None) for every `import module`,
    anywhere in the module's body, function bodies included; relative modules made absolute."""
    is_package = path.name == "__init__.py"
    found: set[tuple[str, str | None]] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found.update((alias.name, None) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            module = node.module or ""
            if node.level:
                # a relative import counts from the module's package (a package counts from itself)
                base = name.split(".")
                base = base[: len(base) - node.level + (1 if is_package else 0)]
                module = ".".join(base + ([node.module] if node.module else []))
            found.update((module, alias.name) for alias in node.names)
    return found


def import_graph() -> dict[str, set[str]]:
    """Module -> the project modules that importing it runs.

    `import a.b.c` runs a, a.b and a.b.c; `from a.b import c` runs a.b.c when c is a module, else a.b
    (and a). The packages above the importing module are left out, Python ran them first, unless
    the module asks one of them for a name (`from a import Thing`).
    """
    modules = project_modules()
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        ancestors = {".".join(name.split(".")[:i]) for i in range(1, name.count(".") + 1)}
        edges: set[str] = set()
        for module, imported in imports_of(name, path):
            target = f"{module}.{imported}" if f"{module}.{imported}" in modules else module
            if target in modules:
                edges.add(target)
            parts = target.split(".")
            prefixes = {".".join(parts[:i]) for i in range(1, len(parts))}
            edges.update(p for p in prefixes if p in modules and p not in ancestors)
        edges.discard(name)
        graph[name] = edges
    return graph


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle `a -> b -> ... -> a` for each group of modules that import each other."""
    cycles: list[list[str]] = []
    done: set[str] = set()

    def path_back(start: str) -> list[str] | None:
        # breadth-first from start along import edges until an edge leads back to start
        previous: dict[str, str] = {}
        frontier = [start]
        while frontier:
            following = []
            for node in frontier:
                for nxt in sorted(graph.get(node, ())):
                    if nxt == start:
                        path = [node]
                        while path[-1] != start:
                            path.append(previous[path[-1]])
                        return [start, *reversed(path[:-1]), start]
                    if nxt not in previous and nxt != start:
                        previous[nxt] = node
                        following.append(nxt)
            frontier = following
        return None

    for node in sorted(graph):
        if node in done:
            continue
        cycle = path_back(node)
        if cycle:
            cycles.append(cycle)
            done.update(cycle)
    return cycles


def test_the_walk_sees_every_package_and_function_local_imports():
    graph = import_graph()
    assert {"slotvla.policy", "slotvla_server.service", "slotvla_client.client", "slotvla_eval.runner"} <= set(graph)
    assert not any(name.startswith("slotvla_client._proto") for name in graph)
    # slotvla_eval.runner imports the client only inside a function: the walk must still see it
    assert "slotvla_client" in graph["slotvla_eval.runner"]


def test_a_cycle_through_a_package_init_is_found_and_loading_a_package_is_not_one():
    graph = {"p": {"p.a"}, "p.a": {"p.b"}, "p.b": {"p.c"}, "p.c": {"p.a"}}
    assert find_cycles(graph) == [["p.a", "p.b", "p.c", "p.a"]]
    # p/__init__ runs p.a, and p.a asks p/__init__ for a name: a cycle
    assert find_cycles({"p": {"p.a"}, "p.a": {"p"}}) == [["p", "p.a", "p"]]
    assert find_cycles({"p": {"p.a"}, "p.a": {"p.b"}, "p.b": set()}) == []


def test_no_module_imports_one_that_imports_it_back():
    cycles = find_cycles(import_graph())
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(cycle) for cycle in cycles)
