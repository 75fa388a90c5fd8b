"""The records the calibration studies generate: their default drive and time grid.

Simulation-based calibration (:mod:`bayespend.analysis.sbc`) and the power of
the diagnosis (:mod:`bayespend.analysis.diagnosis_power`) both generate
synthetic records of the reference rig under one drive, sampled on a uniform
grid; what they share sits here, below both, so that neither study imports
the other.
"""

from __future__ import annotations

import numpy as np

__all__ = ["DEFAULT_DRIVE", "record_forcing", "record_times"]

#: The drive of the calibration records: the reference square drive at 0.6 Hz,
#: the frequency of the hidden-effect records of the tests.
DEFAULT_DRIVE = {"type": "square", "q": 2.0, "freq": 0.6, "phase": 0.163, "joint": 1}


def record_forcing(spec):
    """The drive of a calibration record from its ``Forcing.to_dict()``.

    Parameters
    ----------
    spec : dict
        As :func:`bayespend.model.forcing.forcing_from_dict` takes it.

    Returns
    -------
    bayespend.model.forcing.Forcing
        The studies build it before any work, so that a bad drive is refused
        at once.
    """
    from ..model.forcing import forcing_from_dict

    return forcing_from_dict(spec)


def record_times(duration, dt):
    """Sample times of a calibration record: ``0, dt, ..., round(duration / dt) dt`` (s).

    Returns
    -------
    ndarray, shape (round(duration / dt) + 1,)
    """
    return np.arange(int(round(duration / dt)) + 1) * dt
