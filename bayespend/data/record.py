"""Measured pendulum records: the validated :class:`Record`, and writing it as a CSV file.

A :class:`Record` holds the samples of one experiment (times, angles, and
optionally rates and measured joint torques) with the metadata and free
comments of its file.  It is validated when it is made, in code or from a
file: shapes, finite values, strictly increasing times, and values no
pendulum gives are refused (an angle that jumps between two samples faster
than :data:`MAX_RECORD_RATE`, a rate beyond it, a torque beyond
:data:`MAX_RECORD_TORQUE`).  :func:`write_record` writes it in the CSV format
that :func:`bayespend.data.record_reader.read_record` reads back exactly (the
format is described there); the limits on what a record may hold are here,
the size of a file read (:data:`MAX_RECORD_BYTES`) with them.

The helpers that quote a file's content in a message (:func:`quoted`,
:func:`escape_control`), split a comment into metadata
(:func:`parse_comment`) and find a value beyond a limit
(:func:`first_beyond`) are here, shared by the class and the reader.
"""

import dataclasses
import os
import re
from dataclasses import dataclass, field

import numpy as np

from .._io import atomic_write

__all__ = ["MAX_RECORD_BYTES", "MAX_RECORD_RATE", "MAX_RECORD_TORQUE", "QUOTE_LENGTH", "Record",
           "RecordError", "escape_control", "first_beyond", "parse_comment", "quoted",
           "write_record"]

# Relative tolerance on the sampling intervals for a record to count as uniform.
_UNIFORM_RTOL = 1e-6

# '# key: value'; the space after the colon keeps '# see http://...' or
# '# started 10:30' free comments.
_KEY_PATTERN = r"[A-Za-z_][\w.-]*"
_METADATA_RE = re.compile(rf"(?P<key>{_KEY_PATTERN})\s*:(?:\s+(?P<value>.*))?")


class RecordError(ValueError):
    """A pendulum record (file or in-memory) is malformed."""


#: Angular rate (rad/s) beyond which a record is refused, not warned about:
#: the simulator's own limit (``bayespend.simulation._grid.RATE_LIMIT``, where a
#: solution is said to diverge), so no fit could follow such a motion; 100
#: times :data:`bayespend.data.record_reader.MAX_PLAUSIBLE_RATE`, so that
#: degrees read as radians (57x too fast) are still only warned about.
MAX_RECORD_RATE = 1.0e4

#: Largest drive torque (N m) a record may hold: a laboratory pendulum is
#: driven with a few N m, a large rig with hundreds; beyond a million is a
#: damaged value (once 1e300 was read, and the fit failed with a hint
#: about chaos).
MAX_RECORD_TORQUE = 1.0e6

#: Largest file :func:`bayespend.data.record_reader.read_record` reads by
#: default (bytes): 200 MB, a 3-link record of some 2.5 million rows (7 hours
#: at 100 Hz), and some 4 GB of memory while it is parsed.  ``max_bytes``
#: lifts it.
MAX_RECORD_BYTES = 200_000_000

#: Characters of a file's line or field that an error message quotes: a
#: damaged file may hold a line of megabytes.
QUOTE_LENGTH = 80


def quoted(value):
    """``repr(value)`` cut to :data:`QUOTE_LENGTH` characters of a str (or of the repr), with an ellipsis."""
    if not isinstance(value, str):
        shown = repr(value)
        return shown if len(shown) <= QUOTE_LENGTH else shown[:QUOTE_LENGTH] + "…"
    if len(value) <= QUOTE_LENGTH:
        return repr(value)
    return f"{value[:QUOTE_LENGTH]!r}… ({len(value)} characters)"


# C0 and C1 control characters and DEL, but not tab: a terminal acts on them
# (an ANSI escape sequence recolours or rewrites the screen).
_CONTROL_RE = re.compile(r"[\x00-\x08\x0a-\x1f\x7f-\x9f]")


def escape_control(text):
    """``text`` with its control characters shown as escapes (``\x1b``), safe to print.

    Messages and descriptions that quote a file's content pass through it, so
    that a comment line holding an ANSI escape sequence is shown, not obeyed.
    """
    return _CONTROL_RE.sub(lambda m: m.group().encode("unicode_escape").decode("ascii"), text)


def parse_comment(body):
    """Split a comment body into ``(key, value)``, or ``None`` if free text."""
    match = _METADATA_RE.fullmatch(body)
    if match is None:
        return None
    return match["key"], (match["value"] or "").strip()


def _is_single_line(text):
    """Whether `text` survives read_record's ``splitlines()`` as one line."""
    return "".join(text.splitlines()) == text


def _as_float_array(name, value, ndim):
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise RecordError(f"Record.{name}: cannot convert to a float array ({exc})") from None
    if array.ndim != ndim:
        raise RecordError(
            f"Record.{name}: expected a {ndim}-D array, got shape {array.shape}"
        )
    bad = np.argwhere(~np.isfinite(array))
    if bad.size:
        index = tuple(int(i) for i in bad[0])
        raise RecordError(
            f"Record.{name}[{', '.join(map(str, index))}] = "
            f"{float(array[index])!r} is not finite"
        )
    # Records are immutable: protect the arrays against in-place edits too.
    array.flags.writeable = False
    return array


@dataclass(frozen=True, eq=False)
class Record:
    """A measured trajectory of an N-link pendulum.

    Parameters
    ----------
    times : array_like, shape (n_samples,)
        Sample times in seconds, strictly increasing; ``n_samples >= 2``.
    angles : array_like, shape (n_samples, n_links)
        Link angles in radians.
    rates : array_like, shape (n_samples, n_links), optional
        Angular rates in rad/s.
    torques : array_like, shape (n_samples, n_links), optional
        Measured joint torques in N m (zero for joints without a sensor).
    metadata : dict of str to str, optional
        Key/value pairs from the ``# key: value`` lines of the file. Keys
        must be single words (letters, digits, ``_``, ``.``, ``-``) and
        values single lines; surrounding whitespace of values is dropped.
    source : str, optional
        The path the record was read from.
    comments : sequence of str, optional
        Free comment lines, without the leading ``#``.

    Raises
    ------
    RecordError
        If a field has the wrong shape, holds non-finite values, or the
        times are not strictly increasing; the message names the field.

    Notes
    -----
    Arrays are copied to read-only float64 arrays, so a record cannot be
    changed after it has been validated.
    """

    times: np.ndarray
    angles: np.ndarray
    rates: np.ndarray | None = None
    torques: np.ndarray | None = None
    metadata: dict[str, str] = field(default_factory=dict)
    source: str | None = None
    comments: tuple[str, ...] = ()

    def __post_init__(self):
        times = _as_float_array("times", self.times, ndim=1)
        if times.size < 2:
            raise RecordError(f"Record.times: need at least 2 samples, got {times.size}")
        steps = np.diff(times)
        if np.any(steps <= 0):
            i = int(np.argmax(steps <= 0)) + 1
            raise RecordError(
                f"Record.times must be strictly increasing: times[{i}] = "
                f"{float(times[i])!r} follows times[{i - 1}] = {float(times[i - 1])!r}"
            )
        angles = _as_float_array("angles", self.angles, ndim=2)
        if angles.shape[0] != times.size or angles.shape[1] < 1:
            raise RecordError(
                f"Record.angles: shape {angles.shape} does not fit {times.size} samples; "
                f"expected (n_samples, n_links) = ({times.size}, n_links >= 1)"
            )
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "angles", angles)
        for name in ("rates", "torques"):
            value = getattr(self, name)
            if value is None:
                continue
            array = _as_float_array(name, value, ndim=2)
            if array.shape != angles.shape:
                raise RecordError(
                    f"Record.{name}: shape {array.shape} does not match "
                    f"angles shape {angles.shape}"
                )
            object.__setattr__(self, name, array)
        _check_in_code(self)

        metadata = {}
        for key, value in dict(self.metadata).items():
            if not isinstance(key, str) or not isinstance(value, str):
                raise RecordError(
                    f"Record.metadata: keys and values must be str, got {quoted(key)}: "
                    f"{quoted(value)}"
                )
            if not re.fullmatch(_KEY_PATTERN, key) or not _is_single_line(value):
                raise RecordError(
                    f"Record.metadata: {quoted(key)}: {quoted(value)} cannot be written as a "
                    "'# key: value' line (key must be one word, value one line)"
                )
            metadata[key] = value.strip()
        object.__setattr__(self, "metadata", metadata)

        comments = tuple(self.comments)
        for comment in comments:
            if not isinstance(comment, str) or not _is_single_line(comment):
                raise RecordError(f"Record.comments: {quoted(comment)} is not a single-line str")
            if parse_comment(comment.strip()) is not None:
                # It would come back as metadata after a write/read round trip.
                raise RecordError(
                    f"Record.comments: {quoted(comment)} reads as a '# key: value' "
                    "metadata line; put it in metadata instead"
                )
        object.__setattr__(self, "comments", tuple(c.strip() for c in comments))
        if self.source is not None:
            object.__setattr__(self, "source", os.fspath(self.source))

    @property
    def n_links(self):
        """int : Number of links (angle columns)."""
        return self.angles.shape[1]

    @property
    def n_samples(self):
        """int : Number of samples (rows)."""
        return self.times.size

    @property
    def duration(self):
        """float : ``times[-1] - times[0]`` in seconds."""
        return float(self.times[-1] - self.times[0])

    @property
    def turning_links(self):
        """tuple of int : Links (1-based) whose absolute angle spans more than a turn."""
        span = np.ptp(self.angles, axis=0)
        return tuple(int(i) + 1 for i in np.flatnonzero(span > 2 * np.pi))

    @property
    def turning_joints(self):
        """tuple of int : Joints (1-based) whose relative angle spans more than a turn."""
        span = np.ptp(np.diff(self.angles, axis=1, prepend=0.0), axis=0)
        return tuple(int(i) + 1 for i in np.flatnonzero(span > 2 * np.pi))

    @property
    def sample_interval(self):
        """float : Median interval between samples in seconds."""
        return float(np.median(np.diff(self.times)))

    @property
    def is_uniform(self):
        """bool : Whether all intervals equal the median to 1e-6 relative."""
        median = self.sample_interval
        return bool(np.all(np.abs(np.diff(self.times) - median) <= _UNIFORM_RTOL * median))

    def select(self, start=None, end=None, *, every=1) -> "Record":
        """The samples from ``start`` to ``end`` seconds after the first, every ``every``-th.

        Parameters
        ----------
        start, end : float, optional
            Seconds after ``times[0]`` (both ends included); the record's ends
            by default.
        every : int
            Keep every ``every``-th of those samples (1: all).

        Returns
        -------
        Record
            The same columns, metadata and source on the chosen rows.
        """
        if isinstance(every, bool) or int(every) != every or every < 1:
            raise ValueError(f"every must be a positive integer, got {every!r}")
        t = self.times - self.times[0]
        lo = -np.inf if start is None else float(start)
        hi = np.inf if end is None else float(end)
        keep = np.flatnonzero((t >= lo) & (t <= hi))[::int(every)]
        if keep.size < 2:
            raise ValueError(f"select({start!r}, {end!r}, every={every!r}) keeps {keep.size} "
                             f"sample(s) of a {self.duration:g} s record; need at least 2")
        return self.take(keep)

    def take(self, indices) -> "Record":
        """The samples at ``indices``, increasing: the same columns, metadata and source.

        Parameters
        ----------
        indices : array_like of int, shape (k,)
            At least 2, strictly increasing (gaps allowed: the pieces of
            multiple-shooting windows, say).
        """
        keep = np.asarray(indices)
        if keep.ndim != 1 or keep.size < 2 or not np.issubdtype(keep.dtype, np.integer):
            raise ValueError(f"take needs at least 2 sample indices, got {indices!r}")
        if np.any(np.diff(keep) <= 0) or keep[0] < 0 or keep[-1] >= self.n_samples:
            raise ValueError(f"take needs increasing indices within the record's "
                             f"{self.n_samples} samples")
        return dataclasses.replace(
            self, times=self.times[keep], angles=self.angles[keep],
            rates=None if self.rates is None else self.rates[keep],
            torques=None if self.torques is None else self.torques[keep])

    @property
    def columns(self):
        """list of str : Column names in canonical order, as written to file."""
        links = range(1, self.n_links + 1)
        names = ["t"] + [f"psi{k}" for k in links]
        if self.rates is not None:
            names += [f"omega{k}" for k in links]
        if self.torques is not None:
            names += [f"tau{k}" for k in links]
        return names

    def describe(self):
        """Return a multi-line human-readable summary of the record.

        Returns
        -------
        str
            Links, samples, duration, sample rate, uniformity, columns and
            metadata, one item per line.
        """
        steps = np.diff(self.times)
        if self.is_uniform:
            rate = f"{1.0 / self.sample_interval:.6g} Hz (uniform)"
        else:
            rate = (
                f"{1.0 / self.sample_interval:.6g} Hz median (non-uniform: intervals "
                f"{steps.min():.6g} s to {steps.max():.6g} s)"
            )
        lines = [
            f"Record from {self.source}" if self.source else "Record",
            f"  links:       {self.n_links}",
            f"  samples:     {self.n_samples}",
            f"  duration:    {self.duration:.6g} s ({self.times[0]:.6g} s to {self.times[-1]:.6g} s)",
            f"  sample rate: {rate}",
            f"  columns:     {', '.join(self.columns)}",
        ]
        if self.metadata:
            lines.append("  metadata:")
            lines += [f"    {key}: {value}" for key, value in self.metadata.items()]
        else:
            lines.append("  metadata:    (none)")
        if self.comments:
            lines.append("  comments:")
            lines += [f"    {comment}" for comment in self.comments]
        return "\n".join(escape_control(line) for line in lines)

    def __repr__(self):
        return (
            f"Record(n_links={self.n_links}, n_samples={self.n_samples}, "
            f"duration={self.duration:.6g}, columns={self.columns}, source={self.source!r})"
        )


def first_beyond(values, limit):
    """Index (row, column) of the first entry of ``values`` not within ``limit`` (NaN included), or None."""
    bad = np.argwhere(~(np.abs(values) <= limit))
    return tuple(int(i) for i in bad[0]) if bad.size else None


def _check_in_code(record):
    """The reader's limits on a record made in code: jumps, rates, torques.

    The same physics as for a file
    (:func:`bayespend.data.record_reader.read_record`), with the array index
    in the message instead of the line.
    """
    steps = np.diff(record.times)[:, None]
    jumps = np.abs(np.diff(record.angles, axis=0))
    bad = np.argwhere(~(jumps <= MAX_RECORD_RATE * steps + 2 * np.pi))
    if bad.size:
        pair, k = (int(i) for i in bad[0])
        raise RecordError(
            f"Record.angles[{pair + 1}, {k}] is {float(jumps[pair, k]):.3g} rad from "
            f"angles[{pair}, {k}], {float(steps[pair, 0]):.3g} s away: faster than "
            f"{MAX_RECORD_RATE:g} rad/s, which no pendulum reaches (a spike or a damaged value)")
    for name, limit, unit in (("rates", MAX_RECORD_RATE, "rad/s"),
                              ("torques", MAX_RECORD_TORQUE, "N m")):
        value = getattr(record, name)
        if value is None:
            continue
        index = first_beyond(value, limit)
        if index is not None:
            raise RecordError(
                f"Record.{name}[{index[0]}, {index[1]}] = {float(value[index])!r} {unit} is beyond "
                f"{limit:g} {unit}, which no pendulum reaches (a spike or a damaged value)")


def write_record(path, record, *, comments=None):
    """Write a record as CSV so that `read_record` returns it exactly.

    ``read_record`` is :func:`bayespend.data.record_reader.read_record`.

    Parameters
    ----------
    path : str or os.PathLike
        Destination file, overwritten if it exists; written under a
        temporary name in its folder and renamed when complete.
    record : Record
        The record to write. Angles are written in radians; all N ``tauK``
        columns are written when ``record.torques`` is not ``None``.
    comments : sequence of str, optional
        Free comment lines (without ``#``) to write after the metadata
        lines, instead of ``record.comments``.

    Notes
    -----
    Numbers are written as the shortest decimal that reads back bit for bit
    (Python's ``repr`` of a float).
    """
    if comments is not None:
        # replace() reruns the validation, so bad comments are caught here.
        record = dataclasses.replace(record, comments=tuple(comments))
    preamble = [f"# {key}: {value}" for key, value in record.metadata.items()]
    preamble += [f"# {comment}".rstrip() for comment in record.comments]
    preamble.append(",".join(record.columns))
    columns = [record.times[:, None], record.angles]
    columns += [array for array in (record.rates, record.torques) if array is not None]

    with atomic_write(path) as temporary, \
            open(temporary, "w", encoding="utf-8", newline="\n") as handle:
        handle.write("\n".join(preamble) + "\n")
        values = np.hstack(columns)
        # In blocks: the Python floats of a whole long record would take ten
        # times the memory of its array.
        for start in range(0, values.shape[0], 10_000):
            for row in values[start:start + 10_000].tolist():
                handle.write(",".join(map(repr, row)) + "\n")
