"""How a ``bayespend`` command ends: its exit codes, and the user error of exit code 2.

:data:`EXIT_CODES` says what each code means (the epilog of ``bayespend
--help`` and the README's "Exit codes"); :data:`FIT_EXIT` and
:data:`CAPPED_EXIT` are the codes of a result written but not good.  Its own
module: the commands (:mod:`bayespend.app.commands`), the flag parsers
(:mod:`bayespend.app.cli_flags`) and the parser and entry point
(:mod:`bayespend.app.cli`) all end by these rules.
"""

from __future__ import annotations

__all__ = ["CAPPED_EXIT", "EXIT_CODES", "FIT_EXIT", "STOPPED_EXIT", "CLIError", "error_words"]


class CLIError(Exception):
    """A user error reported as one line and exit code 2."""


#: Exit codes, with what each means: the epilog of ``bayespend --help`` and
#: the README's "Exit codes".  0 only for a result the command itself calls
#: good; 3-7 for results written but not good, the worst one counting.
EXIT_CODES = {
    0: "done: a result the command calls good",
    1: "a bug: an unexpected error, with its traceback",
    2: "usage, input or file error: bad flags, a refused record or folder, a full disk",
    3: "the fit failed (fit, sample; diagnose: its baseline fit)",
    4: "converged to a poor fit (fit, sample; diagnose: a misfit it leaves unexplained)",
    5: "converged, with a parameter on a bound of its prior (fit, sample)",
    6: "sample: the chain stopped at --max-steps before reaching --ess (without --steps), or "
       "its walkers climbed above the fit's optimum again after a refit (not a posterior)",
    7: "diagnose: stopped at --max-time; its partial diagnosis is written and its finished fits "
       "kept for --resume",
    130: "interrupted (Ctrl-C); sample keeps its chain, diagnose its finished fits, for --resume",
}
#: The code of each verdict of :func:`bayespend.inference.verdict.fit_verdict`, and of a
#: chain that stopped at its cap.
FIT_EXIT = {"good": 0, "failed": 3, "poor": 4, "on_bound": 5}
CAPPED_EXIT = 6
#: The code of a diagnosis stopped at its time limit.
STOPPED_EXIT = 7


def error_words(exc):
    """The message of ``exc``; of an OSError, ``FILE: reason`` (not ``[Errno 28] ...``)."""
    if isinstance(exc, OSError) and exc.strerror and exc.filename:
        return f"{exc.filename}: {exc.strerror}"
    return str(exc)
