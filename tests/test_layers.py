"""The package's layers (docs/design.md §5.1): imports go only down them, with no cycle.

Function-local imports count: a cycle hidden behind one still ties the
layers into one (before, ten flat modules formed one, most of it through the
run folders' file-writing helpers, now the leaf ``bayespend._io``).  Heavy
imports stay lazy.
"""

import ast
import graphlib
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "bayespend"
#: Module name -> whether it is a package (``__init__.py``); filled by import_graph.
module_is_package = {}


def _module_name(path):
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _resolve(module, node):
    """The package module an ``ImportFrom`` names, absolute."""
    if node.level == 0:
        return node.module
    base = module.split(".")
    package = base if module_is_package.get(module) else base[:-1]
    base = package[:len(package) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))



def import_graph():
    """Module -> the package modules it imports anywhere in its source (edges to submodules too)."""
    paths = sorted(PACKAGE.rglob("*.py"))
    modules = {}
    for path in paths:
        name = _module_name(path)
        module_is_package[name] = path.name == "__init__.py"
        modules[name] = path
    graph = {}
    for name, path in modules.items():
        targets = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                candidates = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = _resolve(name, node)
                candidates = [base] + [f"{base}.{alias.name}" for alias in node.names]
            else:
                continue
            targets |= {c for c in candidates if c in modules and c != name}
        # The package's __init__ re-exports everything: an edge into it is no layer's.
        graph[name] = targets - {"bayespend"}
    return graph


#: The layers, in the order a record flows through them (docs/design.md §5.1).
LAYERS = ("_io", "model", "data", "simulation", "inference", "sampling", "analysis", "report", "app")


def layer_of(module):
    """Index in LAYERS of a package module; None for the package's own __init__ and __main__."""
    parts = module.split(".")
    if len(parts) == 1 or parts[1] == "__main__":
        return None
    return LAYERS.index(parts[1])


def upward_imports(graph):
    return [f"{a} -> {b}" for a, targets in graph.items() for b in targets
            if layer_of(a) is not None and layer_of(b) is not None and layer_of(b) > layer_of(a)]


def test_every_module_sits_in_a_layer():
    for module in import_graph():
        if module not in ("bayespend", "bayespend.__main__"):
            assert module.split(".")[1] in LAYERS, f"{module} is in no layer of docs/design.md §5.1"
    packages = {p.name for p in PACKAGE.iterdir() if (p / "__init__.py").is_file()}
    assert packages == set(LAYERS) - {"_io"}


def test_imports_go_only_down_the_layers():
    assert upward_imports(import_graph()) == []


def test_an_upward_import_would_be_found():
    graph = import_graph()
    graph["bayespend.model.forcing"] = graph["bayespend.model.forcing"] | {"bayespend.inference.fit"}
    assert upward_imports(graph) == ["bayespend.model.forcing -> bayespend.inference.fit"]


def test_every_subpackage_is_installed():
    # An editable or a plain install takes only the packages pyproject lists.
    pyproject = tomllib.loads((PACKAGE.parent / "pyproject.toml").read_text())
    listed = set(pyproject["tool"]["setuptools"]["packages"])
    assert {f"bayespend.{name}" for name in LAYERS if name != "_io"} <= listed


#: Limits a module and a function stay within (issue 21): past them a module
#: holds more than one concept and a function more than one step.
MAX_MODULE_LINES = 800
MAX_FUNCTION_CODE_LINES = 100


def code_lines(source_lines, node):
    """Lines of ``node`` that hold code: not blank, not a comment, not a docstring."""
    docstrings = set()
    for inner in ast.walk(node):
        body = getattr(inner, "body", None)
        if isinstance(inner, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and body:
            first = body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) \
                    and isinstance(first.value.value, str):
                docstrings |= set(range(first.lineno, first.end_lineno + 1))
    return sum(1 for k in range(node.lineno, node.end_lineno + 1)
               if k not in docstrings and source_lines[k - 1].strip()
               and not source_lines[k - 1].strip().startswith("#"))


def oversized(paths):
    """(what, size) of every module over MAX_MODULE_LINES and function over MAX_FUNCTION_CODE_LINES."""
    found = []
    for path in paths:
        source = path.read_text()
        lines = source.splitlines()
        if len(lines) > MAX_MODULE_LINES:
            found.append((str(path.relative_to(PACKAGE.parent)), len(lines)))
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                size = code_lines(lines, node)
                if size > MAX_FUNCTION_CODE_LINES:
                    found.append((f"{path.relative_to(PACKAGE.parent)}:{node.lineno} {node.name}", size))
    return found


def test_no_module_over_800_lines_and_no_function_over_100_lines_of_code():
    assert oversized(sorted(PACKAGE.rglob("*.py"))) == []


def test_code_lines_count_code_alone():
    # Blank lines, comments and the docstring are not counted; everything else is.
    body = "".join(f"    x{k} = {k}  # a comment\n\n    # a comment line\n" for k in range(7))
    source = f'def f():\n    """Doc\n\n    string."""\n{body}    return x0\n'
    assert code_lines(source.splitlines(), ast.parse(source).body[0]) == 9  # def, 7 assignments, return


def test_the_import_graph_has_no_cycle():
    graph = import_graph()
    assert "bayespend.analysis.discrepancy" in graph and "bayespend._io" in graph  # it read the package
    assert graph["bayespend._io"] == set()  # the leaf
    try:
        graphlib.TopologicalSorter(graph).prepare()
    except graphlib.CycleError as error:
        pytest.fail(f"import cycle: {' -> '.join(error.args[1])}")


def test_a_cycle_would_be_found():
    # The check itself can fail: a local import back up the layers is a cycle.
    graph = import_graph()
    graph["bayespend.data.record"] = graph["bayespend.data.record"] | {"bayespend.app.rundir"}
    with pytest.raises(graphlib.CycleError):
        graphlib.TopologicalSorter(graph).prepare()


def test_importing_the_package_leaves_plotting_arviz_and_dask_unloaded():
    heavy = ("matplotlib", "arviz", "dask", "distributed", "corner")
    code = f"import sys, bayespend; print([m for m in {heavy!r} if m in sys.modules])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout
