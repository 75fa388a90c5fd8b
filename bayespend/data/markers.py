"""Marker tracks: link angles from the image coordinates of tracked points.

A video-tracked pendulum gives, per frame, the image coordinates of its
pivot, of each joint and of the tip of the last link.  Link ``i`` runs from
marker ``i - 1`` to marker ``i`` (marker 0 the pivot), and its absolute angle
from the downward vertical is ``psi_i = atan2(dx, d_down)``, with ``dx`` the
horizontal and ``d_down`` the downward component of that vector: positive
when the link swings towards image +x.  Angles are unwrapped in time, so a
link that turns over keeps counting turns (docs/design.md §2).

The track file is a CSV (``#`` comment lines allowed) with a header row:
``t`` (s) or ``frame`` (integer, with ``frame_rate``), then ``x0, y0`` (the
pivot), ``x1, y1``, ..., ``xN, yN`` in pixels (or any length unit).
"""

from __future__ import annotations

import csv
import os
import re

import numpy as np

from .record import Record, RecordError

__all__ = ["read_marker_track", "marker_angles"]

_COORD_RE = re.compile(r"(?P<axis>[xy])(?P<index>[0-9]+)")


def marker_angles(x, y, *, y_axis="down") -> np.ndarray:
    """Absolute link angles from marker coordinates, unwrapped in time.

    Parameters
    ----------
    x, y : array_like, shape (n_frames, n_links + 1)
        Image coordinates of the pivot, the joints and the tip, in order.
    y_axis : {"down", "up"}
        Direction of the image's +y axis (image rows grow downwards in most
        cameras and trackers).

    Returns
    -------
    ndarray, shape (n_frames, n_links)
        ``psi`` (rad) from the downward vertical.
    """
    if y_axis not in ("down", "up"):
        raise ValueError(f"y_axis must be 'down' or 'up', got {y_axis!r}")
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.shape != y.shape or x.ndim != 2 or x.shape[1] < 2:
        raise ValueError(f"x and y must have the same shape (n_frames, n_links + 1 >= 2), "
                         f"got {x.shape} and {y.shape}")
    dx = np.diff(x, axis=1)
    down = np.diff(y, axis=1) * (1.0 if y_axis == "down" else -1.0)
    if np.any(np.hypot(dx, down) == 0):
        frame, link = np.argwhere(np.hypot(dx, down) == 0)[0]
        raise ValueError(f"frame {frame}: markers {link} and {link + 1} coincide; the angle of "
                         f"link {link + 1} is undefined")
    return np.unwrap(np.arctan2(dx, down), axis=0)


def read_marker_track(path, *, y_axis="down", frame_rate=None) -> Record:
    """A record of link angles from a marker-track CSV file.

    Parameters
    ----------
    path : str or path-like
        Columns ``t`` or ``frame``, then ``x0, y0, x1, y1, ..., xN, yN``.
    y_axis : {"down", "up"}
        Direction of the image's +y axis.
    frame_rate : float, optional
        Frames per second, needed (and only allowed) with a ``frame`` column.

    Returns
    -------
    Record
        ``psi1..psiN`` (rad), unwrapped; metadata says where they came from.

    Raises
    ------
    RecordError
        A file that cannot be read, a missing or duplicated column, a cell
        that is not a finite number, times that do not increase.
    """
    where = os.fspath(path)
    try:
        with open(path, encoding="utf-8-sig", newline="") as handle:
            rows = [row for row in csv.reader(line for line in handle
                                              if line.strip() and not line.startswith("#"))]
    except (OSError, UnicodeDecodeError) as exc:
        raise RecordError(f"{where}: cannot read as a text file ({exc})") from None
    if len(rows) < 3:
        raise RecordError(f"{where}: needs a header row and at least two frames")
    header = [name.strip() for name in rows[0]]
    if len(set(header)) != len(header):
        raise RecordError(f"{where}: duplicated column names in {header}")
    try:
        values = np.array([[float(cell) for cell in row] for row in rows[1:]])
    except ValueError:
        raise RecordError(f"{where}: every cell after the header must be a number") from None
    if values.ndim != 2 or values.shape[1] != len(header):
        raise RecordError(f"{where}: every row must have {len(header)} cells")
    if not np.all(np.isfinite(values)):
        raise RecordError(f"{where}: a cell is not a finite number (a lost marker?)")
    columns = dict(zip(header, values.T))
    if ("t" in columns) == ("frame" in columns):
        raise RecordError(f"{where}: give exactly one of the columns t (s) and frame")
    if "frame" in columns:
        if frame_rate is None or not (np.isfinite(frame_rate) and frame_rate > 0):
            raise RecordError(f"{where}: a frame column needs a positive frame rate (--fps)")
        times = columns["frame"] / float(frame_rate)
    else:
        if frame_rate is not None:
            raise RecordError(f"{where}: the file has times (t); do not give a frame rate")
        times = columns["t"]
    indices = sorted({int(m["index"]) for m in map(_COORD_RE.fullmatch, header) if m})
    if not indices or indices != list(range(len(indices))) or len(indices) < 2:
        raise RecordError(f"{where}: expected columns x0, y0 (the pivot), x1, y1, ... xN, yN; "
                          f"got {', '.join(header)}")
    missing = [f"{a}{i}" for i in indices for a in "xy" if f"{a}{i}" not in columns]
    if missing:
        raise RecordError(f"{where}: missing column(s) {', '.join(missing)}")
    x = np.stack([columns[f"x{i}"] for i in indices], axis=1)
    y = np.stack([columns[f"y{i}"] for i in indices], axis=1)
    try:
        angles = marker_angles(x, y, y_axis=y_axis)
    except ValueError as exc:
        raise RecordError(f"{where}: {exc}") from None
    metadata = {"source": f"marker track {os.path.basename(where)}",
                "units": "s, rad; psi from the downward vertical, unwrapped",
                "image_y_axis": y_axis}
    try:
        return Record(times=times, angles=angles, metadata=metadata, source=where)
    except (RecordError, ValueError) as exc:
        raise RecordError(f"{where}: {exc}") from None
