"""Posterior output: emcee chains as ArviZ ``InferenceData``, summaries, LOO, saving.

This is the only module of the package that imports ArviZ. Everything the
rest of the package needs from ArviZ goes through the functions here:

- :func:`to_inference_data` turns an emcee chain (plain numpy arrays) into an
  :class:`arviz.InferenceData` with the groups ``posterior``,
  ``sample_stats``, and optionally ``log_likelihood`` and ``observed_data``;
- :func:`save` / :func:`load` write and read it as netCDF (HDF5);
- :func:`summary` gives per-parameter statistics as plain Python floats;
- :func:`loo` gives PSIS-LOO as plain Python numbers;
- :func:`ess_bulk` and :func:`hdi` give ArviZ's bulk ESS and HDI of plain
  arrays.

Comparing independent ensembles (nested R-hat) needs no ArviZ:
:func:`bayespend.sampling.rhat.rhat_independent`.  Numbers are made plain
(floats, None for NaN) and run attributes JSON-encoded by
:mod:`bayespend.sampling.json_values`.

Walkers are chains
------------------
Each emcee walker becomes one ArviZ ``chain``. ArviZ's R-hat and ESS then
treat the walkers as independent Markov chains, which they are not: walkers
of one ensemble propose moves from each other's positions (stretch,
differential-evolution moves) and start from one small ball, so the whole
ensemble can sit in one region (or one mode) together while the walkers
agree perfectly. Split R-hat across the walkers
of one ensemble therefore mainly detects a stuck or drifting *walker*; it is
not the independent-chain R-hat of Gelman & Rubin and is no proof of
convergence. Compare independent ensembles with
:func:`bayespend.sampling.rhat.rhat_independent` for that, and use emcee's
integrated autocorrelation time ``tau`` (in steps) alongside ArviZ's ESS.

Kept draws
----------
The kept steps are ``chain[burn::thin]``: steps ``burn, burn + thin, ...``
(see :func:`kept_steps`), as ``bayespend.sample``'s ``flat_samples``. Note
that emcee's own ``get_chain(discard=burn, thin=thin)`` starts at
``burn + thin - 1`` instead. A pointwise log-likelihood passed to
:func:`to_inference_data` must be evaluated on exactly the kept draws.
"""

from __future__ import annotations

import io
import json
import numbers
import warnings
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import xarray as xr

with warnings.catch_warnings():
    # ArviZ 0.2x announces its coming 1.0 refactor with a FutureWarning on import.
    warnings.filterwarnings("ignore", message=r"\s*ArviZ is undergoing", category=FutureWarning)
    import arviz as az

from .json_values import decode_attrs, encode_attrs, plain_float

__all__ = [
    "HDI_PROB",
    "HIGH_PARETO_K",
    "ess_bulk",
    "kept_steps",
    "load",
    "loo",
    "loo_draws",
    "save",
    "summary",
    "to_inference_data",
]

#: Probability mass of the highest-density interval in :func:`summary`
#: (ArviZ's default ``stats.ci_prob``): columns ``hdi_3%`` and ``hdi_97%``.
HDI_PROB = 0.94
#: Pareto-k above which a PSIS-LOO importance-sampling estimate is unreliable.
HIGH_PARETO_K = 0.7

SUMMARY_KEYS = ("mean", "sd", "hdi_3%", "hdi_97%", "ess_bulk", "ess_tail", "r_hat",
                "mcse_mean", "tau")


# -- helpers -------------------------------------------------------------------------------


def ess_bulk(chain) -> np.ndarray:
    """ArviZ's rank-normalised bulk ESS of each parameter of an ensemble chain.

    Parameters
    ----------
    chain : array_like, shape (n_steps, n_walkers, n_dim)
        Each walker is taken as one chain, as :func:`arviz.from_emcee` does.

    Returns
    -------
    ndarray, shape (n_dim,)
    """
    chain = np.asarray(chain, dtype=float)
    if chain.ndim != 3 or chain.shape[0] < 4:
        raise ValueError(f"chain must have shape (n_steps >= 4, n_walkers, n_dim), got {chain.shape}")
    # (walkers as chains, draws, parameter)
    data = {"x": np.swapaxes(chain, 0, 1)}
    dataset = az.convert_to_dataset(data, dims={"x": ["parameter"]})
    return np.asarray(az.ess(dataset, method="bulk")["x"].values, dtype=float)


def _check_name(name, what):
    if not isinstance(name, str) or not name or "/" in name or name in ("chain", "draw"):
        raise ValueError(f"{what}: {name!r} is not a usable variable name "
                         "(non-empty str without '/', not 'chain' or 'draw')")


def _check_int(value, what, minimum):
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ValueError(f"{what} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def kept_steps(n_steps, *, burn, thin):
    """Indices of the steps kept after burn-in and thinning: ``chain[burn::thin]``.

    Steps ``burn, burn + thin, ...`` below ``n_steps``. (emcee's
    ``get_chain(discard=burn, thin=thin)`` would start at ``burn + thin - 1``.)

    Parameters
    ----------
    n_steps : int
        Number of steps in the full chain.
    burn : int
        Steps discarded at the start, ``0 <= burn < n_steps``.
    thin : int
        Keep every ``thin``-th step, ``thin >= 1``.

    Returns
    -------
    ndarray of int, shape (n_draws,)

    Raises
    ------
    ValueError
        If ``burn`` or ``thin`` is out of range.
    """
    n_steps = _check_int(n_steps, "n_steps", 1)
    burn = _check_int(burn, "burn", 0)
    thin = _check_int(thin, "thin", 1)
    if burn >= n_steps:
        raise ValueError(f"burn = {burn} must be smaller than the number of steps {n_steps}")
    return np.arange(burn, n_steps, thin)


def _per_record(value, records, what):
    """A dict record -> value from a dict, or from one value if there is one record."""
    if isinstance(value, Mapping):
        return dict(value)
    if len(records) == 1:
        return {records[0]: value}
    raise ValueError(f"{what} must be a dict record name -> array with several records")


# -- building ------------------------------------------------------------------------------

def to_inference_data(chain, log_prob, *, names, burn, thin, acceptance_fraction=None,
                      log_scale=None, log_likelihood=None, log_likelihood_thin=1, observed=None,
                      observed_times=None, attrs=None):
    """An emcee run as ArviZ ``InferenceData``.

    Parameters
    ----------
    chain : array_like, shape (n_steps, n_walkers, n_dim)
        The full emcee chain (``sampler.get_chain()``), in sampling space.
    log_prob : array_like, shape (n_steps, n_walkers)
        Log posterior of every step (``sampler.get_log_prob()``).
    names : sequence of str, length n_dim
        Parameter names, in the order of the last axis of ``chain``.
    burn : int
        Steps discarded at the start, ``0 <= burn < n_steps``.
    thin : int
        Keep every ``thin``-th step after ``burn`` (see :func:`kept_steps`).
    acceptance_fraction : array_like, shape (n_walkers,), optional
        emcee's per-walker acceptance fraction over the whole run.
    log_scale : array_like of bool, shape (n_dim,), optional
        True where ``chain`` holds the logarithm of the parameter; those
        entries are exponentiated so that the posterior holds natural values
        under the plain names.
    log_likelihood : dict of str -> array_like, optional
        Pointwise log-likelihood per record on the kept draws, shape
        (n_walkers, n_draws, n_obs), or (n_walkers, n_draws, n_obs,
        n_channels) which is summed over channels: one observation is one
        time sample (all channels of it together), which is what PSIS-LOO
        then leaves out.
    log_likelihood_thin : int, optional
        The log-likelihood is given on every ``log_likelihood_thin``-th kept
        draw only (``n_draws`` above is then ``ceil(n_draws / thin)``): a
        pointwise log-likelihood of every kept draw of a long record would be
        gigabytes.  Its ``draw`` coordinate names the posterior draws it
        belongs to.
    observed : dict of str -> array_like, optional
        Observed data per record, shape (n_obs, n_channels) (or (n_obs,)).
        When given with ``log_likelihood`` the records and n_obs must match.
    observed_times : dict of str -> array_like, optional
        Sample times per record, shape (n_obs,); a single array is accepted
        when there is one record. Needs ``observed``.
    attrs : dict, optional
        Run metadata (forcing, seed, ...) kept as top-level attributes
        (``idata.attrs``). Values must be str, int, float or JSON-serialisable
        (dict, list, bool, None, numpy arrays become lists); :func:`save`
        writes the non-scalar ones JSON-encoded and :func:`load` decodes
        them, so ``idata.attrs`` is the same before saving and after loading
        (tuples come back as lists). ``bayespend_version`` is added unless
        given.

    Returns
    -------
    arviz.InferenceData
        Groups:

        ``posterior``
            One variable per name, dims ``(chain, draw)``, shape
            (n_walkers, n_draws): each walker is a chain (see the module
            docstring on what R-hat across walkers means). Attributes
            ``burn``, ``thin``, ``n_steps`` (of the full chain) and
            ``log_scale_params`` (JSON list of the names exponentiated).
        ``sample_stats``
            ``lp``, the log posterior, dims ``(chain, draw)``;
            ``acceptance_rate`` (with ``acceptance_fraction``), the walker's
            acceptance fraction over the whole run (burn-in included)
            repeated along ``draw`` -- ArviZ keeps sample stats on
            ``(chain, draw)``; emcee has no per-draw acceptance probability.
        ``log_likelihood``
            One variable per record, dims ``(chain, draw, <record>_obs)``.
        ``observed_data``
            One variable per record, dims ``(<record>_obs, <record>_channel)``,
            with the coordinate ``<record>_time`` along ``<record>_obs``.

    Raises
    ------
    ValueError
        Naming the offending argument, for shapes that do not fit, bad
        names, ``burn``/``thin`` out of range and unstorable attributes.
    """
    chain, log_prob, names = _checked_chain(chain, log_prob, names)
    n_steps, n_walkers, n_dim = chain.shape
    steps = kept_steps(n_steps, burn=burn, thin=thin)
    log_scale = _checked_log_scale(log_scale, n_dim)
    posterior, sample_stats = _posterior_and_stats(chain, log_prob, steps, names, log_scale,
                                                   acceptance_fraction)
    loglik, dims, coords = _log_likelihood_vars(log_likelihood, log_likelihood_thin, n_walkers, steps.size)
    observed_ds = _observed_dataset(observed, observed_times, loglik,
                                    has_log_likelihood=log_likelihood is not None)

    attrs = dict(attrs or {})
    attrs.setdefault("bayespend_version", _version("bayespend"))
    attrs = decode_attrs(encode_attrs(attrs))  # checked, and as load() will return them

    run_attrs = {
        "inference_library": "emcee",
        "inference_library_version": _version("emcee"),
        "burn": int(burn), "thin": int(thin), "n_steps": int(n_steps),
        "chains_are_walkers": "each ArviZ chain is one walker of one emcee ensemble",
        "log_scale_params": json.dumps([n for n, ls in zip(names, log_scale) if ls]),
    }
    groups = _groups(posterior, sample_stats, loglik, dims, coords, observed_ds, run_attrs)
    return az.InferenceData(attrs=attrs, **groups)


def _checked_chain(chain, log_prob, names):
    """``chain``, ``log_prob`` as float arrays and ``names`` as a list, checked to fit each other."""
    chain = np.asarray(chain, dtype=float)
    if chain.ndim != 3:
        raise ValueError(f"chain must have shape (n_steps, n_walkers, n_dim), got {chain.shape}")
    n_steps, n_walkers, n_dim = chain.shape
    names = list(names)
    if len(names) != n_dim:
        raise ValueError(f"names has {len(names)} entries but chain has n_dim = {n_dim}")
    for name in names:
        _check_name(name, "names")
    if len(set(names)) != len(names):
        raise ValueError(f"names must be unique, got {names}")
    log_prob = np.asarray(log_prob, dtype=float)
    if log_prob.shape != (n_steps, n_walkers):
        raise ValueError(f"log_prob has shape {log_prob.shape}, expected (n_steps, n_walkers) "
                         f"= {(n_steps, n_walkers)}")
    return chain, log_prob, names


def _checked_log_scale(log_scale, n_dim):
    """``log_scale`` as a bool array of shape (n_dim,); all False for None."""
    if log_scale is None:
        return np.zeros(n_dim, dtype=bool)
    raw = np.asarray(log_scale)
    if raw.shape != (n_dim,):
        raise ValueError(f"log_scale has shape {raw.shape}, expected (n_dim,) = ({n_dim},)")
    if raw.dtype != bool and not np.isin(raw, (0, 1)).all():
        raise ValueError("log_scale must hold booleans")
    return raw.astype(bool)


def _posterior_and_stats(chain, log_prob, steps, names, log_scale, acceptance_fraction):
    """The variables of the ``posterior`` and ``sample_stats`` groups on the kept ``steps``."""
    n_walkers = chain.shape[1]
    kept = chain[steps].transpose(1, 0, 2)  # (n_walkers, n_draws, n_dim)
    posterior = {}
    with np.errstate(over="ignore"):
        for i, name in enumerate(names):
            posterior[name] = np.exp(kept[..., i]) if log_scale[i] else kept[..., i].copy()
    sample_stats = {"lp": log_prob[steps].T.copy()}
    if acceptance_fraction is not None:
        acc = np.asarray(acceptance_fraction, dtype=float)
        if acc.shape != (n_walkers,):
            raise ValueError(f"acceptance_fraction has shape {acc.shape}, expected "
                             f"(n_walkers,) = ({n_walkers},)")
        sample_stats["acceptance_rate"] = np.repeat(acc[:, None], steps.size, axis=1)
    return posterior, sample_stats


def _log_likelihood_vars(log_likelihood, log_likelihood_thin, n_walkers, n_draws):
    """(variables, dims, coords) of the ``log_likelihood`` group, channels summed; empty without one."""
    loglik_draws = np.arange(n_draws)[::_check_int(log_likelihood_thin, "log_likelihood_thin", 1)]
    loglik, dims, coords = {}, {}, {"draw": loglik_draws}
    for record, values in (log_likelihood or {}).items():
        _check_name(record, "log_likelihood")
        values = np.asarray(values, dtype=float)
        if values.ndim == 4:
            values = values.sum(axis=-1)
        if values.ndim != 3 or values.shape[:2] != (n_walkers, loglik_draws.size):
            raise ValueError(
                f"log_likelihood[{record!r}] has shape {np.shape(values)}, expected "
                f"(n_walkers, n_draws, n_obs[, n_channels]) with (n_walkers, n_draws) = "
                f"{(n_walkers, loglik_draws.size)} (the kept draws, see kept_steps, "
                f"every {log_likelihood_thin}-th)")
        if np.isnan(values).any():
            raise ValueError(f"log_likelihood[{record!r}] contains NaN")
        loglik[record] = values
        dims[record] = [f"{record}_obs"]
        coords[f"{record}_obs"] = np.arange(values.shape[2])
    return loglik, dims, coords


def _observed_dataset(observed, observed_times, loglik, *, has_log_likelihood):
    """The ``observed_data`` group, checked against the log-likelihood ``loglik``; None without data."""
    if observed is None:
        if observed_times is not None:
            raise ValueError("observed_times given without observed")
        return None
    observed = dict(observed)
    if has_log_likelihood and set(observed) != set(loglik):
        raise ValueError(f"observed has records {sorted(observed)} but log_likelihood has "
                         f"{sorted(loglik)}")
    times = {} if observed_times is None else _per_record(
        observed_times, list(observed), "observed_times")
    unknown = sorted(set(times) - set(observed))
    if unknown:
        raise ValueError(f"observed_times has records {unknown} not in observed")
    data_vars, obs_coords = {}, {}
    for record, values in observed.items():
        _check_name(record, "observed")
        values = np.asarray(values, dtype=float)
        if values.ndim == 1:
            values = values[:, None]
        if values.ndim != 2:
            raise ValueError(f"observed[{record!r}] has shape {values.shape}, expected "
                             "(n_obs, n_channels)")
        n_obs = values.shape[0]
        if record in loglik and loglik[record].shape[2] != n_obs:
            raise ValueError(f"observed[{record!r}] has {n_obs} observations but "
                             f"log_likelihood[{record!r}] has {loglik[record].shape[2]}")
        obs, channel = f"{record}_obs", f"{record}_channel"
        data_vars[record] = ((obs, channel), values)
        obs_coords[obs] = np.arange(n_obs)
        obs_coords[channel] = np.arange(values.shape[1])
        if record in times:
            t = np.asarray(times[record], dtype=float)
            if t.shape != (n_obs,):
                raise ValueError(f"observed_times[{record!r}] has shape {t.shape}, "
                                 f"expected (n_obs,) = ({n_obs},)")
            obs_coords[f"{record}_time"] = (obs, t)
    return xr.Dataset(data_vars, coords=obs_coords, attrs={"created_by": "bayespend"})


def _groups(posterior, sample_stats, loglik, dims, coords, observed_ds, run_attrs):
    """The groups of the ``InferenceData``, by name."""
    with warnings.catch_warnings():
        # Fewer kept draws than walkers is legitimate here; the orientation is known.
        warnings.filterwarnings("ignore", message="More chains", category=UserWarning)
        groups = {
            "posterior": az.dict_to_dataset(posterior, attrs=run_attrs),
            "sample_stats": az.dict_to_dataset(sample_stats, attrs=run_attrs),
        }
        if loglik:
            ds = az.dict_to_dataset(loglik, dims=dims, coords=coords, attrs=run_attrs)
            if observed_ds is not None:
                ds = ds.assign_coords({c: observed_ds[c] for c in observed_ds.coords
                                       if c.endswith("_time")})
            groups["log_likelihood"] = ds
    if observed_ds is not None:
        groups["observed_data"] = observed_ds
    return groups


def _version(dist):
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version(dist)
    except PackageNotFoundError:  # pragma: no cover - running from a bare source tree
        return "unknown"


# -- storage -------------------------------------------------------------------------------

def save(idata, path):
    """Write ``idata`` to a netCDF (HDF5) file, replacing any file at ``path``.

    Top-level attributes that netCDF cannot hold (dict, list, bool, None)
    are written JSON-encoded, with their names listed in the attribute
    ``bayespend_json_attrs``; :func:`load` decodes them. (ArviZ's own
    ``idata.to_netcdf`` refuses such attributes.)

    Parameters
    ----------
    idata : arviz.InferenceData
    path : str or os.PathLike

    Returns
    -------
    str
        The path written.

    Raises
    ------
    ValueError
        For an attribute that cannot be stored.
    """
    import h5netcdf

    encoded = encode_attrs(decode_attrs(dict(idata.attrs)))  # decode: idempotent
    # What idata.to_netcdf writes (the attributes at the root, then each group,
    # compressed), built in memory and written with one plain write: a full
    # disk then fails here, in Python, and never inside HDF5, where a failed
    # write left HDF5's state broken and the process crashed at exit.
    buffer = io.BytesIO()
    h5netcdf.File(buffer, "w").close()
    xr.Dataset(attrs=encoded).to_netcdf(buffer, mode="a", engine="h5netcdf", group="/")
    for group in idata.groups():
        data = idata[group]
        encoding = {name: {"zlib": True} for name, variable in data.variables.items()
                    if variable.dtype.kind in "biufc"}
        data.to_netcdf(buffer, mode="a", engine="h5netcdf", group=group, encoding=encoding)
    Path(path).write_bytes(buffer.getbuffer())
    return str(path)


def load(path):
    """Read an ``InferenceData`` written by :func:`save`, fully into memory.

    The file is closed on return (ArviZ's default lazy loading would keep
    it open). Top-level attributes come back as Python values, JSON-encoded
    ones decoded.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    arviz.InferenceData
    """
    with az.rc_context({"data.load": "eager"}):
        idata = az.from_netcdf(str(path))
    idata.attrs = decode_attrs(dict(idata.attrs))
    return idata


# -- statistics ----------------------------------------------------------------------------

def summary(idata, *, tau=None, names=None):
    """Per-parameter posterior statistics and MCMC diagnostics as plain Python numbers.

    Parameters
    ----------
    idata : arviz.InferenceData
        With a ``posterior`` group of scalar parameters, dims (chain, draw).
    tau : sequence of float or dict of str -> float, optional
        emcee autocorrelation times in steps of the full chain (NaN allowed),
        in the order of ``names`` (or of the posterior's variables), or by name.
    names : sequence of str, optional
        Parameters to summarise, in order; default all posterior variables.

    Returns
    -------
    dict
        name -> {"mean", "sd", "hdi_3%", "hdi_97%", "ess_bulk", "ess_tail",
        "r_hat", "mcse_mean", "tau"}: Python floats, or None where the value
        is NaN or infinite (so that the dict is strict JSON). The HDI is
        ArviZ's 94 % highest-density interval; ``r_hat`` is ArviZ's
        rank-normalised split R-hat and ``ess_*`` ArviZ's ESS with every
        walker taken as a chain -- see the module docstring.

    Raises
    ------
    ValueError
        For unknown names or a ``tau`` that does not fit them.
    """
    posterior = idata.posterior
    available = list(posterior.data_vars)
    names = available if names is None else list(names)
    unknown = [n for n in names if n not in available]
    if unknown:
        raise ValueError(f"names: {unknown} not in the posterior ({available})")
    for name in names:
        if posterior[name].dims != ("chain", "draw"):
            raise ValueError(f"names: {name!r} has dims {posterior[name].dims}, "
                             "expected ('chain', 'draw')")
    if tau is None:
        taus = {}
    elif isinstance(tau, Mapping):
        taus = dict(tau)
        unknown = sorted(set(taus) - set(available))
        if unknown:
            raise ValueError(f"tau: {unknown} not in the posterior ({available})")
    else:
        tau = np.asarray(tau, dtype=float)
        if tau.shape != (len(names),):
            raise ValueError(f"tau has shape {tau.shape}, expected ({len(names)},) "
                             f"for {names}")
        taus = dict(zip(names, tau))
    with warnings.catch_warnings():
        # A parameter constant over all draws makes ArviZ divide 0 by 0 in R-hat
        # (RuntimeWarning, result NaN); the NaN is reported as None.
        warnings.filterwarnings("ignore", category=RuntimeWarning, module=r"arviz\.")
        table = az.summary(idata, var_names=names, fmt="xarray", hdi_prob=HDI_PROB,
                           round_to="none")
    out = {}
    for name in names:
        row = {key: plain_float(table[name].sel(metric=key)) for key in SUMMARY_KEYS[:-1]}
        t = taus.get(name)
        row["tau"] = None if t is None else plain_float(t)
        out[name] = row
    return out


def loo(idata, *, var_name=None):
    """PSIS-LOO cross-validation (``az.loo``) as plain Python numbers.

    One observation is one time sample of one record (channels summed, see
    :func:`to_inference_data`). With several records and ``var_name=None``
    all records are pooled: each time sample of each record is one
    observation, so the elpd is the sum over records and the standard error
    that of the pooled pointwise values. With AR(1) noise the pointwise
    terms are conditional densities ``p(y_k | y_(k-1), theta)``; PSIS-LOO
    then leaves out one such term (``y_k`` still conditions the next one),
    which only approximates leave-one-sample-out for correlated noise.

    Parameters
    ----------
    idata : arviz.InferenceData
        With ``posterior`` and ``log_likelihood`` groups.
    var_name : str, optional
        The record to score; default all records pooled.

    Returns
    -------
    dict
        ``elpd_loo``, ``se``, ``p_loo`` (floats); ``n_samples``,
        ``n_data_points``, ``n_high_pareto_k`` (count with k > 0.7) (ints);
        ``max_pareto_k`` and ``good_k`` (ArviZ's threshold
        ``min(1 - 1/log10(n_samples), 0.7)``) (floats); ``warning`` (bool,
        ArviZ's flag: some k > ``good_k``; ArviZ also emits a UserWarning);
        ``var_name`` (str or None).

    Raises
    ------
    ValueError
        Without a log_likelihood group, for an unknown ``var_name`` or a
        non-finite pointwise log-likelihood.
    """
    if "log_likelihood" not in idata.groups():
        raise ValueError("idata has no log_likelihood group")
    ll = idata.log_likelihood
    records = list(ll.data_vars)
    if var_name is not None:
        if var_name not in records:
            raise ValueError(f"var_name {var_name!r} not in log_likelihood ({records})")
        chosen = [var_name]
    else:
        chosen = records
    arrays = [ll[r].transpose("chain", "draw", ...).values for r in chosen]
    for record, a in zip(chosen, arrays):
        if a.ndim != 3:
            raise ValueError(f"log_likelihood[{record!r}] has dims {ll[record].dims}, "
                             "expected (chain, draw, obs)")
        if not np.isfinite(a).all():
            raise ValueError(f"log_likelihood[{record!r}] has non-finite values; PSIS-LOO "
                             "needs a finite log-likelihood at every kept draw")
    if len(chosen) == 1:
        data, name = idata, chosen[0]
    else:
        name = "__pooled__"
        pooled = np.concatenate(arrays, axis=2)
        data = az.InferenceData(
            posterior=idata.posterior,
            log_likelihood=az.dict_to_dataset({name: pooled}, dims={name: ["obs"]}))
    # Relative efficiency of the draws the log-likelihood is given on: the
    # posterior's ESS per log-likelihood draw, at most 1 (draws thinned out
    # of a longer chain are no worse than independent ones).
    n_ll = arrays[0].shape[0] * arrays[0].shape[1]
    ess_mean = np.mean([float(v) for v in az.ess(idata.posterior, method="mean").data_vars.values()
                        if np.isfinite(float(v))])
    reff = float(min(1.0, ess_mean / n_ll))
    return _loo_numbers(data, name, reff, var_name)


def loo_draws(log_likelihood) -> dict:
    """PSIS-LOO from the pointwise log-likelihood of independent draws.

    For draws that are not a Markov chain, such as draws from the Laplace
    approximation (relative efficiency 1).  All records are pooled, as in
    :func:`loo` with ``var_name=None``.

    Parameters
    ----------
    log_likelihood : dict of str -> array_like, shape (n_draws, n_obs)
        Per record, e.g. :meth:`bayespend.LogPosterior.log_likelihood_pointwise`.

    Returns
    -------
    dict
        As :func:`loo`.
    """
    arrays = [np.asarray(a, dtype=float) for a in log_likelihood.values()]
    if not arrays or any(a.ndim != 2 or a.shape[0] != arrays[0].shape[0] for a in arrays):
        raise ValueError("log_likelihood needs arrays of shape (n_draws, n_obs) with one n_draws")
    pooled = np.concatenate(arrays, axis=1)
    if not np.isfinite(pooled).all():
        raise ValueError("the pointwise log-likelihood has non-finite values")
    name = "__pooled__"
    data = az.InferenceData(
        posterior=az.dict_to_dataset({"draw_index": np.arange(pooled.shape[0])[None, :]}),
        log_likelihood=az.dict_to_dataset({name: pooled[None]}, dims={name: ["obs"]}))
    return _loo_numbers(data, name, 1.0, None)


def _loo_numbers(data, name, reff, var_name):
    result = az.loo(data, var_name=name, pointwise=True, reff=reff)
    k = np.asarray(result.pareto_k)
    return {
        "elpd_loo": plain_float(result.elpd_loo),
        "se": plain_float(result.se),
        "p_loo": plain_float(result.p_loo),
        "n_samples": int(result.n_samples),
        "n_data_points": int(result.n_data_points),
        "n_high_pareto_k": int(np.sum(k > HIGH_PARETO_K)),
        "max_pareto_k": plain_float(np.max(k)),
        "good_k": plain_float(result.good_k),
        "warning": bool(result.warning),
        "var_name": var_name,
    }


def hdi(values, *, prob=HDI_PROB):
    """Highest-density interval of one-dimensional draws (``az.hdi``).

    Parameters
    ----------
    values : array_like, shape (n_draws,)
        Finite draws of one scalar quantity, at least 2.
    prob : float
        Probability mass inside the interval, ``0 < prob < 1``; the default
        0.94 gives the ``hdi_3%`` / ``hdi_97%`` bounds of :func:`summary`.

    Returns
    -------
    low, high : float
        The narrowest interval holding ``prob`` of the draws.

    Raises
    ------
    ValueError
        For values that are not 1-D, fewer than 2 or not finite, or ``prob``
        outside (0, 1).
    """
    values = np.asarray(values, dtype=float)
    if values.ndim != 1 or values.size < 2:
        raise ValueError(f"values must be a 1-D array of at least 2 draws, got shape {values.shape}")
    if not np.isfinite(values).all():
        raise ValueError("values must be finite")
    prob = float(prob)
    if not 0.0 < prob < 1.0:
        raise ValueError(f"prob must lie in (0, 1), got {prob!r}")
    low, high = az.hdi(values, hdi_prob=prob)
    return float(low), float(high)
