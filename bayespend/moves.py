"""An emcee move that proposes from the Laplace approximation.

The optimum and the Laplace covariance are known before sampling starts.
Where the posterior is close to that Gaussian (every forced record tried
here: posterior sd within a few % of the Laplace sd), an independence
Metropolis-Hastings proposal drawn from it is accepted most of the time and
every accepted proposal is a fresh, uncorrelated draw.  A multivariate t
proposal (heavier tails than the Gaussian) keeps the move valid and
geometrically ergodic when the posterior's tails are heavier; mixed with
differential evolution, the chain still explores what the approximation
misses.  The choice is measured in ``benchmarks/bench_sample.py``.
"""

from __future__ import annotations

import numpy as np
from emcee.moves import MHMove

__all__ = ["LaplaceMove"]


class LaplaceMove(MHMove):
    """Independence proposals from a multivariate t around the Laplace approximation.

    Parameters
    ----------
    mean : array_like, shape (n_dim,)
        The optimum, in the sampling space.
    cov : array_like, shape (n_dim, n_dim)
        The Laplace covariance there.
    df : float
        Degrees of freedom of the t proposal (5: tails heavier than any
        Gaussian posterior, still concentrated where the mass is).
    """

    def __init__(self, mean, cov, *, df=5.0):
        mean = np.asarray(mean, dtype=float)
        cov = np.asarray(cov, dtype=float)
        if cov.shape != (mean.size, mean.size):
            raise ValueError(f"cov must have shape ({mean.size}, {mean.size}), got {cov.shape}")
        if not df > 0:
            raise ValueError(f"df must be positive, got {df!r}")
        self.mean = mean
        self.cholesky = np.linalg.cholesky(0.5 * (cov + cov.T))
        self.df = float(df)
        super().__init__(self._propose, ndim=mean.size)

    def log_density(self, coords):
        """Log density of the proposal up to a constant, shape (k,)."""
        z = np.linalg.solve(self.cholesky, (np.atleast_2d(coords) - self.mean).T)
        return -0.5 * (self.df + self.mean.size) * np.log1p(np.sum(z * z, axis=0) / self.df)

    def _propose(self, coords, random):
        k, n_dim = coords.shape
        z = random.standard_normal((k, n_dim))
        scale = np.sqrt(self.df / random.chisquare(self.df, size=k))
        proposal = self.mean + (z @ self.cholesky.T) * scale[:, None]
        # Hastings factor ln q(x) - ln q(x') of an independence proposal.
        return proposal, self.log_density(coords) - self.log_density(proposal)

    def __repr__(self):
        return f"LaplaceMove(df={self.df:g}, n_dim={self.mean.size})"
