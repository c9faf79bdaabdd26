"""The house rules, read from the source (tools/import_graph.py): no import circle, nothing imported
from a higher floor, no private name used across modules, generic code that names no method, and
every function-local import of the package saying why it is there."""
from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tools"))

import import_graph  # noqa: E402

PACKAGE = ROOT / "shallowsim"
METHOD_PACKAGES = ("shallowsim.sph", "shallowsim.nvm")


def modules():
    return import_graph.read_package(PACKAGE)


def test_no_import_cycle_and_nothing_imported_from_above():
    mods = modules()
    assert import_graph.cycles(mods) == []
    assert import_graph.upward(mods, import_graph.layers(mods)) == []


def test_no_private_name_used_across_modules():
    mods = modules()
    assert [(m.name, t, n) for m in mods.values() for t, n in m.private] == []
    for folder in ("tests", "benchmarks"):   # the tests and benchmarks use the public names too
        for path in (ROOT / folder).glob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("shallowsim"):
                    private = [a.name for a in node.names if a.name.startswith("_") and not a.name.startswith("__")]
                    assert not private, f"{path.name} imports {node.module}.{private[0]}"


def test_generic_modules_name_no_method():
    """Outside the method packages no code compares with, indexes by or reads a method's name."""
    names = {"sph", "nvm"}
    for mod in modules().values():
        if mod.name.startswith(METHOD_PACKAGES):
            continue
        tree = ast.parse(mod.path.read_text())
        docstrings = {id(node.body[0].value) for node in ast.walk(tree)
                      if isinstance(node, (ast.Module, ast.FunctionDef, ast.ClassDef, ast.AsyncFunctionDef))
                      and node.body and isinstance(node.body[0], ast.Expr)
                      and isinstance(node.body[0].value, ast.Constant)}
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and id(node) not in docstrings and node.value in names:
                raise AssertionError(f"{mod.name} line {node.lineno} names the method {node.value!r}")
            if isinstance(node, ast.Attribute) and node.attr in names:
                raise AssertionError(f"{mod.name} line {node.lineno} reads .{node.attr}")


def test_function_local_imports_say_why():
    """An import inside a function hides an edge of the graph: allowed where it keeps start-up or an
    optional dependency out of the common path, with a comment on the line saying so."""
    for path in PACKAGE.rglob("*.py"):
        lines = path.read_text().splitlines()
        tree = ast.parse("\n".join(lines))
        for func in ast.walk(tree):
            if not isinstance(func, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for node in ast.walk(func):
                if isinstance(node, (ast.Import, ast.ImportFrom)):
                    line = lines[node.lineno - 1]
                    assert "#" in line, f"{path.relative_to(ROOT)}:{node.lineno}: a local import without its reason"
