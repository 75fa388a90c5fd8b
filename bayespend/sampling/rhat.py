"""R-hat across independent emcee ensembles: the nested R-hat of Margossian et al. (2023).

The walkers of one ensemble are not independent chains (see
:mod:`bayespend.sampling.posterior`, "Walkers are chains"), so ArviZ's R-hat
across them is no test of convergence; independent ensembles are.
:func:`rhat_independent` compares them.  Its own module because it needs
only NumPy and SciPy, not ArviZ.
"""

from __future__ import annotations

import math

import numpy as np

from .json_values import plain_float

__all__ = ["rhat_independent"]


def _z_scale(x):
    """Rank-normalise all of ``x`` jointly (Vehtari et al. 2021, Blom offset 3/8)."""
    from scipy.special import ndtri
    from scipy.stats import rankdata
    r = rankdata(x, method="average").reshape(x.shape)
    return ndtri((r - 0.375) / (x.size + 0.25))


def _nested_rhat(x):
    """Nested R-hat of x, shape (n_superchains, n_subchains, n_draws)."""
    sub_mean = x.mean(axis=2)                         # (K, M)
    super_mean = sub_mean.mean(axis=1)                # (K,)
    between_super = np.var(super_mean, ddof=1)
    within_sub = np.var(x, axis=2, ddof=1).mean(axis=1)   # (K,)
    if x.shape[1] > 1:
        between_sub = np.var(sub_mean, axis=1, ddof=1)    # (K,)
    else:
        between_sub = np.zeros(x.shape[0])
    within_super = np.mean(between_sub + within_sub)
    if within_super == 0:
        return math.nan
    return math.sqrt(1.0 + between_super / within_super)


def rhat_independent(chains_list, *, names=None, method="rank"):
    """R-hat across independent emcee ensembles (split nested R-hat).

    Each ensemble is one Markov chain on the joint space of its walkers, so
    independent runs (independent initial balls and seeds) are the
    independent chains R-hat needs, and the walkers of one run are *not*.
    Pooling all walkers of all runs as separate chains would count the
    walkers as independent; concatenating a run's walkers into one long
    chain would splice unrelated trajectories. This uses the nested R-hat
    of Margossian et al. (2023), "Nested R-hat: assessing the convergence of
    Markov chain Monte Carlo when running many short chains"
    (arXiv:2110.13017), with each ensemble a superchain (chains started from
    one point) and its walkers the subchains::

        nR = sqrt(1 + B / W),
        B  = variance (ddof 1) across superchains of the superchain means,
        W  = mean over superchains of [variance across its walkers of the
             walker means + mean within-walker variance],

    i.e. between-ensemble variance of the mean against the total variance
    seen inside one ensemble. As in split R-hat each ensemble is first cut
    into its first and second half (two superchains; the middle draw is
    dropped for odd n_draws), which also flags a drift within a run. With
    ``method="rank"`` (default) the values are rank-normalised over all
    ensembles and the result is the larger of the nested R-hat of the
    normal scores and of the folded scores ``|x - median|`` (bulk and tail,
    as ArviZ's rank R-hat); the bulk part is invariant to monotone
    transforms such as the log. ``method="split"`` uses the raw values.
    With one walker per ensemble this is ArviZ's R-hat except that
    ``nR**2 = R**2 + 1/n_half`` (no ``(n - 1)/n`` factor on W). Unlike
    R-hat over walkers it does not need each walker to be long compared
    with its autocorrelation time, only the ensemble means to be steady:
    for agreeing ensembles ``nR - 1`` is about ``var(half-run mean) /
    (2 var)``, roughly ``1 / (2 ESS of a half-run)``, so 1.01 is a sensible
    threshold once each half-run has well over 50 effective draws.

    Parameters
    ----------
    chains_list : sequence of array_like, each shape (n_draws, n_walkers, n_dim)
        At least two independent ensembles after burn-in and thinning, all
        of one shape.
    names : sequence of str, optional
        Parameter names; if given a dict is returned.
    method : {"rank", "split"}

    Returns
    -------
    ndarray, shape (n_dim,), or dict of str -> float
        NaN (None in the dict) for a parameter that is constant in every
        ensemble.

    Raises
    ------
    ValueError
        For fewer than two ensembles, mismatched shapes, fewer than 4 draws,
        non-finite values, a wrong number of names or an unknown method.
    """
    if method not in ("rank", "split"):
        raise ValueError(f"method must be 'rank' or 'split', got {method!r}")
    arrays = [np.asarray(c, dtype=float) for c in chains_list]
    if len(arrays) < 2:
        raise ValueError(f"chains_list needs at least two independent ensembles, "
                         f"got {len(arrays)}")
    shape = arrays[0].shape
    if len(shape) != 3:
        raise ValueError(f"chains_list[0] has shape {shape}, expected "
                         "(n_draws, n_walkers, n_dim)")
    for i, a in enumerate(arrays):
        if a.shape != shape:
            raise ValueError(f"chains_list[{i}] has shape {a.shape}, chains_list[0] {shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"chains_list[{i}] has non-finite values")
    n_draws, n_walkers, n_dim = shape
    if n_draws < 4:
        raise ValueError(f"chains_list: need at least 4 draws per ensemble, got {n_draws}")
    if names is not None:
        names = list(names)
        if len(names) != n_dim:
            raise ValueError(f"names has {len(names)} entries but n_dim = {n_dim}")
    half = n_draws // 2
    # (n_ensembles, n_walkers, n_draws, n_dim) -> split -> (2 n_ensembles, n_walkers, half, n_dim)
    x = np.stack(arrays).transpose(0, 2, 1, 3)
    x = np.concatenate([x[:, :, :half], x[:, :, n_draws - half:]], axis=0)
    out = np.empty(n_dim)
    for j in range(n_dim):
        xj = x[..., j]
        if np.ptp(xj) == 0:
            out[j] = math.nan
        elif method == "split":
            out[j] = _nested_rhat(xj)
        else:
            bulk = _nested_rhat(_z_scale(xj))
            tail = _nested_rhat(_z_scale(np.abs(xj - np.median(xj))))
            out[j] = max(bulk, tail)
    if names is None:
        return out
    return {name: plain_float(v) for name, v in zip(names, out)}
