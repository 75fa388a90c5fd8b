"""The noise model: parameters, AR(1) whitening, the density, bad input."""

import numpy as np
import pytest
from scipy.stats import multivariate_normal, norm

import bayespend as bp
from bayespend.inference.noise import AR1_PRIOR, SIGMA_PRIOR, NoiseModel


def irregular_times(n, seed):
    return np.cumsum(np.random.default_rng(seed).uniform(0.005, 0.015, n))


def ar1_noise(times, a, sigma, rng, channels=1):
    """An Ornstein-Uhlenbeck sample built from its innovations: (noise, innovations / sigma)."""
    dt = np.diff(times)
    rho = a ** (dt / np.median(dt))
    nu = rng.standard_normal((times.size, channels))
    x = np.empty_like(nu)
    x[0] = sigma * nu[0]
    for k in range(1, times.size):
        x[k] = rho[k - 1] * x[k - 1] + np.sqrt(1 - rho[k - 1] ** 2) * sigma * nu[k]
    return x, nu


def lag_one_correlation(x):
    x = x - x.mean()
    return float(x[1:] @ x[:-1] / (x @ x))


def test_parameters_priors_and_defaults():
    shared = NoiseModel("shared", n_links=3, ar1=True)
    assert shared.names == ["sigma", "ar1"]
    assert shared.priors == {"sigma": SIGMA_PRIOR, "ar1": AR1_PRIOR}
    assert shared.defaults == {"sigma": 0.01, "ar1": 0.5}
    assert SIGMA_PRIOR == bp.model.priors.LogUniform(1e-5, 1.0)
    assert AR1_PRIOR == bp.model.priors.Uniform(0.0, 0.999)
    assert NoiseModel("per_channel", n_links=2).names == ["sigma1", "sigma2"]
    known = NoiseModel("known", n_links=3, sd=0.002)
    assert known.names == [] and known.priors == {} and not known.ar1
    np.testing.assert_array_equal(known.known_sd, [0.002] * 3)


def test_sigma_and_ar1_of_each_kind():
    values = {"sigma": np.array([0.1, 0.2]), "sigma1": np.array([0.1, 0.2]),
              "sigma2": np.array([0.3, 0.4]), "ar1": np.array([0.5, 0.6])}
    sigma, ar1 = NoiseModel("shared", n_links=2, ar1=True).sigma_and_ar1(values, 2)
    np.testing.assert_array_equal(sigma, [[0.1, 0.1], [0.2, 0.2]])
    np.testing.assert_array_equal(ar1, [0.5, 0.6])
    sigma, ar1 = NoiseModel("per_channel", n_links=2).sigma_and_ar1(values, 2)
    np.testing.assert_array_equal(sigma, [[0.1, 0.3], [0.2, 0.4]])
    assert ar1 is None
    sigma, _ = NoiseModel("known", n_links=2, sd=[0.01, 0.02]).sigma_and_ar1({}, 3)
    np.testing.assert_array_equal(sigma, [[0.01, 0.02]] * 3)


def test_whitening_inverts_the_ar1_recursion_exactly():
    # Built from known innovations on an irregular grid, the noise whitens
    # back to exactly those innovations (scaled by sigma).
    times = irregular_times(400, seed=1)
    x, nu = ar1_noise(times, 0.9, 0.3, np.random.default_rng(2), channels=2)
    z, log_scale = NoiseModel(n_links=2, ar1=True).whiten(x[None], times, np.array([0.9]))
    np.testing.assert_allclose(z[0], 0.3 * nu, rtol=1e-9, atol=1e-12)
    dt = np.diff(times)
    expected = np.concatenate([[0.0], 0.5 * np.log(1 - 0.9 ** (2 * dt / np.median(dt)))])
    np.testing.assert_allclose(log_scale[0], expected, rtol=1e-12)


def test_ar1_sample_with_known_rho_gives_white_innovations():
    times = irregular_times(20000, seed=3)
    x, _ = ar1_noise(times, 0.95, 0.02, np.random.default_rng(4))
    model = NoiseModel(n_links=1, ar1=True)
    z, _ = model.whiten(x[None], times, np.array([0.95]))
    # sd of a lag-one correlation of white noise: 1 / sqrt(n) = 0.007.
    assert lag_one_correlation(x[:, 0]) > 0.9
    assert abs(lag_one_correlation(z[0, :, 0])) < 0.03
    assert np.std(z[0]) == pytest.approx(0.02, rel=0.03)
    # Whitened with the wrong correlation, the innovations stay correlated.
    wrong, _ = model.whiten(x[None], times, np.array([0.5]))
    assert lag_one_correlation(wrong[0, :, 0]) > 0.5


def test_whitened_residuals_give_the_pointwise_log_likelihood():
    times = irregular_times(60, seed=5)
    rng = np.random.default_rng(6)
    residual = 0.01 * rng.standard_normal((2, times.size, 3))
    sigma = np.array([[0.01, 0.02, 0.015], [0.012, 0.011, 0.03]])
    ar1 = np.array([0.7, 0.3])
    model = NoiseModel("per_channel", n_links=3, ar1=True)
    pointwise = model.log_likelihood_pointwise(residual, times, sigma, ar1)
    assert pointwise.shape == (2, times.size)
    z, log_scale = model.whiten(residual, times, ar1)
    whitened = norm.logpdf(z, scale=sigma[:, None, :]).sum(axis=(1, 2)) - 3 * log_scale.sum(axis=1)
    np.testing.assert_allclose(pointwise.sum(axis=1), whitened, rtol=1e-12)
    # Both are the Gaussian-process density of the Ornstein-Uhlenbeck noise.
    dt = np.median(np.diff(times))
    for k in range(2):
        total = 0.0
        for i in range(3):
            cov = sigma[k, i] ** 2 * ar1[k] ** (np.abs(times[:, None] - times[None, :]) / dt)
            total += multivariate_normal(np.zeros(times.size), cov).logpdf(residual[k, :, i])
        assert pointwise[k].sum() == pytest.approx(total, rel=1e-10)


def test_white_noise_is_left_as_is_and_its_density_is_independent_gaussians():
    times = np.arange(50) * 0.01
    residual = np.random.default_rng(7).standard_normal((1, 50, 2))
    model = NoiseModel(n_links=2)
    z, log_scale = model.whiten(residual, times, None)
    np.testing.assert_array_equal(z, residual)
    assert not log_scale.any()
    sigma = np.array([[0.5, 2.0]])
    np.testing.assert_allclose(model.log_likelihood_pointwise(residual, times, sigma, None),
                               norm.logpdf(residual, scale=sigma[:, None, :]).sum(axis=-1),
                               rtol=1e-12)


def test_whitening_acts_alike_on_every_trailing_column():
    # laplace.py whitens simulator sensitivities (n_samples, n_links, d): linear, column by column.
    times = irregular_times(30, seed=8)
    J = np.random.default_rng(9).standard_normal((1, 30, 3, 4))
    z, _ = NoiseModel.whiten(J, times, np.array([0.8]))
    for j in range(4):
        column, _ = NoiseModel.whiten(J[..., j], times, np.array([0.8]))
        np.testing.assert_allclose(z[..., j], column, rtol=1e-14)


@pytest.mark.parametrize("sd", [np.nan, -0.01, 0.0, np.inf, [0.01, np.nan, 0.01]])
def test_a_known_sd_must_be_finite_and_positive(sd):
    with pytest.raises(ValueError, match="noise_sd must be finite and positive"):
        NoiseModel("known", n_links=3, sd=sd)


@pytest.mark.parametrize("kwargs, match", [
    ({"kind": "known"}, "noise='known' needs noise_sd"),
    ({"kind": "known", "sd": [0.01, 0.02]}, "noise_sd must be one number or 3 numbers"),
    ({"kind": "shared", "sd": 0.01}, "noise_sd is the sd of noise='known'"),
    ({"kind": "white"}, "noise must be 'shared', 'per_channel' or 'known'"),
])
def test_bad_noise_options_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        NoiseModel(n_links=3, **kwargs)


def test_the_log_posterior_refuses_a_nan_noise_sd_and_exposes_its_noise_model():
    record = bp.synthetic_record(bp.PAPER_PARAMS, None, np.arange(51) * 0.01,
                                 y0=[0.3, 0.0, 0.0, 0.0, 0.0, 0.0], noise_sd=0.003, seed=1)
    experiment = bp.Experiment(record)
    with pytest.raises(ValueError, match="noise_sd"):
        bp.LogPosterior(experiment, noise="known", noise_sd=np.nan)
    lp = bp.LogPosterior(experiment, noise="per_channel", ar1=True)
    assert isinstance(lp.noise_model, NoiseModel)
    assert lp.noise_names == lp.noise_model.names == ["sigma1", "sigma2", "sigma3", "ar1"]
    assert (lp.noise, lp.ar1) == ("per_channel", True)
    assert all(lp.priors[name] == lp.noise_model.priors[name] for name in lp.noise_names)


@pytest.mark.parametrize("ar1", [None, np.array([0.0, 0.6, 0.95])])
def test_noise_drawn_from_the_model_is_what_whiten_takes_back_to_innovations(ar1):
    # draw colours innovations of sd sigma; whiten is its inverse, exactly.
    times = np.cumsum(np.r_[0.0, np.random.default_rng(1).uniform(0.005, 0.015, 499)])
    sigma = np.array([[0.01, 0.02], [0.03, 0.01], [0.002, 0.004]])
    noise = NoiseModel.draw(np.random.default_rng(7), times, sigma, ar1)
    innovations = np.random.default_rng(7).standard_normal((3, 500, 2)) * sigma[:, None, :]
    z, _ = NoiseModel.whiten(noise, times, ar1)
    np.testing.assert_allclose(z, innovations, rtol=1e-10, atol=1e-15)
    # The marginal sd is sigma whatever the correlation: 500 samples give it
    # within 4 standard errors (of 1/sqrt(2 n_eff)) for the white draw.
    if ar1 is None:
        assert np.all(np.abs(noise.std(axis=1) / sigma - 1) < 4 / np.sqrt(2 * 500))
