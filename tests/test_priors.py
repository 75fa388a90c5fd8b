"""Priors: densities in the sampling space, round trips, bad input."""

import numpy as np
import pytest
from scipy.integrate import quad

from bayespend.priors import LogNormal, LogUniform, Normal, Uniform, prior_from_dict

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
