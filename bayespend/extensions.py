"""Model extensions: physical effects beyond the rigid, viscously damped chain.

Each extension has a fixed name (used in every output) and enters at a
documented place:

==================  =========  =====================================================
name                where      term
==================  =========  =====================================================
coulomb_friction    joint j    joint torque ``-F_j tanh(w_j / eps)``, ``w_j`` the
                               relative rate of joint j
quadratic_drag      link i     generalised force ``-d_i psi_i' |psi_i'|``
joint_stiffness     joint j    joint torque ``-k_j (psi_j - psi_(j-1))``, psi_0 = 0
forcing_lag         drive      applied torque ``u`` follows the command ``f``
                               through ``T u' = f - u`` (``u = 0`` at the start)
forcing_phase       drive      the drive's phase is ``phase + dphi``
sensor_offset       channel i  measured angle ``psi_i + b_i``
sensor_gain         channel i  measured angle ``(1 + s_i) psi_i``
==================  =========  =====================================================

A joint torque acts on link j and, with the opposite sign, on link j - 1.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

__all__ = ["EXTENSION_NAMES", "Extensions", "extension_parameters", "parse_extension_parameter",
           "placement"]

#: Names of the model extensions, as used in outputs.
EXTENSION_NAMES = (
    "coulomb_friction",
    "quadratic_drag",
    "joint_stiffness",
    "forcing_lag",
    "forcing_phase",
    "sensor_offset",
    "sensor_gain",
)

_PER_LINK = ("coulomb_friction", "quadratic_drag", "joint_stiffness", "sensor_offset", "sensor_gain")
_SCALAR = ("forcing_lag", "forcing_phase")

#: What each per-placement extension is placed on, for outputs ("joint 2").
_PLACED_ON = {"coulomb_friction": "joint", "quadratic_drag": "link", "joint_stiffness": "joint",
              "sensor_offset": "channel", "sensor_gain": "channel"}
#: Extensions whose coefficient cannot be negative.
NON_NEGATIVE = ("coulomb_friction", "quadratic_drag", "joint_stiffness", "forcing_lag")

#: Default smoothing rate of the Coulomb friction (rad/s).
COULOMB_EPS = 1e-3


@dataclass(frozen=True)
class Extensions:
    """Coefficients of the model extensions of an ``n_links`` chain.

    Build with :meth:`from_dict`; all coefficients zero means the plain model.

    Attributes
    ----------
    n_links : int
    coulomb_friction, quadratic_drag, joint_stiffness : ndarray, shape (n_links,)
        ``F_j`` (N m), ``d_i`` (kg m^2), ``k_j`` (N m / rad).
    forcing_lag : float
        ``T`` (s).
    forcing_phase : float
        ``dphi`` (rad).
    sensor_offset, sensor_gain : ndarray, shape (n_links,)
        ``b_i`` (rad) and ``s_i`` (dimensionless).
    coulomb_eps : float
        Smoothing rate ``eps`` of the friction (rad/s).
    """

    n_links: int
    coulomb_friction: np.ndarray
    quadratic_drag: np.ndarray
    joint_stiffness: np.ndarray
    forcing_lag: float
    forcing_phase: float
    sensor_offset: np.ndarray
    sensor_gain: np.ndarray
    coulomb_eps: float = COULOMB_EPS

    @classmethod
    def from_dict(cls, values: dict | None, n_links: int, *, coulomb_eps: float = COULOMB_EPS):
        """Coefficients from a mapping of extension name to value.

        Parameters
        ----------
        values : dict or None
            Extension name -> coefficient: a scalar for ``forcing_lag`` and
            ``forcing_phase``; for the others an array of ``n_links`` entries
            (one per joint, link or channel) or a scalar used for all.
        n_links : int
        coulomb_eps : float

        Returns
        -------
        Extensions
        """
        if isinstance(values, Extensions):
            if values.n_links != n_links:
                raise ValueError(f"extensions are for {values.n_links} links, the model has {n_links}")
            return values
        values = dict(values or {})
        unknown = sorted(set(values) - set(EXTENSION_NAMES))
        if unknown:
            raise ValueError(
                f"unknown extension(s) {', '.join(unknown)}; expected names from "
                f"{', '.join(EXTENSION_NAMES)}")
        kwargs = {}
        for name in _PER_LINK:
            raw = values.get(name, 0.0)
            value = np.full(n_links, float(raw)) if np.ndim(raw) == 0 else np.asarray(raw, dtype=float)
            if value.shape != (n_links,):
                raise ValueError(f"{name} needs {n_links} entries (one per joint/link/channel), "
                                 f"got shape {value.shape}")
            kwargs[name] = value
        for name in _SCALAR:
            value = values.get(name, 0.0)
            if np.ndim(value) != 0:
                raise ValueError(f"{name} is a single number, got {value!r}")
            kwargs[name] = float(value)
        ext = cls(n_links=n_links, coulomb_eps=float(coulomb_eps), **kwargs)
        ext._validate()
        return ext

    def _validate(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if not np.all(np.isfinite(value)):
                raise ValueError(f"{f.name} must be finite, got {value!r}")
        for name in ("coulomb_friction", "quadratic_drag", "joint_stiffness"):
            if np.any(getattr(self, name) < 0):
                raise ValueError(f"{name} must be non-negative, got {getattr(self, name)!r}")
        if self.forcing_lag < 0:
            raise ValueError(f"forcing_lag must be non-negative, got {self.forcing_lag!r}")
        if not self.coulomb_eps > 0:
            raise ValueError(f"coulomb_eps must be positive, got {self.coulomb_eps!r}")

    def to_dict(self) -> dict:
        """Non-zero coefficients, name -> value (lists for per-placement ones)."""
        out = {}
        for name in EXTENSION_NAMES:
            value = getattr(self, name)
            if np.any(value != 0):
                out[name] = value.tolist() if np.ndim(value) else value
        return out

    @property
    def any_dynamic(self) -> bool:
        """Whether any extension changes the equations of motion."""
        return bool(np.any(self.coulomb_friction) or np.any(self.quadratic_drag)
                    or np.any(self.joint_stiffness) or self.forcing_lag or self.forcing_phase)

    def kernel_vector(self) -> np.ndarray:
        """Coefficients in the layout of the compiled kernels, shape (3 n + 2,)."""
        return np.concatenate([self.coulomb_friction, self.quadratic_drag, self.joint_stiffness,
                               [self.forcing_lag, self.coulomb_eps]])

    def joint_torques(self, psi, omega) -> np.ndarray:
        """Joint torques of Coulomb friction and stiffness, shape (..., n)."""
        psi = np.asarray(psi, dtype=float)
        omega = np.asarray(omega, dtype=float)
        rel = np.diff(psi, axis=-1, prepend=0.0)
        w = np.diff(omega, axis=-1, prepend=0.0)
        return (-self.coulomb_friction * np.tanh(w / self.coulomb_eps)
                - self.joint_stiffness * rel)

    def link_forces(self, omega) -> np.ndarray:
        """Generalised forces of the quadratic drag, shape (..., n)."""
        omega = np.asarray(omega, dtype=float)
        return -self.quadratic_drag * omega * np.abs(omega)

    def measure(self, angles) -> np.ndarray:
        """Angles as the sensors read them: ``(1 + s_i) psi_i + b_i``, shape (..., n)."""
        return (1.0 + self.sensor_gain) * np.asarray(angles) + self.sensor_offset


def extension_parameters(n_links: int, effects=None) -> list[str]:
    """Names of the extension coefficients as parameters: ``"coulomb_friction[2]"``.

    Per-placement coefficients carry the 1-based joint, link or channel in
    brackets; the drive extensions are plain ``"forcing_lag"`` and
    ``"forcing_phase"``.

    Parameters
    ----------
    n_links : int
    effects : sequence of str, optional
        Extension names; all of :data:`EXTENSION_NAMES` by default.

    Returns
    -------
    list of str
    """
    effects = EXTENSION_NAMES if effects is None else tuple(effects)
    unknown = sorted(set(effects) - set(EXTENSION_NAMES))
    if unknown:
        raise ValueError(f"unknown extension(s) {', '.join(unknown)}; expected names from "
                         f"{', '.join(EXTENSION_NAMES)}")
    names = []
    for effect in effects:
        if effect in _SCALAR:
            names.append(effect)
        else:
            names += [f"{effect}[{i + 1}]" for i in range(n_links)]
    return names


def parse_extension_parameter(name: str, n_links: int) -> tuple[str, int | None]:
    """``(effect, 0-based index or None)`` of a name from :func:`extension_parameters`."""
    effect, _, rest = name.partition("[")
    if effect in _SCALAR and not rest:
        return effect, None
    if effect in _PER_LINK and rest.endswith("]") and rest[:-1].isdigit():
        index = int(rest[:-1]) - 1
        if 0 <= index < n_links:
            return effect, index
    raise ValueError(f"{name!r} is not an extension parameter of a {n_links}-link chain; "
                     f"expected one of {', '.join(extension_parameters(n_links))}")


def placement(effect: str, index: int | None) -> str:
    """Where an extension acts, as outputs say it: ``"joint 2"``, ``"channel 1"``, ``"drive"``."""
    if effect in _SCALAR:
        return "drive"
    return f"{_PLACED_ON[effect]} {index + 1}"
