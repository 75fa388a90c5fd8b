"""The refit of a candidate, and what a refit is measured by.

:func:`refit_candidate` frees one candidate of a diagnosis in a model and
fits it from the model's optimum (at halved simulation steps while the
simulator's own error is not small against the noise floor);
:func:`heldout_rms` fits a model without the later part of its records and
predicts that part.  The measures that judge a refit are here with them:
the residual analyses of every record (:func:`analyse_records`, pooled by
:func:`pooled`, weighed by :func:`weighted_squares`), the log-likelihood and
BIC, the base a delta BIC is taken against (:func:`base_log_likelihood`), and
:data:`DECISIVE_BIC`.  Its own module: both the first refits of
:func:`~bayespend.analysis.discrepancy.diagnose` and the steps of its path
(:class:`~bayespend.analysis.path_search.PathSearch`) refit and measure the
same way, and neither needs the other to.
"""

from __future__ import annotations

import sys
import threading
import time

import numpy as np

from ..model.extensions import get_effect, parse_extension_parameter
from ..inference.fit import inside_bounds
from ..model.forcing import PeriodicDrive
from ..inference.fit_store import stored_fit
from .candidates import WINDOW_STARTS, values_for, with_free
from .residuals import analyse_residuals
from ..simulation.simulate import DEFAULT_MAX_STEP

__all__ = ["DECISIVE_BIC", "MAX_STEP_HALVINGS", "REFIT_SIMULATIONS_PER_PARAMETER",
           "STEP_ERROR_SHARE", "analyse_records", "base_log_likelihood", "bic", "heldout_rms",
           "pooled", "refit_candidate", "say", "total_log_likelihood", "weighted_squares"]

#: Delta BIC above which a refit counts as decisive.
DECISIVE_BIC = 10.0


#: Simulations a refit may take, per free parameter and one more: 50
#: Levenberg-Marquardt iterations.  A refit from the baseline takes 100-600
#: simulations of a 13-parameter model; a wide-secant Stribeck estimate on a
#: record of Coulomb friction went on for 48 000, and found nothing.
REFIT_SIMULATIONS_PER_PARAMETER = 50


#: Largest simulation error a refitted model may carry at its step, as a share
#: of the noise floor per channel.  An error e adds e^2 to the residuals'
#: variance: at a tenth of the floor their rms rises by 0.5 %, well inside the
#: 2 % excess the detection rule allows (residuals.THRESHOLDS["excess"]).
STEP_ERROR_SHARE = 0.1
#: Halvings of the step a refit may take to get there.
MAX_STEP_HALVINGS = 3


def _refit_budget(lp):
    """Simulations a fit from a nearby optimum may take: REFIT_SIMULATIONS_PER_PARAMETER per dimension."""
    return REFIT_SIMULATIONS_PER_PARAMETER * (lp.n_dim + 1)


def _step_error(model, theta):
    """Estimated rms simulation error per channel at ``model``'s step, and ``model`` at half the step.

    The error, shape (n_links,), is the difference to the same simulation at
    half the step, doubled: a bound for any method of order one or more (RK4
    is of order four where the motion is smooth, order one across a joint
    that sticks).
    """
    finer = model.derive(max_step=(model.max_step or DEFAULT_MAX_STEP) / 2)
    coarse, ok = model.predict(theta[None])
    fine, ok_fine = finer.predict(theta[None])
    if not (ok[0] and ok_fine[0]):
        return np.full(model.n_links, np.inf), finer
    squares = sum(np.sum((c[0] - f[0]) ** 2, axis=0) for c, f in zip(coarse, fine))
    count = sum(c.shape[1] for c in coarse)
    return 2.0 * np.sqrt(squares / count), finer


def _resolved(model, result, floor, budget, progress):
    """``(model, result)`` refitted at halved steps until its simulation error is small against ``floor``.

    A friction that makes a joint stick is simulated at the default step with
    an error of 0.018 deg (0.16 N m Stribeck, a record of 0.1 deg noise): the
    true model alone then leaves channel 2 at 1.04 times the floor, and
    whether the path called it explained hung on the last bits of the fit.
    """
    for _ in range(MAX_STEP_HALVINGS):
        error, finer = _step_error(model, result.theta)
        if np.all(error <= STEP_ERROR_SHARE * floor):
            break
        say(progress, f"  simulation error {np.rad2deg(error.max()):.2g} deg at the step: "
                      f"refitting at max_step {finer.max_step:g} s")
        model = finer
        result = stored_fit(model, values_for(model, result.values), continuation=False,
                     final_nelder_mead=False, max_evaluations=budget)
    return model, result


def refit_candidate(lp, baseline, cause, progress, floor):
    """Refit with the cause's coefficient free, from the baseline and its estimate.

    ``floor`` (rad, per channel) sets how small the refit's simulation error
    must be (:func:`_resolved`).
    """
    extended = with_free(lp, [cause.parameter], refit=True)
    budget = _refit_budget(extended)
    if cause.parameter == WINDOW_STARTS:
        # The starts begin where the record puts them: the model before it.
        result = stored_fit(extended, values_for(extended, baseline.values), continuation=False,
                     final_nelder_mead=False, max_evaluations=budget)
        say(progress, f"  refit {WINDOW_STARTS}: F = {result.F:.4g}")
        return extended, result
    prior = extended.priors[cause.parameter]
    low, high = prior.bounds()
    start = float(inside_bounds(cause.estimate, low, high, margin=1e-6))
    values = {**values_for(extended, baseline.values), cause.parameter: start}
    nested = {**values, cause.parameter: float(np.clip(0.0, low, high))}  # the baseline itself
    result = stored_fit(extended, values, continuation=False, final_nelder_mead=False,
                 max_evaluations=budget)
    if get_effect(parse_extension_parameter(cause.parameter, lp.n_links)[0]).wide_secant_steps:
        # A friction that makes a joint stick bends the misfit into basins a
        # fit of the whole record at once stays in: a Stribeck friction of
        # 0.16 N m, refitted from four starts 0.05 to 0.2 N m, ended at 1.7-6.4
        # times the noise floor's F, and at 1.04-1.14 times by the baseline's
        # continuation in time.
        grown = stored_fit(extended, values, continuation=True, final_nelder_mead=False,
                    max_evaluations=budget)
        if grown.F < result.F:
            result = grown
    if result.F > baseline.F:
        # The extended model holds the baseline, so it cannot fit worse: LM
        # went from the score's estimate into a worse basin, or stepped past a
        # prior bound (c2 at the edge of its prior on the real record) and was
        # put back there.  From the baseline itself, the term at zero, with
        # steps kept inside the bounds.  (Nelder-Mead here took 10 000
        # simulations of a 14-parameter model: three quarters of a diagnosis.)
        result = stored_fit(extended, nested, method="bounded-least-squares", continuation=False,
                     final_nelder_mead=False, max_evaluations=budget)
    if result.F > baseline.F:
        # Still worse (a rugged misfit): the best extended fit known is the
        # baseline itself, with the coefficient at zero (or its prior's edge).
        result = stored_fit(extended, nested, continuation=False, final_nelder_mead=False,
                     max_evaluations=1)
        say(progress, f"  refit {cause.parameter}: no better than the baseline")
    else:
        extended, result = _resolved(extended, result, floor, budget, progress)
        say(progress, f"  refit {cause.parameter}: {cause.parameter} = "
                      f"{result.values[cause.parameter]:.4g}")
    return extended, result


def heldout_rms(lp, values, fraction):
    """Fit without the last ``fraction`` of each record; rms there, per channel (rad)."""
    duration = min(e.record.duration for e in lp.experiments)
    train = lp.restricted((1.0 - fraction) * duration)
    # From the fit of the whole record, a refit's budget: without one, LM on
    # a sticking friction's rugged misfit took 28 000 simulations here (110 s
    # of a 140-s diagnosis) for a held-out rms.
    result = stored_fit(train, values_for(train, values), continuation=False, final_nelder_mead=False,
                 max_evaluations=_refit_budget(train))
    merged = {**values, **result.values}
    # The estimated starts of the windows in the held-out end are local to
    # them: no fit without the end can know them.  Each model gets them its
    # own way there -- read off the record, or, where they are estimated,
    # fitted to the end with every other parameter frozen at the fit without
    # it -- so the end still tests what carries over: mu and the terms.
    local = [name for name in lp.state_names if name not in train.names_all]
    if local:
        frozen = lp.derive(fixed={**(lp.fixed or {}), **{
            name: merged[name] for name in lp.names if name not in local}})
        starts = stored_fit(frozen, {name: lp.defaults[name] for name in local}, continuation=False,
                     final_nelder_mead=False,
                     max_evaluations=_refit_budget(frozen))
        merged.update({name: starts.values[name] for name in local})
    theta = lp.to_theta(values_for(lp, merged))
    squares, count = 0.0, 0
    for e, r in zip(lp.experiments, lp.residuals(theta)):
        later = e.record.times > e.record.times[0] + (1.0 - fraction) * duration
        squares = squares + np.sum(r[later] ** 2, axis=0)
        count += int(later.sum())
    return np.sqrt(squares / count)


def _drive_signal(experiment, n_links):
    forcing = experiment.forcing
    if not isinstance(forcing, PeriodicDrive):
        return None, None
    torques = forcing.joint_torques(experiment.record.times, n_links)
    return torques[:, forcing.joint - 1], forcing.freq


def analyse_records(lp, theta):
    """Residual analysis of every record at ``theta``; also returns the residuals."""
    residuals = lp.residuals(theta)
    analyses = []
    for e, r, (angles, rates) in zip(lp.experiments, residuals, lp.trajectories(theta)):
        drive, freq = _drive_signal(e, lp.n_links)
        analyses.append(analyse_residuals(e.record.times, r, record_angles=e.record.angles,
                                          rates=rates, angles_sim=angles, drive=drive,
                                          drive_freq=freq))
    return analyses, residuals


def pooled(analyses, attribute):
    """Per channel, ``attribute`` (an rms per channel) pooled over the records by their samples."""
    n = np.array([a.n_samples for a in analyses], dtype=float)
    values = np.stack([getattr(a, attribute) for a in analyses])
    return np.sqrt(np.sum(n[:, None] * values**2, axis=0) / n.sum())


def weighted_squares(analyses, attribute, weights):
    """Sum over the records of ``n_samples * sum((attribute * weights)^2)``."""
    return sum(a.n_samples * float(np.sum((getattr(a, attribute) * weights) ** 2))
               for a in analyses)


def total_log_likelihood(lp, theta):
    """The log-likelihood of ``lp`` at ``theta``, summed over every record and sample."""
    return float(sum(p.sum() for p in lp.log_likelihood_pointwise(theta[None, :]).values()))


def bic(lp, log_likelihood):
    """The BIC of ``lp`` at a point of log-likelihood ``log_likelihood``."""
    return lp.n_dim * np.log(lp.n_observations) - 2.0 * log_likelihood


def base_log_likelihood(lp, log_likelihood, refit, name):
    """The better of ``lp``'s optimum so far and the point a refit found, its new term at zero.

    A refit frees every parameter; from the base model's optimum it may
    reach a better optimum of the base model itself (on 5 s of the real
    triple pendulum a Stribeck friction refitted to 5e-6 N m gained 106 BIC
    units: the term did nothing, the other parameters moved).  Measured
    against this, a term is credited with what it adds, not with the
    optimiser's luck.
    """
    theta = lp.to_theta(values_for(lp, {**refit.values, name: 0.0}))
    at_zero = total_log_likelihood(lp, theta)
    return max(log_likelihood, at_zero) if np.isfinite(at_zero) else log_likelihood


#: The longest a diagnosis with progress stays silent, in seconds (issue 27: a
#: diagnosis of a real record was once silent for 10-25 minutes at a time).
HEARTBEAT_SECONDS = 30.0
#: When :func:`say` last printed (time.monotonic).
_last_said = [time.monotonic()]


def say(progress, text):
    """Print ``text`` on stderr when ``progress`` (the stage reports of a diagnosis)."""
    if progress:
        print(text, file=sys.stderr, flush=True)
        _last_said[0] = time.monotonic()


class Heartbeat:
    """While a ``with`` block runs: a line on stderr after every ``every`` seconds of silence.

    ``stage()`` (a callable) says what is running, e.g. ``"refits"``.  The
    line is printed from a daemon thread, between the simulations (which
    hold the interpreter for well under a second each).
    """

    def __init__(self, progress, stage, *, every=HEARTBEAT_SECONDS):
        self.progress, self.stage, self.every = progress, stage, float(every)
        self._stop = threading.Event()
        self._thread = None

    def _beat(self):
        started = time.monotonic()
        while not self._stop.wait(min(self.every, 1.0)):
            now = time.monotonic()
            if now - _last_said[0] >= self.every:
                say(True, f"  ... still in the {self.stage()} ({now - started:.0f} s in all)")

    def __enter__(self):
        if self.progress:
            _last_said[0] = time.monotonic()
            self._thread = threading.Thread(target=self._beat, daemon=True,
                                            name="bayespend-heartbeat")
            self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        return False
