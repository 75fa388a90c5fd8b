"""The candidate space of an experiment design: what runs could be made next.

A :class:`Candidate` is one run: a registered forcing (``NoForcing`` for a
free swing), a duration, a sampling rate and a start.  :func:`parse_space`
reads ``--space``, :func:`candidate_grid` spans it, and
:func:`planned_candidates` builds the candidates of a run folder's design
with its defaults (:func:`base_experiment`, :func:`default_space`,
:func:`default_starts`); :func:`planned_noise` is the noise the same rig
would measure.  Scored by :mod:`bayespend.analysis.design` and
:mod:`bayespend.analysis.discrimination`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..inference.experiment import state_from_record
from ..inference.saved_model import SavedModel
from ..model.forcing import Forcing, forcing_from_dict

__all__ = ["Candidate", "DEFAULT_POINTS", "base_experiment", "candidate_grid", "default_space",
           "default_starts", "parse_space", "planned_candidates", "planned_noise"]

#: Default grid points per range of ``--space`` (a 2-range space: 100 candidates).
DEFAULT_POINTS = 10


@dataclass(frozen=True)
class Candidate:
    """One experiment that could be run next.

    Attributes
    ----------
    forcing : Forcing
        Registered (its ``to_dict`` is stored); :class:`NoForcing` for a free swing.
    duration : float
        Record length (s).
    rate : float
        Sampling rate (Hz).
    start : tuple of float or None
        Angles then rates (rad, rad/s) at t = 0; None: rest.
    """

    forcing: Forcing
    duration: float
    rate: float
    start: tuple | None = None

    def __post_init__(self):
        if not isinstance(self.forcing, Forcing):
            raise TypeError(f"forcing must be a bayespend Forcing, got {type(self.forcing).__name__}")
        for what, value in (("duration", self.duration), ("rate", self.rate)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{what} must be a positive number, got {value!r}")
        if self.duration * self.rate < 10:
            raise ValueError(f"a {self.duration:g}-s record at {self.rate:g} Hz has fewer than "
                             "10 samples")

    @property
    def n_samples(self) -> int:
        return int(round(self.duration * self.rate)) + 1

    @property
    def label(self) -> str:
        """Short description for tables, e.g. ``square q=2 freq=0.4 phase=0``."""
        spec = self.forcing.to_dict()
        parts = [spec.get("type", "?")] + [f"{k}={v:.4g}" for k, v in spec.items()
                                           if k not in ("type", "joint") and isinstance(v, float)]
        if self.start is not None:
            parts.append("from " + "/".join(f"{np.rad2deg(a):.0f}"
                                            for a in self.start[:len(self.start) // 2]) + " deg")
        return " ".join(parts)

    def to_dict(self) -> dict:
        return {"forcing": self.forcing.to_dict(), "duration": float(self.duration),
                "rate": float(self.rate),
                "start": None if self.start is None else [float(x) for x in self.start]}

    @classmethod
    def from_dict(cls, data: dict) -> "Candidate":
        start = data.get("start")
        return cls(forcing=forcing_from_dict(data["forcing"]), duration=float(data["duration"]),
                   rate=float(data["rate"]), start=None if start is None else tuple(start))


# -- the candidate space ----------------------------------------------------------------

def parse_space(text: str, *, points: int = None) -> dict:
    """Axes of a candidate grid from ``"freq=0.2:1.2,q=0.5:3:6,phase=0"``.

    Each entry is ``name=value``, ``name=low:high`` (``points`` values,
    evenly spaced) or ``name=low:high:k`` (``k`` values).  Without
    ``points``, each range gets as many as keep the grid near 100
    candidates (10 for one or two ranges).

    Returns
    -------
    dict
        Name -> ndarray of values, in the order given.

    Raises
    ------
    ValueError
        On an entry that is not of these forms, a name given twice, a
        range whose end is below its start, or a count below 1.
    """
    entries = [e.strip() for e in str(text).split(",") if e.strip()]
    if not entries:
        raise ValueError("the space is empty: give name=low:high entries, e.g. freq=0.2:1.2")
    parsed = {}
    n_ranges = sum(":" in e for e in entries)
    default = points or max(2, min(DEFAULT_POINTS, int(round(100 ** (1 / max(n_ranges, 1))))))
    for entry in entries:
        name, sep, value = entry.partition("=")
        name = name.strip()
        if not sep or not name.isidentifier():
            raise ValueError(f"space entry {entry!r} is not name=value or name=low:high")
        if name in parsed:
            raise ValueError(f"space entry {name!r} is given twice")
        fields = value.split(":")
        try:
            numbers = [float(f) for f in fields]
        except ValueError:
            raise ValueError(f"space entry {entry!r}: not numbers") from None
        if not all(np.isfinite(numbers)) or len(numbers) > 3:
            raise ValueError(f"space entry {entry!r} is not value, low:high or low:high:k")
        if len(numbers) == 1:
            parsed[name] = np.array(numbers)
            continue
        low, high = numbers[:2]
        k = default if len(numbers) == 2 else numbers[2]
        if high < low:
            raise ValueError(f"space entry {entry!r}: the range ends below its start")
        if k != int(k) or k < 1:
            raise ValueError(f"space entry {entry!r}: the count must be a whole number >= 1")
        parsed[name] = np.linspace(low, high, int(k))
    return parsed


def candidate_grid(base: dict, axes: dict, *, duration: float, rate: float,
                   starts=(None,)) -> list:
    """Every combination of ``axes`` on the forcing ``base``, from each of ``starts``.

    Parameters
    ----------
    base : dict
        A forcing's ``to_dict`` (``{"type": "none"}`` for free swings); the
        axes replace its entries.
    axes : dict
        Name -> values (:func:`parse_space`); names the forcing takes.
    duration, rate : float
    starts : sequence of (array_like of shape (2 n,) or None)

    Returns
    -------
    list of Candidate
    """
    names = list(axes)
    takes = [k for k in base if k not in ("type", "joint")]
    unknown = [n for n in names if n not in takes]
    if unknown:
        raise ValueError(f"the space names {', '.join(unknown)}, which the {base.get('type')} "
                         "forcing does not take (it takes " + (", ".join(takes) or "nothing")
                         + ")")
    grids = np.meshgrid(*[axes[n] for n in names], indexing="ij") if names else []
    combos = np.stack([g.ravel() for g in grids], axis=-1) if names else np.empty((1, 0))
    candidates = []
    for start in starts:
        for row in combos:
            spec = {**base, **{n: float(v) for n, v in zip(names, row)}}
            forcing = forcing_from_dict(spec)
            candidates.append(Candidate(forcing, duration, rate,
                                        None if start is None else tuple(map(float, start))))
    return candidates


def planned_noise(model: SavedModel) -> np.ndarray:
    """The run's noise sd per channel (rad), shape (n_links,): what the same rig would measure next."""
    if model.noise_sd is not None:
        return np.asarray(model.noise_sd, dtype=float)
    if model.noise == "shared":
        return np.full(model.n_links, model.values["sigma"])
    return np.array([model.values[f"sigma{i + 1}"] for i in range(model.n_links)])


def base_experiment(model: SavedModel):
    """The run's own experiment (its first record): forcing spec, duration, rate, start.

    The start is read off the record file where it is still there and the
    record is a free swing (at the start of the stretch fitted); rest for a
    driven record.

    Returns
    -------
    dict with ``forcing`` (its ``to_dict``), ``duration``, ``rate``, ``start`` (or None).
    """
    from ..data.record_reader import read_record

    first = model.fitted_on[0]
    duration = float(first["t_end"] - first["t_start"])
    rate = (int(first["n_samples"]) - 1) / duration
    forcing = dict(first["forcing"])
    start = None
    if forcing.get("type") == "none":
        path = first.get("path")
        if path and Path(path).is_file():
            record = read_record(path)
            # The fitted stretch may begin later than the file (a fit of its first part).
            index = int(np.searchsorted(record.times, float(first["t_start"]) - 1e-9))
            start = tuple(state_from_record(record, min(index, record.n_samples - 1)))
    return {"forcing": forcing, "duration": duration, "rate": rate, "start": start}


def default_space(base: dict) -> dict:
    """The candidate axes around the run's own drive: frequency and amplitude, 0.5x to 2x.

    Empty for a free swing (its candidates are starts) or a forcing that
    is not a periodic drive.
    """
    forcing = base["forcing"]
    if forcing.get("type") in ("none", "table") or "freq" not in forcing:
        return {}
    return {"freq": np.linspace(0.5, 2.0, DEFAULT_POINTS) * float(forcing["freq"]),
            "q": np.linspace(0.5, 2.0, DEFAULT_POINTS) * float(forcing["q"])}


def default_starts(base: dict, n_links: int) -> list:
    """Release states around a free swing's own: its angles scaled 0.25x to 2x, each link alone.

    Angles are kept below 170 deg; the rates are zero.
    """
    start = base["start"]
    if base["forcing"].get("type") != "none":
        return [None]
    if start is None:
        raise ValueError("the run is of a free swing whose record is not a file bayespend can "
                         "read its release off: give the candidates' starts")
    angles = np.asarray(start[:n_links], dtype=float)
    limit = np.deg2rad(170.0)
    starts = []
    for factor in np.linspace(0.25, 2.0, 8):
        starts.append(np.clip(factor * angles, -limit, limit))
    largest = float(np.max(np.abs(angles))) or np.deg2rad(30.0)
    for link in range(n_links):
        one = np.zeros(n_links)
        one[link] = largest
        starts.append(one)
    return [tuple(np.concatenate([a, np.zeros(n_links)])) for a in starts]


def planned_candidates(model, base, *, candidates=None, space=None, forcing=None, starts=None,
                       duration=None, rate=None) -> list:
    """The candidates of a design or a discrimination, each checked against the model.

    ``candidates`` as given, else the grid of ``space`` on ``forcing`` from
    each of ``starts``, defaults as :func:`bayespend.analysis.design.design`
    says; ``base`` is
    :func:`base_experiment` of the model.

    Raises
    ------
    ValueError
        A space the forcing does not take, a free swing from rest, no
        candidates, or a candidate's forcing that contradicts the model.
    """
    if candidates is None:
        spec = base["forcing"] if forcing is None else forcing
        if isinstance(spec, str):
            spec = ({"type": "none"} if spec == "none" else
                    {**{k: v for k, v in base["forcing"].items() if k != "type"}, "type": spec}
                    if base["forcing"].get("type") not in ("none", "table") else
                    {"type": spec, "q": 1.0, "freq": 0.5})
        spec = dict(spec)
        axes = default_space(base) if space is None and spec == base["forcing"] else (
            parse_space(space) if isinstance(space, str) else dict(space or {}))
        if starts is None:
            starts = (default_starts(base, model.n_links) if spec.get("type") == "none"
                      else [None])
        if spec.get("type") == "none" and any(s is None for s in starts):
            raise ValueError("a free swing from rest does not move: give each start")
        candidates = candidate_grid(spec, axes, duration=duration or base["duration"],
                                    rate=rate or base["rate"], starts=starts)
    candidates = list(candidates)
    if not candidates:
        raise ValueError("no candidates to rank")
    for c in candidates:
        model.check_forcing(c.forcing, c.label)
    return candidates
