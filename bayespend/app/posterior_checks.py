"""The checks of a posterior before a fit, worded for the flags that made it.

:func:`check_posterior` refuses, in a second rather than a minute into a fit,
what :func:`bayespend.inference.fit.check_fittable` refuses (nothing left to
fit, windows or records too short, a record over the simulator's budget, a
record that does not move): the rules are the library's, so ``bp.fit``
refuses the same posteriors, and this module only says them in the words of
``--fix``, ``--window`` and the forcing flags.  A fixed value outside its
prior the posterior refuses itself.
"""

from __future__ import annotations

from ..inference.fit import UnfittableError, check_fittable
from ..model.forcing import TabulatedTorque

__all__ = ["check_posterior"]


def check_posterior(lp, settings):
    """Refuse, before any fit, a posterior that nothing could be learnt from.

    A fixed value outside its prior is refused by the posterior itself
    (:class:`bayespend.inference.likelihood.FixedOutsidePriorError`).

    Parameters
    ----------
    lp : LogPosterior
        Built from ``settings``.
    settings : PosteriorSettings
        Its ``window``, the flag said in the message of a window too short.

    Raises
    ------
    ValueError
        What :func:`bayespend.inference.fit.check_fittable` refuses, said for
        the flags: every model parameter fixed by ``--fix``, a ``--window``
        too short, a record the simulator's budget refuses under its forcing.
    """
    try:
        check_fittable(lp)
    except UnfittableError as exc:
        if exc.rule == "fixed" and lp.n_dim == 0:
            raise ValueError(f"--fix holds all {len(lp.names_all)} parameters fixed: nothing is "
                             "left to fit") from None
        if exc.rule == "fixed":
            raise ValueError(f"--fix holds every model parameter fixed ({', '.join(lp.fixed)}): "
                             f"only the noise ({', '.join(lp.noise_names)}) is left, which the fit "
                             "estimates from a model fit; free at least one parameter") from None
        if exc.rule == "window":
            raise ValueError(f"--window {settings.window:g}: {exc}") from None
        if exc.rule == "budget":
            forcing = lp.experiments[exc.experiment].forcing
            raise ValueError(f"the forcing {_forcing_words(forcing)} on {exc}") from None
        raise


def _forcing_words(forcing):
    """A forcing as a reader would write it: ``square q=2 freq=0.4 phase=0.163``."""
    if isinstance(forcing, TabulatedTorque):
        return "of the tau columns"
    spec = forcing.to_dict()
    return " ".join([spec.pop("type")] + [f"{key}={value:g}" for key, value in spec.items()])
