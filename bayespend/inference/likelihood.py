"""The criterion F(mu), the Gaussian likelihood on it, and the log posterior.

For records ``y_ik`` (channel i, sample k) and simulated angles
``psi_i(t_k; mu)`` the reference identification minimises ::

    F(mu) = sum_i sum_k (psi_i(t_k; mu) - y_ik)^2 .

The likelihood takes ``y_ik = psi_i(t_k) + eps_ik`` with Gaussian noise:

- ``noise="shared"``: one ``sigma`` for every channel, sampled;
  ``log L = -N log sigma - F / (2 sigma^2) - N/2 log(2 pi)``;
- ``noise="per_channel"``: ``sigma1..sigmaN``, sampled;
- ``noise="known"``: ``sigma`` fixed by ``noise_sd``;
- ``ar1=True`` adds correlation: the noise is a sampled Ornstein-Uhlenbeck
  process, ``eps_k = rho_k eps_(k-1) + sqrt(1 - rho_k^2) sigma nu_k`` with
  ``rho_k = ar1 ** (dt_k / dt_median)`` (``ar1`` in [0, 1), the lag-one
  correlation at the median sampling interval), exact on non-uniform grids.

The noise model, its parameters and its density are
:class:`bayespend.inference.noise.NoiseModel` (``LogPosterior.noise_model``).

Several records of one rig (for instance runs at 0.4, 0.6 and 0.8 Hz) share
``mu`` and the noise parameters; each has its own forcing and initial state.

Initial states (:class:`Experiment`): ``"rest"``, ``"record"`` (angles and
rates read off the start of the record: its ``omega`` columns where present,
otherwise a local quadratic fit), ``"estimate"`` (free parameters with a
normal prior centred on the record's values), or given numbers.

Windowed (multiple-shooting) likelihood for long or chaotic records:
``Experiment(window=W)`` cuts the record into windows of ``W`` seconds; each
window is simulated afresh from its own start state, read off the record or
estimated, so that an error in the state does not grow over the whole record.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..model.extensions import Extensions, get_effect, parse_extension_parameter
from ..model.parameters import (
    PAPER_PARAMS,
    check_fixed_realisable,
    mass_matrix_definite,
    n_links_from_params,
    n_params,
    param_names,
    unphysical_entries,
)
from .noise import NoiseModel
from ..model.priors import LogUniform, Normal, Prior
from ..simulation.simulate import MAX_SAMPLES, simulate_batch
from .experiment import experiment_list
from .smoothing import SmoothedStates
from .start import StartEstimate, positive_start

__all__ = ["FixedOutsidePriorError", "LogPosterior", "default_priors"]


class FixedOutsidePriorError(ValueError):
    """A value held fixed where the posterior's prior of it gives no probability."""


#: The default log-uniform prior on each entry of mu reaches this factor
#: either side of its scale.
PRIOR_FACTOR = 10.0
#: Prior sd of an estimated state: this many times the stated error of the
#: smoothed record state, so that the fit can correct what the smoother got
#: wrong while the state stays anchored to the data.
STATE_PRIOR_ERRORS = 10.0
def _within(prior, value, share=1e-3):
    """``value`` moved inside ``prior``'s support by ``share`` of its width (sampled space)."""
    low, high = prior.sampled_bounds()
    z = float(prior.to_sampled(value))
    if np.isfinite(low) and np.isfinite(high):
        z = float(np.clip(z, low + share * (high - low), high - share * (high - low)))
    return float(prior.to_natural(z))


def default_priors(n_links: int, scale=None) -> dict[str, Prior]:
    """Default priors on ``mu``: log-uniform within a factor of 10 of ``scale``.

    Parameters
    ----------
    n_links : int
    scale : array_like, shape (n_params,), optional
        Typical magnitude of each entry; the reference values for three links.

    Returns
    -------
    dict
        Name -> prior.
    """
    if scale is None:
        if n_links != 3:
            raise ValueError("give the prior scale (a rough mu) for a chain that is not the "
                             "reference triple pendulum")
        scale = PAPER_PARAMS
    scale = np.asarray(scale, dtype=float)
    if scale.shape != (n_params(n_links),) or np.any(scale <= 0):
        raise ValueError(f"the prior scale needs {n_params(n_links)} positive entries")
    return {name: LogUniform(s / PRIOR_FACTOR, s * PRIOR_FACTOR)
            for name, s in zip(param_names(n_links), scale)}


class LogPosterior:
    """Log posterior of the pendulum parameters given one or more records.

    Callable on a batch of points in the sampling space (log for
    log-scale priors): ``log_posterior(thetas)`` with ``thetas`` of shape
    ``(k, n_dim)`` returns ``(k,)`` log densities, simulating all ``k`` at
    once over the cores; ``single(theta)`` is the same for one point (for a
    process pool).  Outside the prior support, at a ``mu`` no pendulum has
    (:func:`bayespend.model.parameters.unphysical_entries`: a prior the user widened
    may hold a negative damping), or where the simulation fails, the value
    is ``-inf``; failed simulations are counted in ``n_failed``.

    Parameters
    ----------
    experiments : Experiment or list of Experiment
        Records of one rig; they share ``mu`` and the noise parameters.
    noise : {"shared", "per_channel", "known"}
    noise_sd : float or array_like, shape (n,)
        Angle noise sd (rad) when ``noise="known"``.
    ar1 : bool
        Correlated (Ornstein-Uhlenbeck) noise with a sampled lag-one correlation.
    start : array_like, shape (n_params,) or StartEstimate, optional
        Rough ``mu``: the centre of the default priors and the default
        values.  A start from the data is made beforehand and given as a
        :class:`~bayespend.inference.start.StartEstimate`: the one checked by
        simulation (:func:`bayespend.inference.start_search.search_start`'s
        ``estimate``, which the command line uses) or the equation-error
        estimate alone (:func:`bayespend.inference.start.start_from_data`).
        It is kept as :attr:`start_estimate` and for a free swing also fixes
        the scale of mu by its convention (``B1 = 1``) unless ``fixed``
        holds some entry of mu.  By default the reference values, which only
        a triple has: another chain needs a start.
    priors : dict, optional
        Name -> :class:`~bayespend.model.priors.Prior`, overriding the defaults.
    fixed : dict, optional
        Name -> value of parameters held fixed (any of ``names_all``).
    max_step : float, optional
        Step of the simulator.
    extensions : dict or Extensions, optional
        Extension coefficients held at given values in every simulation
        (see :mod:`bayespend.model.extensions`).
    free_extensions : sequence of str, optional
        Extension coefficients to estimate, named as
        :func:`~bayespend.model.extensions.extension_parameters` names them
        (``"coulomb_friction[2]"``, ``"forcing_lag"``); they start at zero
        with the default priors of their :class:`~bayespend.model.extensions.Effect` unless ``priors`` says
        otherwise, and replace the value of ``extensions`` at their placement.

    Attributes
    ----------
    noise_model : NoiseModel
        The noise model of ``noise``, ``noise_sd`` and ``ar1``.
    names_all : list of str
        Every parameter: ``mu_names``, ``extension_names``, ``noise_names``,
        ``state_names``.
    names : list of str
        The free ones (not ``fixed``), the columns of ``thetas``.
    priors, defaults : dict
        Name -> prior and default value of every parameter.

    :meth:`derive` builds the same posterior with some of these options
    changed; :attr:`options` holds them.
    """

    def __init__(self, experiments, *, noise="shared", noise_sd=None, ar1=False, start=None,
                 priors=None, fixed=None, max_step=None, extensions=None, free_extensions=()):
        given_fixed = dict(fixed or {})  # the caller's, not a start's scale convention
        self._options = dict(noise=noise, noise_sd=noise_sd, ar1=ar1, start=start,
                             priors=priors, fixed=fixed, max_step=max_step,
                             extensions=extensions, free_extensions=free_extensions)
        self.experiments = experiment_list(experiments)
        n = self.n_links = self.experiments[0].record.n_links
        self.max_step = max_step
        self.mu_names = param_names(n)
        self.start_estimate = None
        all_priors, defaults = self._mu_priors(start)
        self.extensions = Extensions.from_dict(extensions, n)
        self.noise_model = NoiseModel(noise, n_links=n, sd=noise_sd, ar1=ar1)
        extension_part = self._free_extension_priors(free_extensions)
        noise_part = (self.noise_model.priors, self.noise_model.defaults)
        state_part = self._start_states()
        for part_priors, part_defaults in (extension_part, noise_part, state_part):
            all_priors.update(part_priors)
            defaults.update(part_defaults)
        self.names_all = self.mu_names + self.extension_names + self.noise_names + self.state_names
        self.priors = self._overridden(all_priors, priors)
        if self.start_estimate is not None:
            # A start from the data is no value the user gave: inside a prior
            # the user narrowed, it moves to the nearest point within it.
            for name in self.mu_names:
                defaults[name] = _within(self.priors[name], defaults[name])
            if not set(fixed or {}) & set(self.mu_names):
                fixed = {**self.start_estimate.fixed, **(fixed or {})}
            # A derived posterior keeps this start and scale, not a new estimate.
            self._options.update(start=positive_start(self.start_estimate.mu, n), fixed=fixed)
        self.fixed = self._fixed_values(fixed)
        for name, value in given_fixed.items():
            prior = self.priors[name]
            if not prior.contains(float(value)):
                low, high = prior.bounds()
                raise FixedOutsidePriorError(f"{name}={float(value):g}: outside {name}'s prior, which "
                                             f"allows {low:g} to {high:g}")
        self.defaults = defaults
        self.names = [name for name in self.names_all if name not in self.fixed]
        self.n_dim = len(self.names)
        self.log_scale = np.array([self.priors[name].log_scale for name in self.names])
        self.n_evaluations = 0
        self.n_failed = 0
        self.n_observations = sum(e.record.n_samples * n for e in self.experiments)

    def _mu_priors(self, start):
        """Default priors and values of ``mu``, on the scale of ``start``."""
        n = self.n_links
        if start is None:
            if n != 3:
                raise ValueError(f"a chain of {n} links has no reference values: give start, "
                                 "e.g. bayespend.search_start(experiments).estimate (checked by "
                                 "simulation) or bayespend.start_from_data(experiments)")
            start = PAPER_PARAMS
        if isinstance(start, StartEstimate):
            # A start from the data made beforehand (search_start's, checked by simulation).
            if start.mu.size != n_params(n):
                raise ValueError(f"the start estimate has {start.mu.size} entries; {n} links "
                                 f"need {n_params(n)}")
            self.start_estimate = start
            start = positive_start(start.mu, n)
        elif isinstance(start, str):
            raise ValueError(f"start must be a rough mu or a StartEstimate, got {start!r}; a start "
                             "from the data is made beforehand: bayespend.search_start(experiments)"
                             ".estimate or bayespend.start_from_data(experiments)")
        start = np.asarray(start, dtype=float)
        if n_links_from_params(start) != n:
            raise ValueError(f"start has {start.size} entries; {n} links need {n_params(n)}")
        return default_priors(n, start), dict(zip(self.mu_names, start))

    def _free_extension_priors(self, free_extensions):
        """Set ``extension_names``; their default priors and values (zero: the plain model)."""
        n = self.n_links
        if isinstance(free_extensions, str):
            free_extensions = [free_extensions]
        self.extension_names = list(dict.fromkeys(free_extensions))
        # (effect, index) of each free coefficient, in the order of extension_names.
        self._extension_slots = [parse_extension_parameter(name, n) for name in self.extension_names]
        self._has_start_effects = bool(np.any(self.extensions.start_offset())) or any(
            get_effect(effect).placed_on == "start" for effect, _ in self._extension_slots)
        priors, defaults = {}, {}
        for name, (effect, _) in zip(self.extension_names, self._extension_slots):
            priors[name] = get_effect(effect).prior
            defaults[name] = 0.0
        return priors, defaults

    def _start_states(self):
        """Set the start state of every window: a fixed array, or parameters to estimate.

        Sets ``state_names`` and ``_states`` (per experiment, per window:
        ``(value, names)``, ``names`` None for a fixed state); returns the
        priors and defaults of the estimated states, normal about the
        values the experiment read off its record (:meth:`Experiment.read_states`).
        """
        n = self.n_links
        self.state_names, self._states = [], []
        priors, defaults = {}, {}
        for e in self.experiments:
            windows = []
            read = dict(zip(e.read_windows, zip(*e.read_states())))
            for w, (start_index, mode) in enumerate(zip(e.window_starts, e.window_modes)):
                if isinstance(mode, np.ndarray):
                    value = mode
                elif mode == "rest":
                    value = np.zeros(2 * n)
                else:
                    value, error = read[w]
                if isinstance(mode, str) and mode == "estimate":
                    t = e.record.times[start_index]
                    kinds = ["psi"] * n + ["omega"] * n
                    state_names = [f"{e.name}:{kind}{i % n + 1}@{t:g}"
                                   for i, kind in enumerate(kinds)]
                    for name, v, err in zip(state_names, value, error):
                        priors[name] = Normal(float(v), STATE_PRIOR_ERRORS * float(err))
                        defaults[name] = float(v)
                    self.state_names += state_names
                    windows.append((value, state_names))
                else:
                    windows.append((value, None))
            self._states.append(windows)
        return priors, defaults

    def _overridden(self, all_priors, priors):
        """The default priors with the user's ``priors`` in their place."""
        out = dict(all_priors)
        for name, prior in (priors or {}).items():
            if name not in out:
                raise ValueError(f"prior for unknown parameter {name!r}; parameters: "
                                 f"{', '.join(self.names_all)}")
            if not isinstance(prior, Prior):
                raise TypeError(f"prior for {name} must be a bayespend Prior, got {prior!r}")
            out[name] = prior
        return out

    def _fixed_values(self, fixed):
        """``fixed`` checked against the parameters, values as floats."""
        out = {}
        for name, value in (fixed or {}).items():
            if name not in self.names_all:
                raise ValueError(f"cannot fix unknown parameter {name!r}; parameters: "
                                 f"{', '.join(self.names_all)}")
            out[name] = float(value)
        check_fixed_realisable(out)  # what no free parameter can repair, refused here
        return out

    @property
    def noise(self) -> str:
        """The noise model's kind: ``"shared"``, ``"per_channel"`` or ``"known"``."""
        return self.noise_model.kind

    @property
    def ar1(self) -> bool:
        """Whether the noise is AR(1) correlated in time."""
        return self.noise_model.ar1

    @property
    def noise_names(self) -> list[str]:
        """The noise parameters, as :attr:`NoiseModel.names`."""
        return list(self.noise_model.names)

    @property
    def scale_reference(self) -> str | None:
        """The entry of mu that fixes the scale by convention, e.g. ``"B1"``; None if none does.

        A free swing cannot tell the scale of mu (docs/design.md §1.4): its
        start from the data fixes one entry (``scale_convention``, ``B1 = 1``),
        and every other entry is relative to it, unless the user fixed an
        entry of their own.
        """
        estimate = self.start_estimate
        if estimate is None or not estimate.scale_convention or not estimate.fixed:
            return None
        if any(self.fixed.get(name) != value for name, value in estimate.fixed.items()):
            return None  # the user fixed the scale another way
        return next(iter(estimate.fixed))

    @property
    def options(self) -> dict:
        """The constructor's keyword options (a copy): what :meth:`derive` changes."""
        return dict(self._options)

    def derive(self, **changes) -> "LogPosterior":
        """The same posterior built with some constructor options changed.

        Parameters
        ----------
        **changes
            ``experiments`` and any keyword of the constructor (the keys of
            :attr:`options`), e.g. ``free_extensions=[...], max_step=0.0025``;
            the others keep their values.

        Returns
        -------
        LogPosterior
            A new posterior (its evaluation counters at zero); unless
            ``start`` changes it keeps :attr:`start_estimate`.
        """
        unknown = sorted(set(changes) - set(self._options) - {"experiments"})
        if unknown:
            raise TypeError(f"derive() got unknown option(s) {', '.join(unknown)}; options: "
                            f"experiments, {', '.join(self._options)}")
        experiments = changes.pop("experiments", self.experiments)
        derived = LogPosterior(experiments, **{**self._options, **changes})
        if "start" not in changes:
            # The same start from the data (and its scale convention), not a new estimate.
            derived.start_estimate = self.start_estimate
        return derived

    def restricted(self, duration: float) -> "LogPosterior":
        """The same posterior on the first ``duration`` seconds of every record.

        State parameters of windows that start later disappear; the others keep
        their names, so values carry over by name, and their states are read
        off the whole record's smoothing (the same values).
        """
        experiments = []
        for e in self.experiments:
            cut = e.record.select(end=duration)
            if cut.n_samples < 3:
                raise ValueError(f"{duration} s of record {e.name} holds fewer than 3 samples")
            smoothed = e.smoothed.prefix(cut) if isinstance(e.smoothed, SmoothedStates) else None
            experiments.append(dataclasses.replace(e, record=cut, smoothed=smoothed))
        # Priors and fixed values of parameters the shorter records lack are dropped.
        names = set(self.derive(experiments=experiments, priors=None, fixed=None).names_all)
        priors, fixed = (self._options[key] or {} for key in ("priors", "fixed"))
        return self.derive(experiments=experiments,
                           priors={k: v for k, v in priors.items() if k in names},
                           fixed={k: v for k, v in fixed.items() if k in names})

    def within_windows(self, horizon: float) -> "LogPosterior":
        """The same posterior on the first ``horizon`` seconds of every window of every record.

        A record without windows is one window (:meth:`restricted`).  Every
        window keeps its start and its start state's name and prior, so
        values carry over by name: the continuation of a fit whose windows'
        states are estimated grows every window at once, each from a state
        near the record's start of it (docs/design.md §3.4).
        """
        experiments = []
        for e in self.experiments:
            t = e.record.times
            starts = list(e.window_starts) + [t.size]
            # A sample at the horizon, to rounding, is within it.
            within = horizon + 1e-6 * e.record.sample_interval
            keep = np.concatenate([np.arange(lo, hi)[t[lo:hi] - t[lo] <= within]
                                   for lo, hi in zip(starts[:-1], starts[1:])])
            if keep.size < 3:
                raise ValueError(f"{horizon} s of the windows of record {e.name} hold fewer "
                                 "than 3 samples")
            cut = e.record.take(keep)
            smoothed = (e.smoothed.taken(cut, keep) if isinstance(e.smoothed, SmoothedStates)
                        else None)
            experiments.append(dataclasses.replace(e, record=cut, smoothed=smoothed))
        # The start states' priors are those of the whole records (a state read
        # off a local quadratic, an unsmoothable record, would see the gaps).
        priors = {**(self._options["priors"] or {}),
                  **{name: self.priors[name] for name in self.state_names}}
        within = self.derive(experiments=experiments, priors=priors)
        if within.names_all != self.names_all:
            raise RuntimeError("within_windows changed the parameters: a window lost its start")
        return within

    # -- parameter vectors ---------------------------------------------------------------

    def to_theta(self, values: dict | None = None) -> np.ndarray:
        """Sampling-space point from natural values (name -> value; defaults for the rest).

        Returns
        -------
        ndarray, shape (n_dim,)
        """
        values = dict(values or {})
        unknown = sorted(set(values) - set(self.names_all))
        if unknown:
            raise ValueError(f"unknown parameter(s) {', '.join(unknown)}")
        out = np.empty(self.n_dim)
        for i, name in enumerate(self.names):
            x = values.get(name, self.defaults[name])
            prior = self.priors[name]
            out[i] = prior.to_sampled(x)
            if not np.isfinite(prior.log_density(out[i])):
                raise ValueError(f"{name} = {float(x)!r} is outside its prior {prior.to_dict()}")
        return out

    def to_natural(self, thetas) -> dict[str, np.ndarray]:
        """Natural values of every parameter (free and fixed) at ``thetas``.

        Parameters
        ----------
        thetas : array_like, shape (k, n_dim) or (n_dim,)

        Returns
        -------
        dict
            Name -> array of shape (k,) (or scalars for a single point).
        """
        thetas = np.asarray(thetas, dtype=float)
        single = thetas.ndim == 1
        thetas = np.atleast_2d(thetas)
        out = {name: np.full(thetas.shape[0], value) for name, value in self.fixed.items()}
        for i, name in enumerate(self.names):
            out[name] = self.priors[name].to_natural(thetas[:, i])
        return {k: v[0] for k, v in out.items()} if single else out

    def mu(self, thetas) -> np.ndarray:
        """``mu`` at ``thetas``, shape (k, n_params) (or (n_params,))."""
        thetas = np.asarray(thetas, dtype=float)
        values = self.to_natural(np.atleast_2d(thetas))
        mus = np.stack([values[name] for name in self.mu_names], axis=-1)
        return mus[0] if thetas.ndim == 1 else mus

    def log_prior(self, thetas) -> np.ndarray:
        """Log prior density in the sampling space, shape (k,)."""
        thetas = np.atleast_2d(np.asarray(thetas, dtype=float))
        lp = np.zeros(thetas.shape[0])
        for i, name in enumerate(self.names):
            lp += self.priors[name].log_density(thetas[:, i])
        return lp

    # -- simulation and likelihood -------------------------------------------------------

    def predict(self, thetas):
        """Simulated measured angles of every experiment.

        Parameters
        ----------
        thetas : array_like, shape (k, n_dim)

        Returns
        -------
        predictions : list of ndarray, shape (k, n_samples, n) per experiment
        ok : ndarray of bool, shape (k,)
            Whether every simulation of the point succeeded (and its mu and
            extension coefficients are physical: no inertia but positive, no
            damping, friction, drag, stiffness or lag negative; a point with
            an unphysical mu is not simulated, its predictions NaN).
        """
        predictions, _, ok = self._simulate(thetas)
        return predictions, ok

    def sample_spans(self) -> list[tuple[int, int, int] | None]:
        """Which samples each free parameter moves: the sparsity of :meth:`predict`'s Jacobian.

        An estimated start state of a window moves that window's samples of
        its record only (each window is simulated from its own state); every
        other parameter moves every sample of every record.  Finite
        differences perturb parameters whose spans are disjoint in one
        simulation (:func:`bayespend.inference.laplace.difference_groups`).

        Returns
        -------
        list, one entry per name of :attr:`names`
            ``(experiment, first, stop)``: the samples ``first:stop`` of
            experiment ``experiment``; None for every sample.
        """
        spans = {}
        for k, (e, windows) in enumerate(zip(self.experiments, self._states)):
            starts = list(e.window_starts) + [e.record.n_samples]
            for w, (_, names) in enumerate(windows):
                for name in names or ():
                    spans[name] = (k, int(starts[w]), int(starts[w + 1]))
        return [spans.get(name) for name in self.names]

    def trajectories(self, theta):
        """Simulated angles and rates (the states, before any sensor extension) at one point.

        Returns
        -------
        list of (angles, rates)
            One pair of arrays (n_samples, n) per experiment.
        """
        _, states, _ = self._simulate(np.atleast_2d(theta), with_states=True)
        return [(angles[0], rates[0]) for angles, rates in states]

    def _simulate(self, thetas, with_states=False):
        thetas = np.atleast_2d(np.asarray(thetas, dtype=float))
        k = thetas.shape[0]
        values = self.to_natural(thetas)
        mus = np.ascontiguousarray(np.stack([values[name] for name in self.mu_names], axis=-1))
        extensions, ok = self._extensions_at(values, k)
        # A point no pendulum has (a negative damping within a prior the user
        # widened, a step of the optimiser past zero) fails without a simulation,
        # which would refuse it.
        physical = ~unphysical_entries(mus).any(axis=1)
        ok &= physical
        simulated = np.flatnonzero(physical)
        # A batch shares its drive breakpoints: a free phase simulates point by point.
        groups = ([[i] for i in simulated] if "forcing_phase" in self.extension_names
                  else [list(simulated)] if simulated.size else [])
        # Start effects (start_angle_error, ...) correct the start a record is
        # given or read off; a window after it, or an estimated start, has none.
        unstarted = ([x.without_start() for x in extensions] if self._has_start_effects
                     else extensions)
        predictions, states = [], []
        for e, windows in zip(self.experiments, self._states):
            times = e.record.times
            starts = list(e.window_starts) + [times.size]
            predicted = np.full((k, times.size, self.n_links), np.nan)  # NaN where not simulated
            angles, rates = (np.full_like(predicted, np.nan), np.full_like(predicted, np.nan)) \
                if with_states else (None, None)
            for w, (value, names) in enumerate(windows):
                lo, hi = starts[w], starts[w + 1]
                y0 = (np.stack([values[name] for name in names], axis=-1) if names
                      else np.broadcast_to(value, (k, value.size)))
                window_extensions = extensions if w == 0 and not names else unstarted
                # Batches within simulate_batch's cap on output values: many
                # points of a long record (the draws of a posterior) run in turn.
                most = max(1, MAX_SAMPLES // ((hi - lo) * self.n_links))
                for group in groups:
                    for first in range(0, len(group), most):
                        rows = group[first:first + most]
                        # A window ends where the next begins; simulate up to and including hi - 1.
                        run = simulate_batch(mus[rows], e.forcing, times[lo:hi], y0=y0[rows],
                                             t0=times[lo], max_step=self.max_step,
                                             extensions=[window_extensions[i] for i in rows])
                        predicted[rows, lo:hi] = run.measured_angles
                        ok[rows] &= run.success
                        if with_states:
                            angles[rows, lo:hi] = run.angles
                            rates[rows, lo:hi] = run.rates
            predictions.append(predicted)
            states.append((angles, rates))
        return predictions, states, ok

    def _extensions_at(self, values, k):
        """Extension coefficients of each point, and which points have physical ones."""
        ok = np.ones(k, dtype=bool)
        if not self.extension_names:
            return [self.extensions] * k, ok
        base = {name: np.array(getattr(self.extensions, name), dtype=float)
                for name in {effect for effect, _ in self._extension_slots}}
        out = []
        for i in range(k):
            coefficients = {name: value.copy() for name, value in base.items()}
            for name, (effect, index) in zip(self.extension_names, self._extension_slots):
                x = float(values[name][i])
                if get_effect(effect).non_negative and x < 0:
                    ok[i] = False
                    x = 0.0  # simulated, but marked failed
                if index is None:
                    coefficients[effect] = x
                else:
                    coefficients[effect][index] = x
            out.append(self.extensions.replace(coefficients))
        return out, ok

    def log_likelihood_pointwise(self, thetas) -> dict[str, np.ndarray]:
        """Log-likelihood of each time sample of each record (channels summed).

        Parameters
        ----------
        thetas : array_like, shape (k, n_dim)

        Returns
        -------
        dict
            Experiment name -> array (k, n_samples); ``-inf`` rows where the
            simulation failed.
        """
        thetas = np.atleast_2d(np.asarray(thetas, dtype=float))
        values = self.to_natural(thetas)
        sigma, ar1 = self.noise_model.sigma_and_ar1(values, thetas.shape[0])
        predictions, ok = self.predict(thetas)
        out = {}
        for e, predicted in zip(self.experiments, predictions):
            with np.errstate(invalid="ignore"):
                ll = self.noise_model.log_likelihood_pointwise(e.record.angles - predicted,
                                                               e.record.times, sigma, ar1)
            ll[~ok] = -np.inf
            out[e.name] = ll
        return out

    def sum_of_squares(self, thetas) -> np.ndarray:
        """The reference criterion F: squared deviations summed over channels, samples
        and records, shape (k,); ``inf`` where a simulation failed."""
        predictions, ok = self.predict(thetas)
        total = sum(np.sum((e.record.angles - p) ** 2, axis=(1, 2))
                    for e, p in zip(self.experiments, predictions))
        return np.where(ok, total, np.inf)

    def residuals(self, theta) -> list[np.ndarray]:
        """Record minus simulation at one point, one (n_samples, n) array per experiment."""
        predictions, _ = self.predict(np.atleast_2d(theta))
        return [e.record.angles - p[0] for e, p in zip(self.experiments, predictions)]

    def __call__(self, thetas) -> np.ndarray:
        thetas = np.atleast_2d(np.asarray(thetas, dtype=float))
        if thetas.shape[1] != self.n_dim:
            raise ValueError(f"thetas must have {self.n_dim} columns ({', '.join(self.names)}), "
                             f"got shape {thetas.shape}")
        lp = self.log_prior(thetas)
        inside = np.isfinite(lp)
        if inside.any():
            mus = self.mu(thetas[inside])
            inside[inside] = mass_matrix_definite(mus) & ~unphysical_entries(mus).any(axis=1)
        lp[~inside] = -np.inf
        if inside.any():
            pointwise = self.log_likelihood_pointwise(thetas[inside])
            ll = sum(p.sum(axis=1) for p in pointwise.values())
            self.n_failed += int(np.count_nonzero(~np.isfinite(ll)))
            lp[inside] += ll
        self.n_evaluations += thetas.shape[0]
        lp[np.isnan(lp)] = -np.inf
        return lp

    def single(self, theta) -> float:
        """Log posterior at one point (for a process pool's ``map``)."""
        return float(self(np.asarray(theta, dtype=float)[None, :])[0])
