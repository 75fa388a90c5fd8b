"""The pipeline end to end: optimum -> Laplace -> emcee -> InferenceData."""

import warnings

import numpy as np
import pytest

import bayespend as bp
from reference import reference_drive
from bayespend.inference.fit import fit
from bayespend.inference.experiment import Experiment
from bayespend.inference.likelihood import LogPosterior
from bayespend.sampling.posterior import loo, summary
from bayespend.sampling.sample import ShortChainWarning
from bayespend.sampling.workflow import inference_data, sample_from_fit

DRIVE = reference_drive(0.4)
NOISE = np.deg2rad(0.2)


def run(seed, duration=20.0, n_steps=300):
    times = np.arange(int(duration / 0.01) + 1) * 0.01
    record = bp.synthetic_record(bp.PAPER_PARAMS, DRIVE, times, noise_sd=NOISE, seed=seed)
    lp = LogPosterior(Experiment(record, DRIVE))
    result = fit(lp, bp.PAPER_PARAMS * 1.1, final_nelder_mead=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ShortChainWarning)
        samples = sample_from_fit(lp, result, seed=seed, n_steps=n_steps, progress=False)
    return lp, result, samples


def interval_covers(samples, truth_log, level=0.9):
    """Whether the central interval of each of the first len(truth_log) parameters covers it."""
    flat = samples.flat_samples()[:, :len(truth_log)]
    lo, hi = np.quantile(flat, [(1 - level) / 2, (1 + level) / 2], axis=0)
    return (lo <= truth_log) & (truth_log <= hi)


@pytest.fixture(scope="module")
def seeded_run():
    return run(seed=12)


def test_walkers_start_from_the_laplace_approximation(seeded_run):
    lp, result, samples = seeded_run
    start_sd = samples.chain[0].std(axis=0)
    laplace_sd = np.sqrt(np.diag(result.covariance))
    # 52 walkers: the sample sd of each coordinate is within ~25 % (3 standard
    # errors of an sd from 52 draws is 29 %) of the Laplace sd -- not a tiny ball.
    np.testing.assert_allclose(start_sd, laplace_sd, rtol=0.3)


def test_ninety_percent_intervals_cover_the_truth(seeded_run):
    lp, result, samples = seeded_run
    truth = np.log(bp.PAPER_PARAMS)
    covered = interval_covers(samples, truth)
    # Twelve 90 % intervals all cover with probability 0.9^12 = 0.28 only: a
    # test of that held by luck, on one seed and one processor's rounding.
    # Misses are about Binomial(12, 0.1): 5 or more has probability 0.4 %
    # (more where parameters are correlated, less where intervals are
    # conservative).  The rate itself is measured over repeated datasets
    # (test_coverage_over_repeated_datasets, slow).
    misses = int(np.count_nonzero(~covered))
    assert misses <= 4, dict(zip(bp.PARAM_NAMES, covered))
    # The posterior sd agrees with the Laplace sd (the posterior is close to
    # Gaussian at this noise): within 25 %, the Monte-Carlo error of an sd
    # from about 1000 effective draws being 2 %.
    posterior_sd = samples.flat_samples().std(axis=0)
    np.testing.assert_allclose(posterior_sd, np.sqrt(np.diag(result.covariance)), rtol=0.25)


def test_inference_data_and_loo(seeded_run):
    lp, _, samples = seeded_run
    idata = inference_data(lp, samples, loglik_draws=100)
    table = summary(idata, tau=samples.tau)
    assert list(table) == lp.names
    assert table["M1"]["mean"] == pytest.approx(bp.PAPER_PARAMS[6], rel=1e-3)
    ll = idata.log_likelihood["record"]
    assert ll.shape[0] == samples.n_walkers and ll.shape[2] == 2001
    assert ll.shape[1] * ll.shape[0] <= 2 * 100
    result = loo(idata)
    # elpd is close to the log-likelihood at the optimum minus the number of
    # parameters (p_loo ~ 13 for a well-determined 13-parameter model).
    best = lp.log_likelihood_pointwise(samples.chain[-1][:1])["record"].sum()
    assert result["p_loo"] == pytest.approx(13, abs=6)
    assert result["elpd_loo"] == pytest.approx(best - 13, abs=15)


@pytest.mark.slow
def test_coverage_over_repeated_datasets():
    # 20 datasets x 12 parameters: a calibrated 90 % interval covers 216 of
    # 240 on average; for independent hits the sd would be 4.6, and the
    # parameters of one run are correlated, so allow 190..236 (too narrow
    # intervals fail below, too wide ones above).
    hits = 0
    for seed in range(20):
        _, _, samples = run(seed=100 + seed, duration=10.0, n_steps=250)
        hits += int(interval_covers(samples, np.log(bp.PAPER_PARAMS)).sum())
    assert 190 <= hits <= 236, hits


def test_real_process_pool_gives_the_vectorised_chain():
    import multiprocessing

    from bayespend.sampling.sample import sample

    times = np.arange(201) * 0.01
    record = bp.synthetic_record(bp.PAPER_PARAMS, DRIVE, times, noise_sd=NOISE, seed=9)
    lp = LogPosterior(Experiment(record, DRIVE))
    rng = np.random.default_rng(0)
    center = lp.to_theta({**bp.params_to_dict(bp.PAPER_PARAMS), "sigma": NOISE})
    initial = center + 1e-3 * rng.standard_normal((28, lp.n_dim))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ShortChainWarning)
        serial = sample(lp, initial, n_steps=4, seed=5, progress=False)
        with multiprocessing.get_context("spawn").Pool(2) as pool:
            pooled = sample(lp, initial, n_steps=4, seed=5, pool=pool, progress=False)
    # The same proposals and the same log densities: the same chain, to the
    # last bit of the simulation.
    np.testing.assert_allclose(pooled.chain, serial.chain, rtol=0, atol=1e-12)
    assert np.all(np.isfinite(pooled.log_prob))


def _stranded(result, lp, sds=30):
    """``result`` moved ``sds`` Laplace sds along M1, its covariance kept: a fit off the mode."""
    import dataclasses

    k = lp.names.index("M1")
    theta = result.theta.copy()
    theta[k] += sds * np.sqrt(result.covariance[k, k])
    return dataclasses.replace(result, theta=theta)


#: Cases of the family of stranded starts: seeds of which parameter is moved, which way and how far.
STRANDED_SEEDS = range(8)


@pytest.mark.slow
def test_chains_stranded_anywhere_restart_and_sample_the_posterior(seeded_run):
    # Issue 22, "test families, not cases": the one stranded start above moved
    # M1 30 sds up.  Here each seed moves one parameter (any of the 13), up
    # or down, 15 to 60 Laplace sds: a wrong basin anywhere.  Every chain
    # must notice its climb, restart once from a refit and then sample the
    # posterior the right fit's chain samples (means within half a sd: 300
    # steps of 52 walkers hold an ESS of a few hundred, a few tenths of a sd
    # of error; the start was 15 or more sds away).  Measured: 8 of 8.
    import dataclasses

    lp, result, samples = seeded_run
    sd = np.sqrt(np.diag(result.covariance))
    right = samples.flat_samples().mean(axis=0)
    failures = []
    for seed in STRANDED_SEEDS:
        rng = np.random.default_rng([22, seed])
        k = int(rng.integers(len(lp.names)))
        theta = result.theta.copy()
        theta[k] += rng.choice([-1, 1]) * rng.uniform(15, 60) * sd[k]
        if not np.isfinite(lp.log_prior(theta[None, :])[0]):
            theta[k] = result.theta[k] - (theta[k] - result.theta[k])  # the other way: in the prior
        stranded = dataclasses.replace(result, theta=theta)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ShortChainWarning)
            restarted = sample_from_fit(lp, stranded, seed=seed, n_steps=300, progress=False)
        error = np.abs(restarted.flat_samples().mean(axis=0) - right) / sd
        if len(restarted.restarts) != 1 or restarted.rose_above is not None or error.max() > 0.5:
            failures.append((seed, lp.names[k], len(restarted.restarts), float(error.max())))
    assert failures == []


def test_a_chain_from_a_point_that_is_not_the_mode_says_it_is_no_posterior(seeded_run):
    # Issue 22: walkers started away from the mode climbed for thousands of
    # steps and nothing said so.  A fit result moved 30 Laplace sds along M1
    # stands for a fit stranded off the mode: without a restart allowed, the
    # chain runs its steps and says that it is no posterior.
    from bayespend.sampling.workflow import CLIMB_MARGIN, climb_above_fit

    lp, result, samples = seeded_run
    # The right fit: its own chain never rises past it.
    assert climb_above_fit(lp, result, samples) is None
    assert samples.rose_above is None and not samples.restarts
    stranded = _stranded(result, lp)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ShortChainWarning)
        climbed = sample_from_fit(lp, stranded, seed=3, n_steps=20, restarts=0, progress=False)
    assert not climbed.converged and climbed.n_steps == 20
    assert climbed.stop_reason.startswith("not a posterior: the walkers climbed")
    rise = np.max(climbed.log_prob) - lp(stranded.theta[None, :])[0]
    assert rise > 20 * CLIMB_MARGIN


def test_a_chain_started_in_a_wrong_basin_restarts_from_a_refit_and_samples_the_posterior(
        seeded_run, tmp_path):
    # Issue 22 item 5: the walkers' climb stops the chain; the refit from the
    # best draw is the fit at the mode, and the new chain (written over the
    # abandoned one, with the refit as the run's fit.json) is the posterior.
    import json

    from bayespend.app.rundir import RunFolder

    lp, result, samples = seeded_run
    folder = RunFolder(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ShortChainWarning)
        restarted, table = folder.sample(lp, _stranded(result, lp), seed=3, n_steps=300,
                                         progress=False)
    assert len(restarted.restarts) == 1
    refit = folder.load_fit()
    sd = np.sqrt(np.diag(result.covariance))
    # The refit is the right fit's optimum (both end with LM, to a small
    # fraction of a posterior sd), and F no higher than its.
    np.testing.assert_array_less(np.abs(refit.theta - result.theta), 0.05 * sd)
    assert refit.F <= result.F * (1 + 1e-6)
    assert restarted.rose_above is None
    assert restarted.stop_reason.startswith("a new chain from a refit (1 chain(s) abandoned")
    assert restarted.chain.shape[0] == 300  # the abandoned steps are no part of it
    # The kept chain samples the posterior the right fit's chain samples: 300
    # steps of 52 walkers hold an ESS of a few hundred per parameter, so
    # their means agree within a few tenths of a sd (the wrong basin was 30 sd away).
    mean, right = restarted.flat_samples().mean(axis=0), samples.flat_samples().mean(axis=0)
    np.testing.assert_array_less(np.abs(mean - right), 0.5 * sd)
    stored = json.loads(folder.sample_file.read_text())
    assert len(stored["restarts"]) == 1 and stored["restarts"][0]["rise"] > 5
    folder.run_file.write_text("{}")  # the CLI writes it; load_sample asks only that it exists
    assert folder.load_sample().restarts == stored["restarts"]
