"""Drive torques.

A forcing is a known torque acting in one or more joints.  Each forcing says
where it is discontinuous (:meth:`Forcing.breakpoints`) so that the
integrators can stop there instead of stepping across a jump, which would
cost them their order of accuracy.

Sign convention of the square wave (the reference experiment)::

    f(t) = q * sign(sin(2 pi freq t + phase))
"""

from __future__ import annotations

import numpy as np

from ._spec import build

__all__ = [
    "Forcing",
    "NoForcing",
    "SquareWave",
    "SineWave",
    "TabulatedTorque",
    "forcing_from_dict",
    "forcing_from_record",
]

# Codes shared with the compiled kernels.
KIND_NONE, KIND_SQUARE, KIND_SINE, KIND_TABLE = 0, 1, 2, 3


class Forcing:
    """Base class: a torque in the joints as a function of time.

    Subclasses define :meth:`joint_torques` and, if discontinuous,
    :meth:`breakpoints`.
    """

    kind = KIND_NONE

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
        return np.zeros(np.shape(t) + (n_links,))

    def breakpoints(self, t_start: float, t_end: float, *, phase_shift: float = 0.0) -> np.ndarray:
        """Times in the open interval ``(t_start, t_end)`` where the torque jumps or kinks.

        Returns
        -------
        ndarray, shape (k,), sorted
        """
        return np.empty(0)

    def to_dict(self) -> dict:
        """JSON-serialisable description; inverse of :func:`forcing_from_dict`."""
        return {"type": "none"}

    def _kernel_args(self, n_links):
        """(kind, params, table_times, table_torques) for the compiled kernels."""
        return self.kind, np.zeros(4), np.zeros(1), np.zeros((1, n_links))

    def __repr__(self):
        args = ", ".join(f"{k}={v!r}" for k, v in self.to_dict().items() if k != "type")
        return f"{type(self).__name__}({args})"


class NoForcing(Forcing):
    """No drive: free swing."""


class _PeriodicDrive(Forcing):
    """A drive of amplitude ``q`` and frequency ``freq`` acting in one joint."""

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
        return {"type": self.type_name, "q": self.q, "freq": self.freq,
                "phase": self.phase, "joint": self.joint}

    def _kernel_args(self, n_links):
        self._check_joint(n_links)
        params = np.array([self.q, self.freq, self.phase, self.joint - 1], dtype=float)
        return self.kind, params, np.zeros(1), np.zeros((1, n_links))


class SquareWave(_PeriodicDrive):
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


class SineWave(_PeriodicDrive):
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

    kind = KIND_TABLE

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
        """The ``tau`` columns of a :class:`~bayespend.data.Record`."""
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
        return {"type": "table", "times": self.times.tolist(), "torques": self.torques.tolist()}

    def __repr__(self):
        return (f"TabulatedTorque({self.times.size} samples, t = {self.times[0]:g}.."
                f"{self.times[-1]:g} s, {self.torques.shape[1]} joint(s))")

    def _kernel_args(self, n_links):
        return self.kind, np.zeros(4), self.times, self._padded(n_links)


def forcing_from_dict(spec: dict) -> Forcing:
    """Build a forcing from the output of :meth:`Forcing.to_dict`."""
    builders = {"none": NoForcing, "square": SquareWave, "sine": SineWave, "table": TabulatedTorque}
    return build(spec, builders, "forcing")


def forcing_from_record(record) -> Forcing | None:
    """The forcing a record says drove it: its ``tau`` columns, else its metadata.

    Parameters
    ----------
    record : Record

    Returns
    -------
    Forcing or None
        A :class:`TabulatedTorque` from the ``tau`` columns; else the forcing
        of the metadata key ``forcing`` when it holds :meth:`Forcing.to_dict`
        JSON (as :func:`bayespend.synthetic_record` writes) or ``none``; else
        None (the record does not say).
    """
    import json

    if record.torques is not None:
        return TabulatedTorque.from_record(record)
    said = record.metadata.get("forcing")
    if said is None:
        return None
    if said.strip() == "none":
        return NoForcing()
    try:
        spec = json.loads(said)
    except json.JSONDecodeError:
        return None  # free text
    return forcing_from_dict(spec) if isinstance(spec, dict) and "type" in spec else None
