"""Measured pendulum records: reading, validating and writing CSV files.

A record file is plain text::

    # forcing: none
    # a free comment
    t,psi1,psi2,omega1,omega2
    0,-0.5258,0.3998,7.834,-1.410
    0.001,-0.5180,0.3982,7.866,-1.482
    ...

Comment lines (starting with ``#``) come first; a line ``# key: value``
becomes ``metadata[key] = value`` and any other comment line is kept as a
free comment. Then comes one header row and one row of comma-separated
numbers per sample. Columns, in any order:

``t``
    Time in seconds, strictly increasing, not necessarily uniform.
``psi1..psiN`` or ``psi1_deg..psiN_deg``
    Link angles in radians (or degrees, converted on reading); one of the
    two per link, links numbered contiguously from 1.
``omega1..omegaN`` (optional)
    Angular rates in rad/s, for all links or none.
``tau1..tauN`` (optional)
    Measured joint torques in N m, for any subset of the joints; missing
    joints are read as zero torque.

Every problem found is reported as a `RecordError` naming the file, the
line (1-based, counted in the file) and/or the column, and the offending
value, quoted to at most :data:`QUOTE_LENGTH` characters.  Values no
pendulum gives are refused too: an angle that jumps between two samples
faster than :data:`MAX_RECORD_RATE`, or a rate beyond it.  A file larger
than ``max_bytes`` (:data:`MAX_RECORD_BYTES` by default) is refused before
it is read.  Nothing in a file is ever evaluated or unpickled.
"""

import dataclasses
import os
import re
import warnings
from dataclasses import dataclass, field

import numpy as np

from .._io import atomic_write

__all__ = ["DegreesWarning", "MAX_RECORD_BYTES", "MAX_RECORD_RATE", "MAX_RECORD_TORQUE", "Record",
           "RecordError", "TimeUnitWarning", "escape_control", "read_record", "write_record"]

# Relative tolerance on the sampling intervals for a record to count as uniform.
_UNIFORM_RTOL = 1e-6

_COLUMN_RE = re.compile(r"(?P<kind>t|psi|omega|tau)(?P<index>[1-9][0-9]*)?(?P<deg>_deg)?")
_ACCEPTED_COLUMNS = (
    "t, psi1..psiN (or psi1_deg..psiN_deg), omega1..omegaN, tau1..tauN"
)
# '# key: value'; the space after the colon keeps '# see http://...' or
# '# started 10:30' free comments.
_KEY_PATTERN = r"[A-Za-z_][\w.-]*"
_METADATA_RE = re.compile(rf"(?P<key>{_KEY_PATTERN})\s*:(?:\s+(?P<value>.*))?")


class RecordError(ValueError):
    """A pendulum record (file or in-memory) is malformed."""


class DegreesWarning(UserWarning):
    """A radian angle column holds values that look like degrees."""


class TimeUnitWarning(UserWarning):
    """A record's time column looks like milliseconds (or another unit than seconds)."""


#: Median sample interval (s) from which a record that moves smoothly from
#: sample to sample is taken to have a time column in another unit: at 2 Hz
#: or less no swing of a laboratory pendulum (0.3 to 3 Hz) is resolved, so
#: such a record was sampled far faster than its times say (milliseconds
#: read as seconds make a 100 Hz record look like 0.1 Hz).
SLOW_SAMPLE_INTERVAL = 0.5
#: A link moves smoothly when its median step between samples is under this
#: fraction of its range (10 samples or more across it; a swing sampled at
#: 2 Hz or less takes a few).
SMOOTH_STEP_FRACTION = 0.1


#: Angular rate (rad/s, about 16 turns per second) beyond which a pendulum
#: record's radian column is taken for degrees: the fastest laboratory links
#: turn over at a few tens of rad/s, while degrees read as radians are 57x
#: their true rate.
MAX_PLAUSIBLE_RATE = 100.0


#: Angular rate (rad/s) beyond which a record is refused, not warned about:
#: the simulator's own limit (``bayespend.simulation._kernels.RATE_LIMIT``, where a
#: solution is said to diverge), so no fit could follow such a motion; 100
#: times :data:`MAX_PLAUSIBLE_RATE`, so that degrees read as radians (57x too
#: fast) are still only warned about.
MAX_RECORD_RATE = 1.0e4

#: Largest drive torque (N m) a record may hold: a laboratory pendulum is
#: driven with a few N m, a large rig with hundreds; beyond a million is a
#: damaged value (once 1e300 was read, and the fit failed with a hint
#: about chaos).
MAX_RECORD_TORQUE = 1.0e6

#: Largest file :func:`read_record` reads by default (bytes): 200 MB, a
#: 3-link record of some 2.5 million rows (7 hours at 100 Hz), and some 4 GB
#: of memory while it is parsed.  ``max_bytes`` lifts it.
MAX_RECORD_BYTES = 200_000_000

#: Characters of a file's line or field that an error message quotes: a
#: damaged file may hold a line of megabytes.
QUOTE_LENGTH = 80


def _quoted(value):
    """``repr(value)`` cut to :data:`QUOTE_LENGTH` characters of a str (or of the repr), with an ellipsis."""
    if not isinstance(value, str):
        shown = repr(value)
        return shown if len(shown) <= QUOTE_LENGTH else shown[:QUOTE_LENGTH] + "…"
    if len(value) <= QUOTE_LENGTH:
        return repr(value)
    return f"{value[:QUOTE_LENGTH]!r}… ({len(value)} characters)"


def _check_time_unit(where, times, angles):
    """Warn (:class:`TimeUnitWarning`) of a time column that is likely not in seconds."""
    if times.size < 3:
        return
    interval = float(np.median(np.diff(times)))
    if interval < SLOW_SAMPLE_INTERVAL:
        return
    span = np.ptp(angles, axis=0)
    step = np.median(np.abs(np.diff(angles, axis=0)), axis=0)
    smooth = (span > 1e-2) & (step < SMOOTH_STEP_FRACTION * span)  # 1e-2 rad: more than noise
    if smooth.any():
        k = int(np.argmax(smooth)) + 1
        warnings.warn(
            f"{where}: the samples are {interval:.3g} s apart, yet psi{k} moves smoothly from "
            f"one to the next ({span[k - 1] / step[k - 1]:.0f} samples across its range): a "
            "pendulum swings within seconds, so the time column is likely in milliseconds; "
            "if so, divide it by 1000",
            TimeUnitWarning,
            stacklevel=3,
        )


def _typical_peak_rate(times, angle):
    """The 99th percentile of ``|d angle / dt|`` between samples (robust to a few glitches)."""
    if angle.size < 2:
        return 0.0
    return float(np.percentile(np.abs(np.diff(angle) / np.diff(times)), 99))


# C0 and C1 control characters and DEL, but not tab: a terminal acts on them
# (an ANSI escape sequence recolours or rewrites the screen).
_CONTROL_RE = re.compile(r"[\x00-\x08\x0a-\x1f\x7f-\x9f]")


def escape_control(text):
    """``text`` with its control characters shown as escapes (``\x1b``), safe to print.

    Messages and descriptions that quote a file's content pass through it, so
    that a comment line holding an ANSI escape sequence is shown, not obeyed.
    """
    return _CONTROL_RE.sub(lambda m: m.group().encode("unicode_escape").decode("ascii"), text)


def _parse_comment(body):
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
                    f"Record.metadata: keys and values must be str, got {_quoted(key)}: "
                    f"{_quoted(value)}"
                )
            if not re.fullmatch(_KEY_PATTERN, key) or not _is_single_line(value):
                raise RecordError(
                    f"Record.metadata: {_quoted(key)}: {_quoted(value)} cannot be written as a "
                    "'# key: value' line (key must be one word, value one line)"
                )
            metadata[key] = value.strip()
        object.__setattr__(self, "metadata", metadata)

        comments = tuple(self.comments)
        for comment in comments:
            if not isinstance(comment, str) or not _is_single_line(comment):
                raise RecordError(f"Record.comments: {_quoted(comment)} is not a single-line str")
            if _parse_comment(comment.strip()) is not None:
                # It would come back as metadata after a write/read round trip.
                raise RecordError(
                    f"Record.comments: {_quoted(comment)} reads as a '# key: value' "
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


def _span(prefix, n):
    """'psi1' for one link, 'psi1..psiN' for more."""
    return f"{prefix}1" if n == 1 else f"{prefix}1..{prefix}{n}"


def _parse_header(where, line_number, header):
    """Map the header row to column positions.

    Returns
    -------
    names : list of str
        The column names as written.
    layout : dict
        ``'t'``: position; ``'psi'``, ``'omega'``, ``'tau'``: dict of link
        index to position; ``'deg'``: set of link indices given in degrees.
    """
    names = [name.strip() for name in header.split(",")]
    at = f"{where}, line {line_number}"
    layout = {"t": None, "psi": {}, "omega": {}, "tau": {}, "deg": set()}
    seen = set()
    for position, name in enumerate(names):
        if name in seen:
            raise RecordError(f"{at}: column {_quoted(name)} appears more than once")
        seen.add(name)
        match = _COLUMN_RE.fullmatch(name)
        kind = match and match["kind"]
        # 't' takes no index, 'omega'/'tau' no '_deg' suffix.
        if match is None or (kind == "t") != (match["index"] is None) or (
            match["deg"] and kind != "psi"
        ):
            shown = _quoted(name) if name else f"(empty, field {position + 1})"
            raise RecordError(
                f"{at}: unknown column {shown}; accepted columns are {_ACCEPTED_COLUMNS}"
            )
        if kind == "t":
            layout["t"] = position
            continue
        index = int(match["index"])
        if kind == "psi":
            if index in layout["psi"]:
                raise RecordError(
                    f"{at}: both psi{index} and psi{index}_deg given; use one of them"
                )
            if match["deg"]:
                layout["deg"].add(index)
        layout[kind][index] = position

    if layout["t"] is None:
        raise RecordError(f"{at}: no time column 't' in header {_quoted(header.strip())}")
    if not layout["psi"]:
        raise RecordError(
            f"{at}: no angle column (psi1 or psi1_deg) in header {_quoted(header.strip())}"
        )
    n_links = max(layout["psi"])
    missing = sorted(set(range(1, n_links + 1)) - set(layout["psi"]))
    if missing:
        raise RecordError(
            f"{at}: angle columns must be {_span('psi', n_links)} without gaps; "
            f"psi{missing[0]} is missing"
        )
    omegas = sorted(layout["omega"])
    if omegas and omegas != list(range(1, n_links + 1)):
        raise RecordError(
            f"{at}: rate columns {', '.join(f'omega{k}' for k in omegas)} do not match "
            f"the {n_links} angle column(s); give {_span('omega', n_links)} or none"
        )
    beyond = sorted(k for k in layout["tau"] if k > n_links)
    if beyond:
        raise RecordError(
            f"{at}: column 'tau{beyond[0]}' names joint {beyond[0]}, but the record "
            f"has only {n_links} link(s) ({_span('psi', n_links)})"
        )
    return names, layout


def _to_float(text):
    """``float(text)``, or ``None`` if `text` is not a number."""
    # float() accepts '1_0' but numpy (the fast path) does not; agree with numpy.
    if "_" in text:
        return None
    try:
        return float(text)
    except ValueError:
        return None


def _scan_rows(where, line_numbers, rows, names):
    """Parse data rows one by one, naming the first bad line.

    The slow path, used only when `numpy.loadtxt` rejects the rows.
    """
    values = np.empty((len(rows), len(names)))
    for i, (line_number, row) in enumerate(zip(line_numbers, rows)):
        at = f"{where}, line {line_number}"
        if row.lstrip().startswith("#"):
            raise RecordError(
                f"{at}: comment line after the header; comments and metadata "
                "must come before the header row"
            )
        fields = row.split(",")
        if len(fields) != len(names):
            raise RecordError(
                f"{at}: expected {len(names)} fields ({','.join(names)}), "
                f"found {len(fields)}: {_quoted(row.strip())}"
            )
        for j, text in enumerate(fields):
            value = _to_float(text)
            if value is None:
                raise RecordError(
                    f"{at}, column {names[j]!r}: {_quoted(text.strip())} is not a number"
                )
            values[i, j] = value
    return values


def _too_large(where, size, max_bytes):
    """The message refusing a file beyond ``max_bytes`` (``size`` None: known only from reading it)."""
    found = "" if size is None else f" ({size / 1e6:.4g} MB)"
    return (f"{where}: the file{found} is larger than the {max_bytes / 1e6:.4g} MB a record is "
            "read to (max_bytes; bayespend --max-record-mb): if it is a record, raise the limit")


def _first_beyond(values, limit):
    """Index (row, column) of the first entry of ``values`` not within ``limit`` (NaN included), or None."""
    bad = np.argwhere(~(np.abs(values) <= limit))
    return tuple(int(i) for i in bad[0]) if bad.size else None


def _check_in_code(record):
    """:func:`read_record`'s limits on a record made in code: jumps, rates, torques.

    The same physics as for a file (:func:`_check_plausible`), with the
    array index in the message instead of the line.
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
        index = _first_beyond(value, limit)
        if index is not None:
            raise RecordError(
                f"Record.{name}[{index[0]}, {index[1]}] = {float(value[index])!r} {unit} is beyond "
                f"{limit:g} {unit}, which no pendulum reaches (a spike or a damaged value)")


def _check_plausible(where, line_numbers, values, layout, times, angles, rates):
    """Refuse angles that jump, or rates that reach, beyond :data:`MAX_RECORD_RATE`.

    A jump may also add a turn (``2 pi``), as a tracker's wrap does, and is
    refused only beyond that: this spares fast-sampled noise.  The sample
    named is the one of the pair farther from its column's median (the
    spike, not its neighbour).
    """
    steps = np.diff(times)[:, None]
    limit = MAX_RECORD_RATE * steps + 2 * np.pi
    with np.errstate(over="ignore", invalid="ignore"):
        jumps = np.abs(np.diff(angles, axis=0))
    bad = np.argwhere(~(jumps <= limit))
    if bad.size:
        pair, k = (int(i) for i in bad[0])
        median = np.median(angles[:, k])
        with np.errstate(over="ignore"):
            row = pair + 1 if abs(angles[pair + 1, k] - median) >= abs(angles[pair, k] - median) \
                else pair
        other = pair if row == pair + 1 else pair + 1
        column = layout["psi"][k + 1]
        name = f"psi{k + 1}_deg" if k + 1 in layout["deg"] else f"psi{k + 1}"
        raise RecordError(
            f"{where}, line {line_numbers[row]}, column {name!r}: {float(values[row, column])!r} "
            f"is {float(jumps[pair, k]):.3g} rad from the angle of line {line_numbers[other]}, "
            f"{float(steps[pair, 0]):.3g} s away: faster than {MAX_RECORD_RATE:g} rad/s, which no "
            "pendulum reaches (a spike or a damaged value)")
    if rates is not None:
        index = _first_beyond(rates, MAX_RECORD_RATE)
        if index is not None:
            row, k = index
            raise RecordError(
                f"{where}, line {line_numbers[row]}, column 'omega{k + 1}': "
                f"{float(rates[row, k])!r} rad/s is beyond {MAX_RECORD_RATE:g} rad/s, which no "
                "pendulum reaches (a spike or a damaged value)")


def read_record(path, *, n_links=None, max_bytes=MAX_RECORD_BYTES):
    """Read and validate a pendulum record CSV file.

    Parameters
    ----------
    path : str or os.PathLike
        The CSV file (format described in the module docstring).
    n_links : int, optional
        Expected number of links; if given, a file with a different number
        of angle columns is rejected.
    max_bytes : int or None
        Largest file read (bytes), :data:`MAX_RECORD_BYTES` by default; a
        larger file is refused before it is read.  None: no limit.

    Returns
    -------
    Record
        With ``angles`` in radians (``psiK_deg`` columns converted) and
        ``torques`` of shape (n_samples, n_links), zero for joints without
        a ``tauK`` column, or ``None`` if the file has no torque columns.

    Raises
    ------
    RecordError
        If the file is missing, larger than ``max_bytes`` or malformed, or
        holds values no pendulum gives (an angle that jumps between two
        samples faster than :data:`MAX_RECORD_RATE`, a rate beyond it); the
        message names the file, the line and/or the column, and the
        offending value.
    TypeError
        If ``path`` is not a str or os.PathLike (the file's contents, say).

    Warns
    -----
    DegreesWarning
        If a radian angle column ``psiK`` exceeds 2 pi in magnitude, which
        suggests degrees mislabelled as radians.
    """
    if not isinstance(path, (str, os.PathLike)):
        # Not os.fspath's bytes either: a bytes object is more often a file's
        # contents than its name, and a message quoting it would be as long.
        raise TypeError(f"read_record: path must be a str or os.PathLike naming the file, "
                        f"got {type(path).__name__}")
    if max_bytes is not None and (isinstance(max_bytes, bool) or int(max_bytes) != max_bytes
                                  or max_bytes < 1):
        raise ValueError(f"read_record: max_bytes must be a positive integer or None, got "
                         f"{max_bytes!r}")
    where = os.fspath(path)
    try:
        size = os.stat(path).st_size
        if max_bytes is not None and size > max_bytes:
            raise RecordError(_too_large(where, size, max_bytes))
        # 'utf-8-sig' drops the byte-order mark some spreadsheet exports add.
        with open(path, encoding="utf-8-sig") as handle:
            # Bounded again: a pipe or a device has no size to check first.
            text = handle.read(-1 if max_bytes is None else max_bytes + 1)
    except FileNotFoundError:
        raise RecordError(f"{where}: no such file") from None
    except OSError as exc:
        raise RecordError(f"{where}: cannot read as a text file ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise RecordError(f"{where}: cannot read as a text file ({exc})") from None
    if max_bytes is not None and len(text) > max_bytes:
        raise RecordError(_too_large(where, None, max_bytes))
    lines = text.splitlines()
    del text  # the lines are all that is parsed: free the text's memory now

    metadata, comments = {}, []
    header_index = None
    for index, line in enumerate(lines):
        stripped = line.strip()
        if not stripped:
            continue
        if not stripped.startswith("#"):
            header_index = index
            break
        body = stripped[1:].strip()
        parsed = _parse_comment(body)
        if parsed is None:
            comments.append(body)
        elif parsed[0] in metadata:
            raise RecordError(
                f"{where}, line {index + 1}: metadata key {_quoted(parsed[0])} given twice"
            )
        else:
            metadata[parsed[0]] = parsed[1]
    if header_index is None:
        what = "is empty" if not any(line.strip() for line in lines) else "has only comment lines"
        raise RecordError(f"{where}: file {what}; expected a header row and data rows")

    names, layout = _parse_header(where, header_index + 1, lines[header_index])
    n_found = len(layout["psi"])
    if n_links is not None and n_links != n_found:
        raise RecordError(
            f"{where}: expected {n_links} link(s) (n_links={n_links}), but the file "
            f"has {n_found} angle column(s): {_span('psi', n_found)}"
        )

    # Keep the 1-based file line of every data row for error messages.
    line_numbers = [i + 1 for i in range(header_index + 1, len(lines)) if lines[i].strip()]
    rows = [lines[i - 1] for i in line_numbers]
    if len(rows) < 2:
        raise RecordError(
            f"{where}: need at least 2 data rows after the header (line "
            f"{header_index + 1}), found {len(rows)}"
        )
    # Fast path: numpy's C parser. Only if it fails (or every row has the
    # wrong field count) rescan in Python to name the bad line.
    try:
        values = np.loadtxt(rows, delimiter=",", comments=None, ndmin=2)
    except ValueError:
        values = None
    if values is None or values.shape[1] != len(names):
        values = _scan_rows(where, line_numbers, rows, names)

    bad = np.argwhere(~np.isfinite(values))
    if bad.size:
        row, column = (int(i) for i in bad[0])
        raise RecordError(
            f"{where}, line {line_numbers[row]}, column {names[column]!r}: "
            f"{float(values[row, column])!r} is not finite (NaN and infinity are not allowed)"
        )
    times = values[:, layout["t"]]
    steps = np.diff(times)
    if np.any(steps <= 0):
        row = int(np.argmax(steps <= 0)) + 1
        previous, current = float(times[row - 1]), float(times[row])
        problem = "repeats" if current == previous else "is less than"
        raise RecordError(
            f"{where}, line {line_numbers[row]}: time {current!r} {problem} the previous "
            f"time {previous!r} (line {line_numbers[row - 1]}); times must be strictly increasing"
        )

    links = range(1, n_found + 1)
    angles = values[:, [layout["psi"][k] for k in links]]
    for k in layout["deg"]:
        angles[:, k - 1] = np.deg2rad(angles[:, k - 1])
    rates = None
    if layout["omega"]:
        rates = values[:, [layout["omega"][k] for k in links]]
    _check_plausible(where, line_numbers, values, layout, times, angles, rates)
    for k in links:
        if k in layout["deg"]:
            continue
        peak = float(np.max(np.abs(angles[:, k - 1])))
        rate = _typical_peak_rate(times, angles[:, k - 1])
        if peak > 2 * np.pi and rate > MAX_PLAUSIBLE_RATE:
            # Beyond 2 pi a link may simply turn over (quietly accepted, see
            # Record.turning_links); degrees read as radians also swing 57x
            # too fast, and that is what gives them away.
            warnings.warn(
                f"{where}, column 'psi{k}': max |psi{k}| = {peak:.6g} and rates near "
                f"{rate:.3g} rad/s: these look like degrees; if so, name the column "
                f"psi{k}_deg",
                DegreesWarning,
                stacklevel=2,
            )
    _check_time_unit(where, times, angles)
    torques = None
    if layout["tau"]:
        torques = np.zeros_like(angles)
        for k, position in layout["tau"].items():
            torques[:, k - 1] = values[:, position]
        index = _first_beyond(torques, MAX_RECORD_TORQUE)
        if index is not None:
            row, k = index
            raise RecordError(
                f"{where}, line {line_numbers[row]}, column 'tau{k + 1}': "
                f"{float(torques[row, k])!r} N m is beyond {MAX_RECORD_TORQUE:g} N m, which no "
                "pendulum's drive reaches (a spike or a damaged value)")

    return Record(
        times=times,
        angles=angles,
        rates=rates,
        torques=torques,
        metadata=metadata,
        source=where,
        comments=tuple(comments),
    )


def write_record(path, record, *, comments=None):
    """Write a record as CSV so that `read_record` returns it exactly.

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
