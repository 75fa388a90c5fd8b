"""Priors: densities in the sampling space, round trips, bad input."""

import numpy as np
import pytest
from scipy.integrate import quad

from bayespend.model.priors import LogNormal, LogUniform, Normal, Uniform, prior_from_dict

PRIORS = [Uniform(-1.0, 3.0), LogUniform(0.01, 10.0), Normal(0.5, 0.2), LogNormal(2.0, 0.3)]


@pytest.mark.parametrize("prior", PRIORS, ids=lambda p: type(p).__name__)
def test_density_of_the_sampled_value_integrates_to_one(prior):
    if isinstance(prior, (Uniform, LogUniform)):
        lo, hi = prior.to_sampled(prior.low), prior.to_sampled(prior.high)
    else:
        lo, hi = -50.0, 50.0  # sampled value: x, or log x
    total, _ = quad(lambda z: np.exp(prior.log_density(z)), lo, hi, limit=200)
    assert total == pytest.approx(1.0, abs=1e-8)


@pytest.mark.parametrize("prior", PRIORS, ids=lambda p: type(p).__name__)
def test_round_trip_and_transform(prior):
    assert prior_from_dict(prior.to_dict()) == prior
    x = np.array([0.3, 1.7])
    np.testing.assert_allclose(prior.to_natural(prior.to_sampled(x)), x, rtol=1e-15)
    assert prior.log_scale == isinstance(prior, (LogUniform, LogNormal))


def test_support():
    assert LogUniform(0.01, 10.0).contains(5.0) and not LogUniform(0.01, 10.0).contains(20.0)
    assert not LogUniform(0.01, 10.0).contains(-1.0)
    assert Uniform(-1.0, 3.0).log_density(3.5) == -np.inf
    assert LogUniform(0.01, 10.0).log_density(np.log(0.1)) == pytest.approx(-np.log(np.log(1000.0)))


@pytest.mark.parametrize("spec, match", [
    ({"type": "cauchy"}, "unknown prior type 'cauchy'"),
    ({"type": "normal", "mu": 1}, "bad parameters for prior 'normal'"),
    ({"type": "loguniform", "low": -1.0, "high": 1.0}, "0 < low < high"),
    ({"type": "normal", "mean": 0.0, "sd": 0.0}, "sd > 0"),
])
def test_bad_specs(spec, match):
    with pytest.raises(ValueError, match=match):
        prior_from_dict(spec)


def _sampled_integral(prior, f):
    """``E[f(z)]`` under the prior's density of the sampled value, by quadrature."""
    lo, hi = np.clip(prior.sampled_bounds(), -50.0, 50.0)  # as above: far into the tails
    total, _ = quad(lambda z: f(z) * np.exp(prior.log_density(z)), lo, hi, limit=200)
    return total


@pytest.mark.parametrize("prior, natural, sampled", [
    (Uniform(-1.0, 3.0), (-1.0, 3.0), (-1.0, 3.0)),
    (LogUniform(0.01, 10.0), (0.01, 10.0), (np.log(0.01), np.log(10.0))),
    (Normal(0.5, 0.2), (-np.inf, np.inf), (-np.inf, np.inf)),
    (LogNormal(2.0, 0.3), (0.0, np.inf), (-np.inf, np.inf)),
], ids=["Uniform", "LogUniform", "Normal", "LogNormal"])
def test_bounds_in_the_natural_and_the_sampled_space(prior, natural, sampled):
    assert prior.bounds() == natural
    assert prior.sampled_bounds() == pytest.approx(sampled, rel=1e-15)
    lo, hi = prior.bounds()
    assert lo < prior.mean < hi and prior.contains(prior.mean)


@pytest.mark.parametrize("prior", PRIORS, ids=lambda p: type(p).__name__)
def test_moments_are_those_of_the_density(prior):
    mean = _sampled_integral(prior, prior.to_natural)
    assert prior.mean == pytest.approx(mean, rel=1e-8)
    assert prior.variance() == pytest.approx(
        _sampled_integral(prior, lambda z: (prior.to_natural(z) - mean) ** 2), rel=1e-7)
    z_mean = _sampled_integral(prior, lambda z: z)
    assert prior.sampled_variance() == pytest.approx(
        _sampled_integral(prior, lambda z: (z - z_mean) ** 2), rel=1e-7)


@pytest.mark.parametrize("prior", PRIORS, ids=lambda p: type(p).__name__)
def test_cdf_is_the_integral_of_the_density(prior):
    lo = max(prior.sampled_bounds()[0], -50.0)
    for z in np.linspace(*np.clip(prior.sampled_bounds(), -3.0, 3.0), 7):
        mass, _ = quad(lambda u: np.exp(prior.log_density(u)), lo, z, limit=200)
        assert prior.cdf(prior.to_natural(z)) == pytest.approx(mass, abs=1e-9)
    low, high = prior.bounds()
    assert prior.cdf(low - 1.0) == 0.0 and prior.cdf(high if np.isfinite(high) else 1e300) == 1.0


@pytest.mark.parametrize("prior", PRIORS, ids=lambda p: type(p).__name__)
def test_samples_follow_the_prior(prior):
    x = prior.sample(200_000, rng=np.random.default_rng(0))
    assert x.shape == (200_000,)
    assert all(prior.contains(v) for v in x[:1000])
    # Mean within 5 standard errors; the distribution within a Kolmogorov
    # bound (1.95 / sqrt(n) is its 0.1 % level).
    assert abs(x.mean() - prior.mean) < 5 * np.sqrt(prior.variance() / x.size)
    u = np.sort(prior.cdf(x))
    assert np.max(np.abs(u - (np.arange(x.size) + 0.5) / x.size)) < 1.95 / np.sqrt(x.size)
    np.testing.assert_array_equal(prior.sample((2, 3), rng=np.random.default_rng(5)),
                                  prior.sample((2, 3), rng=np.random.default_rng(5)))


@pytest.mark.parametrize("rng", [None, 3, np.random.RandomState(0)])
def test_sampling_needs_a_generator(rng):
    with pytest.raises(TypeError, match="numpy.random.Generator"):
        Normal(0.0, 1.0).sample(3, rng=rng)
