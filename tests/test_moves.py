"""The Laplace independence move: a valid Metropolis-Hastings move."""

import numpy as np
import pytest
from scipy.stats import multivariate_t

from bayespend.sampling.moves import LaplaceMove
from bayespend.sampling.sample import sample


class Gaussian:
    """A correlated 3-D Gaussian target (vectorised, picklable)."""

    names = ["a", "b", "c"]
    n_dim = 3
    mean = np.array([1.0, -2.0, 0.5])
    cov = np.array([[1.0, 0.6, 0.1], [0.6, 2.0, -0.3], [0.1, -0.3, 0.5]])

    def __call__(self, thetas):
        d = np.atleast_2d(thetas) - self.mean
        return -0.5 * np.einsum("ki,ij,kj->k", d, np.linalg.inv(self.cov), d)

    def single(self, theta):
        return float(self(theta)[0])


def test_log_density_is_the_multivariate_t():
    move = LaplaceMove(Gaussian.mean, Gaussian.cov, df=5.0)
    points = np.random.default_rng(0).normal(size=(6, 3))
    exact = multivariate_t(Gaussian.mean, Gaussian.cov, df=5.0).logpdf(points)
    diff = move.log_density(points) - exact
    np.testing.assert_allclose(diff, diff[0], atol=1e-12)  # equal up to the normalising constant


def test_recovers_the_target_from_a_wrong_approximation():
    # The proposal is off by half an sd in the mean and twice too wide; with
    # the Hastings factor the chain still has the target's moments.  32
    # walkers x 3000 steps at tau ~ 3: ESS ~ 30 000, so the mean is known to
    # 0.006 sd; bounds of 5 standard errors.
    target = Gaussian()
    move = LaplaceMove(target.mean + 0.5 * np.sqrt(np.diag(target.cov)), 2.0 * target.cov)
    rng = np.random.default_rng(1)
    initial = rng.multivariate_normal(target.mean, target.cov, size=32)
    run = sample(target, initial, n_steps=3000, moves=[(move, 1.0)], seed=3, progress=False)
    draws = run.chain[100:].reshape(-1, 3)
    sd = np.sqrt(np.diag(target.cov))
    np.testing.assert_allclose((draws.mean(axis=0) - target.mean) / sd, 0.0, atol=0.03)
    # sd to 5 standard errors of 0.4 %; correlations to 0.02.
    np.testing.assert_allclose(draws.std(axis=0), sd, rtol=0.02)
    np.testing.assert_allclose(np.corrcoef(draws, rowvar=False),
                               target.cov / np.outer(sd, sd), atol=0.02)
    assert 0.3 < run.acceptance_fraction.mean() < 0.9
    assert np.nanmax(run.tau) < 5


def test_bad_input():
    with pytest.raises(ValueError, match="cov must have shape"):
        LaplaceMove(np.zeros(3), np.eye(2))
    with pytest.raises(ValueError, match="df must be positive"):
        LaplaceMove(np.zeros(2), np.eye(2), df=0.0)
