"""The emcee moves: the default schedule, a move proposing from the Laplace approximation, storage.

A move schedule is a list of (move, weight) pairs.  :func:`default_moves` is
the schedule :func:`bayespend.sampling.sample.sample` uses when given none,
chosen by measurement (``benchmarks/bench_moves.py``): differential
evolution.  :func:`normalise_moves` turns what emcee accepts as moves into a
schedule and :func:`describe_moves` says it in one line; the sampler and the
chain file's resume (:mod:`bayespend.sampling.chain_file`) both need them,
so they live here with the moves rather than in either.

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

__all__ = ["LaplaceMove", "MoveStorageError", "default_moves", "describe_moves", "moves_from_dict",
           "moves_to_dict", "normalise_moves"]


# --------------------------------------------------------------------------
# The move schedule
# --------------------------------------------------------------------------


def default_moves():
    """The emcee moves :func:`bayespend.sampling.sample.sample` uses by default, chosen by measurement.

    Returns
    -------
    list of (emcee.moves.Move, float)
        ``[(DEMove(), 1.0)]``: differential evolution (ter Braak 2006,
        Nelson et al. 2013) with emcee's defaults (``gamma0 = 2.38 /
        sqrt(2 n_dim)``, ``sigma = 1e-5``); a fresh instance on every call.

    Notes
    -----
    Measured by ``benchmarks/bench_moves.py`` on a 2-core machine (emcee
    3.1.6, mean of 2 seeds, chains started from exact draws of the target,
    first 10 % dropped; tau = integrated autocorrelation time in steps, max
    and mean over parameters, range of max tau over the seeds in brackets;
    ESS = walkers * kept steps / max tau, per 1000 log-posterior evaluations
    and per second of wall time).

    12-D correlated Gaussian, covariance condition number 1e4, coordinate
    scales 1e-3..1e3, 48 walkers, 10 000 steps:

    ==============================  ======  ===============  ========  ==========  =====
    moves                           accept  max tau          mean tau  ESS/1e3 ev  ESS/s
    ==============================  ======  ===============  ========  ==========  =====
    StretchMove (emcee default)     0.383   143.4 [138-148]  133.4      7.0        1364
    DEMove                          0.256    40.6 [40-41]     38.9     24.6        4268
    DEMove 0.8 + DESnookerMove 0.2  0.206    51.5 [51-52]     48.3     19.4        1936
    StretchMove 0.5 + DEMove 0.5    0.320    61.0 [61-61]     58.1     16.4        2789
    WalkMove                        0.122    51.5 [51-52]     49.0     19.4         147
    KDEMove                         0.033    94.5 [93-96]     82.8     10.6         490
    ==============================  ======  ===============  ========  ==========  =====

    The same with 24 walkers (``--walkers 24``; KDEMove cannot run): max tau
    160.6 (stretch), 44.5 (DE), 59.1 (DE + snooker), 64.6 (stretch + DE).

    2-D banana ``x1 ~ N(0, 10**2)``, ``x2 + 0.03 (x1**2 - 100) ~ N(0, 1)``,
    32 walkers, 40 000 steps:

    ==============================  ======  ===============  ========  ==========  =====
    moves                           accept  max tau          mean tau  ESS/1e3 ev  ESS/s
    ==============================  ======  ===============  ========  ==========  =====
    StretchMove (emcee default)     0.530   212.6 [193-232]  201.5      4.7         674
    DEMove                          0.171   135.5 [115-156]  105.0      7.6         924
    DEMove 0.8 + DESnookerMove 0.2  0.143   139.5 [127-152]  109.9      7.2         610
    StretchMove 0.5 + DEMove 0.5    0.350   134.7 [124-146]  113.2      7.5        1000
    WalkMove                        0.213   157.3 [148-167]  132.0      6.4          58
    KDEMove                         0.296    35.7 [31-40]     26.4     28.4         851
    ==============================  ======  ===============  ========  ==========  =====

    The pendulum posterior (12 log-parameters, strongly correlated, close to
    Gaussian near the mode) is like the first target, and one evaluation is
    a 100 s simulation (milliseconds), so what counts is ESS per evaluation,
    not the moves' own overhead (which ESS/s on these microsecond targets
    shows).  DEMove needs 3.5 times fewer evaluations than the stretch move
    for the same ESS there, and 1.3 times fewer than DE + 20 % snooker (the
    mix emcee's documentation suggests); on the banana DE, DE + snooker and
    stretch + DE tie within the seed-to-seed spread, all 1.6 times better
    than stretch.  KDEMove wins the 2-D banana but is second worst in 12-D
    with 48 walkers and fails with 24.  Not measured: multimodal targets,
    where snooker updates are reported to help.
    """
    from emcee.moves import DEMove

    return [(DEMove(), 1.0)]


_MOVE_PARAMS = {
    "StretchMove": ("a",),
    "WalkMove": ("s",),
    "DEMove": ("sigma", "gamma0"),
    "DESnookerMove": ("gammas",),
    "KDEMove": ("bw_method",),
    "LaplaceMove": ("df",),
}


def normalise_moves(moves):
    """``moves`` as emcee accepts them, to a list of (move, weight) pairs.

    Parameters
    ----------
    moves : emcee Move, list of Move, list of (Move, weight), or None
        As :class:`emcee.EnsembleSampler` accepts them; None means
        :func:`default_moves`.

    Returns
    -------
    list of (emcee.moves.Move, float)

    Raises
    ------
    ValueError
        An entry that is not a Move or a (Move, weight) pair, a weight that
        is not positive, or an empty list.
    """
    from emcee.moves import Move

    if moves is None:
        return default_moves()
    if isinstance(moves, Move):
        return [(moves, 1.0)]
    pairs = []
    for item in moves:
        if isinstance(item, Move):
            pairs.append((item, 1.0))
        else:
            try:
                move, weight = item
            except (TypeError, ValueError):
                raise ValueError(f"moves: each entry must be an emcee Move or (Move, weight), got {item!r}") from None
            if not isinstance(move, Move):
                raise ValueError(f"moves: {move!r} is not an emcee Move")
            weight = float(weight)
            if not (np.isfinite(weight) and weight > 0):
                raise ValueError(f"moves: weight of {type(move).__name__} must be positive, got {weight}")
            pairs.append((move, weight))
    if not pairs:
        raise ValueError("moves: empty list of moves")
    return pairs


def describe_moves(moves) -> str:
    """One line describing a move schedule.

    Parameters
    ----------
    moves : emcee Move, list of Move, list of (Move, weight), or None
        As :class:`emcee.EnsembleSampler` accepts them; None means
        :func:`default_moves`.

    Returns
    -------
    str
        For example ``"DEMove(sigma=1e-05, gamma0=None) x0.8 + DESnookerMove(gammas=1.7) x0.2"``
        (weights normalised to sum 1).
    """
    pairs = normalise_moves(moves)
    total = sum(w for _, w in pairs)
    parts = []
    for move, weight in pairs:
        name = type(move).__name__
        params = ", ".join(f"{p}={getattr(move, p, None)!r}" for p in _MOVE_PARAMS.get(name, ()))
        parts.append(f"{name}({params}) x{weight / total:.3g}")
    return " + ".join(parts)


# --------------------------------------------------------------------------
# Proposals from the Laplace approximation, and storing a schedule
# --------------------------------------------------------------------------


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
