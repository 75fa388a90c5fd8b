"""Reading a pendulum record CSV file: parsing it line by line and checking every value.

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

Every problem found is reported as a
:class:`~bayespend.data.record.RecordError` naming the file, the line
(1-based, counted in the file) and/or the column, and the offending value,
quoted to at most :data:`~bayespend.data.record.QUOTE_LENGTH` characters.
Values no pendulum gives are refused too: an angle that jumps between two
samples faster than :data:`~bayespend.data.record.MAX_RECORD_RATE`, or a
rate beyond it.  A file larger than ``max_bytes``
(:data:`~bayespend.data.record.MAX_RECORD_BYTES` by default) is refused
before it is read.  Nothing in a file is ever evaluated or unpickled.

Its own module because reading a text file, with messages that name its
line and column, is apart from what a record is: the
:class:`~bayespend.data.record.Record` (validated as well when it is made in
code) and its writer are in :mod:`bayespend.data.record`.
"""

import os
import re
import warnings

import numpy as np

from .record import (
    MAX_RECORD_BYTES,
    MAX_RECORD_RATE,
    MAX_RECORD_TORQUE,
    Record,
    RecordError,
    first_beyond,
    parse_comment,
    quoted,
)

__all__ = ["DegreesWarning", "TimeUnitWarning", "read_record"]

_COLUMN_RE = re.compile(r"(?P<kind>t|psi|omega|tau)(?P<index>[1-9][0-9]*)?(?P<deg>_deg)?")
_ACCEPTED_COLUMNS = (
    "t, psi1..psiN (or psi1_deg..psiN_deg), omega1..omegaN, tau1..tauN"
)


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
            raise RecordError(f"{at}: column {quoted(name)} appears more than once")
        seen.add(name)
        match = _COLUMN_RE.fullmatch(name)
        kind = match and match["kind"]
        # 't' takes no index, 'omega'/'tau' no '_deg' suffix.
        if match is None or (kind == "t") != (match["index"] is None) or (
            match["deg"] and kind != "psi"
        ):
            shown = quoted(name) if name else f"(empty, field {position + 1})"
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
        raise RecordError(f"{at}: no time column 't' in header {quoted(header.strip())}")
    if not layout["psi"]:
        raise RecordError(
            f"{at}: no angle column (psi1 or psi1_deg) in header {quoted(header.strip())}"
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
                f"found {len(fields)}: {quoted(row.strip())}"
            )
        for j, text in enumerate(fields):
            value = _to_float(text)
            if value is None:
                raise RecordError(
                    f"{at}, column {names[j]!r}: {quoted(text.strip())} is not a number"
                )
            values[i, j] = value
    return values


def _too_large(where, size, max_bytes):
    """The message refusing a file beyond ``max_bytes`` (``size`` None: known only from reading it)."""
    found = "" if size is None else f" ({size / 1e6:.4g} MB)"
    return (f"{where}: the file{found} is larger than the {max_bytes / 1e6:.4g} MB a record is "
            "read to (max_bytes; bayespend --max-record-mb): if it is a record, raise the limit")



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
        index = first_beyond(rates, MAX_RECORD_RATE)
        if index is not None:
            row, k = index
            raise RecordError(
                f"{where}, line {line_numbers[row]}, column 'omega{k + 1}': "
                f"{float(rates[row, k])!r} rad/s is beyond {MAX_RECORD_RATE:g} rad/s, which no "
                "pendulum reaches (a spike or a damaged value)")



def _checked_arguments(path, max_bytes):
    """``path`` as a str, once it and ``max_bytes`` are of the kinds :func:`read_record` takes."""
    if not isinstance(path, (str, os.PathLike)):
        # Not os.fspath's bytes either: a bytes object is more often a file's
        # contents than its name, and a message quoting it would be as long.
        raise TypeError(f"read_record: path must be a str or os.PathLike naming the file, "
                        f"got {type(path).__name__}")
    if max_bytes is not None and (isinstance(max_bytes, bool) or int(max_bytes) != max_bytes
                                  or max_bytes < 1):
        raise ValueError(f"read_record: max_bytes must be a positive integer or None, got "
                         f"{max_bytes!r}")
    return os.fspath(path)


def _read_lines(path, where, max_bytes):
    """The lines of the text file ``path``, no more than ``max_bytes`` of it read."""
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
    # The lines are all that is parsed: the text's memory is freed on return.
    return text.splitlines()


def _read_preamble(where, lines):
    """The comment lines before the header: ``(metadata, comments, header_index)``.

    ``header_index`` is the 0-based index in ``lines`` of the header row,
    the first line that is neither blank nor a comment.
    """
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
        parsed = parse_comment(body)
        if parsed is None:
            comments.append(body)
        elif parsed[0] in metadata:
            raise RecordError(
                f"{where}, line {index + 1}: metadata key {quoted(parsed[0])} given twice"
            )
        else:
            metadata[parsed[0]] = parsed[1]
    if header_index is None:
        what = "is empty" if not any(line.strip() for line in lines) else "has only comment lines"
        raise RecordError(f"{where}: file {what}; expected a header row and data rows")
    return metadata, comments, header_index


def _data_rows(where, lines, header_index):
    """The non-blank lines after the header, and the 1-based file line of each."""
    # Keep the 1-based file line of every data row for error messages.
    line_numbers = [i + 1 for i in range(header_index + 1, len(lines)) if lines[i].strip()]
    rows = [lines[i - 1] for i in line_numbers]
    if len(rows) < 2:
        raise RecordError(
            f"{where}: need at least 2 data rows after the header (line "
            f"{header_index + 1}), found {len(rows)}"
        )
    return line_numbers, rows


def _parse_values(where, line_numbers, rows, names):
    """The data rows as numbers, shape (n_rows, len(names)), every one finite."""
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
    return values


def _check_times(where, line_numbers, times):
    """Refuse times that are not strictly increasing, naming the line."""
    steps = np.diff(times)
    if np.any(steps <= 0):
        row = int(np.argmax(steps <= 0)) + 1
        previous, current = float(times[row - 1]), float(times[row])
        problem = "repeats" if current == previous else "is less than"
        raise RecordError(
            f"{where}, line {line_numbers[row]}: time {current!r} {problem} the previous "
            f"time {previous!r} (line {line_numbers[row - 1]}); times must be strictly increasing"
        )


def _angles_and_rates(values, layout):
    """The angle columns in radians (``psiK_deg`` converted), and the rate columns or None."""
    links = range(1, len(layout["psi"]) + 1)
    angles = values[:, [layout["psi"][k] for k in links]]
    for k in layout["deg"]:
        angles[:, k - 1] = np.deg2rad(angles[:, k - 1])
    rates = None
    if layout["omega"]:
        rates = values[:, [layout["omega"][k] for k in links]]
    return angles, rates


def _warn_of_degrees(where, times, angles, layout):
    """Warn (:class:`DegreesWarning`) of a radian column that looks like degrees."""
    for k in range(1, angles.shape[1] + 1):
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
                stacklevel=3,  # the caller of read_record
            )


def _torques(where, line_numbers, values, layout, angles):
    """The torque columns, zero for joints without one, or None; none beyond the limit."""
    if not layout["tau"]:
        return None
    torques = np.zeros_like(angles)
    for k, position in layout["tau"].items():
        torques[:, k - 1] = values[:, position]
    index = first_beyond(torques, MAX_RECORD_TORQUE)
    if index is not None:
        row, k = index
        raise RecordError(
            f"{where}, line {line_numbers[row]}, column 'tau{k + 1}': "
            f"{float(torques[row, k])!r} N m is beyond {MAX_RECORD_TORQUE:g} N m, which no "
            "pendulum's drive reaches (a spike or a damaged value)")
    return torques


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
    where = _checked_arguments(path, max_bytes)
    lines = _read_lines(path, where, max_bytes)
    metadata, comments, header_index = _read_preamble(where, lines)
    names, layout = _parse_header(where, header_index + 1, lines[header_index])
    n_found = len(layout["psi"])
    if n_links is not None and n_links != n_found:
        raise RecordError(
            f"{where}: expected {n_links} link(s) (n_links={n_links}), but the file "
            f"has {n_found} angle column(s): {_span('psi', n_found)}"
        )
    line_numbers, rows = _data_rows(where, lines, header_index)
    values = _parse_values(where, line_numbers, rows, names)
    times = values[:, layout["t"]]
    _check_times(where, line_numbers, times)
    angles, rates = _angles_and_rates(values, layout)
    _check_plausible(where, line_numbers, values, layout, times, angles, rates)
    _warn_of_degrees(where, times, angles, layout)
    _check_time_unit(where, times, angles)
    torques = _torques(where, line_numbers, values, layout, angles)
    return Record(
        times=times,
        angles=angles,
        rates=rates,
        torques=torques,
        metadata=metadata,
        source=where,
        comments=tuple(comments),
    )
