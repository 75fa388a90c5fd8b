"""Every dotted ``bayespend.…`` name the docs, docstrings, tests and examples cite exists.

A module that moves or splits leaves its old path behind in prose, where no
import fails: the layout by layer (issue 21) left a dozen such.
"""

import importlib
import inspect
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = re.compile(r"\bbayespend(?:\.[A-Za-z_][A-Za-z_0-9]*)+")


def cited_files():
    """The files that cite names; not this one, whose probes name missing ones on purpose."""
    files = [*ROOT.glob("*.md"), *(ROOT / "docs").glob("*.md"), *(ROOT / "bayespend").rglob("*.py"),
             *(ROOT / "tests").glob("*.py"), *(ROOT / "benchmarks").glob("*.py"),
             *(ROOT / "examples").rglob("*.py"), *(ROOT / "examples").rglob("*.ipynb")]
    return [path for path in files if path.resolve() != Path(__file__).resolve()]


def _has(owner, name):
    """Whether ``owner`` has ``name``, counting a class's instance attributes (set in its source)."""
    if hasattr(owner, name):
        return True
    if inspect.isclass(owner):
        fields = getattr(owner, "__dataclass_fields__", {})
        return name in fields or re.search(rf"\bself\.{name}\s*=", inspect.getsource(owner)) is not None
    return False


def resolves(reference):
    """Whether a dotted name is a module of the package, or an attribute chain from one."""
    parts = reference.split(".")
    for k in range(len(parts), 0, -1):
        try:
            owner = importlib.import_module(".".join(parts[:k]))
        except ImportError:
            continue
        for name in parts[k:]:
            if not _has(owner, name):
                return False
            owner = getattr(owner, name, None)
        return True
    return False


def test_every_cited_name_exists():
    missing = {}
    for path in cited_files():
        for match in REFERENCE.finditer(path.read_text()):
            reference = match.group(0)
            # ``python -m bayespend``'s module runs the command line when imported.
            if "__main__" not in reference and not resolves(reference):
                missing.setdefault(reference, []).append(str(path.relative_to(ROOT)))
    assert missing == {}


def test_a_moved_name_would_be_found():
    assert resolves("bayespend.inference.verdict.fit_verdict")
    assert resolves("bayespend.analysis.path_search.PathSearch.rejected")  # set in __init__
    assert not resolves("bayespend.fit.fit_verdict")  # bayespend.fit is the function
    assert not resolves("bayespend.simulation._kernels")  # split into _scalar, _lanes, _terms, _grid
