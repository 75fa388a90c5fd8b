"""The README's commands and Python snippets, read in order, with the time each states.

A step is one logical line of a ``bash`` block (continuation lines joined)
or one top-level statement of a ``python`` block.  Its trailing comment may
state a time, ``about 25 s`` or ``about 3 min``, and the exit codes it ends
with besides 0, ``exit 4``.  A step the README gives no time for is one a
user runs without waiting: it must take under :data:`UNSTATED_LIMIT_S`.

The first two blocks are the install-and-run commands, which CI runs
verbatim in a fresh clone (``.ci/run``; ``tests/test_readme.py`` keeps them
in step): of the first, the runner runs the command after the install; of
the second, nothing (it is the test suite that holds the runner).

``tests/test_readme_runs.py`` runs the steps; its fast tests check the parse.
"""

import ast
import re
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"

#: Seconds a step without a stated time may take: what a user waits for without being told.
UNSTATED_LIMIT_S = 30.0

#: A stated time holds when the measured one is within this factor of it, either way (the issue's 2x).
TIME_FACTOR = 2.0

_TIME = re.compile(r"\babout (\d+(?:\.\d+)?) (s|min)\b")
_EXIT = re.compile(r"\bexits? (\d+)\b")
_INSTALL = re.compile(r"^python3 -m venv \.venv && \. \.venv/bin/activate && pip install -e \S+ && ")


@dataclass(frozen=True)
class Step:
    """One README command or statement.

    Attributes
    ----------
    kind : {"bash", "python"}
    code : str
        What runs: a bash command line, or Python source.
    line : int
        Its first line in README.md (1-based), for messages.
    stated_s : float or None
        The time its comment states, in seconds.
    exit_codes : tuple of int
        The exit codes it may end with (0 and those its comment names).
    """

    kind: str
    code: str
    line: int
    stated_s: float | None
    exit_codes: tuple

    def time_is_right(self, seconds):
        """Whether `seconds` measured agrees with what the README states (or does not)."""
        if self.stated_s is None:
            return seconds < UNSTATED_LIMIT_S
        return self.stated_s / TIME_FACTOR <= seconds <= self.stated_s * TIME_FACTOR

    def __str__(self):
        time = "no time stated" if self.stated_s is None else f"about {self.stated_s:g} s"
        return f"README.md:{self.line} ({time}): {self.code.splitlines()[0][:100]}"


def _comment(line):
    """The trailing ``# ...`` comment of a bash line (outside quotes), or ``""``."""
    quote = None
    for i, char in enumerate(line):
        if quote:
            quote = None if char == quote else quote
        elif char in "'\"":
            quote = char
        elif char == "#" and (i == 0 or line[i - 1].isspace()):
            return line[i:]
    return ""


def _stated(comments):
    """The time (s) and the extra exit codes stated in `comments`."""
    times = [float(v) * (60.0 if unit == "min" else 1.0) for v, unit in _TIME.findall(comments)]
    if len(times) > 1:
        raise ValueError(f"more than one time stated in {comments!r}")
    codes = tuple(sorted({0, *(int(c) for c in _EXIT.findall(comments))}))
    return (times[0] if times else None), codes


def _blocks(text):
    """Every fenced ``bash`` and ``python`` block: (language, first line number, lines)."""
    blocks, current = [], None
    for number, line in enumerate(text.splitlines(), start=1):
        if current is None:
            match = re.fullmatch(r"```(bash|python)\s*", line)
            if match:
                current = (match.group(1), number + 1, [])
        elif line.strip() == "```":
            blocks.append(current)
            current = None
        else:
            current[2].append(line)
    if current is not None:
        raise ValueError(f"README.md:{current[1] - 1}: a code block is not closed")
    return blocks


def _bash_steps(first, lines):
    steps, pending, start = [], "", None
    for offset, line in enumerate(lines):
        if start is None:
            if not line.strip() or line.lstrip().startswith("#"):
                continue  # a comment line: what the command prints, or why
            start = first + offset
        pending += line
        if line.endswith("\\"):
            pending += "\n"  # bash joins the lines itself
            continue
        comments = " ".join(_comment(part) for part in pending.split("\n"))
        stated, codes = _stated(comments)
        steps.append(Step("bash", pending, start, stated, codes))
        pending, start = "", None
    return steps


def _python_steps(first, lines):
    source = "\n".join(lines)
    steps = []
    for node in ast.parse(source).body:
        chunk = lines[node.lineno - 1:node.end_lineno]
        comments = " ".join(c[c.index("#"):] for c in chunk if "#" in c)
        stated, codes = _stated(comments)
        steps.append(Step("python", "\n".join(chunk), first + node.lineno - 1, stated, codes))
    return steps


def readme_steps(text=None):
    """Every step of the README, in order; a list of :class:`Step`."""
    blocks = _blocks(README.read_text() if text is None else text)
    steps = []
    for index, (language, first, lines) in enumerate(blocks):
        if index == 1:
            continue  # the test command: CI runs it; it holds this runner
        if index == 0:
            (command,) = lines
            match = _INSTALL.match(command)
            if match is None:
                raise ValueError("the README's first command is not an install followed by a run")
            lines = [command[match.end():]]
        make = _bash_steps if language == "bash" else _python_steps
        steps.extend(make(first, lines))
    return steps
