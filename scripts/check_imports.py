#!/usr/bin/env python3
"""Fails (exit 1) when the project's modules import each other in a circle, or a module imports
from a layer above its own.

Every import counts: at module level, inside a function (a lazy import is still a dependency that
a reader follows) and under ``if TYPE_CHECKING`` (an annotation is one too). Edges go from a module
to the project modules it names; ``from pkg import name`` counts as importing ``pkg.name`` when that
is a module, else ``pkg``. A registry that finds its entries by file name
(``fem_skin.discover.module_names``) counts as importing every module of its package. A package's
``__init__`` is not an edge from its submodules (Python loads it first, but it depends on nothing
of theirs here).

``LAYERS`` is the architecture, bottom first (the README's Layout section explains it): a module
may import its own layer and those below. Run from the repository root:
``python scripts/check_imports.py``.
"""
from __future__ import annotations

import ast
import sys
from pathlib import Path

PACKAGES = ("fem_skin", "forms", "meshes", "oracles", "studies")

LAYERS = (
    ("forms", "oracles", "fem_skin.discover"),                        # pure UFL, closed forms, registries
    ("fem_skin.trimesh", "fem_skin.fem", "fem_skin.config",           # surface geometry, FEM, input rules,
     "fem_skin.usd"),                                                 #   USD stages (pxr) read and written
    ("meshes",),                                                      # shape generators
    ("fem_skin.solver", "fem_skin.sliding", "fem_skin.muscle", "fem_skin.contact"),   # subsystems
    ("fem_skin.io",),                                                 # files in and out
    ("fem_skin.effects",),                                            # scene keys → subsystems
    ("fem_skin.run",),                                                # scene, frame loop, durability
    ("studies",),                                                     # experiments: demo, bench, studies
    ("fem_skin.cli", "fem_skin.__main__", "fem_skin"),                # the entry point dispatches to both
)


def modules(root: Path) -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = path
    return out


def imports(name: str, path: Path, known: dict) -> set[str]:
    is_pkg = path.name == "__init__.py"
    here = name if is_pkg else name.rpartition(".")[0]
    found = set()
    tree = ast.parse(path.read_text(), str(path))
    for node in ast.walk(tree):
        if isinstance(node, (ast.Assign, ast.AnnAssign)) and _is_registry(node):
            # EFFECTS = {"name": "module", …}: lazily imported modules of this package
            for v in node.value.values:
                target = f"{here}.{v.value}"
                if target in known and target != name:
                    found.add(target)
            continue
        if isinstance(node, ast.Call) and _calls(node, "module_names"):
            found |= {m for m in known if m.rpartition(".")[0] == here and m != name}
            continue
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = here.split(".")[: len(here.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in known:
                t = t.rpartition(".")[0]
            if t and t != name:
                found.add(t)
    return found


def _calls(node: ast.Call, function: str) -> bool:
    f = node.func
    return (isinstance(f, ast.Name) and f.id == function) or (isinstance(f, ast.Attribute) and f.attr == function)


def _is_registry(node) -> bool:
    """An upper-case module-level dict of string → string: a registry of lazily loaded modules."""
    t = node.targets[0] if isinstance(node, ast.Assign) else node.target
    return (isinstance(t, ast.Name) and t.id.isupper() and isinstance(node.value, ast.Dict)
            and node.value.values and all(isinstance(v, ast.Constant) and isinstance(v.value, str)
                                          for v in node.value.values))


def layer(module: str) -> int | None:
    """Index in LAYERS of the longest prefix that names ``module`` (None: not placed)."""
    best, depth = None, -1
    for i, names in enumerate(LAYERS):
        for n in names:
            if (module == n or module.startswith(n + ".")) and n.count(".") > depth:
                best, depth = i, n.count(".")
    return best


def upward(graph: dict[str, set[str]]) -> list[tuple[str, str]]:
    """Imports from a module to one of a higher layer, and modules no layer places."""
    out = []
    for a, targets in sorted(graph.items()):
        la = layer(a)
        if la is None:
            out.append((a, "(no layer)"))
            continue
        out += [(a, b) for b in sorted(targets) if layer(b) is not None and layer(b) > la]
    return out


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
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

    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(max(limit, 10000))      # deep import chains; restored after (a test
    try:                                          # runs this in-process, beside depth checks)
        for v in graph:
            if v not in index:
                visit(v)
    finally:
        sys.setrecursionlimit(limit)
    return out


def main(root=Path(".")) -> int:
    known = modules(Path(root))
    graph = {n: imports(n, p, known) for n, p in known.items()}
    found = cycles(graph)
    for comp in found:
        print("import circle: " + " ↔ ".join(comp))
        for a in comp:
            print(f"  {a} → " + ", ".join(sorted(graph[a] & set(comp))))
    up = upward(graph)
    for a, b in up:
        print(f"import up the layers: {a} → {b}")
    if not found and not up:
        print(f"no import circle and no import up the layers among {len(known)} modules")
    return 1 if found or up else 0


if __name__ == "__main__":
    sys.exit(main())
