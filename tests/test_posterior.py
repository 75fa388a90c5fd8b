"""Posterior output: InferenceData layout, netCDF, summaries, LOO and R-hat."""

import json
import warnings

import emcee
import numpy as np
import pytest
import xarray as xr
from scipy.special import logsumexp
from scipy.stats import norm

from bayespend.sampling import posterior as bpp
from bayespend.sampling.rhat import rhat_independent

NAMES = ["B1", "N12", "log_sigma"]
LOG_SCALE = [True, True, False]
#: Sampling-space (log for B1, N12) means and sds of the i.i.d. synthetic chain.
MU = np.array([np.log(2.0), np.log(0.3), -1.0])
SD = np.array([0.1, 0.2, 0.5])
N_STEPS, N_WALKERS, BURN, THIN = 600, 16, 100, 2
N_DRAWS = 250  # steps 100, 102, ..., 598
N_TOTAL = N_WALKERS * N_DRAWS  # 4000 kept draws
Z97 = norm.ppf(0.97)  # 1.8808: the 94 % HDI of a normal is mean +- 1.88 sd


def iid_chain(seed=1, n_walkers=N_WALKERS):
    rng = np.random.default_rng(seed)
    chain = MU + SD * rng.standard_normal((N_STEPS, n_walkers, 3))
    log_prob = rng.standard_normal((N_STEPS, n_walkers))
    acceptance = rng.uniform(0.2, 0.5, n_walkers)
    return chain, log_prob, acceptance


def iid_idata(seed=1, **kwargs):
    chain, log_prob, acceptance = iid_chain(seed)
    return bpp.to_inference_data(chain, log_prob, names=NAMES, burn=BURN, thin=THIN,
                                 acceptance_fraction=acceptance, log_scale=LOG_SCALE, **kwargs)


def test_posterior_holds_natural_values_of_the_kept_draws_walkers_as_chains():
    chain, log_prob, acceptance = iid_chain()
    idata = iid_idata()
    steps = bpp.kept_steps(N_STEPS, burn=BURN, thin=THIN)
    np.testing.assert_array_equal(steps, np.arange(BURN, N_STEPS, THIN))
    assert steps.size == N_DRAWS
    for i, name in enumerate(NAMES):
        values = idata.posterior[name]
        assert values.dims == ("chain", "draw")
        assert values.shape == (N_WALKERS, N_DRAWS)
        expected = chain[steps, :, i].T
        np.testing.assert_array_equal(values.values,
                                      np.exp(expected) if LOG_SCALE[i] else expected)
    assert json.loads(idata.posterior.attrs["log_scale_params"]) == ["B1", "N12"]
    np.testing.assert_array_equal(idata.sample_stats["lp"].values, log_prob[steps].T)
    acc = idata.sample_stats["acceptance_rate"]
    assert acc.dims == ("chain", "draw")
    np.testing.assert_array_equal(acc.values, np.repeat(acceptance[:, None], N_DRAWS, axis=1))
    assert "log_likelihood" not in idata.groups() and "observed_data" not in idata.groups()


def test_kept_draws_of_an_emcee_run_are_chain_burn_colon_colon_thin():
    def log_prob(x):
        return -0.5 * np.sum(x ** 2)

    sampler = emcee.EnsembleSampler(6, 2, log_prob, vectorize=False)
    sampler.run_mcmc(np.random.default_rng(0).standard_normal((6, 2)), 40, progress=False)
    idata = bpp.to_inference_data(sampler.get_chain(), sampler.get_log_prob(),
                                  names=["a", "b"], burn=7, thin=3)
    kept = sampler.get_chain()[7::3]  # (n_draws, n_walkers, n_dim), as Sampler.flat_samples
    assert idata.posterior.sizes["draw"] == 11
    np.testing.assert_array_equal(idata.posterior["b"].values, kept[:, :, 1].T)
    np.testing.assert_array_equal(idata.sample_stats["lp"].values,
                                  sampler.get_log_prob()[7::3].T)
    # Not emcee's get_chain(discard, thin), which starts at discard + thin - 1.
    assert not np.array_equal(kept, sampler.get_chain(discard=7, thin=3))


def test_summary_of_iid_normal_draws_matches_the_known_distribution():
    idata = iid_idata()
    s = bpp.summary(idata, tau=[1.0, 2.0, 3.0])
    assert list(s) == NAMES
    # Natural-unit truths: log-normal for B1 and N12, normal for log_sigma.
    mean = np.where(LOG_SCALE, np.exp(MU + SD ** 2 / 2), MU)
    sd = np.where(LOG_SCALE, mean * np.sqrt(np.exp(SD ** 2) - 1), SD)
    for i, name in enumerate(NAMES):
        row = s[name]
        assert set(row) == {"mean", "sd", "hdi_3%", "hdi_97%", "ess_bulk", "ess_tail", "r_hat",
                            "mcse_mean", "tau"}
        # 4000 i.i.d. draws: standard error of the mean sd/63, of the sd about
        # sd/89 (a little more for the skewed log-normal); 4 standard errors.
        assert abs(row["mean"] - mean[i]) < 4 * sd[i] / np.sqrt(N_TOTAL)
        assert abs(row["sd"] - sd[i]) < 4 * sd[i] / np.sqrt(N_TOTAL / 2)
        # mcse_mean of i.i.d. draws is sd / sqrt(N) (ESS ~ N): within 15 %.
        assert row["mcse_mean"] == pytest.approx(sd[i] / np.sqrt(N_TOTAL), rel=0.15)
        # ESS of i.i.d. draws is N; ArviZ's estimate scatters by a few per cent
        # (3888..4146 seen here), so [0.75 N, 1.33 N] only fails if it is wrong.
        assert 0.75 * N_TOTAL < row["ess_bulk"] < 1.33 * N_TOTAL
        assert 0.75 * N_TOTAL < row["ess_tail"] < 1.33 * N_TOTAL
        # Rank split R-hat of 32 half-chains of 125 i.i.d. draws scatters by
        # about 0.001 around 1.
        assert row["r_hat"] < 1.01
        assert row["tau"] == float(i + 1)
    # The normal parameter's 94 % HDI is mean +- 1.88 sd; the 3 % / 97 %
    # sample quantiles of 4000 draws have a standard error of 0.04 sd, so
    # 0.15 sd is ~4 standard errors.
    row, m, d = s["log_sigma"], MU[2], SD[2]
    assert row["hdi_3%"] < row["mean"] < row["hdi_97%"]
    assert abs(row["hdi_3%"] - (m - Z97 * d)) < 0.15 * d
    assert abs(row["hdi_97%"] - (m + Z97 * d)) < 0.15 * d
    # Of a log-normal the HDI is shifted left of the quantiles but still
    # brackets the mode and lies inside the 0.1 % .. 99.9 % range.
    for i in (0, 1):
        lo, hi = s[NAMES[i]]["hdi_3%"], s[NAMES[i]]["hdi_97%"]
        assert np.exp(MU[i] - 3.1 * SD[i]) < lo < np.exp(MU[i] - SD[i] ** 2) < hi
        assert hi < np.exp(MU[i] + 3.1 * SD[i])


def test_ess_drops_for_autocorrelated_draws():
    # Negative control for the ESS bound above: AR(1) with rho = 0.9 has
    # ESS = N (1 - rho) / (1 + rho) = N / 19.
    rng = np.random.default_rng(4)
    x = np.empty((N_STEPS, N_WALKERS, 1))
    x[0] = rng.standard_normal((N_WALKERS, 1))
    for k in range(1, N_STEPS):
        x[k] = 0.9 * x[k - 1] + np.sqrt(1 - 0.81) * rng.standard_normal((N_WALKERS, 1))
    idata = bpp.to_inference_data(x, np.zeros((N_STEPS, N_WALKERS)), names=["x"], burn=0,
                                  thin=1)
    ess = bpp.summary(idata)["x"]["ess_bulk"]
    assert ess < 0.1 * N_STEPS * N_WALKERS  # expected ~0.053 N


def test_r_hat_flags_one_shifted_walker():
    chain, log_prob, _ = iid_chain(seed=2)
    chain[:, 0, 2] += 5 * SD[2]  # walker 0 of log_sigma stuck 5 sd away
    idata = bpp.to_inference_data(chain, log_prob, names=NAMES, burn=BURN, thin=THIN)
    s = bpp.summary(idata)
    # Rank-normalised R-hat saturates for a fully separated walker: with 1 of
    # 16 walkers it is about 1.17 whatever the shift (1.09 with 32 walkers).
    assert s["log_sigma"]["r_hat"] > 1.1
    assert s["B1"]["r_hat"] < 1.01 and s["N12"]["r_hat"] < 1.01


def test_summary_is_strict_json_with_nan_as_none():
    rng = np.random.default_rng(3)
    chain = rng.standard_normal((100, 8, 2))
    chain[..., 1] = 1.5  # constant: ArviZ's R-hat is 0/0
    idata = bpp.to_inference_data(chain, np.zeros((100, 8)), names=["a", "b"], burn=0, thin=1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # and it does so quietly
        s = bpp.summary(idata, tau={"a": np.float64(np.nan), "b": np.float32(4.0)})
    json.dumps(s, allow_nan=False)
    assert s["a"]["tau"] is None and s["b"]["r_hat"] is None
    assert s["b"]["tau"] == 4.0
    for row in s.values():
        for value in row.values():
            assert value is None or type(value) is float


def test_summary_selects_names_and_checks_tau():
    idata = iid_idata()
    s = bpp.summary(idata, names=["log_sigma", "B1"], tau=[5.0, 6.0])
    assert list(s) == ["log_sigma", "B1"] and s["B1"]["tau"] == 6.0
    with pytest.raises(ValueError, match="tau"):
        bpp.summary(idata, tau=[1.0, 2.0])
    with pytest.raises(ValueError, match="names"):
        bpp.summary(idata, names=["nope"])
    with pytest.raises(ValueError, match="tau"):
        bpp.summary(idata, tau={"nope": 1.0})


# -- log-likelihood, observed data, netCDF -------------------------------------------------

N_OBS = 50
Y = np.random.default_rng(5).normal(0.3, 1.0, N_OBS)


def normal_mean_idata(seed=6, n_walkers=8, n_draws=500, split=20, attrs=None):
    """Posterior draws of mu for y_i ~ N(mu, 1) with a flat prior: mu ~ N(ybar, 1/n)."""
    rng = np.random.default_rng(seed)
    mu = Y.mean() + rng.standard_normal((n_draws, n_walkers)) / np.sqrt(N_OBS)
    ll = norm.logpdf(Y, loc=mu.T[:, :, None], scale=1.0)  # (n_walkers, n_draws, n_obs)
    times = np.arange(N_OBS) * 0.01
    idata = bpp.to_inference_data(
        mu[:, :, None], np.zeros((n_draws, n_walkers)), names=["mu"], burn=0, thin=1,
        log_likelihood={"a": ll[:, :, :split], "b": ll[:, :, split:]},
        observed={"a": Y[:split, None], "b": Y[split:, None]},
        observed_times={"a": times[:split], "b": times[split:]}, attrs=attrs)
    return idata, ll


def test_log_likelihood_and_observed_data_layout():
    idata, ll = normal_mean_idata()
    a = idata.log_likelihood["a"]
    assert a.dims == ("chain", "draw", "a_obs") and a.shape == (8, 500, 20)
    np.testing.assert_array_equal(idata.log_likelihood["b"].values, ll[:, :, 20:])
    obs = idata.observed_data["b"]
    assert obs.dims == ("b_obs", "b_channel") and obs.shape == (30, 1)
    np.testing.assert_array_equal(obs["b_time"].values, np.arange(20, 50) * 0.01)
    np.testing.assert_array_equal(a["a_time"].values, np.arange(20) * 0.01)


def test_channels_are_summed_into_one_observation_per_time_sample():
    rng = np.random.default_rng(7)
    chain = rng.standard_normal((10, 4, 1))
    ll = rng.standard_normal((4, 10, 6, 3))  # (walker, draw, time, channel)
    idata = bpp.to_inference_data(chain, np.zeros((10, 4)), names=["x"], burn=0, thin=1,
                                  log_likelihood={"r": ll},
                                  observed={"r": rng.standard_normal((6, 3))})
    np.testing.assert_allclose(idata.log_likelihood["r"].values, ll.sum(axis=-1))
    assert idata.observed_data["r"].shape == (6, 3)


def test_netcdf_round_trip_keeps_groups_values_and_attrs(tmp_path):
    attrs = {"seed": np.int64(7), "noise": "shared", "sd": 0.25, "ok": True, "note": None,
             "forcing": {"kind": "sine", "amplitude": 0.5, "frequency": 0.4},
             "records": ["a", "b"]}
    idata, _ = normal_mean_idata(attrs=attrs)
    path = tmp_path / "run.nc"
    bpp.save(idata, path)
    with xr.open_dataset(path) as root:  # on disk: JSON text for the non-scalars
        assert json.loads(root.attrs["forcing"]) == attrs["forcing"]
        assert root.attrs["noise"] == "shared"
    loaded = bpp.load(path)
    assert set(loaded.groups()) == {"posterior", "sample_stats", "log_likelihood",
                                    "observed_data"}
    for group in loaded.groups():
        xr.testing.assert_identical(loaded[group], idata[group])
    expected = dict(attrs, seed=7, bayespend_version=loaded.attrs["bayespend_version"])
    assert loaded.attrs == expected == idata.attrs
    assert type(loaded.attrs["seed"]) is int and loaded.attrs["ok"] is True
    # Loaded eagerly: the file is closed and can be overwritten at once.
    bpp.save(loaded, path)
    xr.testing.assert_identical(bpp.load(path).posterior, idata.posterior)


def test_unstorable_attrs_are_rejected():
    chain, log_prob, _ = iid_chain()
    with pytest.raises(ValueError, match="attrs"):
        bpp.to_inference_data(chain, log_prob, names=NAMES, burn=0, thin=1,
                              attrs={"f": object()})
    with pytest.raises(ValueError, match="attrs"):
        bpp.to_inference_data(chain, log_prob, names=NAMES, burn=0, thin=1, attrs={1: "x"})


# -- LOO ------------------------------------------------------------------------------------

def test_loo_matches_the_analytic_leave_one_out_predictive():
    idata, ll = normal_mean_idata()
    n, ybar = N_OBS, Y.mean()
    # Exact: mu | y_-i ~ N(ybar_-i, 1/(n-1)), so y_i | y_-i ~ N(ybar_-i, 1 + 1/(n-1)).
    exact_i = norm.logpdf(Y, (Y.sum() - Y) / (n - 1), np.sqrt(1 + 1 / (n - 1)))
    lppd_i = norm.logpdf(Y, ybar, np.sqrt(1 + 1 / n))
    result = bpp.loo(idata)
    json.dumps(result, allow_nan=False)
    assert result["n_samples"] == 4000 and result["n_data_points"] == n
    assert result["n_high_pareto_k"] == 0 and result["warning"] is False
    # Monte Carlo error of elpd_loo and p_loo from 4000 posterior draws: sd
    # 0.022 over 40 seeds (max 0.066); 0.1 is 4.5 sd. p_loo ~ 1 parameter.
    assert result["elpd_loo"] == pytest.approx(exact_i.sum(), abs=0.1)
    assert result["p_loo"] == pytest.approx((lppd_i - exact_i).sum(), abs=0.1)
    # se = sqrt(n var(elpd_i)); its Monte Carlo scatter is 0.08 %.
    assert result["se"] == pytest.approx(np.sqrt(n * exact_i.var()), rel=0.005)
    # Direct importance sampling on the same draws: PSIS only smooths the
    # largest weights; with k < 0.1 it moves the total by 0.0015 +- 0.0003.
    flat = ll.reshape(-1, n)
    direct = -(logsumexp(-flat, axis=0) - np.log(flat.shape[0]))
    assert result["elpd_loo"] == pytest.approx(direct.sum(), abs=0.01)


def test_loo_pools_records_and_selects_one():
    idata, _ = normal_mean_idata()
    pooled = bpp.loo(idata)
    a, b = bpp.loo(idata, var_name="a"), bpp.loo(idata, var_name="b")
    assert (a["n_data_points"], b["n_data_points"]) == (20, 30)
    # PSIS works point by point with one r_eff: the elpds add up exactly.
    assert a["elpd_loo"] + b["elpd_loo"] == pytest.approx(pooled["elpd_loo"], abs=1e-9)
    assert a["p_loo"] + b["p_loo"] == pytest.approx(pooled["p_loo"], abs=1e-9)
    with pytest.raises(ValueError, match="var_name"):
        bpp.loo(idata, var_name="c")


def test_loo_counts_high_pareto_k():
    idata, ll = normal_mean_idata()
    ll = ll.copy()
    # One observation whose likelihood varies wildly between draws: heavy-tailed
    # importance ratios exp(-ll), k >> 0.7.
    ll[:, :, 0] = -30 * np.random.default_rng(8).standard_normal(ll.shape[:2]) ** 2
    bad = bpp.to_inference_data(idata.posterior["mu"].values.T[:, :, None],
                                np.zeros((500, 8)), names=["mu"], burn=0, thin=1,
                                log_likelihood={"a": ll})
    with pytest.warns(UserWarning, match="Pareto"):
        result = bpp.loo(bad)
    assert result["n_high_pareto_k"] == 1 and result["warning"] is True
    assert result["max_pareto_k"] > 0.7


def test_loo_needs_a_finite_log_likelihood():
    idata, _ = normal_mean_idata()
    with pytest.raises(ValueError, match="log_likelihood"):
        bpp.loo(iid_idata())
    ll = idata.log_likelihood["a"].values.copy()
    ll[0, 0, 0] = -np.inf
    bad = bpp.to_inference_data(idata.posterior["mu"].values.T[:, :, None],
                                np.zeros((500, 8)), names=["mu"], burn=0, thin=1,
                                log_likelihood={"a": ll})
    with pytest.raises(ValueError, match="non-finite"):
        bpp.loo(bad)


# -- bad input ------------------------------------------------------------------------------

def _bad(**changes):
    chain, log_prob, acceptance = iid_chain()
    kwargs = dict(chain=chain, log_prob=log_prob, names=NAMES, burn=BURN, thin=THIN,
                  acceptance_fraction=acceptance, log_scale=LOG_SCALE)
    kwargs.update(changes)
    return kwargs


@pytest.mark.parametrize("changes, field", [
    (dict(names=NAMES[:2]), "names"),
    (dict(names=["B1", "B1", "c"]), "names"),
    (dict(names=["B1", "N12", "a/b"]), "names"),
    (dict(log_prob=np.zeros((N_STEPS, N_WALKERS + 1))), "log_prob"),
    (dict(log_prob=np.zeros(N_STEPS)), "log_prob"),
    (dict(burn=N_STEPS), "burn"),
    (dict(burn=-1), "burn"),
    (dict(burn=1.5), "burn"),
    (dict(thin=0), "thin"),
    (dict(chain=np.zeros((N_STEPS, N_WALKERS))), "chain"),
    (dict(acceptance_fraction=np.zeros(3)), "acceptance_fraction"),
    (dict(log_scale=[True, False]), "log_scale"),
    (dict(log_likelihood={"r": np.zeros((N_WALKERS, N_STEPS, 5))}), "log_likelihood"),
    (dict(log_likelihood={"r": np.zeros((N_WALKERS, N_DRAWS, 5))},
          observed={"r": np.zeros((4, 2))}), "observed"),
    (dict(log_likelihood={"r": np.zeros((N_WALKERS, N_DRAWS, 5))},
          observed={"s": np.zeros((5, 2))}), "observed"),
    (dict(observed={"r": np.zeros((5, 2))}, observed_times={"r": np.zeros(4)}),
     "observed_times"),
    (dict(observed_times=np.zeros(5)), "observed_times"),
])
def test_bad_input_raises_value_error_naming_the_field(changes, field):
    kwargs = _bad(**changes)
    chain, log_prob = kwargs.pop("chain"), kwargs.pop("log_prob")
    with pytest.raises(ValueError, match=field):
        bpp.to_inference_data(chain, log_prob, **kwargs)


# -- R-hat across independent ensembles -----------------------------------------------------

def ensembles(seed=9, n=3, n_draws=400, n_walkers=16, n_dim=2):
    rng = np.random.default_rng(seed)
    return [rng.standard_normal((n_draws, n_walkers, n_dim)) for _ in range(n)]


def test_rhat_independent_is_near_one_for_agreeing_ensembles():
    # 6 half-ensembles of 3200 draws: E[nR - 1] ~ 1/(2 * 3200), far below 0.01.
    r = rhat_independent(ensembles(), names=["a", "b"])
    assert set(r) == {"a", "b"} and all(1.0 <= v < 1.01 for v in r.values())
    json.dumps(r, allow_nan=False)


def test_rhat_independent_flags_a_shifted_ensemble_that_its_walkers_miss():
    ens = ensembles()
    ens[2][..., 0] += 2.0  # third run sits 2 sd away, its walkers agreeing
    r = rhat_independent(ens)
    assert r.shape == (2,)
    # Superchain means 0,0,0,0,~1.5,~1.5 in normal scores: nR ~ 1.4.
    assert r[0] > 1.2 and r[1] < 1.01
    assert rhat_independent(ens, method="split")[0] > 1.2
    # Walker R-hat inside the shifted run alone sees nothing.
    alone = bpp.to_inference_data(ens[2], np.zeros(ens[2].shape[:2]), names=["a", "b"],
                                  burn=0, thin=1)
    assert bpp.summary(alone)["a"]["r_hat"] < 1.01


def test_rhat_independent_splits_runs_to_catch_a_common_drift():
    # Every run drifts the same way: the runs agree, only the split sees it.
    drift = np.linspace(-1.5, 1.5, 400)[:, None]
    ens = [e + np.stack([drift, 0 * drift], axis=-1) for e in ensembles()]
    r = rhat_independent(ens)
    assert r[0] > 1.1 and r[1] < 1.01


def test_rhat_independent_accepts_short_stationary_runs_that_walker_rhat_rejects():
    # Many short, strongly autocorrelated (AR(1), rho = 0.95, tau = 39 steps)
    # but stationary walkers: each walker's 20-draw half-mean wanders (variance
    # ~0.8 against a total of 1), so walker R-hat is ~1.85, yet the mean of 64
    # walkers is steady: nR - 1 ~ 0.8 / 64 / 2 = 0.006 (0.004..0.010 seen).
    rng = np.random.default_rng(11)
    rho, x = 0.95, np.empty((4, 40, 64, 1))
    x[:, 0] = rng.standard_normal((4, 64, 1))
    for t in range(1, 40):
        x[:, t] = rho * x[:, t - 1] + np.sqrt(1 - rho ** 2) * rng.standard_normal((4, 64, 1))
    assert rhat_independent(list(x))[0] < 1.03
    pooled = np.concatenate(list(x), axis=1)
    idata = bpp.to_inference_data(pooled, np.zeros(pooled.shape[:2]), names=["a"], burn=0,
                                  thin=1)
    assert bpp.summary(idata)["a"]["r_hat"] > 1.5


def test_rhat_independent_reduces_to_arviz_rank_rhat_with_one_walker_per_run():
    # With one walker per run the nested R-hat drops ArviZ's (n - 1)/n factor
    # on W: nR^2 = R^2 + 1/n_half, exactly (same ranks, same split).
    rng = np.random.default_rng(10)
    x = rng.standard_normal((300, 4, 2))
    x[:, 1, 0] += 0.3
    nested = rhat_independent([x[:, [k], :] for k in range(4)])
    idata = bpp.to_inference_data(x, np.zeros((300, 4)), names=["a", "b"], burn=0, thin=1)
    s = bpp.summary(idata)
    for j, name in enumerate(["a", "b"]):
        assert nested[j] ** 2 == pytest.approx(s[name]["r_hat"] ** 2 + 1 / 150, abs=1e-12)


@pytest.mark.parametrize("chains, kwargs, message", [
    (ensembles(n=1), {}, "at least two"),
    ([np.zeros((10, 4, 2)), np.zeros((10, 5, 2))], {}, "shape"),
    ([np.zeros((10, 4)), np.zeros((10, 4))], {}, "shape"),
    ([np.zeros((3, 4, 2)), np.zeros((3, 4, 2))], {}, "4 draws"),
    ([np.full((10, 4, 2), np.nan), np.zeros((10, 4, 2))], {}, "non-finite"),
    (ensembles(), {"names": ["a"]}, "names"),
    (ensembles(), {"method": "folded"}, "method"),
])
def test_rhat_independent_rejects_bad_input(chains, kwargs, message):
    with pytest.raises(ValueError, match=message):
        rhat_independent(chains, **kwargs)
