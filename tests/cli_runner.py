"""Run the ``bayespend`` command in the test's own process, as a subprocess would see it.

A subprocess costs about two seconds of start-up (imports, loading the
compiled kernels) before the command does anything; most CLI tests check a
refusal or a folder that takes far less.  :func:`run_bayespend` calls
``bayespend.app.cli.main`` with the working folder, stdout and stderr of a
subprocess, and gives back what ``subprocess.run`` would: the exit code
(argparse's ``SystemExit`` included) and the text of both streams, with the
traceback of an uncaught exception on stderr and exit code 1, as the
interpreter would print it.  ``tests/test_cli.py`` keeps one real
subprocess of the installed console script.

Commands that load user code into the registry of terms (``--terms FILE``)
change the process for the tests after them: run those in a subprocess.
"""

import contextlib
import io
import subprocess
import traceback
import warnings

from bayespend.app.cli import main


def run_bayespend(*argv, cwd):
    """``bayespend ARGV...`` run in folder `cwd`; a ``subprocess.CompletedProcess``.

    Not thread-safe: it changes the process's working folder and streams.
    """
    argv = [str(a) for a in argv]
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.chdir(cwd), contextlib.redirect_stdout(stdout), \
            contextlib.redirect_stderr(stderr), warnings.catch_warnings():
        # A fresh interpreter's filters (each warning shown once, whatever earlier tests
        # showed; deprecations of libraries hidden), not pytest's.
        warnings.resetwarnings()
        for category in (DeprecationWarning, PendingDeprecationWarning, ImportWarning,
                         ResourceWarning):
            warnings.simplefilter("ignore", category)
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse's usage errors, --help, --version
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        except Exception:  # noqa: BLE001 - shown as the interpreter would, for the test to see
            traceback.print_exc(file=stderr)
            code = 1
    return subprocess.CompletedProcess(["bayespend", *argv], code, stdout.getvalue(),
                                       stderr.getvalue())


def write_cli_inputs(folder, record, drive, mu):
    """A diagnose run's files in `folder`: the record with its drive line, and `mu` as --start.

    Returns
    -------
    data, start : pathlib.Path
        ``folder/record.csv`` and ``folder/start.json``.
    """
    import json
    from pathlib import Path

    import bayespend as bp

    data, start = Path(folder) / "record.csv", Path(folder) / "start.json"
    bp.write_record(data, bp.Record(times=record.times, angles=record.angles,
                                    metadata={"forcing": json.dumps(drive.to_dict())}))
    start.write_text(json.dumps(bp.params_to_dict(mu)))
    return data, start
