"""The package's import graph from its source (ast): layers, cycles, upward imports, private names.

    python tools/import_graph.py [--package shallowsim] [--dot]

A module's layer is 0 when it imports no other module of the package, else one more than the
highest layer it imports (cycles are reported and broken). An import is *upward* when a module
imports one of a higher layer than itself, which only happens inside a cycle. Imports inside
functions are counted like the others and listed apart; `from x import _name` across modules
is listed as a private-name use. tests/test_architecture.py asserts the rules on this graph.
"""
from __future__ import annotations

import argparse
import ast
import sys
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class Module:
    name: str
    path: Path
    imports: dict = field(default_factory=dict)       # imported module -> True when at module level
    private: list = field(default_factory=list)        # (imported module, private name)
    local_imports: list = field(default_factory=list)  # (line, imported module) inside functions


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _resolve(current: str, is_package: bool, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = current.split(".")
    if not is_package:
        base = base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def read_package(root: Path) -> dict[str, Module]:
    package = root.name
    modules = {}
    for path in sorted(root.rglob("*.py")):
        modules[module_name(path, root)] = Module(module_name(path, root), path)
    for mod in modules.values():
        tree = ast.parse(mod.path.read_text())
        is_package = mod.path.name == "__init__.py"
        parents = {}
        for node in ast.walk(tree):
            for child in ast.iter_child_nodes(node):
                parents[child] = node

        def in_function(node):
            while node in parents:
                node = parents[node]
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    return True
            return False

        for node in ast.walk(tree):
            targets = []
            if isinstance(node, ast.Import):
                targets = [(a.name, None) for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = _resolve(mod.name, is_package, node)
                for alias in node.names:
                    sub = f"{base}.{alias.name}"
                    targets.append((sub, None) if sub in modules else (base, alias.name))
            for target, name in targets:
                if not (target == package or target.startswith(package + ".")):
                    continue
                while target not in modules and "." in target:
                    target = target.rsplit(".", 1)[0]
                if target == mod.name:
                    continue
                local = in_function(node)
                mod.imports[target] = mod.imports.get(target, False) or not local
                if local:
                    mod.local_imports.append((node.lineno, target))
                if name and name.startswith("_") and not name.startswith("__"):
                    mod.private.append((target, name))
    return modules


def cycles(modules: dict[str, Module]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in modules[v].imports:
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
                out.append(sorted(comp))

    sys.setrecursionlimit(10000)
    for v in modules:
        if v not in index:
            visit(v)
    return out


def layers(modules: dict[str, Module]) -> dict[str, int]:
    """Longest import chain below each module, following imports not inside a cycle."""
    in_cycle = {m: frozenset(c) for c in cycles(modules) for m in c}
    layer: dict[str, int] = {}

    def depth(v, seen=()):
        if v in layer:
            return layer[v]
        below = [w for w in modules[v].imports if w not in seen and w not in in_cycle.get(v, ())]
        layer[v] = 1 + max((depth(w, seen + (v,)) for w in below), default=-1)
        return layer[v]

    for v in modules:
        depth(v)
    return layer


def upward(modules: dict[str, Module], layer: dict[str, int]) -> list[tuple[str, str]]:
    return [(m.name, w) for m in modules.values() for w in m.imports if layer[w] >= layer[m.name]]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--package", default=str(Path(__file__).resolve().parent.parent / "shallowsim"))
    ap.add_argument("--dot", action="store_true", help="print the graph in Graphviz dot format")
    args = ap.parse_args(argv)
    modules = read_package(Path(args.package))
    layer = layers(modules)
    if args.dot:
        print("digraph imports {")
        for m in modules.values():
            for w in m.imports:
                print(f'  "{m.name}" -> "{w}";')
        print("}")
        return 0
    n_edges = sum(len(m.imports) for m in modules.values())
    print(f"{len(modules)} modules, {n_edges} imports, {max(layer.values()) + 1} layers")
    for level in range(max(layer.values()) + 1):
        names = sorted(n for n, v in layer.items() if v == level)
        print(f"  layer {level}: {', '.join(names)}")
    for c in cycles(modules):
        print(f"cycle: {' <-> '.join(c)}")
    for a, b in upward(modules, layer):
        print(f"upward: {a} (layer {layer[a]}) imports {b} (layer {layer[b]})")
    private = [(m.name, t, n) for m in modules.values() for t, n in m.private]
    for a, t, n in private:
        print(f"private: {a} uses {t}.{n}")
    local = sum(len(m.local_imports) for m in modules.values())
    print(f"{local} package imports inside functions")
    return 0


if __name__ == "__main__":
    sys.exit(main())
