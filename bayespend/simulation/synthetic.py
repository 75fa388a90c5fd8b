"""Synthetic records: simulate a rig and add measurement noise."""

from __future__ import annotations

import json

import numpy as np

from ..data.record import Record
from ..model.extensions import Extensions
from ..model.forcing import NoForcing, TabulatedTorque
from ..model.parameters import n_links_from_params, params_to_dict
from .simulate import simulate

__all__ = ["synthetic_record"]


def synthetic_record(mu, forcing=None, times=None, *, y0=None, noise_sd=0.0, seed=None,
                     extensions=None, include_rates=False, max_step=None) -> Record:
    """Simulate a record as a rig with parameters ``mu`` would measure it.

    Parameters
    ----------
    mu : array_like, shape (n_params,)
    forcing : Forcing, optional
        Drive; none by default.  A :class:`~bayespend.TabulatedTorque` is
        written to the record's ``tau`` columns.
    times : array_like, shape (n_times,)
        Sample times (s).
    y0 : array_like, shape (2 n,), optional
        Initial angles then rates at ``times[0]``; rest by default.
    noise_sd : float or array_like, shape (n,)
        Standard deviation of the white Gaussian angle noise (rad), shared or
        per channel.
    seed : int or numpy.random.Generator, optional
        Source of the noise.
    extensions : dict or Extensions, optional
        Model extensions the "rig" has (the sensor ones act on the angles
        before the noise is added).
    include_rates : bool
        Also write the true (noise-free) rates as ``omega`` columns.
    max_step : float, optional
        Step of the simulator; a finer one than a fit uses keeps the fit
        from seeing its own discretisation in the data.

    Returns
    -------
    Record
        Its metadata say how it was made (parameters, forcing, noise, seed).
    """
    mu = np.asarray(mu, dtype=float)
    n = n_links_from_params(mu)
    forcing = NoForcing() if forcing is None else forcing
    ext = Extensions.from_dict(extensions, n)
    noise_sd = np.broadcast_to(np.asarray(noise_sd, dtype=float), (n,))
    if np.any(noise_sd < 0) or not np.all(np.isfinite(noise_sd)):
        raise ValueError(f"noise_sd must be finite and non-negative, got {noise_sd!r}")
    result = simulate(mu, forcing, times, y0=y0, extensions=ext, max_step=max_step)
    if not result.success:
        raise RuntimeError(f"the simulation failed: {result.message}")
    rng = np.random.default_rng(seed)
    angles = result.measured_angles + noise_sd * rng.standard_normal(result.angles.shape)
    torques = None
    if isinstance(forcing, TabulatedTorque):
        torques = forcing.joint_torques(result.times, n)
    metadata = {
        "source": "synthetic (bayespend.synthetic_record)",
        "mu": json.dumps(params_to_dict(mu)),
        "noise_sd_rad": json.dumps(noise_sd.tolist()),
        "seed": str(seed) if isinstance(seed, (int, np.integer)) else "none",
        "y0": json.dumps(np.zeros(2 * n).tolist() if y0 is None else np.asarray(y0, float).tolist()),
    }
    if isinstance(forcing, TabulatedTorque):
        metadata["forcing"] = "table (tau columns)"
    elif type(forcing).registered():
        metadata["forcing"] = json.dumps(forcing.to_dict())
    # Else no name to write it under: the record leaves its forcing unsaid
    # (read back, it asks for one) rather than naming another.
    if ext.to_dict():
        metadata["extensions"] = json.dumps(ext.to_dict())
    return Record(times=result.times, angles=angles,
                  rates=result.rates if include_rates else None,
                  torques=torques, metadata=metadata)
