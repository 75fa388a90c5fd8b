"""The form of a missing joint torque, outside the physical library: selection through output sensitivities.

When the discrepancy path (:func:`bayespend.analysis.discrepancy.diagnose`) ends above
the noise floor, :func:`search_torque_terms` looks for the torque the model
still misses among functions of the state and the drive.  Every function of
the library (:func:`basis_library`), placed in every joint, is a candidate
``torque_term`` extension (:func:`bayespend.model.torque_terms.register_torque_term`)
with coefficient 0, and the candidates go through the path's own forward
steps:

1. **Score.**  Each candidate's score is the gradient of the log-likelihood
   in its coefficient at 0: Rao's score test (C. R. Rao, "Large sample tests
   of statistical hypotheses concerning several parameters with applications
   to problems of estimation", Proc. Cambridge Philos. Soc. 44, 50-57,
   1948), the test the path applies to the library's effects.  The
   sensitivity of the predicted angles to the coefficient comes from one
   finite-difference simulation per candidate, all batched through
   :func:`bayespend.simulation.simulate.simulate_batch`; made orthogonal to the
   sensitivities of the model's own parameters (re-tuning those is free) and
   weighted by the noise floor, its statistic ``(g'r)^2 / g'g`` is the drop
   in the weighted sum of squares a small step along it buys.  A candidate
   whose simulation fails is skipped and counted.
2. **Refit.**  The best few are refitted in the simulator with their
   coefficient free, together with every parameter of the model, and the best
   refit is kept only when it is decisive, ``delta BIC > 10``.
3. **Repeat** at the extended optimum until the residuals reach the noise
   floor, nothing is decisive, or :data:`MAX_TERMS` are in.  This is
   orthogonal matching pursuit (Y. C. Pati, R. Rezaiifar and
   P. S. Krishnaprasad, "Orthogonal matching pursuit: recursive function
   approximation with applications to wavelet decomposition", Proc. 27th
   Asilomar Conference on Signals, Systems and Computers, 40-44, 1993) in
   the space of the measured angles: the atoms are the candidates' output
   sensitivities, computed again at every optimum because the model is
   nonlinear, and the projection onto the chosen atoms is a refit of the
   whole model.

The library follows SINDy's (S. L. Brunton, J. L. Proctor and J. N. Kutz,
"Discovering governing equations from data by sparse identification of
nonlinear dynamical systems", PNAS 113, 3932-3937, 2016): joint and absolute
rates, ``rate |rate|``, sign and Stribeck terms of the joint rates, sin and
cos of absolute and relative angles with harmonics up to
:data:`MAX_HARMONIC`, a constant, the drive, its products with the first
harmonics and the joint rates, and pairwise products of those.  SINDy's
sequential thresholding in equation error did not thin this library (it is
collinear: ``sin(5 x)`` and ``sin(6 x)`` over a swing of half a radian), and
proposed nothing for a planted detent; in output space the collinear
candidates compete by what each explains after the model's own parameters,
and a refit decides between the best.

A term kept is reported as a formula in the joint where it acts, with its
coefficient and interval, labelled as outside the physical library: a
fitted basis function, not a named physical effect.

With some 600 candidates, a clean record's largest score is the largest of
600 chi-squared variables; ``delta BIC > 10`` asks for a chi-squared of
``10 + ln(n_observations)`` (19 for 20 s of three channels at 100 Hz), which
one candidate of pure noise exceeds with probability 1.5e-5, so about one
search in a hundred keeps a term from noise alone (fewer: the candidates
are correlated).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from itertools import combinations

from ..model.extensions import EXTENSION_NAMES, parse_extension_parameter, unregister
from ..model.torque_terms import BasisFactor, register_torque_term
from ..model.forcing import NoForcing

__all__ = ["MAX_HARMONIC", "MAX_TERMS", "TorqueSearch", "basis_library",
           "candidate_torque_terms", "search_torque_terms"]

#: Highest harmonic of the sin and cos terms of the library.
MAX_HARMONIC = 6
#: Most terms one search adds to the path.  Each costs a round of scores and
#: refits; a misfit that several terms outside the library only chip at is
#: not explained by a longer list of them.
MAX_TERMS = 3

#: Library effects whose joint torque is one basis function (a constant, or of
#: the joint's own rate): with the effect free in that joint, the torque term
#: is a copy of it.
_LIBRARY_TWINS = {"const": "torque_bias", "sign": "coulomb_friction",
                  "stribeck": "stribeck_friction"}


def basis_library(n_links: int, *, driven: bool) -> list[tuple]:
    """The candidate functions, each a tuple of one or two :class:`BasisFactor`.

    Parameters
    ----------
    n_links : int
    driven : bool
        Whether the drive and its products belong in the library.

    Returns
    -------
    list of tuple
        210 functions for three links with a drive, 194 without.
    """
    n = n_links
    joints = [(j, j - 1) for j in range(1, n + 1)]
    angles = joints + [(a, 0) for a in range(2, n + 1)] + [(a, b) for a in range(3, n + 1)
                                                         for b in range(1, a - 1)]
    rates = [BasisFactor(kind, a, b) for a, b in joints
             for kind in ("rate", "rate_abs", "sign", "stribeck")]
    rates += [BasisFactor(kind, a, 0) for a in range(2, n + 1) for kind in ("rate", "rate_abs")]
    waves = [BasisFactor(kind, a, b, h) for a, b in angles for h in range(1, MAX_HARMONIC + 1)
             for kind in ("sin", "cos")]
    first = [f for f in waves if f.harmonic == 1] + [BasisFactor("rate", a, b) for a, b in joints]
    single = [(BasisFactor("const"),)] + [(f,) for f in rates + waves]
    products = [pair for pair in combinations(first, 2)]
    if driven:
        drive = BasisFactor("drive")
        single.append((drive,))
        products += [(drive, f) for f in first]
    return single + products


def _held_by_model(factors, joint, free) -> bool:
    """Whether the function in ``joint`` is a term the model already has.

    The joint's own rate is its viscous damping ``c_j``; ``sin(psi1)`` in
    joint 1 is the gravity torque ``M1 sin(psi1)``; a constant, or a sign or
    Stribeck term of the joint's own rate, copies a library effect
    (:data:`_LIBRARY_TWINS`) when that is free in the joint.
    """
    if len(factors) != 1:
        return False
    f = factors[0]
    own = (f.a, f.b) == (joint, joint - 1)
    if f.kind == "const" or (own and f.kind in _LIBRARY_TWINS):
        return f"{_LIBRARY_TWINS[f.kind]}[{joint}]" in free
    return own and (f.kind == "rate" or (f.kind == "sin" and f.harmonic == 1 and joint == 1))


def candidate_torque_terms(log_posterior) -> list[str]:
    """Every library function in every joint, as registered torque-term parameters.

    Parameters
    ----------
    log_posterior : LogPosterior
        The model the terms would extend.

    Returns
    -------
    list of str
        ``"torque_term_sin6_psi3_psi2[3]"``, ...: the functions of
        :func:`basis_library` (with the drive when some record is driven),
        each in each joint, less those the model holds already: free ones,
        each joint's own rate (its damping), ``sin(psi1)`` in joint 1 (the
        gravity torque of link 1), and the copy of a library effect free in
        the joint (a constant of ``torque_bias``, a sign of
        ``coulomb_friction``, a Stribeck term of ``stribeck_friction``).
        Each function is registered (:func:`register_torque_term`).
    """
    lp = log_posterior
    n = lp.n_links
    driven = any(not isinstance(e.forcing, NoForcing) for e in lp.experiments)
    free = set(lp.extension_names)
    names = []
    for factors in basis_library(n, driven=driven):
        effect = register_torque_term(factors)
        names += [f"{effect.name}[{j}]" for j in range(1, n + 1)
                  if f"{effect.name}[{j}]" not in free and not _held_by_model(factors, j, free)]
    return names


@dataclass
class TorqueSearch:
    """What one search outside the library did.

    Attributes
    ----------
    n_candidates : int
        Torque terms scored (functions times joints).
    failed : list of str
        Candidates skipped because a simulation a secant step away failed.
    rounds : int
        Score tests run (one per optimum of the path it started from).
    added : list of str
        Terms the search added to the path, in order (the backward step that
        follows may drop some).
    stopped : str
        Why it stopped: ``"noise floor"``, ``"nothing decisive"`` or
        ``"max terms"``.
    seconds : float
    """

    n_candidates: int
    failed: list = field(default_factory=list)
    rounds: int = 0
    added: list = field(default_factory=list)
    stopped: str = ""
    seconds: float = 0.0

    def to_dict(self) -> dict:
        return {"n_candidates": self.n_candidates, "n_failed": len(self.failed),
                "failed": list(self.failed), "rounds": self.rounds, "added": list(self.added),
                "stopped": self.stopped, "seconds": float(self.seconds)}


def search_torque_terms(search, state, path, *, max_terms=MAX_TERMS):
    """Extend the path with torque terms outside the library while they are decisive.

    Parameters
    ----------
    search : bayespend.analysis.path_search.PathSearch
        The path's forward and backward steps (weights, misfit, refits).
    state : bayespend.analysis.diagnosis.PathStep
        Where the library path ended (above the noise floor).
    path : list of PathStep
        The path so far; the steps the search keeps are appended.
    max_terms : int
        Most terms added.

    Returns
    -------
    state : PathStep
        The model after the last term added (``state`` when none was).
    record : TorqueSearch
    """
    clock = time.perf_counter()
    registered = set(EXTENSION_NAMES)
    candidates = candidate_torque_terms(state.model)
    rounds, failed, length = search.rounds, set(search.failed), len(path)
    end = search.forward(state, candidates, path, max_terms=len(state.chosen) + int(max_terms))
    # The registry is global: the candidates this search registered and did not
    # keep leave it, so that a session's later models do not carry hundreds of
    # zero terms; the models of the new steps, built while they were in, are
    # built again without them.
    # (Of the chosen, only registry coefficients: the diagnosis's window_starts is none.)
    kept = {parse_extension_parameter(name, state.model.n_links)[0] for name in end.chosen
            if "[" in name or name in registered}
    for name in set(EXTENSION_NAMES) - registered - kept:
        unregister(name)
    for step in path[length:]:
        step.model = step.model.derive()
    return end, TorqueSearch(
        n_candidates=len(candidates), failed=sorted(set(search.failed) - failed),
        rounds=search.rounds - rounds, added=[step.parameter for step in path[length:]],
        stopped=search.stopped, seconds=time.perf_counter() - clock)
