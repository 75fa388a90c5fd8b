"""Drive torques.

A forcing is a known torque acting in one or more joints.  Each forcing says
where it is discontinuous (:meth:`Forcing.breakpoints`) so that the
integrators can stop there instead of stepping across a jump, which would
cost them their order of accuracy.

Sign convention of the square wave (the reference experiment)::

    f(t) = q * sign(sin(2 pi freq t + phase))

The contract with the fast simulator (:meth:`Forcing.kernel_form`): the
built-in forcings have compiled forms; any other subclass only defines
:meth:`Forcing.joint_torques` (and :meth:`Forcing.breakpoints` where it jumps)
and runs on the fast path as its torque sampled on a fine uniform grid,
never as zero torque.

The contract with records and run folders (:meth:`Forcing.to_dict`,
:func:`forcing_from_dict`): a subclass that sets ``type_name`` is
registered under it in :data:`FORCING_TYPES` when the class is created, and
is rebuilt from its description as ``cls(**parameters)``.  A forcing whose
class is not registered refuses :meth:`Forcing.to_dict`, so that nothing
writes it down as some other forcing.
"""

from __future__ import annotations

import functools
import inspect
import json
import math
import re
from typing import NamedTuple

import numpy as np

from ._compiled import KIND_NONE, KIND_SAMPLED, KIND_SINE, KIND_SQUARE, KIND_TABLE
from ._spec import build

__all__ = [
    "Forcing",
    "KernelForcing",
    "NoForcing",
    "PeriodicDrive",
    "SquareWave",
    "SineWave",
    "TabulatedTorque",
    "forcing_from_dict",
    "forcing_from_record",
    "forcing_metadata",
    "FORCING_TYPES",
    "joint_torques_at",
    "breakpoints_at",
]

#: Registered forcing classes by ``type_name``: what :func:`forcing_from_dict`,
#: record metadata and run folders can name.
FORCING_TYPES: dict[str, type] = {}

_TYPE_NAME = re.compile(r"[a-z][a-z0-9_]*")

#: Sampling step of a forcing without a compiled form, as a fraction of the
#: simulator's step: linear interpolation between samples then misses a
#: smooth torque by about (step / 4)^2 / 8 times its second derivative.
SAMPLING_FRACTION = 0.25


class KernelForcing(NamedTuple):
    """A forcing in the form the compiled kernels take.

    Attributes
    ----------
    kind : int
        One of the drive kind codes of :mod:`bayespend.model._compiled`.
    params : ndarray, shape (4,)
        ``q, freq, phase, joint - 1`` of a periodic drive.
    table_times : ndarray
        Node times of a measured table, or ``[t_first, step]`` of a sampled drive.
    table_torques : ndarray, shape (m, n_links)
    """

    kind: int
    params: np.ndarray
    table_times: np.ndarray
    table_torques: np.ndarray


class Forcing:
    """Base class: a torque in the joints as a function of time.

    A subclass defines :meth:`joint_torques` and, where the torque jumps or
    kinks, :meth:`breakpoints`.  That is all the fast simulator needs: it
    samples the torque (:meth:`kernel_form`).  A subclass that defines
    neither ``joint_torques`` nor ``kernel_form`` is refused when the class
    is created.
    """

    #: The name records and run folders give this forcing; set it to register
    #: the class (:data:`FORCING_TYPES`).
    type_name = None

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if (cls.joint_torques is Forcing.joint_torques
                and cls.kernel_form is Forcing.kernel_form):
            raise TypeError(f"{cls.__name__} must define joint_torques (the torque in each "
                            "joint as a function of time)")
        name = cls.__dict__.get("type_name")
        if name is None:
            return
        if not isinstance(name, str) or not _TYPE_NAME.fullmatch(name):
            raise ValueError(f"{cls.__name__}.type_name must be lower-case letters, digits and "
                             f"underscores, starting with a letter; got {name!r}")
        known = FORCING_TYPES.get(name)
        if known is not None and (known.__module__, known.__qualname__) != (cls.__module__,
                                                                            cls.__qualname__):
            raise ValueError(f"type_name {name!r} of {cls.__qualname__} is taken by "
                             f"{known.__module__}.{known.__qualname__}")
        # The same class defined again (a notebook cell run twice) replaces itself.
        FORCING_TYPES[name] = cls

    @classmethod
    def registered(cls) -> bool:
        """Whether this class is the one :data:`FORCING_TYPES` holds under its ``type_name``."""
        return cls.type_name is not None and FORCING_TYPES.get(cls.type_name) is cls

    def joint_torques(self, t, n_links: int, *, phase_shift: float = 0.0) -> np.ndarray:
        """Torques acting in the joints.

        Parameters
        ----------
        t : array_like, shape (m,) or scalar
            Times (s).
        n_links : int
        phase_shift : float
            Added to the drive's phase (the ``forcing_phase`` extension).

        Returns
        -------
        ndarray, shape (m, n_links) or (n_links,)
        """
        raise NotImplementedError

    def breakpoints(self, t_start: float, t_end: float, *, phase_shift: float = 0.0) -> np.ndarray:
        """Times in the open interval ``(t_start, t_end)`` where the torque jumps or kinks.

        Returns
        -------
        ndarray, shape (k,), sorted
        """
        return np.empty(0)

    def to_dict(self) -> dict:
        """JSON-serialisable description; inverse of :func:`forcing_from_dict`.

        ``{"type": type_name, **parameters}``, the parameters those of the
        constructor.  A subclass with parameters defines it.

        Raises
        ------
        TypeError
            The class is not registered (no ``type_name`` of its own), or has
            parameters it does not describe.
        """
        self._check_registered()
        raise TypeError(f"{type(self).__name__} must define to_dict: its type_name and the "
                        "parameters its constructor takes")

    def _check_registered(self):
        if not type(self).registered():
            raise TypeError(
                f"{type(self).__name__} is not a registered forcing, so no record or run folder "
                "can name it: give the class a type_name of its own (and a to_dict of its "
                "constructor's parameters)")

    def kernel_form(self, n_links: int, t_start: float, t_end: float, *,
                    max_step: float, phase_shift: float = 0.0) -> KernelForcing:
        """This forcing as the compiled kernels take it, on ``[t_start, t_end]``.

        Without a compiled form of its own, the torque of :meth:`joint_torques`
        sampled every ``SAMPLING_FRACTION * max_step`` and interpolated
        linearly; jumps must be listed by :meth:`breakpoints`, where the
        simulator stops.

        Parameters
        ----------
        n_links : int
        t_start, t_end : float
            The simulated interval (s).
        max_step : float
            Largest step of the simulator (s).
        phase_shift : float
            Added to a drive's phase (the ``forcing_phase`` extension).

        Returns
        -------
        KernelForcing
        """
        step = SAMPLING_FRACTION * max_step
        count = max(2, int(np.ceil((t_end - t_start) / step)) + 2)
        grid = t_start + step * np.arange(count)
        torques = joint_torques_at(self, grid, n_links, phase_shift)
        return KernelForcing(KIND_SAMPLED, np.array([0.0, 0.0, 0.0, 0.0]),
                             np.array([t_start, step]), np.ascontiguousarray(torques))

    def __repr__(self):
        try:
            items = self.to_dict().items()
        except TypeError:  # not registered: nothing to describe it by
            return f"{type(self).__name__}()"
        args = ", ".join(f"{k}={v!r}" for k, v in items if k != "type")
        return f"{type(self).__name__}({args})"


@functools.lru_cache(maxsize=None)
def _takes_phase_shift(function) -> bool:
    """Whether ``function`` (a class's method: cached, as the SciPy path asks at every step) takes ``phase_shift``."""
    parameters = inspect.signature(function).parameters.values()
    return any(p.name == "phase_shift" or p.kind is p.VAR_KEYWORD for p in parameters)


def breakpoints_at(forcing: Forcing, t_start: float, t_end: float,
                   phase_shift: float = 0.0) -> np.ndarray:
    """``forcing.breakpoints(t_start, t_end)``, shifted by ``phase_shift`` as :func:`joint_torques_at` is."""
    if phase_shift == 0.0:
        return np.asarray(forcing.breakpoints(t_start, t_end), dtype=float)
    if not _takes_phase_shift(type(forcing).breakpoints):
        raise ValueError(f"forcing_phase and forcing_delay shift the drive's phase, but "
                         f"{type(forcing).__name__}.breakpoints takes no phase_shift")
    return np.asarray(forcing.breakpoints(t_start, t_end, phase_shift=phase_shift), dtype=float)


def joint_torques_at(forcing: Forcing, t, n_links: int, phase_shift: float = 0.0) -> np.ndarray:
    """``forcing.joint_torques(t, n_links)``, its phase shifted by ``phase_shift`` where not zero.

    A subclass's ``joint_torques(t, n_links)`` need not take ``phase_shift``
    (CONTRIBUTING's recipe): it is then called without it, and a shift it
    cannot take is refused rather than dropped.

    Every simulator (the fast path's sampled table, the SciPy reference at
    each step) takes a forcing's torques through here, so that a
    ``joint_torques`` that returns the wrong shape or non-finite torques is
    refused alike on every path.

    Returns
    -------
    ndarray of float, shape ``np.shape(t) + (n_links,)``

    Raises
    ------
    ValueError
        A non-zero ``phase_shift`` for a ``joint_torques`` that takes none,
        or torques not finite or not of that shape.
    """
    if phase_shift == 0.0:
        torques = forcing.joint_torques(t, n_links)
    elif not _takes_phase_shift(type(forcing).joint_torques):
        raise ValueError(f"forcing_phase and forcing_delay shift the drive's phase, but "
                         f"{type(forcing).__name__}.joint_torques takes no phase_shift")
    else:
        torques = forcing.joint_torques(t, n_links, phase_shift=phase_shift)
    return _checked_torques(forcing, t, n_links, torques)


def _checked_torques(forcing, t, n_links, torques):
    """``torques`` as a float array, refused unless finite and of shape ``np.shape(t) + (n_links,)``."""
    expected = np.shape(t) + (n_links,)
    said = (f"{type(forcing).__name__}.joint_torques(t, {n_links}) must return finite torques of "
            f"shape {expected} (that of t, then one per joint), got")
    try:
        array = np.asarray(torques, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{said} {type(torques).__name__}") from None
    if array.shape != expected:
        raise ValueError(f"{said} shape {array.shape}")
    bad = np.argwhere(~np.isfinite(array))
    if bad.size:
        index = tuple(int(i) for i in bad[0])
        at = float(np.asarray(t, dtype=float)[index[:-1]])
        raise ValueError(f"{said} {float(array[index])!r} in joint {index[-1] + 1} at t = {at:g} s")
    return array


class NoForcing(Forcing):
    """No drive: free swing."""

    type_name = "none"

    def joint_torques(self, t, n_links, *, phase_shift=0.0):
        return np.zeros(np.shape(t) + (n_links,))

    def to_dict(self):
        self._check_registered()
        return {"type": "none"}

    def kernel_form(self, n_links, t_start, t_end, *, max_step, phase_shift=0.0):
        return KernelForcing(KIND_NONE, np.zeros(4), np.zeros(1), np.zeros((1, n_links)))


class PeriodicDrive(Forcing):
    """A periodic drive of amplitude ``q`` and frequency ``freq`` acting in one joint.

    The base of :class:`SquareWave` and :class:`SineWave`; the drive
    extensions (``forcing_lag``, ``forcing_phase``) act on these.  A subclass
    defines ``_drive(t, phase_shift)`` (the torque in the driven joint) or
    ``joint_torques``, and ``type_name`` to be named in records and run
    folders.  The built-in ones set ``kind``, their compiled code; any other
    runs on the fast path sampled (:meth:`Forcing.kernel_form`), its phase
    shifted as on the SciPy path, while ``forcing_lag``, which only the
    compiled drives carry, is refused for it.
    """

    kind = None

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if cls._drive is PeriodicDrive._drive and cls.joint_torques is PeriodicDrive.joint_torques:
            raise TypeError(f"{cls.__name__} must define _drive(t, phase_shift), the torque in "
                            "the driven joint, or joint_torques")

    @property
    def compiled(self) -> bool:
        """Whether the kernels have this drive's own form (square and sine); else it is sampled."""
        return self.kind is not None

    def __init__(self, q: float, freq: float, phase: float = 0.0, *, joint: int = 1):
        for name, value in (("q", q), ("freq", freq), ("phase", phase)):
            if isinstance(value, bool) or not np.isfinite(value):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
        if freq <= 0:
            raise ValueError(f"freq must be positive, got {freq!r}")
        if isinstance(joint, bool) or int(joint) != joint or joint < 1:
            raise ValueError(f"joint must be a positive integer (1-based), got {joint!r}")
        self.q = float(q)
        self.freq = float(freq)
        self.phase = float(phase)
        self.joint = int(joint)

    def _check_joint(self, n_links):
        if self.joint > n_links:
            raise ValueError(f"the drive acts in joint {self.joint} but the chain has {n_links} link(s)")

    def _drive(self, t, phase_shift):
        raise NotImplementedError

    def joint_torques(self, t, n_links, *, phase_shift=0.0):
        self._check_joint(n_links)
        t = np.asarray(t, dtype=float)
        out = np.zeros(t.shape + (n_links,))
        out[..., self.joint - 1] = self._drive(t, phase_shift)
        return out

    def to_dict(self):
        self._check_registered()
        return {"type": self.type_name, "q": self.q, "freq": self.freq,
                "phase": self.phase, "joint": self.joint}

    def kernel_form(self, n_links, t_start, t_end, *, max_step, phase_shift=0.0):
        self._check_joint(n_links)
        if not self.compiled:
            return super().kernel_form(n_links, t_start, t_end, max_step=max_step,
                                       phase_shift=phase_shift)
        params = np.array([self.q, self.freq, self.phase + phase_shift, self.joint - 1],
                          dtype=float)
        return KernelForcing(self.kind, params, np.zeros(1), np.zeros((1, n_links)))


class SquareWave(PeriodicDrive):
    """Square torque ``q * sign(sin(2 pi freq t + phase))`` in one joint.

    Parameters
    ----------
    q : float
        Amplitude (N m).
    freq : float
        Frequency (Hz).
    phase : float
        Initial phase (rad).
    joint : int
        Joint the torque acts in (1-based; the reference rig drives joint 1).
    """

    kind = KIND_SQUARE
    type_name = "square"

    def _drive(self, t, phase_shift):
        return self.q * np.sign(np.sin(2 * np.pi * self.freq * t + self.phase + phase_shift))

    def breakpoints(self, t_start, t_end, *, phase_shift=0.0):
        # sin(2 pi f t + phi) = 0  <=>  t = (k pi - phi) / (2 pi f)
        phi = self.phase + phase_shift
        scale = 2 * np.pi * self.freq
        k_first = np.floor((scale * t_start + phi) / np.pi) + 1
        k_last = np.ceil((scale * t_end + phi) / np.pi) - 1
        times = (np.arange(k_first, k_last + 1) * np.pi - phi) / scale
        return times[(times > t_start) & (times < t_end)]


class SineWave(PeriodicDrive):
    """Sinusoidal torque ``q * sin(2 pi freq t + phase)`` in one joint.

    Parameters are those of :class:`SquareWave`.
    """

    kind = KIND_SINE
    type_name = "sine"

    def _drive(self, t, phase_shift):
        return self.q * np.sin(2 * np.pi * self.freq * t + self.phase + phase_shift)


class TabulatedTorque(Forcing):
    """Measured joint torques, linearly interpolated in time.

    Outside the table the end values are held.

    Parameters
    ----------
    times : array_like, shape (m,)
        Strictly increasing times (s).
    torques : array_like, shape (m, n_links) or (m,)
        Torque in each joint (N m); a 1-D array is the torque in joint 1.
    """

    type_name = "table"

    def __init__(self, times, torques):
        times = np.asarray(times, dtype=float)
        torques = np.asarray(torques, dtype=float)
        if torques.ndim == 1:
            torques = torques[:, None]
        if times.ndim != 1 or times.size < 2:
            raise ValueError("times must be a 1-D array with at least 2 entries")
        if torques.ndim != 2 or torques.shape[0] != times.size:
            raise ValueError(
                f"torques must have shape ({times.size}, n_links), got {torques.shape}")
        if not (np.all(np.isfinite(times)) and np.all(np.isfinite(torques))):
            raise ValueError("times and torques must be finite")
        if np.any(np.diff(times) <= 0):
            raise ValueError("times must be strictly increasing")
        self.times = times
        self.torques = torques

    @classmethod
    def from_record(cls, record):
        """The ``tau`` columns of a :class:`~bayespend.data.record.Record`."""
        if record.torques is None:
            raise ValueError("the record has no tau columns to take a tabulated torque from")
        return cls(record.times, record.torques)

    def _padded(self, n_links):
        if self.torques.shape[1] > n_links:
            raise ValueError(
                f"the table has torques for {self.torques.shape[1]} joints but the chain "
                f"has {n_links} link(s)")
        out = np.zeros((self.times.size, n_links))
        out[:, :self.torques.shape[1]] = self.torques
        return out

    def joint_torques(self, t, n_links, *, phase_shift=0.0):
        table = self._padded(n_links)
        t = np.asarray(t, dtype=float)
        return np.stack([np.interp(t, self.times, table[:, j]) for j in range(n_links)], axis=-1)

    def breakpoints(self, t_start, t_end, *, phase_shift=0.0):
        # Linear interpolation has kinks at the table nodes.
        return self.times[(self.times > t_start) & (self.times < t_end)]

    def to_dict(self):
        self._check_registered()
        return {"type": "table", "times": self.times.tolist(), "torques": self.torques.tolist()}

    def __repr__(self):
        return (f"TabulatedTorque({self.times.size} samples, t = {self.times[0]:g}.."
                f"{self.times[-1]:g} s, {self.torques.shape[1]} joint(s))")

    def kernel_form(self, n_links, t_start, t_end, *, max_step, phase_shift=0.0):
        return KernelForcing(KIND_TABLE, np.zeros(4), self.times, self._padded(n_links))


def forcing_from_dict(spec: dict) -> Forcing:
    """Build a forcing from the output of :meth:`Forcing.to_dict`: any type in :data:`FORCING_TYPES`."""
    return build(spec, FORCING_TYPES, "forcing")


#: Free-text forcing metadata: ``square q=2 freq=0.4 phase=0.163``.
_FORCING_TEXT = re.compile(r"(?P<type>[A-Za-z_]+)((?:\s+[A-Za-z_]+\s*=\s*\S+)*)\s*")
_FORCING_ITEM = re.compile(r"([A-Za-z_]+)\s*=\s*(\S+)")


def forcing_metadata(said: str) -> dict | None:
    """A record's ``# forcing:`` line as a dict: ``type`` and the numbers it gives.

    Parameters
    ----------
    said : str
        The line's value: ``none``, the JSON of :meth:`Forcing.to_dict` (as
        :func:`bayespend.synthetic_record` writes), or free text
        ``square q=2 freq=0.4 phase=0.163``.

    Returns
    -------
    dict or None
        None for prose, which says nothing to check against.

    Raises
    ------
    ValueError
        A number that is not finite, or JSON nested too deeply to read.
    """
    if said.strip() == "none":
        return {"type": "none"}
    try:
        spec = json.loads(said)
    except RecursionError:
        raise ValueError("the forcing metadata is nested too deeply to read") from None
    except json.JSONDecodeError:
        match = _FORCING_TEXT.fullmatch(said.strip())
        if match is None:
            return None
        spec = {"type": match["type"]}
        for key, value in _FORCING_ITEM.findall(match.group(2)):
            try:
                spec[key] = float(value)
            except ValueError:
                spec[key] = value
    if not isinstance(spec, dict) or "type" not in spec:
        return None
    for key in ("q", "freq", "phase"):
        value = spec.get(key, 0.0)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"the forcing metadata gives {key} = {json.dumps(value)[:40]}, "
                             "not a finite number")
    return spec


def forcing_from_record(record) -> Forcing | None:
    """The forcing a record says drove it: its ``tau`` columns, else its metadata.

    Parameters
    ----------
    record : Record

    Returns
    -------
    Forcing or None
        A :class:`TabulatedTorque` from the ``tau`` columns; else the forcing
        of the metadata key ``forcing`` (:func:`forcing_metadata`) when it
        names a drive and gives all its numbers; else None (the record does
        not say, or not all of it).

    Raises
    ------
    ValueError
        Metadata that :func:`forcing_metadata` refuses, or a drive named in
        full with values or keys it does not take.
    """
    if record.torques is not None:
        return TabulatedTorque.from_record(record)
    said = record.metadata.get("forcing")
    spec = None if said is None else forcing_metadata(said)
    if spec is None:
        return None
    if spec["type"] not in FORCING_TYPES:
        return None  # a type no forcing has: the record does not say one
    if issubclass(FORCING_TYPES[spec["type"]], PeriodicDrive):
        if not {"q", "freq", "phase"} <= set(spec):
            return None
        if isinstance(spec.get("joint"), float) and spec["joint"].is_integer():
            spec["joint"] = int(spec["joint"])  # free text reads every number as a float
    # A drive it names in full but with values or keys no drive takes is an
    # error of the record, said as such (not "the record says no forcing").
    return forcing_from_dict(spec)
