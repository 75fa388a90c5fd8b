"""CONTRIBUTING's recipe for a built-in effect, executed: a toy effect added by its steps alone runs alike on every path.

The steps are applied to a copy of the package (the compiled term in
``model/_compiled.py``, its row of ``TERM_TABLE``, its ``Effect`` record),
and ``tests/test_every_effect.py`` of the copy, unchanged, must pass with the
toy among the registry's effects: ``simulate_batch`` equal to ``simulate``
and both matching SciPy.  Before the table, these steps gave a right
``simulate`` and a ``simulate_batch`` 56 deg off with status OK.
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: Step 1: the compiled term, appended to model/_compiled.py.
TERM = '''

@term
def cubic_stiffness_term(t, y, n, j, coef, par, drive):
    """``-k x^3``, x the joint's relative angle (a toy of CONTRIBUTING's recipe)."""
    x = joint_rel(y, n, j)[0]
    return -coef * x * x * x
'''
#: ... and its row of TERM_TABLE (no lane form, no switch).
ROW = "    BuiltinTerm(cubic_stiffness_term, None, None),\n"
#: Step 2: its Effect record, appended to model/extensions.py.
EFFECT = '''

register(Effect(
    "cubic_stiffness", "joint", "N m / rad^3", "-k_j (psi_j - psi_(j-1))^3",
    prior=Uniform(0.0, 50.0), secant_step=5e-2, non_negative=True,
    kernel_term=_compiled.cubic_stiffness_term,
    numpy_term=lambda t, psi, omega, coef, s, drive: -coef * _relative(psi) ** 3,
    signature=lambda j: "psi1^3" if j == 1 else f"(psi{j} - psi{j - 1})^3",
    on_turning_joint=False))
'''


def apply_the_recipe(copy):
    package = copy / "bayespend"
    compiled = package / "model" / "_compiled.py"
    compiled.write_text(compiled.read_text() + TERM)
    terms = package / "simulation" / "_terms.py"
    text = terms.read_text()
    table_end = text.index(")\n", text.index("TERM_TABLE = ("))
    text = text[:table_end] + ROW + text[table_end:]
    text = text.replace("    coulomb_friction_term,\n", "    coulomb_friction_term,\n    cubic_stiffness_term,\n", 1)
    terms.write_text(text)
    extensions = package / "model" / "extensions.py"
    extensions.write_text(extensions.read_text() + EFFECT)


@pytest.mark.slow
def test_a_toy_built_in_effect_added_by_contributing_s_steps_runs_alike_on_every_path(tmp_path):
    copy = tmp_path / "repo"
    ignore = shutil.ignore_patterns("__pycache__")
    for folder in ("bayespend", "tests"):
        shutil.copytree(ROOT / folder, copy / folder, ignore=ignore)
    shutil.copy(ROOT / "pyproject.toml", copy / "pyproject.toml")
    (copy / "data").symlink_to(ROOT / "data")
    apply_the_recipe(copy)
    env = {k: v for k, v in os.environ.items() if not k.startswith("BAYESPEND_")}
    env.update(PYTHONPATH=str(copy), NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    out = subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-n", "0", "-q",
                          "tests/test_every_effect.py", "-k", "cubic_stiffness or dispatched or refused"],
                         cwd=copy, env=env, capture_output=True, text=True, timeout=1800)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-2000:]
    # The toy was among the cases, on its own and in the dispatch test.
    assert "3 passed" in out.stdout, out.stdout[-1000:]
