"""Model extensions: physical effects beyond the rigid, viscously damped chain.

Every extension is one declarative :class:`Effect` record in a registry
(docs/design.md §4).  Names, default priors, diagnosis candidates, the
kernels' term layout and the residual hints all derive from it, so adding an
effect is one :func:`register` call with its record and its compiled term
(:func:`term`, of signature :data:`TERM_SIGNATURE`: the public names of both).  The built-in library:

===================  =========  ====================================================
name                 where      term
===================  =========  ====================================================
coulomb_friction     joint j    joint torque ``-F_j tanh(w_j / eps)``, ``w_j`` the
                                relative rate of joint j
quadratic_drag       link i     generalised force ``-d_i psi_i' |psi_i'|``
joint_stiffness      joint j    joint torque ``-k_j (psi_j - psi_(j-1))``, psi_0 = 0
stribeck_friction    joint j    joint torque ``-S_j exp(-(w_j / w_s)^2) tanh(w_j / eps)``
torque_bias          joint j    constant joint torque ``b_j``
forcing_lag          drive      applied torque ``u`` follows the command ``f``
                                through ``T u' = f - u`` (``u = 0`` at the start)
forcing_phase        drive      the drive's phase is ``phase + dphi``
forcing_delay        drive      the drive acts at ``t - dt`` of the angle channels'
                                clock: its phase is ``phase - 2 pi freq dt``
sensor_offset        channel i  measured angle ``psi_i + b_i``
sensor_gain          channel i  measured angle ``(1 + s_i) psi_i``
start_angle_error    link i     the simulation starts from the given angle ``+ e_i``
start_rate_error     link i     the simulation starts from the given rate ``+ e_i``
===================  =========  ====================================================

Torques outside the physical library (``torque_term_*``,
:func:`bayespend.model.torque_terms.register_torque_term`): ``c_j f(state,
drive)`` in joint j, ``f`` a basis function
(:class:`bayespend.model.torque_terms.BasisFactor`) or a product of two,
registered here as any other effect.

A joint torque acts on link j and, with the opposite sign, on link j - 1.
How an effect acts follows from where it is placed: a joint effect is a joint
torque, a link effect a generalised force on its link, a channel effect acts
on the measurement, and a drive effect on the drive (the last are handled by
name in :mod:`bayespend.simulation.simulate`, since each changes the drive differently).
A start effect adds to the start state a simulation is given
(:meth:`Extensions.start_offset`); a likelihood applies it to a record's own
start only, not to the windows after it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from . import _compiled
from ._compiled import TERM_SIGNATURE, term
from .priors import Prior, Uniform

__all__ = ["EXTENSION_NAMES", "Effect", "Extensions", "extension_parameters", "get_effect",
           "is_registered", "parse_extension_parameter", "placement", "register", "term",
           "unregister", "TERM_SIGNATURE"]

PLACEMENTS = ("joint", "link", "channel", "drive", "start")


@dataclass(frozen=True)
class Effect:
    """One model extension, declared once.

    Parameters
    ----------
    name : str
        Used in every output and in parameter names (``"coulomb_friction[2]"``).
    placed_on : {"joint", "link", "channel", "drive", "start"}
        Where it acts: a joint torque, a generalised force on a link, the
        measured angle of a channel, the drive (one coefficient), or the
        start state of a link (added to the start a simulation is given).
    unit : str
        Of the coefficient.
    description : str
        The term, as a formula.
    prior : Prior
        Default prior of a free coefficient; it must contain 0, the plain model.
    secant_step : float
        Coefficient step of the diagnosis's score test: small next to an
        effect worth naming, large enough that kinks (friction at zero rate,
        square-wave switches) do not dominate the secant.
    wide_secant_steps : tuple of float
        Further, larger steps of a one-sided score test, for an effect whose
        signature changes with its size: a friction large enough to make a
        joint stick.  The score test keeps the secant that explains most, and
        the diagnosis refits the effect also by continuation in time.
    non_negative : bool
        A negative coefficient is outside the model.
    kernel_term : numba function, optional
        Compiled term of :data:`TERM_SIGNATURE` (joint and
        link effects): the fast path.
    numpy_term : callable, optional
        ``numpy_term(t, psi, omega, coef, settings, drive)`` -> torque in each
        joint (or force on each link), shape (n,), with ``coef`` shape (n,):
        the SciPy reference path, written independently of ``kernel_term``.
    measure : callable, optional
        ``measure(angles, coef)`` -> measured angles (channel effects).
    measure_order : int
        Channel effects apply in increasing order (a gain before an offset).
    settings : tuple of float
        Fixed settings of the term (``par`` of the kernel term), e.g. the
        smoothing rate of a friction.
    signature : callable, optional
        ``signature(index)`` -> name of the residual regressor (see
        :func:`bayespend.analysis.residuals.build_regressors`) that the effect at 1-based
        ``index`` leaves in the residuals of a model without it.
    refit_max_step : float, optional
        Largest simulator step when the coefficient is refitted: for a kink
        that RK4 at the default step would resolve poorly and the kernel's
        sub-steps at rate reversals do not see (an out-of-tree term's).
    needs_periodic_drive : bool
        Only meaningful with a periodic drive (:class:`~bayespend.model.forcing.PeriodicDrive`).
    needs_compiled_drive : bool
        Only with the compiled square and sine drives, not a sampled one.
    on_turning_joint : bool
        Meaningful on a joint or channel whose angle turns over (a stiffness
        or gain on an unwrapped angle is not).
    state_part : {"angles", "rates"}, optional
        Of a start effect: the half of the start state it adds to.
    """

    name: str
    placed_on: str
    unit: str
    description: str
    prior: Prior
    secant_step: float
    wide_secant_steps: tuple = ()
    non_negative: bool = False
    kernel_term: object = None
    numpy_term: object = None
    measure: object = None
    measure_order: int = 0
    settings: tuple = ()
    signature: object = None
    refit_max_step: float | None = None
    needs_periodic_drive: bool = False
    needs_compiled_drive: bool = False
    on_turning_joint: bool = True
    state_part: str | None = None

    def __post_init__(self):
        if self.placed_on not in PLACEMENTS:
            raise ValueError(f"{self.name}: placed_on must be one of {', '.join(PLACEMENTS)}, "
                             f"got {self.placed_on!r}")
        if not isinstance(self.prior, Prior) or not self.prior.contains(0.0):
            raise ValueError(f"{self.name}: the default prior must be a Prior that holds 0 "
                             "(the plain model)")
        if not self.secant_step > 0:
            raise ValueError(f"{self.name}: secant_step must be positive")
        object.__setattr__(self, "wide_secant_steps", tuple(float(h) for h in self.wide_secant_steps))
        if self.wide_secant_steps and not (
                self.non_negative and all(h > self.secant_step for h in self.wide_secant_steps)):
            raise ValueError(f"{self.name}: wide_secant_steps are one-sided steps beyond "
                             "secant_step, for a non-negative effect")
        if self.placed_on in ("joint", "link") and (self.kernel_term is None
                                                     or self.numpy_term is None):
            raise ValueError(f"{self.name}: a {self.placed_on} effect needs kernel_term and "
                             "numpy_term (the fast and the reference simulator)")
        if self.placed_on == "channel" and self.measure is None:
            raise ValueError(f"{self.name}: a channel effect needs measure")
        if (self.placed_on == "start") != (self.state_part is not None) or \
                self.state_part not in (None, "angles", "rates"):
            raise ValueError(f"{self.name}: a start effect, and only one, takes state_part "
                             "'angles' or 'rates'")

    @property
    def per_placement(self) -> bool:
        """One coefficient per joint, link or channel (else one for the drive)."""
        return self.placed_on != "drive"


_REGISTRY: dict[str, Effect] = {}
#: The start effects of the registry (:func:`_start_effects`), emptied by every registration.
_START_CACHE: dict = {}
#: Counts the changes of the registry: the key of what is built under one registry.
_REGISTRY_CHANGES = [0]


def register(effect: Effect) -> Effect:
    """Add ``effect`` to the library; every name, prior and candidate list follows."""
    if not isinstance(effect, Effect):
        raise TypeError(f"register takes an Effect, got {type(effect).__name__}")
    if effect.name in _REGISTRY:
        raise ValueError(f"an extension named {effect.name!r} is already registered")
    if not effect.name.isidentifier():
        raise ValueError(f"extension names are identifiers, got {effect.name!r}")
    _REGISTRY[effect.name] = effect
    _START_CACHE.clear()
    _REGISTRY_CHANGES[0] += 1
    return effect


def unregister(name: str) -> None:
    """Remove an extension from the library (for out-of-tree effects and tests)."""
    get_effect(name)
    del _REGISTRY[name]
    _START_CACHE.clear()
    _REGISTRY_CHANGES[0] += 1


def get_effect(name: str) -> Effect:
    """The registered :class:`Effect` called ``name``."""
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown extension {name!r}; expected one of "
                         f"{', '.join(_REGISTRY)}") from None


def is_registered(name: str) -> bool:
    """Whether an extension called ``name`` is in the library now (no error if not)."""
    return name in _REGISTRY


def _start_effects() -> tuple:
    """The registered start effects; kept between registrations, as every simulation asks."""
    if "effects" not in _START_CACHE:
        _START_CACHE["effects"] = tuple(e for e in _REGISTRY.values() if e.placed_on == "start")
    return _START_CACHE["effects"]


class _RegisteredNames(Sequence):
    """The names of the registered extensions, in registration order (a live view)."""

    def __getitem__(self, index):
        return tuple(_REGISTRY)[index]

    def __len__(self):
        return len(_REGISTRY)

    def __repr__(self):
        return repr(tuple(_REGISTRY))


#: Names of the model extensions, as used in outputs (follows :func:`register`).
EXTENSION_NAMES = _RegisteredNames()


# -- the built-in library -------------------------------------------------------------------

def _relative(x):
    """Joint quantities from link quantities: x_j - x_(j-1), x_0 = 0."""
    return np.diff(np.asarray(x, dtype=float), axis=-1, prepend=0.0)


def _joint_rate_regressor(j):
    return f"sign(omega{j})" if j == 1 else f"sign(omega{j} - omega{j - 1})"


#: Default smoothing rate of friction at zero joint rate (rad/s).
FRICTION_EPS = 1e-3
#: Wide secants of a friction's score test (N m).  A friction that makes a
#: joint stick leaves a signature the 2e-3 N m secant does not see: a hidden
#: Stribeck friction of 0.16 N m in joint 2 (20 s of the reference drive)
#: ranked 15th of 17 on it, first by a factor of 25 on the 0.15 N m secant,
#: whose estimate was 0.168.
FRICTION_WIDE_STEPS = (0.02, 0.15)

register(Effect(
    "coulomb_friction", "joint", "N m", "-F_j tanh(w_j / eps)",
    prior=Uniform(0.0, 0.5), secant_step=2e-3, wide_secant_steps=FRICTION_WIDE_STEPS,
    non_negative=True, kernel_term=_compiled.coulomb_friction_term,
    numpy_term=lambda t, psi, omega, coef, s, drive: -coef * np.tanh(_relative(omega) / s[0]),
    # The near-kink of tanh(w / eps) at each joint reversal is resolved by
    # the kernel's sub-steps there (docs/design.md §5.2), so the default step
    # serves: 0.0016 deg from DOP853 over 10 s of the reference drive,
    # against 0.010 deg before at 0.01 s and 0.0028 deg at 0.0025 s.
    settings=(FRICTION_EPS,), signature=_joint_rate_regressor))

register(Effect(
    "quadratic_drag", "link", "kg m²", "-d_i psi_i' |psi_i'|",
    prior=Uniform(0.0, 0.05), secant_step=1e-4, non_negative=True,
    kernel_term=_compiled.quadratic_drag_term,
    numpy_term=lambda t, psi, omega, coef, s, drive: -coef * omega * np.abs(omega),
    signature=lambda i: f"omega{i}|omega{i}|"))

register(Effect(
    "joint_stiffness", "joint", "N m / rad", "-k_j (psi_j - psi_(j-1))",
    prior=Uniform(0.0, 5.0), secant_step=1e-2, non_negative=True,
    kernel_term=_compiled.joint_stiffness_term,
    numpy_term=lambda t, psi, omega, coef, s, drive: -coef * _relative(psi),
    signature=lambda j: "psi1" if j == 1 else f"psi{j} - psi{j - 1}",
    on_turning_joint=False))

register(Effect(
    "forcing_lag", "drive", "s", "T u' = f - u",
    prior=Uniform(0.0, 0.5), secant_step=5e-3, non_negative=True,
    signature=lambda _: "drive", needs_periodic_drive=True, needs_compiled_drive=True))

register(Effect(
    "forcing_phase", "drive", "rad", "phase + dphi",
    prior=Uniform(-np.pi, np.pi), secant_step=5e-3,
    signature=lambda _: "drive", needs_periodic_drive=True))

register(Effect(
    "sensor_offset", "channel", "rad", "psi_i + b_i",
    prior=Uniform(-0.2, 0.2), secant_step=1e-3,
    measure=lambda angles, coef: angles + coef, measure_order=1))

register(Effect(
    "sensor_gain", "channel", "", "(1 + s_i) psi_i",
    prior=Uniform(-0.2, 0.2), secant_step=1e-3,
    measure=lambda angles, coef: (1.0 + coef) * angles, measure_order=0,
    signature=lambda i: f"psi{i}", on_turning_joint=False))

#: Default velocity scale of the Stribeck friction (rad/s): friction at rest
#: that fades within a few tenths of a rad/s, as in lubricated bearings.
STRIBECK_RATE = 0.1

register(Effect(
    "stribeck_friction", "joint", "N m", "-S_j exp(-(w_j / w_s)^2) tanh(w_j / eps)",
    prior=Uniform(0.0, 0.5), secant_step=2e-3, wide_secant_steps=FRICTION_WIDE_STEPS,
    non_negative=True, kernel_term=_compiled.stribeck_friction_term,
    numpy_term=lambda t, psi, omega, coef, s, drive: (
        -coef * np.exp(-(_relative(omega) / s[0]) ** 2) * np.tanh(_relative(omega) / s[1])),
    settings=(STRIBECK_RATE, FRICTION_EPS), signature=_joint_rate_regressor))

register(Effect(
    "torque_bias", "joint", "N m", "b_j",
    prior=Uniform(-0.5, 0.5), secant_step=2e-3,
    kernel_term=_compiled.torque_bias_term,
    numpy_term=lambda t, psi, omega, coef, s, drive: coef * np.ones_like(np.asarray(psi))))

register(Effect(
    "forcing_delay", "drive", "s", "the drive acts at t - dt of the angle channels' clock",
    # A clock offset of a few samples at most; for a periodic drive the phase
    # shift -2 pi freq dt, shared by records at different frequencies.
    prior=Uniform(-0.2, 0.2), secant_step=1e-3,
    signature=lambda _: "drive", needs_periodic_drive=True))

# The start a simulation is given is read off the record for a free swing
# (smoothed angles and their rates) or given by the user; either may be off.
# On a chaotic swing a rate off by 0.01 rad/s grows into degrees within
# seconds, a misfit no torque explains.  Candidates only where the start is
# read off the record or given, not at rest, nor where it is estimated
# (bayespend.analysis.candidates.candidate_parameters).
register(Effect(
    "start_angle_error", "start", "rad", "psi_i(t0) = given + e_i",
    prior=Uniform(-0.1, 0.1), secant_step=1e-4, state_part="angles"))

register(Effect(
    "start_rate_error", "start", "rad/s", "psi_i'(t0) = given + e_i",
    prior=Uniform(-2.0, 2.0), secant_step=1e-3, state_part="rates"))


# -- coefficients of one simulation -------------------------------------------------------------

#: The plain model's Extensions per chain length, for the registry they were
#: built under (its count of changes: the ids of its effects were the key
#: once, and an effect unregistered and another registered can share an id,
#: which gave a plain model without the new effect's name): most simulations
#: have no extension, and building the record costs half of a short
#: simulation's overhead.
_PLAIN = {}


def _plain_model(n_links):
    """All coefficients zero, shared: its arrays are read-only."""
    key = (int(n_links), _REGISTRY_CHANGES[0])
    plain = _PLAIN.get(key)
    if plain is None:
        plain = Extensions.build({}, n_links)
        for value in plain.coefficients.values():
            if isinstance(value, np.ndarray):
                value.flags.writeable = False
        if len(_PLAIN) > 8:
            _PLAIN.clear()  # built under registries gone since
        _PLAIN[key] = plain
    return plain


@dataclass(frozen=True)
class Extensions:
    """Coefficients of the model extensions of an ``n_links`` chain.

    Build with :meth:`from_dict`; all coefficients zero means the plain model.
    Each coefficient is read as an attribute named after its effect
    (``ext.coulomb_friction``): an array of shape (n_links,) for effects
    placed on joints, links or channels, a float for drive effects.

    Attributes
    ----------
    n_links : int
    coefficients : dict
        Effect name -> coefficient(s), every registered effect.
    settings : dict
        Effect name -> settings of its term (tuple of float).
    """

    n_links: int
    coefficients: dict = field(repr=False)
    settings: dict = field(repr=False, default_factory=dict)

    @classmethod
    def from_dict(cls, values: dict | None, n_links: int, *, settings: dict | None = None):
        """Coefficients from a mapping of extension name to value.

        Parameters
        ----------
        values : dict or None
            Extension name -> coefficient: a scalar for drive effects; for the
            others an array of ``n_links`` entries (one per joint, link or
            channel) or a scalar used for all.
        n_links : int
        settings : dict, optional
            Extension name -> settings of its term, replacing the defaults
            of its :class:`Effect` (e.g. ``{"coulomb_friction": (1e-4,)}``).

        Returns
        -------
        Extensions
        """
        if isinstance(values, Extensions):
            if values.n_links != n_links:
                raise ValueError(f"extensions are for {values.n_links} links, the model has {n_links}")
            return values
        if not values and not settings:
            return _plain_model(n_links)
        return cls.build(values, n_links, settings=settings)

    @classmethod
    def build(cls, values: dict, n_links: int, *, settings: dict | None = None):
        """A new record of ``values`` (:meth:`from_dict` without its shared plain model)."""
        values = dict(values or {})
        for name in values:
            get_effect(name)
        coefficients = {name: _checked_coefficient(effect, values.get(name, 0.0), n_links)
                        for name, effect in _REGISTRY.items()}
        all_settings = {name: tuple(map(float, e.settings)) for name, e in _REGISTRY.items()}
        for name, value in (settings or {}).items():
            default = get_effect(name).settings
            value = tuple(map(float, np.atleast_1d(value)))
            if len(value) != len(default) or not all(v > 0 and np.isfinite(v) for v in value):
                raise ValueError(f"settings of {name} must be {len(default)} positive numbers, "
                                 f"got {value!r}")
            all_settings[name] = value
        return cls(n_links=n_links, coefficients=coefficients, settings=all_settings)

    def __getattr__(self, name):
        coefficients = self.__dict__.get("coefficients", {})
        if name in coefficients:
            return coefficients[name]
        raise AttributeError(f"{type(self).__name__!s} has no attribute {name!r}")

    def replace(self, values: dict) -> "Extensions":
        """The same extensions with some coefficients replaced (name -> value)."""
        # Only the replaced values are checked: the others were when this
        # record was built.  A likelihood replaces its free coefficients at
        # every point it evaluates, so this is on the path of every simulation.
        for name in self.coefficients.keys() - _REGISTRY.keys():
            get_effect(name)  # unregistered since: refused, as a new record would be
        coefficients, settings = {}, {}
        for name, effect in _REGISTRY.items():
            if name in values:
                coefficients[name] = _checked_coefficient(effect, values[name], self.n_links)
            elif name in self.coefficients:
                coefficients[name] = self.coefficients[name]
            else:  # registered after this record was built: zero
                coefficients[name] = _checked_coefficient(effect, 0.0, self.n_links)
            settings[name] = self.settings.get(name, tuple(map(float, effect.settings)))
        for name in values.keys() - _REGISTRY.keys():
            get_effect(name)
        return Extensions(n_links=self.n_links, coefficients=coefficients, settings=settings)

    def to_dict(self) -> dict:
        """Non-zero coefficients, name -> value (lists for per-placement ones)."""
        out = {}
        for name, value in self.coefficients.items():
            if np.any(value != 0):
                out[name] = value.tolist() if np.ndim(value) else value
        return out

    def start_offset(self) -> np.ndarray:
        """What the start effects add to a given start state: angles then rates, shape (2 n,)."""
        n = self.n_links
        offset = np.zeros(2 * n)
        for e in _start_effects():
            part = slice(0, n) if e.state_part == "angles" else slice(n, 2 * n)
            offset[part] += self.coefficients.get(e.name, 0.0)
        return offset

    def without_start(self) -> "Extensions":
        """The same extensions with every start effect at zero."""
        zero = {e.name: 0.0 for e in _start_effects() if np.any(self.coefficients.get(e.name, 0.0))}
        return self.replace(zero) if zero else self

    def active_terms(self) -> list[Effect]:
        """Joint and link effects with a non-zero coefficient, in registry order."""
        # An effect registered after these coefficients were set (a torque term
        # a diagnosis found) is zero here.
        return [e for name, e in _REGISTRY.items()
                if e.placed_on in ("joint", "link") and _nonzero(self.coefficients.get(name, 0.0))]

    def forces(self, t, psi, omega, drive=0.0):
        """Joint torques and link forces of the active terms at one state.

        Returns
        -------
        joint_torques, link_forces : ndarray, shape (n,)
        """
        return self.force_function()(t, psi, omega, drive)

    def force_function(self):
        """:meth:`forces` with the active terms looked up once, for an integrator's many calls.

        Returns
        -------
        callable
            ``forces(t, psi, omega, drive=0.0)`` -> ``(joint_torques, link_forces)``,
            each of shape (n,).
        """
        n = self.n_links
        terms = [(e.numpy_term, e.placed_on == "joint", self.coefficients[e.name],
                  self.settings[e.name]) for e in self.active_terms()]

        def forces(t, psi, omega, drive=0.0):
            tau = np.zeros(n)
            link = np.zeros(n)
            for term, in_joint, coefficient, settings in terms:
                value = term(t, psi, omega, coefficient, settings, drive)
                if in_joint:
                    tau += value
                else:
                    link += value
            return tau, link

        return forces

    def measure(self, angles) -> np.ndarray:
        """Angles as the sensors read them, shape (..., n)."""
        out = np.asarray(angles, dtype=float)
        channel = sorted((e for e in _REGISTRY.values() if e.placed_on == "channel"),
                         key=lambda e: e.measure_order)
        for e in channel:
            if np.any(self.coefficients[e.name]):
                out = e.measure(out, self.coefficients[e.name])
        return out


def _checked_coefficient(effect: Effect, raw, n_links: int):
    """``raw`` as the coefficient of ``effect``: an array of ``n_links`` or a float, checked."""
    name = effect.name
    if effect.per_placement:
        value = (np.full(n_links, float(raw)) if np.ndim(raw) == 0
                 else np.asarray(raw, dtype=float))
        if value.shape != (n_links,):
            raise ValueError(f"{name} needs {n_links} entries (one per "
                             f"{effect.placed_on}), got shape {value.shape}")
    else:
        if np.ndim(raw) != 0:
            raise ValueError(f"{name} is a single number, got {raw!r}")
        value = float(raw)
    if not np.all(np.isfinite(value)):
        raise ValueError(f"{name} must be finite, got {raw!r}")
    if effect.non_negative and np.any(np.asarray(value) < 0):
        raise ValueError(f"{name} must be non-negative, got {raw!r}")
    return value


def _nonzero(coefficient) -> bool:
    """Whether a coefficient (a float, or an array per placement) has a non-zero entry."""
    # The ndarray method, not np.any: this runs per effect per simulation.
    return bool(coefficient.any()) if isinstance(coefficient, np.ndarray) else coefficient != 0


def extension_parameters(n_links: int, effects=None) -> list[str]:
    """Names of the extension coefficients as parameters: ``"coulomb_friction[2]"``.

    Per-placement coefficients carry the 1-based joint, link or channel in
    brackets; the drive extensions are plain ``"forcing_lag"`` and
    ``"forcing_phase"``.

    Parameters
    ----------
    n_links : int
    effects : sequence of str, optional
        Extension names; every registered one by default.

    Returns
    -------
    list of str
    """
    effects = tuple(_REGISTRY) if effects is None else tuple(effects)
    names = []
    for name in effects:
        if get_effect(name).per_placement:
            names += [f"{name}[{i + 1}]" for i in range(n_links)]
        else:
            names.append(name)
    return names


def parse_extension_parameter(name: str, n_links: int) -> tuple[str, int | None]:
    """``(effect, 0-based index or None)`` of a name from :func:`extension_parameters`."""
    effect, _, rest = name.partition("[")
    known = _REGISTRY.get(effect)
    if known is not None and not known.per_placement and not rest:
        return effect, None
    if known is not None and known.per_placement and rest.endswith("]") and rest[:-1].isdigit():
        index = int(rest[:-1]) - 1
        if 0 <= index < n_links:
            return effect, index
    raise ValueError(f"{name!r} is not an extension parameter of a {n_links}-link chain; "
                     f"expected one of {', '.join(extension_parameters(n_links))}")


def placement(effect: str, index: int | None) -> str:
    """Where an extension acts, as outputs say it: ``"joint 2"``, ``"channel 1"``, ``"drive"``,
    ``"link 3 start"``."""
    e = get_effect(effect)
    if e.placed_on == "start":
        return f"link {index + 1} start"
    return f"{e.placed_on} {index + 1}" if e.per_placement else "drive"
