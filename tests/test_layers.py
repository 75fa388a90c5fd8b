"""The package's import graph has no cycle, function-local imports included; heavy imports stay lazy.

A cycle hidden behind a function-local import still ties the layers into
one: before, ten modules (data, rundir, likelihood, start, fit, windows,
workflow, report, report_page, identifiability) formed one, most of it
through rundir's file-writing helpers, now the leaf ``bayespend._io``.
"""

import ast
import graphlib
import subprocess
import sys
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


def test_the_import_graph_has_no_cycle():
    graph = import_graph()
    assert "bayespend.discrepancy" in graph and "bayespend._io" in graph  # it read the package
    assert graph["bayespend._io"] == set()  # the leaf
    try:
        graphlib.TopologicalSorter(graph).prepare()
    except graphlib.CycleError as error:
        pytest.fail(f"import cycle: {' -> '.join(error.args[1])}")


def test_a_cycle_would_be_found():
    # The check itself can fail: a local import back up the layers is a cycle.
    graph = import_graph()
    graph["bayespend.data"] = graph["bayespend.data"] | {"bayespend.rundir"}
    with pytest.raises(graphlib.CycleError):
        graphlib.TopologicalSorter(graph).prepare()


def test_importing_the_package_leaves_plotting_arviz_and_dask_unloaded():
    heavy = ("matplotlib", "arviz", "dask", "distributed", "corner")
    code = f"import sys, bayespend; print([m for m in {heavy!r} if m in sys.modules])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout
