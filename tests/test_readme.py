"""The README's two opening commands are the ones CI runs; its exit codes are the CLI's."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def readme_commands():
    text = (ROOT / "README.md").read_text()
    return re.findall(r"```bash\n(.+?)\n```", text)[:2]


def test_readme_opens_with_install_and_test_commands():
    run, test = readme_commands()
    assert "pip install -e ." in run and "bayespend " in run
    assert 'pip install -e ".[test]"' in test and "pytest" in test


def test_ci_runs_exactly_the_readme_commands():
    # The main job with --quick (every stage, short records): the full demo
    # is three of CI's ten minutes, and the slow tier runs it.
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    run, test = readme_commands()
    run = run.split("   # ")[0]  # the time it states is the full demo's
    assert run.replace("bayespend demo ", "bayespend demo --quick ") in ci, run
    assert test in ci, test


def test_the_readme_lists_the_exit_codes_of_bayespend_help():
    from bayespend.app.exit_codes import EXIT_CODES

    text = (ROOT / "README.md").read_text()
    section = text[text.index("### Exit codes"):]
    rows = dict(re.findall(r"^\| (\d+) \| (.+?) \|$", section, flags=re.M))
    assert rows == {str(code): words for code, words in EXIT_CODES.items()}
