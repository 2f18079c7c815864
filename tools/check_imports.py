"""Check that the layers point one way and that no modules import each other.

    python tools/check_imports.py        # exit 1 and one line per problem, else "ok"

Layers, bottom to top: ``abc_memory`` (memory building and the store) ->
``runtime`` (query, correspondence, grasp, API) -> ``flows`` (Prefect) ->
``robo_abc`` (the command line and the demo). A module may import its own
layer and the ones below it, never one above. Every import counts, including
the lazy ones inside functions (they are how cycles hide), and any cycle
between modules is reported with its path.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

LAYERS = ["abc_memory", "runtime", "flows", "robo_abc"]
ROOT = Path(__file__).resolve().parents[1]


def modules(root: Path = ROOT) -> dict[str, Path]:
    """Every module of the four packages by dotted name (a package is its ``__init__``)."""
    out = {}
    for pkg in LAYERS:
        for path in sorted((root / pkg).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def imports_of(name: str, path: Path, known: dict[str, Path]) -> list[tuple[str, int]]:
    """The project modules ``name`` imports, with line numbers (relative imports resolved)."""
    is_pkg = path.name == "__init__.py"
    base = name.split(".") if is_pkg else name.split(".")[:-1]
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                prefix = base[: len(base) - node.level + 1]
                mod = ".".join(prefix + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            # `from pkg import sub` imports the submodule when there is one
            targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in known else mod for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in known:  # `import a.b.c` of a name inside a module
                t = t.rpartition(".")[0]
            if t and t != name:
                found.append((t, node.lineno))
    return found


def layer(name: str) -> int:
    return LAYERS.index(name.split(".")[0])


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan), each as a cycle path."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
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

    sys.setrecursionlimit(10000)
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def problems(root: Path = ROOT) -> list[str]:
    known = modules(root)
    graph: dict[str, set[str]] = {m: set() for m in known}
    out = []
    for name, path in known.items():
        for target, line in imports_of(name, path, known):
            graph[name].add(target)
            if layer(target) > layer(name):
                out.append(f"{path.relative_to(root)}:{line}: {name} imports {target}, a layer above it "
                           f"({' -> '.join(LAYERS)})")
    for comp in cycles(graph):
        out.append("import cycle: " + " <-> ".join(comp))
    return out


def main() -> int:
    found = problems()
    for line in found:
        print(line)
    if not found:
        print(f"ok: {len(modules())} modules, layers {' -> '.join(LAYERS)}, no cycles")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
