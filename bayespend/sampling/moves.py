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

The moves are part of a run: :func:`moves_to_dict` and :func:`moves_from_dict`
store a move schedule (each move's parameters, for :class:`LaplaceMove` its
mean and Cholesky factor bit for bit) with the chain, so that a resumed chain
continues with the moves it was started with.
"""

from __future__ import annotations

import numpy as np
from emcee.moves import MHMove

__all__ = ["LaplaceMove", "MoveStorageError", "moves_from_dict", "moves_to_dict"]


class MoveStorageError(ValueError):
    """A move schedule that cannot be stored (or a stored one that cannot be rebuilt)."""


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
        self._setup(mean, np.linalg.cholesky(0.5 * (cov + cov.T)), df)

    @classmethod
    def from_cholesky(cls, mean, cholesky, *, df=5.0):
        """The move of ``N(mean, cholesky @ cholesky.T)``, the factor taken as given.

        Rebuilds a stored move bit for bit (a covariance refactorised could
        differ in the last bits).
        """
        mean = np.asarray(mean, dtype=float)
        cholesky = np.asarray(cholesky, dtype=float)
        if cholesky.shape != (mean.size, mean.size):
            raise ValueError(f"cholesky must have shape ({mean.size}, {mean.size}), got {cholesky.shape}")
        if not df > 0:
            raise ValueError(f"df must be positive, got {df!r}")
        move = cls.__new__(cls)
        move._setup(mean, cholesky, df)
        return move

    def _setup(self, mean, cholesky, df):
        self.mean = mean
        self.cholesky = cholesky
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


#: Constructor parameters of the emcee moves that can be stored, beyond the
#: red-blue moves' common ``nsplits``, ``randomize_split``, ``live_dangerously``.
_EMCEE_PARAMETERS = {
    "StretchMove": ("a",),
    "WalkMove": ("s",),
    "DEMove": ("sigma", "gamma0"),
    "DESnookerMove": ("gammas",),
    "KDEMove": ("bw_method",),
}
_RED_BLUE = ("nsplits", "randomize_split", "live_dangerously")


def _plain(value, where):
    """``value`` if JSON stores it exactly (None, bool, int, float, str), else MoveStorageError."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, np.generic):
        return value.item()
    raise MoveStorageError(f"{where} = {value!r} cannot be stored with the chain")


def moves_to_dict(pairs) -> list:
    """A move schedule as plain JSON values.

    Parameters
    ----------
    pairs : list of (emcee.moves.Move, float)
        Moves and their weights.

    Returns
    -------
    list of dict
        One ``{"type", "weight", "params"}`` per move; a :class:`LaplaceMove`
        stores ``mean``, ``cholesky`` and ``df``.

    Raises
    ------
    MoveStorageError
        A move of another type, or a parameter JSON cannot hold (e.g. a
        callable ``bw_method``).
    """
    import emcee.moves

    out = []
    for move, weight in pairs:
        name = type(move).__name__
        if isinstance(move, LaplaceMove):
            params = {"mean": move.mean.tolist(), "cholesky": move.cholesky.tolist(), "df": move.df}
        elif name in _EMCEE_PARAMETERS and type(move) is getattr(emcee.moves, name):
            params = {p: _plain(getattr(move, p), f"{name}.{p}")
                      for p in _EMCEE_PARAMETERS[name] + _RED_BLUE}
        else:
            raise MoveStorageError(f"{name} cannot be stored with the chain: give the moves "
                                   "again when resuming")
        out.append({"type": name, "weight": float(weight), "params": params})
    return out


def moves_from_dict(items) -> list:
    """Inverse of :func:`moves_to_dict`: a list of (move, weight).

    Raises
    ------
    MoveStorageError
        An entry that does not describe a move.
    """
    import emcee.moves

    pairs = []
    try:
        for item in items:
            name, params = item["type"], dict(item["params"])
            if name == "LaplaceMove":
                move = LaplaceMove.from_cholesky(params["mean"], params["cholesky"], df=params["df"])
            elif name in _EMCEE_PARAMETERS:
                move = getattr(emcee.moves, name)(**params)
            else:
                raise MoveStorageError(f"unknown move type {name!r}")
            pairs.append((move, float(item["weight"])))
    except (KeyError, TypeError, ValueError) as exc:
        raise MoveStorageError(f"the stored moves cannot be rebuilt ({exc!r})") from None
    return pairs
