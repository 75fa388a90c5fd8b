"""The checks of a posterior before a fit: refused in a second, not a minute into a fit.

:func:`check_posterior` refuses a posterior that nothing could be learnt from
(every parameter fixed, windows or records too short, a forcing the
simulator cannot follow, a record that does not move) or whose priors exclude
its fixed values.  Its own module: these are the rules of what may be
fitted, apart from how the settings build the posterior
(:mod:`bayespend.app.posterior_settings`).
"""

from __future__ import annotations

from pathlib import Path

from ..inference.fit import MIN_RESIDUALS_PER_PARAMETER, check_fittable
from ..model.forcing import TabulatedTorque
from ..simulation.simulate import check_budget

__all__ = ["MIN_WINDOW_SAMPLES", "check_posterior"]

#: Samples a multiple-shooting window must span: shorter windows are each
#: simulated afresh at every evaluation, so a fit of them would run for hours.
MIN_WINDOW_SAMPLES = 10


def check_posterior(lp, settings):
    """Refuse, before any fit, a posterior that nothing could be learnt from.

    A fixed value outside its prior is refused by the posterior itself
    (:class:`bayespend.inference.likelihood.FixedOutsidePriorError`).

    Parameters
    ----------
    lp : LogPosterior
        Built from ``settings``.
    settings : PosteriorSettings
        Its ``fix`` and ``data`` (the record files, named in the messages).

    Raises
    ------
    ValueError
        Nothing left to fit, a window shorter
        than :data:`MIN_WINDOW_SAMPLES` samples, a record the simulator's
        budget refuses, records too short for the free parameters, or a
        posterior :func:`bayespend.inference.fit.check_fittable` refuses.
    """
    if lp.n_dim == 0:
        raise ValueError(f"--fix holds all {len(lp.names_all)} parameters fixed: nothing is left "
                         "to fit")
    if not set(lp.names) - set(lp.noise_names):
        raise ValueError(f"--fix holds every model parameter fixed ({', '.join(lp.fixed)}): only "
                         f"the noise ({', '.join(lp.noise_names)}) is left, which the fit "
                         "estimates from a model fit; free at least one parameter")
    for path, e in zip(settings.data, lp.experiments):
        name = Path(path).name
        if e.window is not None and e.window < MIN_WINDOW_SAMPLES * e.record.sample_interval:
            raise ValueError(f"--window {e.window:g}: a window spans "
                             f"{e.window / e.record.sample_interval:.3g} samples of {name} (one "
                             f"every {e.record.sample_interval:g} s); it must span at least "
                             f"{MIN_WINDOW_SAMPLES} ({MIN_WINDOW_SAMPLES * e.record.sample_interval:g} s)")
        try:
            check_budget(e.forcing, e.record.n_samples, lp.n_links, e.record.times[0],
                         e.record.times[-1], max_step=lp.max_step)
        except ValueError as exc:
            raise ValueError(f"{name} with the forcing {_forcing_words(e.forcing)}: "
                             f"{exc}") from None
    needed = MIN_RESIDUALS_PER_PARAMETER * lp.n_dim
    if lp.n_observations < needed:
        samples = ", ".join(f"{Path(path).name}: {e.record.n_samples}"
                            for path, e in zip(settings.data, lp.experiments))
        raise ValueError(f"the records are too short to fit: {lp.n_observations} angle samples "
                         f"({samples} rows) for {lp.n_dim} free parameters; need at least "
                         f"{needed} ({MIN_RESIDUALS_PER_PARAMETER} per parameter)")
    # The fit's own checks (a record that does not move, said in the same words
    # by bp.fit), here and not a minute into a fit that could only fail.
    check_fittable(lp)


def _forcing_words(forcing):
    """A forcing as a reader would write it: ``square q=2 freq=0.4 phase=0.163``."""
    if isinstance(forcing, TabulatedTorque):
        return "of the tau columns"
    spec = forcing.to_dict()
    return " ".join([spec.pop("type")] + [f"{key}={value:g}" for key, value in spec.items()])
