"""The n-link physical pendulum: parameter vector, physical parameters, equations.

The equations of motion of a chain of ``n`` rigid links hanging in a vertical
plane, with absolute link angles ``psi`` measured from the downward vertical,
are ::

    M(psi) psi'' + N(psi) psi'^2 + C psi' + p(psi) = f_e(t)

with ``M_ii = B_i``, ``M_ij = N_ij cos(psi_i - psi_j)``,
``N(psi)_ij = N_ij sin(psi_i - psi_j)`` (zero diagonal), ``p_i = M_i sin(psi_i)``
and ``C`` the viscous damping of the joints acting on the *relative* joint
rates.  The model parameters are collected in ``mu``::

    mu = [B_1..B_n, N_ij (i < j, row by row), M_1..M_n, c_1..c_n]

so that ``mu`` has ``3 n + n (n - 1) / 2`` entries (3, 7 and 12 for one, two
and three links) and the number of links can be read off its length.

The functions here are plain NumPy; they define the model once for the SciPy
reference integrator and for checks.  The compiled fast path lives in
:mod:`bayespend.simulation._scalar` and :mod:`bayespend.simulation._lanes` and is held to this reference by the tests.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass, field
from itertools import combinations

import numpy as np

__all__ = [
    "GRAVITY",
    "check_fixed_realisable",
    "check_physical",
    "unphysical_entries",
    "PARAM_NAMES",
    "PAPER_PARAMS",
    "param_names",
    "n_params",
    "n_links_from_params",
    "params_from_dict",
    "params_to_dict",
    "unpack_params",
    "mass_matrix",
    "mass_matrix_definite",
    "generalized_forces",
    "energy",
    "physical_to_params",
    "recoverable_combinations",
    "constraint_residuals",
    "Realisability",
    "check_realisable",
]

#: Standard gravity used in the physical-parameter relations (m/s^2).
GRAVITY = 9.81


def _check_n_links(n_links) -> int:
    if isinstance(n_links, bool) or int(n_links) != n_links or n_links < 1:
        raise ValueError(f"n_links must be a positive integer, got {n_links!r}")
    return int(n_links)


def n_params(n_links: int) -> int:
    """Number of entries of ``mu`` for a chain of ``n_links`` links."""
    return 3 * n_links + n_links * (n_links - 1) // 2


def param_names(n_links: int = 3) -> list[str]:
    """Names of the entries of ``mu``, in order.

    Parameters
    ----------
    n_links : int
        Number of links, at least 1.

    Returns
    -------
    list of str
        ``B1..Bn``, ``Nij`` for ``i < j`` row by row, ``M1..Mn``, ``c1..cn``.
    """
    n_links = _check_n_links(n_links)
    links = range(1, n_links + 1)
    return (
        [f"B{i}" for i in links]
        + [f"N{i}{j}" for i, j in combinations(links, 2)]
        + [f"M{i}" for i in links]
        + [f"c{i}" for i in links]
    )


#: Names of the 12 parameters of the triple pendulum, in the order of ``mu``.
PARAM_NAMES = tuple(param_names(3))

#: Parameters identified on the reference rig, in the order of :data:`PARAM_NAMES`.
#: B and N in kg m^2, M in kg m^2/s^2, c in kg m^2/s.
PAPER_PARAMS = np.array(
    [0.2705, 0.1547, 0.0480, 0.1176, 0.0776, 0.0452,
     11.020, 5.6508, 3.7383, 0.1203, 0.0025, 0.0028]
)
PAPER_PARAMS.setflags(write=False)


def n_links_from_params(mu) -> int:
    """Number of links implied by the length of ``mu`` (3 -> 1, 7 -> 2, 12 -> 3)."""
    size = np.shape(mu)[-1] if np.ndim(mu) else 0
    for n in range(1, 9):
        if n_params(n) == size:
            return n
    raise ValueError(
        f"mu has {size} entries; a chain of n links has 3n + n(n-1)/2 "
        f"(3, 7, 12, 18, ... for n = 1, 2, 3, 4, ...)"
    )


def params_from_dict(values: dict, n_links: int = 3, *, default=None) -> np.ndarray:
    """Build ``mu`` from a mapping of parameter name to value.

    Parameters
    ----------
    values : dict
        Parameter name -> value.  Unknown names are an error.
    n_links : int
        Number of links.
    default : array_like, shape (n_params,), optional
        Values for the names missing from ``values``.  Without it every name
        must be given.

    Returns
    -------
    ndarray, shape (n_params,)
    """
    names = param_names(n_links)
    unknown = sorted(set(values) - set(names))
    if unknown:
        raise ValueError(
            f"unknown parameter name(s) {', '.join(unknown)} for {n_links} link(s); "
            f"expected names from {', '.join(names)}"
        )
    if default is None:
        missing = [name for name in names if name not in values]
        if missing:
            raise ValueError(f"missing parameter(s): {', '.join(missing)}")
        mu = np.empty(len(names))
    else:
        mu = np.array(default, dtype=float)
        if mu.shape != (len(names),):
            raise ValueError(f"default must have shape ({len(names)},), got {mu.shape}")
    for i, name in enumerate(names):
        if name in values:
            value = values[name]
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
                raise ValueError(f"parameter {name} must be a number, got {value!r}")
            if not np.isfinite(value):
                raise ValueError(f"parameter {name} must be finite, got {value!r}")
            mu[i] = float(value)
    return mu


def params_to_dict(mu) -> dict[str, float]:
    """Mapping of parameter name to value for a vector ``mu``."""
    mu = np.asarray(mu, dtype=float)
    return dict(zip(param_names(n_links_from_params(mu)), map(float, mu)))


def unpack_params(mu):
    """Split ``mu`` into its blocks.

    Parameters
    ----------
    mu : array_like, shape (..., n_params)
        One parameter vector, or several along the leading axes.

    Returns
    -------
    B : ndarray, shape (..., n)
    N : ndarray, shape (..., n, n)
        Symmetric coupling matrix with zero diagonal, ``N[i, j] = N_ij``.
    M : ndarray, shape (..., n)
    c : ndarray, shape (..., n)
    """
    mu = np.asarray(mu, dtype=float)
    n = n_links_from_params(mu)
    n_pairs = n * (n - 1) // 2
    B = mu[..., :n]
    N = np.zeros(mu.shape[:-1] + (n, n))
    iu = np.triu_indices(n, 1)
    N[..., iu[0], iu[1]] = mu[..., n:n + n_pairs]
    N = N + np.swapaxes(N, -1, -2)
    M = mu[..., n + n_pairs:2 * n + n_pairs]
    c = mu[..., 2 * n + n_pairs:]
    return B, N, M, c


def mass_matrix(mu, psi) -> np.ndarray:
    """Mass matrix ``M(psi)``.

    Parameters
    ----------
    mu : array_like, shape (n_params,)
    psi : array_like, shape (..., n)
        Link angles (rad); leading dimensions broadcast.

    Returns
    -------
    ndarray, shape (..., n, n)
    """
    B, N, _, _ = unpack_params(mu)
    return _mass_matrix(B, N, np.asarray(psi, dtype=float))


def _mass_matrix(B, N, psi):
    # Leading axes of B (..., n) and N (..., n, n) broadcast against those of psi.
    return N * np.cos(psi[..., :, None] - psi[..., None, :]) + B[..., :, None] * np.eye(B.shape[-1])


def _configurations(rel):
    """Angles with ``psi_1 = 0`` and differences ``psi_(i+1) - psi_i = rel_i``.

    ``rel`` of shape (..., n - 1) gives ``psi`` of shape (..., n).
    """
    rel = np.asarray(rel, dtype=float)
    return np.concatenate([np.zeros(rel.shape[:-1] + (1,)), np.cumsum(rel, axis=-1)], axis=-1)


def _torus_grid(n, points):
    """Configurations covering the torus of the ``n - 1`` angle differences, shape (m, n).

    ``M(psi)`` depends on the differences only, through their cosines, so
    ``M(-d) = M(d)``: the first difference needs only ``[0, pi]``.  With an
    even ``points`` per difference the grid holds 0 and pi, where the two-link
    minimum lies.
    """
    if n == 1:
        return np.zeros((1, 1))
    d = np.linspace(0.0, 2 * np.pi, points, endpoint=False)
    axes = [d[:points // 2 + 1]] + [d] * (n - 2)
    return _configurations(np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, n - 1))


def _grid_points(n, points):
    if points is None:
        return 32 if n <= 3 else 8
    if isinstance(points, bool) or int(points) != points or points < 2 or points % 2:
        raise ValueError(f"points must be an even integer >= 2, got {points!r}")
    return int(points)


def mass_matrix_definite(mus, *, points=None) -> np.ndarray:
    """Whether ``M(psi)`` is positive definite in every configuration, per row of ``mus``.

    Sylvester's criterion on a grid over the torus of the angle differences
    (exact for one and two links, to the grid's resolution beyond); the
    compiled simulator checks along the trajectory as well.

    Parameters
    ----------
    mus : array_like, shape (k, n_params) or (n_params,)
    points : int, optional
        Grid points per angle difference, even; 32 for up to three links and
        8 beyond (``8^(n - 1)`` configurations), which keeps a check of a
        batch of walkers cheap next to simulating it.

    Returns
    -------
    ndarray of bool, shape (k,)
    """
    mus = np.atleast_2d(np.asarray(mus, dtype=float))
    n = n_links_from_params(mus)
    cosines = _grid_cosines(n, _grid_points(n, points))  # (n, n, m)
    B, N, _, _ = unpack_params(mus)
    # The LDL^T pivots of every configuration of every row at once: all are
    # positive exactly when the matrix is definite (Sylvester: the j-th pivot
    # is the ratio of the j-th and (j-1)-th leading minors), far cheaper than
    # eigenvalues.  They are held as planes a[i][j] of shape (k, m) (lower
    # triangle): each update is one array operation on contiguous memory,
    # where a (k, m, n, n) stack of matrices would be strided n x n slices.
    a = [[N[:, i, j, None] * cosines[i, j] for j in range(i)] + [B[:, i, None] + 0.0 * cosines[i, i]]
         for i in range(n)]
    smallest = None
    with np.errstate(divide="ignore", invalid="ignore"):  # past a zero pivot: NaN, not definite
        for j in range(n):
            pivot = a[j][j]
            smallest = pivot if smallest is None else np.minimum(smallest, pivot)
            factors = [a[i][j] / pivot for i in range(j + 1, n)]
            for i in range(j + 1, n):
                for col in range(j + 1, i + 1):
                    a[i][col] = a[i][col] - factors[i - j - 1] * a[col][j]
    # NaN (a zero pivot) is not definite, nor is a matrix with an entry that is not finite.
    finite = np.isfinite(B).all(axis=1) & np.isfinite(N).all(axis=(1, 2))
    return (smallest.min(axis=1) > 0) & finite


@functools.lru_cache(maxsize=None)
def _grid_cosines(n, points):
    """``cos(psi_i - psi_j)`` on :func:`_torus_grid` (n, points), shape (n, n, m), read-only."""
    psi = _torus_grid(n, points)
    cosines = np.ascontiguousarray(np.cos(psi[:, :, None] - psi[:, None, :]).transpose(1, 2, 0))
    cosines.setflags(write=False)
    return cosines


def damping_matrix(c) -> np.ndarray:
    """Viscous damping matrix ``C`` for joint coefficients ``c`` (shape (n,))."""
    c = np.asarray(c, dtype=float)
    n = c.size
    C = np.zeros((n, n))
    for j in range(n):
        C[j, j] += c[j]
        if j > 0:
            C[j - 1, j - 1] += c[j]
            C[j - 1, j] -= c[j]
            C[j, j - 1] -= c[j]
    return C


def joint_to_generalized(joint_torques) -> np.ndarray:
    """Generalised forces of torques acting in the joints.

    A torque ``tau_j`` in joint ``j`` acts on link ``j`` and, with the opposite
    sign, on link ``j - 1``.

    Parameters
    ----------
    joint_torques : array_like, shape (..., n)

    Returns
    -------
    ndarray, shape (..., n)
    """
    tau = np.asarray(joint_torques, dtype=float)
    out = tau.copy()
    out[..., :-1] -= tau[..., 1:]
    return out


def generalized_forces(mu, psi, omega, joint_torques=0.0) -> np.ndarray:
    """Right-hand side ``f_e - N(psi) psi'^2 - C psi' - p(psi)``.

    Parameters
    ----------
    mu : array_like, shape (n_params,)
    psi, omega : array_like, shape (n,)
        Angles (rad) and angular rates (rad/s).
    joint_torques : array_like, shape (n,) or scalar
        External torques acting in the joints (N m).

    Returns
    -------
    ndarray, shape (n,)
    """
    _, N, M, c = unpack_params(mu)
    psi = np.asarray(psi, dtype=float)
    tau = np.broadcast_to(np.asarray(joint_torques, dtype=float), psi.shape)
    return _generalized_forces(N, M, damping_matrix(c), psi, np.asarray(omega, dtype=float), tau)


def _generalized_forces(N, M, C, psi, omega, joint_torques):
    coriolis = (N * np.sin(psi[:, None] - psi[None, :])) @ omega**2
    return joint_to_generalized(joint_torques) - coriolis - C @ omega - M * np.sin(psi)


def equations_of_motion(mu):
    """The mass matrix and the generalised forces of one ``mu``, as functions of the state.

    :func:`mass_matrix` and :func:`generalized_forces` with ``mu`` unpacked
    once: an integrator calls them thousands of times for the same ``mu``
    (unpacking took half of each call of the SciPy reference's right-hand side).

    Parameters
    ----------
    mu : array_like, shape (n_params,)

    Returns
    -------
    mass : callable
        ``mass(psi)``, psi of shape (n,): ``M(psi)``, shape (n, n).
    forces : callable
        ``forces(psi, omega, joint_torques)``, each of shape (n,): the
        generalised forces, shape (n,).
    """
    B, N, M, c = unpack_params(mu)
    if B.ndim != 1:
        raise ValueError(f"mu must be one parameter vector, got shape {np.shape(mu)}")
    C = damping_matrix(c)
    diagonal = np.diag(B)

    def mass(psi):
        return N * np.cos(psi[:, None] - psi[None, :]) + diagonal

    def forces(psi, omega, joint_torques):
        return _generalized_forces(N, M, C, psi, omega, joint_torques)

    return mass, forces


def energy(mu, psi, omega) -> np.ndarray:
    """Total mechanical energy ``1/2 psi'^T M(psi) psi' - sum_i M_i cos(psi_i)``.

    Parameters
    ----------
    mu : array_like, shape (n_params,)
    psi, omega : array_like, shape (..., n)

    Returns
    -------
    ndarray, shape (...)
    """
    _, _, M, _ = unpack_params(mu)
    omega = np.asarray(omega, dtype=float)
    kinetic = 0.5 * np.einsum("...i,...ij,...j->...", omega, mass_matrix(mu, psi), omega)
    return kinetic - np.sum(M * np.cos(psi), axis=-1)


def physical_to_params(masses, com, lengths, inertias, damping=None, *, g=GRAVITY):
    """Parameter vector ``mu`` of a rig given by its physical parameters.

    Parameters
    ----------
    masses : array_like, shape (n,)
        Link masses ``m_i`` (kg).
    com : array_like, shape (n,)
        Distance ``e_i`` of each link's centre of mass from its upper joint (m).
    lengths : array_like, shape (n,) or (n - 1,)
        Joint spacings ``l_i`` (m): distance from joint ``i`` to joint ``i + 1``.
        The last link's length does not enter the dynamics and may be omitted.
    inertias : array_like, shape (n,)
        Moments of inertia ``J_i`` about each link's centre of mass (kg m^2).
    damping : array_like, shape (n,), optional
        Joint damping ``c_j`` (kg m^2/s); zeros by default.
    g : float
        Gravity (m/s^2).

    Returns
    -------
    ndarray, shape (n_params,)
        ``B_i = J_i + e_i^2 m_i + l_i^2 sum_{k>i} m_k``,
        ``N_ij = l_i (m_j e_j + l_j sum_{k>j} m_k)``,
        ``M_i = g (m_i e_i + l_i sum_{k>i} m_k)``.
    """
    m = np.asarray(masses, dtype=float)
    e = np.asarray(com, dtype=float)
    J = np.asarray(inertias, dtype=float)
    n = m.size
    l = np.zeros(n)
    lengths = np.asarray(lengths, dtype=float)
    if lengths.size not in (n, n - 1) or e.shape != (n,) or J.shape != (n,):
        raise ValueError("masses, com and inertias need n entries and lengths n or n - 1")
    l[:lengths.size] = lengths
    c = np.zeros(n) if damping is None else np.asarray(damping, dtype=float)
    below = np.concatenate([np.cumsum(m[::-1])[::-1][1:], [0.0]])  # sum_{k>i} m_k
    static = m * e + l * below  # static moment about joint i of link i and all below
    B = J + e**2 * m + l**2 * below
    N = [l[i] * static[j] for i, j in combinations(range(n), 2)]
    return np.concatenate([B, N, g * static, c])


def recoverable_combinations(mu, *, g=GRAVITY) -> dict[str, float]:
    """Physical quantities that a parameter vector determines.

    ``mu`` does not give masses, centre-of-mass positions or inertias one by
    one.  What it does give:

    - ``l{i}[{j}]``: joint spacing ``l_i = g N_ij / M_j``, once from every
      ``j > i`` (for three links ``l1`` twice, from ``N12/M2`` and ``N13/M3``,
      and ``l2`` from ``N23/M3``).  A physical rig gives equal values.
    - ``S{i}``: ``M_i / g = m_i e_i + l_i sum_{k>i} m_k`` (kg m), the static
      moment about joint ``i`` of link ``i`` with the links below it lumped at
      joint ``i + 1``; for the last link ``S_n = m_n e_n``.
    - ``B{i}``: moment of inertia about joint ``i`` of link ``i`` with the
      links below lumped at joint ``i + 1``; for the last link
      ``B_n = J_n + m_n e_n^2``.
    - ``c{j}``: joint damping.

    Parameters
    ----------
    mu : array_like, shape (..., n_params)
        One parameter vector, or several (posterior draws) along the leading axes.

    Returns
    -------
    dict
        Name -> value, of shape (...) (a scalar for one vector).
    """
    B, N, M, c = unpack_params(mu)
    n = B.shape[-1]
    out = {}
    for i, j in combinations(range(n), 2):
        out[f"l{i + 1}[{i + 1}{j + 1}]"] = g * N[..., i, j] / M[..., j]
    for i in range(n):
        out[f"S{i + 1}"] = M[..., i] / g
    for i in range(n):
        out[f"B{i + 1}"] = B[..., i]
    for j in range(n):
        out[f"c{j + 1}"] = c[..., j]
    return out


def constraint_residuals(mu, *, g=GRAVITY) -> dict[str, float]:
    """How far ``mu`` is from the physical constraint ``N_ij = l_i M_j / g``.

    For every ``i < j < k`` a physical rig has ``N_ij / M_j = N_ik / M_k``
    (both equal ``l_i / g``).  For three links there is one such constraint,
    ``N12/M2 - N13/M3``.

    Parameters
    ----------
    mu : array_like, shape (..., n_params)
        One parameter vector, or several along the leading axes.

    Returns
    -------
    dict
        ``"Nij/Mj - Nik/Mk"`` -> difference (s^2), for each triple, and
        ``"relative"`` -> the largest difference relative to the mean of the
        two ratios (0 when there is no constraint, for one or two links);
        values of shape (...) (scalars for one vector).
    """
    _, N, M, _ = unpack_params(mu)
    n = M.shape[-1]
    out = {}
    relative = np.zeros(M.shape[:-1])[()]  # [()]: a scalar for one vector
    for i, j, k in combinations(range(n), 3):
        a, b = N[..., i, j] / M[..., j], N[..., i, k] / M[..., k]
        out[f"N{i + 1}{j + 1}/M{j + 1} - N{i + 1}{k + 1}/M{k + 1}"] = a - b
        relative = np.maximum(relative, np.abs(a - b) / np.abs(0.5 * (a + b)))
    out["relative"] = relative
    return out


@dataclass(frozen=True)
class Realisability:
    """Whether a parameter vector can belong to a physical rig.

    Attributes
    ----------
    realisable : bool
        All entries positive (couplings and damping non-negative) and the
        mass matrix positive definite for every configuration.  The constraint
        ``N_ij = l_i M_j / g`` is reported, not required: data fit ``mu`` in
        all 12 dimensions.
    nonpositive : list of str
        Names of entries that violate their sign.
    min_mass_eigenvalue : float
        Smallest eigenvalue of ``M(psi)`` over all configurations (kg m^2).
    worst_configuration : ndarray, shape (n,)
        Angles at which it is attained.
    constraint_relative : float
        Largest relative violation of ``N_ij / M_j = N_ik / M_k``.
    message : str
    """

    realisable: bool
    nonpositive: list = field(default_factory=list)
    min_mass_eigenvalue: float = np.nan
    worst_configuration: np.ndarray = None
    constraint_relative: float = 0.0
    message: str = ""


def _min_mass_eigenvalue(mu):
    """Minimum over all configurations of the smallest eigenvalue of M(psi).

    The torus grid of :func:`mass_matrix_definite` (finer here) locates the
    minimum and a Nelder-Mead polish refines it.
    """
    from scipy.optimize import minimize

    n = n_links_from_params(mu)
    if n == 1:
        return float(mu[0]), np.zeros(1)

    def smallest(rel):
        return float(np.linalg.eigvalsh(mass_matrix(mu, _configurations(rel)))[0])

    grid = _torus_grid(n, 48 if n == 3 else 24)
    values = np.linalg.eigvalsh(mass_matrix(mu, grid))[:, 0]
    start = np.diff(grid[np.argmin(values)])
    res = minimize(smallest, start, method="Nelder-Mead", options={"xatol": 1e-10, "fatol": 1e-14})
    best = res.x if res.fun < values.min() else start
    return smallest(best), _configurations(best)


def check_realisable(mu, *, g=GRAVITY) -> Realisability:
    """Check that ``mu`` can belong to a physical rig.

    Parameters
    ----------
    mu : array_like, shape (n_params,)

    Returns
    -------
    Realisability
    """
    mu = np.asarray(mu, dtype=float)
    names = param_names(n_links_from_params(mu))
    nonpositive = [
        name for name, value in zip(names, mu)
        if (value < 0 if name[0] in "Nc" else value <= 0)
    ]
    min_eig, worst = _min_mass_eigenvalue(mu)
    relative = constraint_residuals(mu, g=g)["relative"]
    problems = []
    if nonpositive:
        problems.append("entries with the wrong sign: " + ", ".join(nonpositive))
    if not min_eig > 0:
        problems.append(
            f"mass matrix not positive definite: smallest eigenvalue {min_eig:.4g} "
            f"at psi = {np.array2string(worst, precision=3)}"
        )
    message = "; ".join(problems) if problems else "realisable"
    message += f" (constraint N_ij/M_j = N_ik/M_k violated by {100 * relative:.2g} %)"
    return Realisability(
        realisable=not problems,
        nonpositive=nonpositive,
        min_mass_eigenvalue=min_eig,
        worst_configuration=worst,
        constraint_relative=relative,
        message=message,
    )


#: Why an entry of mu is refused, by its block (the first letter of its name).
_UNPHYSICAL = {"B": "an inertia B_i must be positive",
               "c": "a damping c_i must not be negative"}


def _unphysical(block, values, allow_negative_damping):
    """Which ``values`` of the block ``"B"``, ``"N"``, ``"M"`` or ``"c"`` no pendulum has."""
    values = np.asarray(values, dtype=float)
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(values)
        if block == "B":
            bad |= ~(values > 0)
        elif block == "c" and not allow_negative_damping:
            bad |= values < 0
    return bad


def _entry_problem(name, value, allow_negative_damping=False):
    """Why the entry ``name`` of mu (``"B1"``, ``"c3"``) cannot be ``value``; None if it can."""
    if not np.isfinite(value):
        return "must be a finite number"
    if _unphysical(name[0], value, allow_negative_damping):
        return _UNPHYSICAL[name[0]]
    return None


def unphysical_entries(mus, *, allow_negative_damping=False) -> np.ndarray:
    """Which entries of mu no pendulum has: not finite, an inertia ``B_i <= 0``, a damping ``c_i < 0``.

    The signs a simulation needs; :func:`check_realisable` checks the rest
    (``M_i``, ``N_ij`` and a definite mass matrix).

    Parameters
    ----------
    mus : array_like, shape (..., n_params)
    allow_negative_damping : bool
        Let ``c_i < 0`` pass: a rig that gains energy (a test of divergence).

    Returns
    -------
    ndarray of bool, shape (..., n_params)
    """
    mus = np.asarray(mus, dtype=float)
    n = n_links_from_params(mus)
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(mus)
        bad[..., :n] |= ~(mus[..., :n] > 0)  # B, in the order of param_names
        if not allow_negative_damping:
            bad[..., -n:] |= mus[..., -n:] < 0  # c
    return bad


def check_physical(mus, *, allow_negative_damping=False, label="mu") -> None:
    """Refuse mu with an entry :func:`unphysical_entries` flags, naming the first.

    Parameters
    ----------
    mus : array_like, shape (n_params,) or (k, n_params)
    allow_negative_damping : bool
    label : str
        What the message calls ``mus``: ``"mu: c1 = -0.5: ..."``, or for
        several ``"mus[3]: c1 = -0.5: ..."``.

    Raises
    ------
    ValueError
        One line naming the row, the entry, its value and why.
    """
    mus = np.asarray(mus, dtype=float)
    bad = np.argwhere(unphysical_entries(mus, allow_negative_damping=allow_negative_damping))
    if not bad.size:
        return
    index = tuple(int(i) for i in bad[0])
    name = param_names(n_links_from_params(mus))[index[-1]]
    value = float(mus[index])
    where = label + "".join(f"[{i}]" for i in index[:-1])
    raise ValueError(f"{where}: {name} = {value:g}: "
                     f"{_entry_problem(name, value, allow_negative_damping)}")


def check_fixed_realisable(fixed: dict) -> None:
    """Refuse held values of mu that no physical pendulum has, whatever the free parameters.

    The mass matrix ``M(psi)`` holds only the B and N entries.  Every
    principal submatrix of a positive definite matrix is positive definite,
    so for every set of links whose B and N entries are all held, the mass
    matrix of those links alone must be definite in every configuration: no
    value of the free parameters can repair it.

    Parameters
    ----------
    fixed : dict
        Parameter name -> held value; names other than mu's are ignored.

    Raises
    ------
    ValueError
        An entry :func:`unphysical_entries` refuses (``B1=0: an inertia
        B_i must be positive``); or values that are each physical but not
        together, naming them and the links, e.g. ``B1=0.1,B2=0.1,N12=0.2:
        no physical pendulum has these values, whatever the free parameters: ...``.
    """
    for name, value in fixed.items():
        problem = (_entry_problem(name, value)
                   if re.fullmatch(r"[BNMc][1-9][0-9]*", name) else None)
        if problem is not None:
            raise ValueError(f"{name}={value:g}: {problem}")
    links = {int(name[1:]) for name in fixed if re.fullmatch(r"B[1-9]", name)}
    for size in range(len(links), 1, -1):
        for subset in combinations(sorted(links), size):
            pairs = list(combinations(subset, 2))
            if not all(f"N{i}{j}" in fixed for i, j in pairs):
                continue
            # The chain of these links alone; its M and c only need a valid sign.
            sub = ([fixed[f"B{i}"] for i in subset] + [fixed[f"N{i}{j}"] for i, j in pairs]
                   + [1.0] * size + [0.0] * size)
            realisable = check_realisable(sub)
            if not realisable.realisable:
                reason = realisable.message.split(" (constraint")[0]
                given = ",".join(f"{name}={fixed[name]:g}" for name in
                                 [f"B{i}" for i in subset] + [f"N{i}{j}" for i, j in pairs])
                raise ValueError(f"{given}: no physical pendulum has these values, whatever "
                                 f"the free parameters: {reason} (the chain of links "
                                 f"{', '.join(map(str, subset))} alone)")
