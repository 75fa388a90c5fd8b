"""What the data determine: identifiability of the parameters from posterior draws.

A posterior can be narrow in some directions of the parameter space and as
wide as the prior in others.  :func:`analyse` reads posterior draws (in the
sampling space of a :class:`~bayespend.inference.likelihood.LogPosterior`: log for
log-scale priors) and reports

- per free parameter the *contraction* ``1 - var_post / var_prior`` (both in
  the sampling space; 1 when the data pin it down, 0 when the posterior is
  the prior), the relative posterior sd, and a class (see below);
- the posterior correlation matrix;
- the *directions* of the posterior covariance of ``log mu``: its
  eigenvectors, stiffest (smallest sd) first.  A stiff direction such as
  ``N12 - N13 + 0.98 M3`` is a product ``N12 M3^0.98 / N13`` the data fix
  well although its factors may each be poorly known; a sloppy one is what
  the data leave open;
- the *scale degeneracy* of free-swing data: with no forcing the equations of
  motion are homogeneous in ``mu``, so ``s mu`` moves exactly like ``mu`` for
  every ``s > 0`` and the direction ``log mu + log s (1, ..., 1)`` is fixed
  only by the prior (docs/design.md §1.4);
- optionally the Fisher (Gauss-Newton) prediction of the posterior sd next
  to the sd of the draws;
- the physical reading: the combinations of masses, lengths and inertias
  that ``mu`` does determine (:func:`bayespend.model.parameters.recoverable_combinations`),
  the physical constraint ``N12/M2 - N13/M3`` (zero for a real rig), and a
  plain list of what these data cannot give.

Classes (thresholds in :data:`THRESHOLDS`)
------------------------------------------
``well_determined``
    contraction >= 0.9 and marginal relative sd <= 0.1.
``combination_only``
    not well determined, but its *conditional* relative sd -- the sd with
    every other free parameter held at a fixed value, ``1 / sqrt(P_ii)``
    with ``P`` the inverse posterior covariance -- is <= 0.1, and the
    conditional variance is at most 0.1 of the prior variance: the data pin
    it down only together with others (a stiff combination).
``not_determined``
    otherwise.

Why these numbers: a relative sd of 0.1 (10 %) is the coarsest precision at
which an identified rig parameter is still useful for prediction or design,
and the scale on which the reference identification is judged; a
contraction of 0.9 means the posterior sd is below ``sqrt(0.1) = 0.32`` of
the prior sd, i.e. at least two thirds of the prior width was removed by the
data.  The contraction test matters for informative priors: with a tight
Normal prior a parameter can have a small relative sd without any help from
the data, which is not identification.  Under the default log-uniform
priors (a factor 10 either side, prior sd 1.33 in ``log x``) a relative sd
of 0.1 already implies a contraction of 0.994.

Relative sd: for a log-scale parameter the posterior sd of ``log x`` (a
relative sd to first order); otherwise ``sd / |mean|``, with ``|mean|``
replaced by the prior sd where the mean is closer to zero than that (a
parameter centred on zero, such as an estimated initial angle, would
otherwise never count as determined).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..model.forcing import NoForcing
from ..model.parameters import constraint_residuals, recoverable_combinations

__all__ = [
    "CLASSES",
    "CONSTRAINT_EXPRESSION",
    "Direction",
    "Identifiability",
    "SCALE_REMEDY",
    "TAU_MULTIPLE",
    "THRESHOLDS",
    "analyse",
    "laplace_draws",
    "prior_variance",
    "run_length_warning",
]

#: Thresholds of the classification and of the scale-degeneracy test
#: (the module docstring says why these numbers):
#:
#: - ``contraction``: minimum ``1 - var_post / var_prior`` of a well-determined
#:   parameter (and of the conditional variance of a combination-only one);
#: - ``rel_sd``: maximum marginal relative sd of a well-determined parameter,
#:   and maximum conditional relative sd of a combination-only one;
#: - ``weight_cut``: weights of a direction below this (after scaling the
#:   largest to 1) are dropped from its coefficients and label;
#: - ``scale_angle_deg``: the sloppiest ``log mu`` direction counts as the
#:   all-equal (scale) direction within this angle;
#: - ``scale_ratio``: ... and when its sd is at least this multiple of the
#:   next sloppiest direction's.
THRESHOLDS = {
    "contraction": 0.9,
    "rel_sd": 0.1,
    "weight_cut": 0.05,
    "scale_angle_deg": 10.0,
    "scale_ratio": 10.0,
}
#: The three classes, best first.
CLASSES = ("well_determined", "combination_only", "not_determined")
#: The physical constraint of a three-link chain (zero for a real rig).
CONSTRAINT_EXPRESSION = "N12/M2 - N13/M3"
#: What to do about a scale-degenerate posterior.
SCALE_REMEDY = "fix one parameter, e.g. --fix M1=..., or give a known mass or length"
#: A chain shorter than this many (largest) autocorrelation times is too short.
TAU_MULTIPLE = 50
#: Probability mass of the reported highest-density intervals (``hdi_3%``, ``hdi_97%``).
HDI_PROB = 0.94


def _plain(x):
    """A Python float, or None for NaN / infinity (strict JSON)."""
    x = float(x)
    return x if math.isfinite(x) else None


# -- prior and data information --------------------------------------------------------------

def prior_variance(log_posterior) -> np.ndarray:
    """Prior variance of each free parameter in the sampling space.

    :meth:`bayespend.model.priors.Prior.sampled_variance`: uniform and log-uniform
    ``(b - a)^2 / 12`` of the sampled bounds (log bounds for log-uniform);
    normal ``sd^2``; log-normal ``log_sd^2``.  These are the variances whose
    inverses :func:`bayespend.inference.fit.laplace_covariance` adds as prior curvature.

    Parameters
    ----------
    log_posterior : LogPosterior

    Returns
    -------
    ndarray, shape (n_dim,)
        In the order of ``log_posterior.names``.
    """
    return np.array([log_posterior.priors[name].sampled_variance()
                     for name in log_posterior.names], dtype=float)


def laplace_draws(fit_result, n_draws=20000, *, seed=None) -> np.ndarray:
    """Draws from the Laplace approximation ``N(theta, covariance)`` of a fit.

    A cheap stand-in for MCMC draws when the posterior is close to Gaussian
    in the sampling space (small relative sds).  The draws are not cut to
    the prior support.

    Parameters
    ----------
    fit_result : FitResult
    n_draws : int
    seed : int or numpy.random.Generator, optional

    Returns
    -------
    ndarray, shape (n_draws, n_dim)
    """
    rng = np.random.default_rng(seed)
    theta = np.asarray(fit_result.theta, dtype=float)
    cov = np.asarray(fit_result.covariance, dtype=float)
    return rng.multivariate_normal(theta, cov, size=int(n_draws), method="eigh")


# -- result objects ----------------------------------------------------------------------------

@dataclass
class Direction:
    """One eigen-direction of the posterior covariance of ``log mu``.

    Attributes
    ----------
    coefficients : dict
        Parameter name -> weight, scaled so that the largest ``|weight|`` is
        +1, weights below ``THRESHOLDS["weight_cut"]`` dropped, in parameter
        order.  The direction is the combination ``sum_i w_i log x_i``, i.e.
        the product ``prod_i x_i^w_i``.
    rel_sd : float
        ``sqrt(eigenvalue)``: the posterior sd along the *unit* eigenvector
        (the sd of the combination as written, with the largest weight 1, is
        ``rel_sd / |v|_max`` of the unit vector, at most ``sqrt(d)`` times larger).
    label : str
        Readable form, e.g. ``"N12 - N13 + 0.98 M3"``.
    """

    coefficients: dict
    rel_sd: float
    label: str

    def to_dict(self) -> dict:
        return {"coefficients": {k: float(v) for k, v in self.coefficients.items()},
                "rel_sd": _plain(self.rel_sd), "label": self.label}


def _label(coefficients) -> str:
    parts = []
    for name, w in coefficients.items():
        size = f"{abs(w):.2g}"
        term = name if size == "1" else f"{size} {name}"
        if not parts:
            parts.append(("-" if w < 0 else "") + term)
        else:
            parts.append(("- " if w < 0 else "+ ") + term)
    return " ".join(parts)


def _direction(vector, names, eigenvalue, cut) -> Direction:
    k = int(np.argmax(np.abs(vector)))
    w = vector / vector[k]  # the largest weight becomes +1
    coefficients = {name: float(x) for name, x in zip(names, w) if abs(x) >= cut}
    return Direction(coefficients=coefficients, rel_sd=float(np.sqrt(max(eigenvalue, 0.0))),
                     label=_label(coefficients))


@dataclass
class Identifiability:
    """What the posterior draws say the data determine.

    Attributes
    ----------
    names : list of str
        Free parameters, in the order of the draws' columns.
    classes : dict
        Name -> one of :data:`CLASSES`.
    contraction : dict
        Name -> ``1 - var_post / var_prior`` (sampling space).
    rel_sd : dict
        Name -> marginal relative posterior sd.
    conditional_rel_sd : dict
        Name -> relative sd with all other free parameters held fixed,
        ``1 / sqrt(P_ii)`` (relative as ``rel_sd``).
    mean : dict
        Name -> posterior mean in natural units.
    sd : ndarray, shape (n_dim,)
        Posterior sd in the sampling space.
    correlation : ndarray, shape (n_dim, n_dim)
        Posterior correlation matrix of the draws.
    mu_names : list of str
        The free entries of ``mu``, the space of :attr:`directions`.
    directions : list of Direction
        Eigen-directions of the posterior covariance of ``log mu``, stiffest first.
    scale_degenerate : bool
    scale_reason : str
        Why (or why not) the posterior is taken as scale degenerate.
    scale_angle : float
        Angle (degrees) between the sloppiest direction and the all-equal
        direction over the free ``mu`` entries.
    scale_ratio : float
        sd of the sloppiest direction over that of the next sloppiest.
    remedy : str or None
        What to do when scale degenerate.
    constraint : dict or None
        ``expression``, ``mean``, ``hdi_3%``, ``hdi_97%``, ``covers_zero`` of
        the first physical constraint (``N12/M2 - N13/M3`` for three links,
        in s^2); None for one or two links.
    constraint_covers_zero : bool or None
    physical : dict
        Recoverable combination name -> ``mean``, ``hdi_3%``, ``hdi_97%``.
    cannot_determine : list of str
        Plain-language list of what these data cannot give.
    fisher : dict or None
        Name -> ``posterior_sd``, ``fisher_sd``, ``ratio`` (posterior over
        Fisher, sampling space), when a Fisher information was given.
    thresholds : dict
    n_draws : int
    """

    names: list
    classes: dict
    contraction: dict
    rel_sd: dict
    conditional_rel_sd: dict
    mean: dict
    sd: np.ndarray
    correlation: np.ndarray
    mu_names: list
    directions: list
    scale_degenerate: bool
    scale_reason: str
    scale_angle: float
    scale_ratio: float
    remedy: str | None
    constraint: dict | None
    constraint_covers_zero: bool | None
    physical: dict
    cannot_determine: list
    fisher: dict | None = None
    thresholds: dict = field(default_factory=lambda: dict(THRESHOLDS))
    n_draws: int = 0

    @property
    def sloppiest(self) -> Direction:
        """The least determined direction of ``log mu``."""
        return self.directions[-1]

    def to_dict(self) -> dict:
        """JSON-serialisable form, the content of ``identifiability.json``.

        Returns
        -------
        dict
            ``parameters`` (name -> ``class``, ``contraction``, ``rel_sd``,
            ``conditional_rel_sd``, ``mean``), ``directions`` (stiffest
            first), ``scale_degenerate``, ``scale`` (angle, ratio, reason),
            ``remedy``, ``constraint``, ``constraint_covers_zero``,
            ``physical``, ``cannot_determine``, ``fisher``, ``thresholds``,
            ``correlation`` (``names`` and ``matrix``), ``n_draws``.  Plain
            Python numbers; None for NaN or infinite values.
        """
        parameters = {
            name: {"class": self.classes[name],
                   "contraction": _plain(self.contraction[name]),
                   "rel_sd": _plain(self.rel_sd[name]),
                   "conditional_rel_sd": _plain(self.conditional_rel_sd[name]),
                   "mean": _plain(self.mean[name])}
            for name in self.names}
        constraint = None
        if self.constraint is not None:
            constraint = {k: (_plain(v) if isinstance(v, float) else v)
                          for k, v in self.constraint.items()}
        return {
            "parameters": parameters,
            "directions": [d.to_dict() for d in self.directions],
            "scale_degenerate": bool(self.scale_degenerate),
            "scale": {"angle_deg": _plain(self.scale_angle), "ratio": _plain(self.scale_ratio),
                      "reason": self.scale_reason},
            "remedy": self.remedy,
            "constraint": constraint,
            "constraint_covers_zero": (None if self.constraint_covers_zero is None
                                       else bool(self.constraint_covers_zero)),
            "physical": {name: {k: _plain(v) for k, v in row.items()}
                         for name, row in self.physical.items()},
            "cannot_determine": list(self.cannot_determine),
            "fisher": (None if self.fisher is None else
                       {name: {k: _plain(v) for k, v in row.items()}
                        for name, row in self.fisher.items()}),
            "thresholds": {k: float(v) for k, v in self.thresholds.items()},
            "correlation": {"names": list(self.names),
                            "matrix": [[_plain(x) for x in row] for row in self.correlation]},
            "n_draws": int(self.n_draws),
        }

    def summary_lines(self) -> list[str]:
        """A one-page Markdown report, one line per list entry.

        Returns
        -------
        list of str
        """
        t = self.thresholds
        g = _fmt
        lines = [
            "## Identifiability",
            "",
            f"From {self.n_draws} posterior draws. Classes: **well determined** = contraction "
            f">= {g(t['contraction'])} and relative sd <= {g(t['rel_sd'])}; **combination only** "
            f"= not well determined, but relative sd <= {g(t['rel_sd'])} with the other "
            f"parameters held fixed (conditional sd, conditional contraction >= "
            f"{g(t['contraction'])}): known only together with others; **not determined** "
            "otherwise. Contraction = 1 - posterior variance / prior variance.",
            "",
            "| parameter | class | contraction | rel. sd | conditional rel. sd | mean |",
            "|---|---|---|---|---|---|",
        ]
        for name in self.names:
            lines.append(f"| {name} | {self.classes[name].replace('_', ' ')} | "
                         f"{g(self.contraction[name])} | {g(self.rel_sd[name])} | "
                         f"{g(self.conditional_rel_sd[name])} | {g(self.mean[name])} |")
        lines += ["", "### Directions in log mu, stiffest first", "",
                  "A combination `a X + b Y` is the product `X^a Y^b`; rel. sd is the posterior "
                  "sd along the unit direction.", "",
                  "| # | combination | rel. sd |", "|---|---|---|"]
        for k, d in enumerate(self.directions, 1):
            lines.append(f"| {k} | {d.label} | {g(d.rel_sd)} |")
        lines += ["", "### Scale", ""]
        if self.scale_degenerate:
            lines.append(f"**Scale degenerate**: {self.scale_reason}. Remedy: {self.remedy}.")
        else:
            lines.append(f"Not scale degenerate: {self.scale_reason}.")
        lines += ["", "### Physical constraint", ""]
        if self.constraint is None:
            lines.append("No constraint among the entries of mu for fewer than three links.")
        else:
            c = self.constraint
            verdict = ("covers 0: consistent with a physical rig" if c["covers_zero"] else
                       "excludes 0: these mu cannot belong to a rigid physical rig of this model")
            lines.append(f"`{c['expression']}` = {g(c['mean'])} s^2, 94 % HDI "
                         f"[{g(c['hdi_3%'])}, {g(c['hdi_97%'])}]: {verdict}.")
        lines += ["", "### Physical quantities (94 % HDI)", "",
                  "`l{i}[{ij}]` = g N_ij / M_j (joint spacing, m); `S{i}` = M_i / g (static "
                  "moment, kg m); `B{i}` (kg m^2); `c{j}` (kg m^2/s).", "",
                  "| quantity | mean | hdi 3% | hdi 97% |", "|---|---|---|---|"]
        for name, row in self.physical.items():
            lines.append(f"| {name} | {g(row['mean'])} | {g(row['hdi_3%'])} | "
                         f"{g(row['hdi_97%'])} |")
        if self.fisher is not None:
            lines += ["", "### Fisher prediction against the posterior (sampling space)", "",
                      "| parameter | posterior sd | Fisher sd | ratio |", "|---|---|---|---|"]
            for name, row in self.fisher.items():
                lines.append(f"| {name} | {g(row['posterior_sd'])} | {g(row['fisher_sd'])} | "
                             f"{g(row['ratio'])} |")
        lines += ["", "### What these data cannot determine", ""]
        lines += [f"- {item}" for item in self.cannot_determine]
        return lines


def _fmt(x) -> str:
    if x is None or not np.isfinite(x):
        return "n/a"
    return f"{x:.3g}"


# -- the analysis ------------------------------------------------------------------------------

def _thresholds(thresholds):
    out = dict(THRESHOLDS)
    if thresholds is not None:
        unknown = sorted(set(thresholds) - set(THRESHOLDS))
        if unknown:
            raise ValueError(f"thresholds: unknown key(s) {unknown}; known: {sorted(THRESHOLDS)}")
        for key, value in thresholds.items():
            value = float(value)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"thresholds[{key!r}] must be a finite number >= 0, got {value!r}")
            out[key] = value
    return out


def _inverse(matrix):
    """Inverse of a symmetric matrix, the pseudo-inverse where it is singular."""
    try:
        inv = np.linalg.inv(matrix)
        if np.all(np.isfinite(inv)):
            return 0.5 * (inv + inv.T), False
    except np.linalg.LinAlgError:
        pass
    return np.linalg.pinv(matrix, hermitian=True), True


def _log_mu_columns(draws, lp, names):
    """Columns of ``log x`` for the free mu entries: the sampled value for
    log-scale ones, ``log`` of the natural value for others (or ``x / |mean|``
    where a draw is not positive), shape (n_draws, d)."""
    index = [lp.names.index(name) for name in names]
    cols = []
    for i, name in zip(index, names):
        if lp.log_scale[i]:
            cols.append(draws[:, i])
        else:
            x = lp.priors[name].to_natural(draws[:, i])
            cols.append(np.log(x) if np.all(x > 0) else x / abs(np.mean(x)))
    return np.stack(cols, axis=-1)


def _interval(values):
    from ..sampling.posterior import hdi  # ArviZ is imported only by bayespend.sampling.posterior
    low, high = hdi(values, prob=HDI_PROB)
    return {"mean": float(np.mean(values)), "hdi_3%": low, "hdi_97%": high}


def analyse(draws, log_posterior, *, fisher=None, thresholds=None) -> Identifiability:
    """Identifiability of the free parameters from posterior draws.

    Parameters
    ----------
    draws : array_like, shape (n_draws, n_dim)
        Posterior draws in the sampling space of ``log_posterior`` (emcee's
        ``SampleResult.flat_samples()``, or :func:`laplace_draws`), columns in
        the order of ``log_posterior.names``; ``n_draws > n_dim + 1``.
    log_posterior : LogPosterior
        Gives the names, priors, sampling space, fixed values and the
        experiments' forcings.
    fisher : array_like, shape (n_dim, n_dim), optional
        Data information (:func:`bayespend.inference.laplace.fisher_information`) to compare with: its
        sd ``sqrt(diag(inv(fisher + diag(1 / prior_variance))))`` (the
        pseudo-inverse where singular) against the sd of the draws.
    thresholds : dict, optional
        Overrides of :data:`THRESHOLDS` by key.

    Returns
    -------
    Identifiability
    """
    lp = log_posterior
    t = _thresholds(thresholds)
    draws = np.asarray(draws, dtype=float)
    names = list(lp.names)
    _check_draws(draws, names)
    spread = _spread(draws, lp, t)
    natural = lp.to_natural(draws)
    mean_natural = {name: float(np.mean(natural[name])) for name in names}
    mu_free, directions, angle, ratio = _log_mu_directions(draws, lp, names, t)
    scale_degenerate, reason = _scale_degeneracy(lp, angle, ratio, t)
    fisher_rows = None if fisher is None else _fisher_rows(fisher, spread, names)
    physical, constraint, covers = _physical_reading(lp, draws)
    cannot = _cannot_determine(lp, names, spread, scale_degenerate)

    return Identifiability(
        names=names, classes=spread.classes,
        contraction={name: float(spread.contraction[i]) for i, name in enumerate(names)},
        rel_sd={name: float(spread.rel_sd[i]) for i, name in enumerate(names)},
        conditional_rel_sd={name: float(spread.cond_rel[i]) for i, name in enumerate(names)},
        mean=mean_natural, sd=spread.sd, correlation=spread.correlation, mu_names=mu_free,
        directions=directions, scale_degenerate=scale_degenerate, scale_reason=reason,
        scale_angle=float(angle), scale_ratio=float(ratio),
        remedy=SCALE_REMEDY if scale_degenerate else None,
        constraint=constraint, constraint_covers_zero=covers, physical=physical,
        cannot_determine=cannot, fisher=fisher_rows, thresholds=t, n_draws=int(draws.shape[0]))


def _check_draws(draws, names):
    """Raise ValueError unless ``draws`` is finite, (n_draws, len(names)), n_draws > n_dim + 1."""
    n_dim = len(names)
    if draws.ndim != 2 or draws.shape[1] != n_dim:
        raise ValueError(f"draws must have shape (n_draws, {n_dim}) for {', '.join(names)}; "
                         f"got {draws.shape}")
    if draws.shape[0] < n_dim + 2:
        raise ValueError(f"draws: need more than {n_dim + 1} draws for a {n_dim}-dimensional "
                         f"covariance, got {draws.shape[0]}")
    if not np.all(np.isfinite(draws)):
        raise ValueError("draws must be finite")


@dataclass
class _Spread:
    """Marginal and conditional spread of the draws, per parameter, and the classes it gives."""

    sd: np.ndarray
    prior_var: np.ndarray
    contraction: np.ndarray
    rel_sd: np.ndarray
    correlation: np.ndarray
    cond_rel: np.ndarray
    classes: dict


def _spread(draws, lp, t) -> _Spread:
    """The spread of the draws against the prior, and each parameter's class of :data:`CLASSES`."""
    names = list(lp.names)
    log_scale = np.asarray(lp.log_scale, dtype=bool)
    mean_s = draws.mean(axis=0)
    cov = np.atleast_2d(np.cov(draws, rowvar=False))
    var = np.diag(cov).copy()
    sd = np.sqrt(var)
    prior_var = prior_variance(lp)
    with np.errstate(divide="ignore", invalid="ignore"):
        contraction = 1.0 - var / prior_var
        scale = np.where(log_scale, 1.0, np.maximum(np.abs(mean_s), np.sqrt(prior_var)))
        rel_sd = sd / scale
        correlation = cov / np.outer(sd, sd)
        precision, _ = _inverse(cov)
        cond_var = 1.0 / np.diag(precision)
        cond_rel = np.sqrt(cond_var) / scale
        cond_contraction = 1.0 - cond_var / prior_var
    classes = {}
    for i, name in enumerate(names):
        if contraction[i] >= t["contraction"] and rel_sd[i] <= t["rel_sd"]:
            classes[name] = "well_determined"
        elif cond_rel[i] <= t["rel_sd"] and cond_contraction[i] >= t["contraction"]:
            classes[name] = "combination_only"
        else:
            classes[name] = "not_determined"
    return _Spread(sd=sd, prior_var=prior_var, contraction=contraction, rel_sd=rel_sd,
                   correlation=correlation, cond_rel=cond_rel, classes=classes)


def _log_mu_directions(draws, lp, names, t):
    """The eigen-directions of ``log mu`` over its free entries, stiffest first.

    Returns ``(mu_free, directions, angle, ratio)``: the free entries, the
    directions, the sloppiest direction's angle (degrees) to the all-equal
    direction and its sd over the next sloppiest's (NaN where there is none).
    """
    mu_free = [name for name in lp.mu_names if name in names]
    directions, angle, ratio = [], math.nan, math.nan
    if mu_free:
        log_mu = _log_mu_columns(draws, lp, mu_free)
        eigval, eigvec = np.linalg.eigh(np.atleast_2d(np.cov(log_mu, rowvar=False)))
        directions = [_direction(eigvec[:, k], mu_free, eigval[k], t["weight_cut"])
                      for k in range(len(mu_free))]  # eigh: ascending, stiffest first
        ones = np.ones(len(mu_free)) / math.sqrt(len(mu_free))
        angle = math.degrees(math.acos(min(1.0, abs(float(eigvec[:, -1] @ ones)))))
        if len(mu_free) > 1 and eigval[-2] > 0:
            ratio = math.sqrt(max(eigval[-1], 0.0) / eigval[-2])
    return mu_free, directions, angle, ratio


def _scale_degeneracy(lp, angle, ratio, t):
    """Whether the posterior is scale degenerate, and why (or why not)."""
    free_swing = all(isinstance(e.forcing, NoForcing) for e in lp.experiments)
    mu_fixed = [name for name in lp.mu_names if name in lp.fixed]
    analytic = free_swing and not mu_fixed
    empirical = bool(angle <= t["scale_angle_deg"] and ratio >= t["scale_ratio"])
    measured = (f"the sloppiest direction of log mu is {angle:.1f} deg from the all-equal "
                f"direction, its sd {ratio:.3g} times the next sloppiest")
    if analytic:
        reason = ("every record is a free swing and no entry of mu is fixed, so the equations "
                  "are homogeneous in mu and only the prior bounds the common scale; " + measured)
    elif empirical:
        reason = measured
    else:
        why = ("" if not free_swing else
               f" (free swing, but {', '.join(mu_fixed)} fixed sets the scale)")
        reason = measured + why
    return bool(analytic or empirical), reason


def _fisher_rows(fisher, spread, names):
    """Name -> ``{posterior_sd, fisher_sd, ratio}``: the draws' sd against the Fisher sd."""
    n_dim = len(names)
    fisher = np.asarray(fisher, dtype=float)
    if fisher.shape != (n_dim, n_dim) or not np.all(np.isfinite(fisher)):
        raise ValueError(f"fisher must be a finite ({n_dim}, {n_dim}) matrix, "
                         f"got shape {fisher.shape}")
    sd, prior_var = spread.sd, spread.prior_var
    with np.errstate(divide="ignore"):
        prior_precision = np.where(np.isfinite(prior_var), 1.0 / prior_var, 0.0)
    fisher_cov, _ = _inverse(0.5 * (fisher + fisher.T) + np.diag(prior_precision))
    fisher_sd = np.sqrt(np.clip(np.diag(fisher_cov), 0.0, None))
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = sd / fisher_sd
    return {name: {"posterior_sd": float(sd[i]), "fisher_sd": float(fisher_sd[i]),
                   "ratio": float(ratios[i])} for i, name in enumerate(names)}


def _physical_reading(lp, draws):
    """The recoverable physical combinations, the first constraint, and whether it covers zero."""
    mus = lp.mu(draws)
    physical = {name: _interval(values) for name, values in recoverable_combinations(mus).items()}
    residuals = {k: v for k, v in constraint_residuals(mus).items() if k != "relative"}
    constraint, covers = None, None
    if residuals:
        expression = next(iter(residuals))
        constraint = {"expression": expression, **_interval(residuals[expression])}
        covers = bool(constraint["hdi_3%"] <= 0.0 <= constraint["hdi_97%"])
        constraint["covers_zero"] = covers
    return physical, constraint, covers


def _cannot_determine(lp, names, spread, scale_degenerate) -> list:
    """What the data cannot determine, one sentence each."""
    classes, contraction, rel_sd = spread.classes, spread.contraction, spread.rel_sd
    correlation = spread.correlation
    n = lp.n_links
    links = ", ".join(str(i + 1) for i in range(n))
    cannot = [f"the masses, centre-of-mass positions and inertias of links {links} one by one: "
              "even an exact mu gives only the combinations listed under the physical "
              "quantities (joint spacings l, static moments S = M / g, lumped inertias B, "
              "damping c)"]
    if scale_degenerate:
        cannot.append("the overall scale of mu: multiplying every B, N, M and c by one factor "
                      f"leaves the motion unchanged ({SCALE_REMEDY})")
    for i, name in enumerate(names):
        if classes[name] == "not_determined":
            cannot.append(f"{name}: the posterior is hardly narrower than its prior "
                          f"(contraction {contraction[i]:.2f}, relative sd {rel_sd[i]:.3g})")
        elif classes[name] == "combination_only":
            r = np.nan_to_num(np.abs(correlation[i]))
            r[i] = 0.0
            partners = [names[j] for j in np.argsort(-r) if r[j] >= 0.5]
            shown = ", ".join(partners[:3]) + (f" and {len(partners) - 3} more"
                                               if len(partners) > 3 else "")
            cannot.append(f"{name} on its own (relative sd {rel_sd[i]:.3g}): only in "
                          f"combination with {shown or 'the other parameters'}")
    return cannot


def run_length_warning(tau, n_steps, *, names=None, multiple=TAU_MULTIPLE) -> str | None:
    """A warning when the chain is shorter than ``multiple`` autocorrelation times.

    Parameters
    ----------
    tau : array_like, shape (n_dim,)
        Integrated autocorrelation time per parameter in steps (NaN where
        unknown), e.g. ``SampleResult.tau``.
    n_steps : int
        Steps in the chain.
    names : sequence of str, optional
        Parameter names, to name the slowest one.
    multiple : float
        50 by default (emcee's advice, and :func:`bayespend.sampling.sample.sample`'s
        stopping rule).

    Returns
    -------
    str or None
        None when ``n_steps >= multiple * max(tau)``.
    """
    tau = np.atleast_1d(np.asarray(tau, dtype=float))
    if tau.ndim != 1 or tau.size == 0:
        raise ValueError(f"tau must be a non-empty 1-D array, got shape {tau.shape}")
    if names is not None and len(names) != tau.size:
        raise ValueError(f"names has {len(names)} entries, tau {tau.size}")
    n_steps = int(n_steps)
    consequence = ("the posterior intervals and identifiability classes from it are not reliable")
    if not np.all(np.isfinite(tau)):
        unknown = ([names[i] for i in np.flatnonzero(~np.isfinite(tau))] if names is not None
                   else [str(int(np.count_nonzero(~np.isfinite(tau)))) + " parameter(s)"])
        return (f"the autocorrelation time could not be estimated for {', '.join(unknown)} "
                f"after {n_steps} steps; run longer: {consequence}")
    k = int(np.argmax(tau))
    longest = float(tau[k])
    if n_steps >= multiple * longest:
        return None
    who = f" ({names[k]})" if names is not None else ""
    return (f"the chain has {n_steps} steps, fewer than {multiple:g} autocorrelation times: "
            f"the longest is {longest:.1f} steps{who}, so run at least "
            f"{int(math.ceil(multiple * longest))} steps; {consequence}")
