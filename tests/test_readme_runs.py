"""Every README command and snippet, run in order as written, each within its stated time.

The run (marker ``readme``) takes about 27 minutes here and times what it runs, so
it runs alone: ``python -m pytest -m readme -n 0``.  It works in a temporary
folder that stands for the repository's root (its ``data/``, ``examples/``,
``benchmarks/`` and ``scripts/`` linked in, as the README's paths assume),
with the ``bayespend`` and ``python`` of this environment, and writes a log
of every step, its time and its output to ``readme-run.log`` there.
The fast tests below check the reading of the README.
"""

import contextlib
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from readme_runner import README, ROOT, UNSTATED_LIMIT_S, Step, readme_steps


# --------------------------------------------------------------------------- the reading

def test_a_bash_step_joins_its_continuations_and_reads_its_time_and_exit_codes():
    text = ("```bash\nA\n```\n```bash\nB\n```\n"
            "```bash\n# what it prints\nbayespend fit a.csv \\\n    --out f/   # about 6 s\n"
            "bayespend diagnose x.csv   # unexplained: exit 4; about 2 min\necho '# not a comment'\n```\n")
    # The first block is the install: refused unless it is one.
    with pytest.raises(ValueError, match="install"):
        readme_steps(text)
    text = text.replace("A\n", "python3 -m venv .venv && . .venv/bin/activate && "
                        "pip install -e . && bayespend demo --out d   # about 3 min\n", 1)
    demo, fit, diagnose, echo = readme_steps(text)
    assert (demo.code, demo.stated_s, demo.line) == ("bayespend demo --out d   # about 3 min", 180.0, 2)
    assert fit.code == "bayespend fit a.csv \\\n    --out f/   # about 6 s"
    assert (fit.line, fit.stated_s, fit.exit_codes) == (9, 6.0, (0,))
    assert (diagnose.stated_s, diagnose.exit_codes) == (120.0, (0, 4))
    assert echo.stated_s is None


def test_a_python_step_is_a_statement_with_its_comments():
    text = ("```bash\npython3 -m venv .venv && . .venv/bin/activate && pip install -e . && x\n```\n"
            "```bash\nB\n```\n```python\nimport numpy as np\nresult = f(\n    1)   # about 25 s\n```\n")
    _, imports, call = readme_steps(text)
    assert (imports.kind, imports.stated_s, imports.line) == ("python", None, 8)
    assert (call.code, call.stated_s, call.line) == ("result = f(\n    1)   # about 25 s", 25.0, 9)


def test_a_stated_time_holds_within_a_factor_of_two_either_way():
    step = Step("bash", "x", 1, 60.0, (0,))
    assert step.time_is_right(31.0) and step.time_is_right(119.0)
    assert not step.time_is_right(29.0) and not step.time_is_right(121.0)
    unstated = Step("bash", "x", 1, None, (0,))
    assert unstated.time_is_right(UNSTATED_LIMIT_S - 1) and not unstated.time_is_right(UNSTATED_LIMIT_S)


def test_the_readme_reads_and_every_long_step_says_how_long():
    steps = readme_steps()
    assert len(steps) > 20
    # What the README's own text says takes minutes must say so where it is run.
    for step in steps:
        if any(word in step.code for word in ("bayespend demo", "bayespend sample", "calibrate",
                                              "bayespend diagnose", "sweep", "reference_study")
               ) and "--resume" not in step.code:
            assert step.stated_s is not None, str(step)


def test_no_readme_step_holds_a_placeholder():
    # Issue 27: a command with a literal "..." in it fails when copied.
    for step in readme_steps():
        code = "\n".join(line.split(" #")[0] for line in step.code.splitlines())
        assert "..." not in code, str(step)


# --------------------------------------------------------------------------- the run

def _folder_as_repository(tmp_path):
    for name in ("data", "examples", "benchmarks", "scripts"):
        (tmp_path / name).symlink_to(ROOT / name)
    return tmp_path


def _run_bash(step, folder, env, log):
    """Run a bash step with its output going to the log as it comes; (exit code, its output)."""
    log.flush()
    began = log.tell()
    code = subprocess.run(["bash", "-c", step.code], cwd=folder, env=env, stdout=log,
                          stderr=subprocess.STDOUT).returncode
    log.seek(began)
    output = log.read()
    return code, output


def _run_python(step, folder, namespace, log):
    with contextlib.chdir(folder):
        code = compile(step.code, f"README.md:{step.line}", "exec")
        exec(code, namespace)  # noqa: S102 -- the README's own snippet
    return 0, ""


@pytest.mark.readme
def test_every_readme_step_runs_as_written_within_its_stated_time(tmp_path):
    folder = _folder_as_repository(tmp_path)
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
    env.pop("BAYESPEND_ROUNDING_PROBE", None)
    namespace = {"__name__": "__readme__"}
    failures = []
    with open(folder / "readme-run.log", "w+") as log:
        for step in readme_steps():
            log.write(f"\n===== {step}\n")
            log.flush()
            began = time.perf_counter()
            if step.kind == "bash":
                code, output = _run_bash(step, folder, env, log)
            else:
                code, output = _run_python(step, folder, namespace, log)
            seconds = time.perf_counter() - began
            log.write(f"===== exit {code} in {seconds:.1f} s\n")
            print(f"{seconds:7.1f} s  exit {code}  {step}", flush=True)
            if code not in step.exit_codes:
                # Go on: the whole list of what is wrong is worth the steps that fail after it.
                failures.append(f"{step}: exit {code}\n{output[-3000:]}")
            if not step.time_is_right(seconds):
                failures.append(f"{step}: took {seconds:.0f} s")
    assert not failures, "\n".join(failures)
    # The shipped-data loop ends with the extended model's page.
    assert (folder / "ext" / "report.html").stat().st_size > 10_000
    assert (folder / "ext" / "identifiability.json").exists()
