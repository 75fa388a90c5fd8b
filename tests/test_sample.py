"""Ensemble sampling: recovery, seeding, resuming, stopping, pools, initial walkers."""

import multiprocessing
import os
import signal
import subprocess
import sys
import textwrap
import warnings

import emcee
import numpy as np
import pytest
from emcee.autocorr import integrated_time
from emcee.moves import DEMove, StretchMove

from bayespend.sampling.posterior import ess_bulk
from bayespend.sampling.moves import default_moves, describe_moves
from bayespend.sampling.sample import (
    SampleResult,
    ShortChainWarning,
    initial_walkers,
    sample,
)

# Toy log posteriors (module level so that a pool can pickle them).


class Gaussian:
    """Multivariate normal log density (up to a constant), vectorised."""

    def __init__(self, mean, cov):
        self.mean = np.asarray(mean, dtype=float)
        self.cov = np.asarray(cov, dtype=float)
        self.prec = np.linalg.inv(self.cov)
        self.n_dim = self.mean.size
        self.names = [f"x{i}" for i in range(self.n_dim)]

    def __call__(self, thetas):
        d = np.asarray(thetas) - self.mean
        return -0.5 * np.einsum("ki,ij,kj->k", d, self.prec, d)

    def single(self, theta):
        return float(self(np.asarray(theta)[None, :])[0])


class Boxed(Gaussian):
    """Gaussian restricted to ``|x_i - mean_i| < half_width``; outside -inf (or NaN)."""

    def __init__(self, mean, cov, half_width, outside=-np.inf):
        super().__init__(mean, cov)
        self.half_width = half_width
        self.outside = outside

    def __call__(self, thetas):
        inside = np.all(np.abs(np.asarray(thetas) - self.mean) < self.half_width, axis=1)
        return np.where(inside, super().__call__(thetas), self.outside)


class TrapAt(Gaussian):
    """The Gaussian, but its ``trap``-th call raises KeyboardInterrupt (as Ctrl-C would)."""

    def __init__(self, mean, cov, trap):
        super().__init__(mean, cov)
        self.trap = trap
        self.calls = 0

    def __call__(self, thetas):
        self.calls += 1
        if self.calls == self.trap:
            raise KeyboardInterrupt
        return super().__call__(thetas)


COV3 = np.array([[1.0, 0.8 * 0.5, -0.5 * 3.0],
                 [0.8 * 0.5, 0.25, 0.0],
                 [-0.5 * 3.0, 0.0, 9.0]])  # sds 1, 0.5, 3; correlations 0.8, -0.5, 0
MEAN3 = np.array([1.0, -2.0, 0.5])
EASY = Gaussian(np.zeros(2), np.diag([1.0, 4.0]))


def start(post, n_walkers, seed=0):
    return initial_walkers(post.mean, post.cov, n_walkers, post, seed=seed)


def quiet_sample(*args, **kwargs):
    """sample() with the progress bar off and ShortChainWarning ignored (short test chains)."""
    kwargs.setdefault("progress", False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ShortChainWarning)
        return sample(*args, **kwargs)


# --------------------------------------------------------------------- recovery


def test_recovers_mean_and_covariance_of_a_correlated_gaussian():
    post = Gaussian(MEAN3, COV3)
    # Start away from the truth (shifted, too narrow) so burn-in matters.
    p0 = initial_walkers(MEAN3 + 1.0, 0.01 * COV3, 24, post, seed=11)
    res = sample(post, p0, n_steps=4000, seed=12, progress=False)
    assert res.chain.shape == (4000, 24, 3) and res.log_prob.shape == (4000, 24)
    draws = res.chain[res.burn_in:]                          # (n, walkers, 3)
    n_kept = draws.shape[0] * draws.shape[1]

    def ess(series):  # series (n, walkers): effective sample size from emcee's tau
        return n_kept / integrated_time(series[:, :, None], tol=0)[0]

    # Means: standard error sd / sqrt(ESS) with ESS from each coordinate's own tau.
    mean = draws.mean(axis=(0, 1))
    for i in range(3):
        se = np.sqrt(COV3[i, i] / ess(draws[:, :, i]))
        assert abs(mean[i] - MEAN3[i]) < 4 * se, (i, mean[i], MEAN3[i], se)
    # Covariances: the sample mean of the products d_i d_j, whose variance for a
    # Gaussian is (S_ii S_jj + S_ij^2) / ESS, ESS from the tau of the product series.
    # At this seed the ESS is about 8500 for the means and 12000-14000 for the
    # products (tau ~ 11 steps), so 4 standard errors are 4-5 % of a variance:
    # wide enough not to fail by chance (errors here are 0.1-1.4 SE), narrow
    # enough that sampling a tempered posterior (log p * 0.9, variances +11 %)
    # fails.
    d = draws - MEAN3
    for i in range(3):
        for j in range(i, 3):
            prod = d[:, :, i] * d[:, :, j]
            se = np.sqrt((COV3[i, i] * COV3[j, j] + COV3[i, j] ** 2) / ess(prod))
            assert abs(prod.mean() - COV3[i, j]) < 4 * se, (i, j, prod.mean(), COV3[i, j], se)
    assert np.all((res.acceptance_fraction > 0.05) & (res.acceptance_fraction < 0.9))
    assert np.all(np.isfinite(res.tau)) and res.names == ["x0", "x1", "x2"]
    # the stored log_prob is the posterior at the stored positions
    np.testing.assert_allclose(res.log_prob[-1], post(res.chain[-1]), rtol=1e-12, atol=1e-12)


# --------------------------------------------------------------------- seeding


def test_same_seed_same_chain_different_seed_different_chain():
    post = Gaussian(MEAN3, COV3)
    p0 = start(post, 12)
    a = quiet_sample(post, p0, n_steps=60, seed=3)
    b = quiet_sample(post, p0, n_steps=60, seed=3)
    c = quiet_sample(post, p0, n_steps=60, seed=4)
    assert np.array_equal(a.chain, b.chain) and np.array_equal(a.log_prob, b.log_prob)
    assert not np.array_equal(a.chain, c.chain)
    # seed=None is fresh entropy: emcee on its own would copy NumPy's global
    # state, so two unseeded runs in a row would be identical.
    d = quiet_sample(post, p0, n_steps=60)
    e = quiet_sample(post, p0, n_steps=60)
    assert not np.array_equal(d.chain, e.chain)
    assert np.array_equal(initial_walkers(MEAN3, COV3, 12, post, seed=5),
                          initial_walkers(MEAN3, COV3, 12, post, seed=5))


# --------------------------------------------------------------------- resume


def test_resume_keeps_stored_steps_and_continues_the_same_chain(tmp_path):
    post = Gaussian(MEAN3, COV3)
    p0 = start(post, 12)
    path = str(tmp_path / "chain.h5")
    first = quiet_sample(post, p0, n_steps=30, seed=7, backend_path=path)
    stored = emcee.backends.HDFBackend(path, read_only=True).get_chain()
    assert stored.shape == (30, 12, 3) and np.array_equal(stored, first.chain)

    # n_steps counts the whole chain: the resume runs the 20 steps it lacks.
    resumed = quiet_sample(post, None, n_steps=50, backend_path=path, resume=True, seed=999)
    assert resumed.n_steps == 50 and resumed.chain.shape == (50, 12, 3)
    assert resumed.stop_reason.startswith("ran 20 steps after the 30 stored, to the requested "
                                          "n_steps = 50 (50 in the chain)")
    back = emcee.backends.HDFBackend(path, read_only=True)
    assert back.iteration == 50
    assert np.array_equal(back.get_chain()[:30], stored)             # first K untouched
    # The generator state stored with step 30 is restored (the seed is not used),
    # so K + M steps equal one uninterrupted run with the first seed, bit for bit.
    whole = quiet_sample(post, p0, n_steps=50, seed=7)
    assert np.array_equal(resumed.chain, whole.chain)
    assert np.array_equal(resumed.log_prob, whole.log_prob)
    np.testing.assert_allclose(resumed.acceptance_fraction, whole.acceptance_fraction)
    # A resume of a chain that holds n_steps (or more) already runs none, and says so.
    for n_steps in (50, 40):
        again = quiet_sample(post, None, n_steps=n_steps, backend_path=path, resume=True)
        assert again.n_steps == 50 and np.array_equal(again.chain, whole.chain)
        assert again.stop_reason.startswith(f"ran no step: the chain held 50 steps already, "
                                            f"n_steps = {n_steps}")

    # resume=False on the existing file starts over
    again = quiet_sample(post, p0, n_steps=10, seed=7, backend_path=path)
    assert emcee.backends.HDFBackend(path, read_only=True).iteration == 10
    assert np.array_equal(again.chain, whole.chain[:10])


def test_resume_refuses_a_file_of_another_shape_and_needs_something_to_resume(tmp_path):
    post = Gaussian(MEAN3, COV3)
    path = str(tmp_path / "chain.h5")
    quiet_sample(post, start(post, 12), n_steps=5, seed=1, backend_path=path)
    with pytest.raises(ValueError, match=r"\(n_walkers, n_dim\) = \(12, 3\).*\(14, 3\)"):
        quiet_sample(post, start(post, 14), n_steps=5, backend_path=path, resume=True)
    with pytest.raises(ValueError, match=r"\(n_walkers, n_dim\) = \(12, 3\).*\(12, 2\)"):
        quiet_sample(EASY, None, n_steps=5, backend_path=path, resume=True)
    assert emcee.backends.HDFBackend(path, read_only=True).iteration == 5  # left as it was
    with pytest.raises(ValueError, match="nothing to resume"):
        quiet_sample(post, None, n_steps=5, backend_path=str(tmp_path / "new.h5"), resume=True)
    with pytest.raises(ValueError, match="needs backend_path"):
        quiet_sample(post, start(post, 12), n_steps=5, resume=True)
    # resume=True and no file yet: a fresh start from initial
    fresh = quiet_sample(post, start(post, 12), n_steps=5, seed=1, backend_path=str(tmp_path / "b.h5"),
                         resume=True)
    assert fresh.n_steps == 5
    # a damaged file (here truncated) is reported, for resume and for a restart alike
    damaged = str(tmp_path / "damaged.h5")
    quiet_sample(post, start(post, 12), n_steps=20, seed=1, backend_path=damaged)
    with open(damaged, "r+b") as f:
        f.truncate(os.path.getsize(damaged) // 2)
    for resume in (True, False):
        with pytest.raises(ValueError, match="is damaged and cannot be read"):
            quiet_sample(post, start(post, 12), n_steps=5, backend_path=damaged, resume=resume)
    not_hdf = tmp_path / "notes.txt"
    not_hdf.write_text("mine")
    with pytest.raises(ValueError, match="not an HDF5 file"):
        quiet_sample(post, start(post, 12), n_steps=5, backend_path=str(not_hdf))
    assert not_hdf.read_text() == "mine"


def test_keyboard_interrupt_keeps_finished_steps_and_resume_continues(tmp_path, capsys):
    path = str(tmp_path / "chain.h5")
    p0 = start(Gaussian(MEAN3, COV3), 12)
    # With the stretch move a step makes 2 calls (one per half-ensemble) after
    # the 1 call for the initial walkers: calls 20 and 21 are step 10, so a trap
    # at call 21 interrupts step 10 and leaves exactly 9 finished steps.
    trapped = TrapAt(MEAN3, COV3, trap=21)
    res = quiet_sample(trapped, p0, n_steps=40, seed=8, moves=StretchMove(), backend_path=path)
    assert res.interrupted and not res.converged
    assert res.stop_reason.startswith("interrupted") and "resume" in res.stop_reason
    assert res.n_steps == 9 and res.chain.shape == (9, 12, 3)
    assert capsys.readouterr().out == ""        # no traceback dump from emcee's wrapper
    on_disk = emcee.backends.HDFBackend(path, read_only=True).get_chain()
    assert np.array_equal(on_disk, res.chain)
    whole = quiet_sample(Gaussian(MEAN3, COV3), p0, n_steps=25, seed=8, moves=StretchMove())
    assert np.array_equal(res.chain, whole.chain[:9])
    # Resume: the half-done step 10 is redone from the stored generator state.
    more = quiet_sample(Gaussian(MEAN3, COV3), None, n_steps=25, moves=StretchMove(), backend_path=path,
                        resume=True)
    assert not more.interrupted and more.n_steps == 25
    assert np.array_equal(more.chain, whole.chain)
    # Without a backend the finished steps are returned all the same.
    mem = quiet_sample(TrapAt(MEAN3, COV3, trap=21), p0, n_steps=40, seed=8, moves=StretchMove())
    assert mem.interrupted and mem.n_steps == 9 and "memory" in mem.stop_reason


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs SIGKILL")
def test_killed_process_keeps_finished_steps(tmp_path):
    path = str(tmp_path / "chain.h5")
    # The child's posterior SIGKILLs its own process at call 21: mid step 10
    # with the stretch move (see the KeyboardInterrupt test), nothing cleaned up.
    script = textwrap.dedent(f"""
        import os, signal
        import numpy as np
        from emcee.moves import DEMove, StretchMove
        from bayespend.sampling.sample import sample
        class Post:
            n_dim = 3
            names = ["a", "b", "c"]
            calls = 0
            def __call__(self, t):
                self.calls += 1
                if self.calls == 21:
                    os.kill(os.getpid(), signal.SIGKILL)
                return -0.5 * np.sum(np.asarray(t) ** 2, axis=1)
        p0 = np.random.default_rng(0).standard_normal((8, 3))
        sample(Post(), p0, n_steps=40, seed=2, moves=StretchMove(), backend_path={path!r}, progress=False)
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=120)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()
    back = emcee.backends.HDFBackend(path, read_only=True)
    assert back.iteration == 9
    chain = back.get_chain()
    assert np.all(np.isfinite(chain)) and np.all(np.isfinite(back.get_log_prob()))
    post = Gaussian(np.zeros(3), np.eye(3))
    more = quiet_sample(post, None, n_steps=14, moves=StretchMove(), backend_path=path, resume=True)
    assert more.n_steps == 14 and np.array_equal(more.chain[:9], chain)


def test_waits_for_a_reader_that_holds_the_file_open(tmp_path):
    path = str(tmp_path / "chain.h5")
    post = Gaussian(MEAN3, COV3)
    quiet_sample(post, start(post, 12), n_steps=5, seed=1, backend_path=path)
    # Another process holds the file open (HDF5 takes a lock) for 1 s; without
    # waiting, the first write of the resumed run fails with BlockingIOError.
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import time, h5py
        f = h5py.File({path!r}, "r")
        print("open", flush=True)
        time.sleep(1.0)
        f.close()
    """)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "open"
        more = quiet_sample(post, None, n_steps=10, backend_path=path, resume=True)
    finally:
        holder.wait(timeout=30)
    assert more.n_steps == 10


# --------------------------------------------------------------------- stopping rule


# emcee's documented rule alone (50 tau, tau stable to 1 %), without an ESS target.
EMCEE_RULE = dict(target_ess=None, min_tau_multiple=50, tau_rtol=0.01, check_interval=100)


def rule_holds(chain, n, interval=100, multiple=50, rtol=0.01):
    tau = integrated_time(chain[:n], tol=0)
    prev = integrated_time(chain[:n - interval], tol=0)
    return n >= multiple * tau.max() and np.max(np.abs(tau - prev) / tau) < rtol


def test_stops_when_the_rule_first_holds_on_an_easy_gaussian():
    p0 = initial_walkers(EASY.mean, EASY.cov, 8, EASY, seed=21)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ShortChainWarning)
        res = sample(EASY, p0, seed=22, progress=False, **EMCEE_RULE)
    assert res.converged and res.stop_reason.startswith("converged")
    assert res.n_steps >= 50 * res.tau.max() and res.n_steps < 20000
    assert res.n_steps % 100 == 0
    # it stopped at the first check where the rule held, not later
    assert rule_holds(res.chain, res.n_steps)
    assert all(not rule_holds(res.chain, n) for n in range(200, res.n_steps, 100))
    # A rule where the length, not the stability, binds: 150 tau, 50 %.
    long = quiet_sample(EASY, p0, seed=22, target_ess=None, check_interval=100,
                        min_tau_multiple=150, tau_rtol=0.5)
    assert long.converged and long.n_steps >= 150 * long.tau.max()
    assert rule_holds(long.chain, long.n_steps, multiple=150, rtol=0.5)
    assert all(not rule_holds(long.chain, n, multiple=150, rtol=0.5) for n in range(200, long.n_steps, 100))


def test_the_default_rule_stops_at_the_target_ess_and_not_far_past_it():
    # 52 walkers as on the 13-parameter posterior; the ESS of the kept draws
    # (ArviZ's bulk ESS, computed here afresh) must reach the target, and the
    # run must not oversample: it stops at the first check past the target,
    # so at most one check interval (25 steps = 52 * 25 / tau draws) late.
    post = Gaussian(MEAN3, COV3)
    p0 = initial_walkers(post.mean, post.cov, 52, post, seed=5)
    res = quiet_sample(post, p0, seed=6)
    assert res.converged and res.stop_reason.startswith("reached the target ESS"), res.stop_reason
    kept = res.chain[res.burn_in:]
    ess = ess_bulk(kept)
    assert ess.min() >= 1000
    assert ess.max() <= 3000
    assert "ess_bulk" in res.stop_reason
    # The same seed and a lower target stop earlier on the same chain.
    low = quiet_sample(post, p0, seed=6, target_ess=400)
    assert low.n_steps < res.n_steps and np.array_equal(low.chain, res.chain[:low.n_steps])


def test_step_cap_and_given_n_steps_report_not_converged():
    p0 = initial_walkers(EASY.mean, EASY.cov, 8, EASY, seed=21)
    with pytest.warns(ShortChainWarning, match="fewer than 50"):
        capped = sample(EASY, p0, seed=22, max_steps=250, progress=False, **EMCEE_RULE)
    assert capped.n_steps == 250 and not capped.converged and not capped.interrupted
    assert "max_steps = 250" in capped.stop_reason and "max tau" in capped.stop_reason
    with pytest.warns(ShortChainWarning):
        given = sample(EASY, p0, seed=22, n_steps=150, progress=False, **EMCEE_RULE)
    assert given.n_steps == 150 and not given.converged
    assert "n_steps = 150" in given.stop_reason and "did not hold" in given.stop_reason
    # the given-n_steps chain is the start of the capped one (same seed)
    assert np.array_equal(given.chain, capped.chain[:150])


def test_stopping_rule_continues_after_resume(tmp_path):
    path = str(tmp_path / "chain.h5")
    p0 = initial_walkers(EASY.mean, EASY.cov, 8, EASY, seed=21)
    # A loose rule (10 tau, 5 %) so that the file-backed run (several ms per
    # step for the HDF5 writes) stays short.
    rule = dict(target_ess=None, min_tau_multiple=10, tau_rtol=0.05, check_interval=50)
    whole = quiet_sample(EASY, p0, seed=22, **rule)
    assert whole.converged and 150 < whole.n_steps < 2000
    # Stop one check before the end: the first check after resuming must compare
    # with the tau of the stored chain to stop where the single run stops.
    quiet_sample(EASY, p0, seed=22, n_steps=whole.n_steps - 50, backend_path=path)
    rest = quiet_sample(EASY, None, backend_path=path, resume=True, **rule)
    assert rest.converged and rest.n_steps == whole.n_steps
    assert rule_holds(rest.chain, rest.n_steps, interval=50, multiple=10, rtol=0.05)
    assert np.array_equal(rest.chain, whole.chain)
    # max_steps caps the total length, stored steps included
    quiet_sample(EASY, p0, seed=22, n_steps=100, backend_path=path)
    capped = quiet_sample(EASY, None, backend_path=path, resume=True, max_steps=130,
                          **{**EMCEE_RULE, "check_interval": 10})
    assert capped.n_steps == 130 and not capped.converged and "max_steps = 130" in capped.stop_reason


# --------------------------------------------------------------------- pool


def test_multiprocessing_pool_gives_the_vectorised_chain():
    post = Gaussian(MEAN3, COV3)
    p0 = start(post, 8)
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(2) as pool:
        res = quiet_sample(post, p0, n_steps=15, seed=5, pool=pool)
    assert res.chain.shape == (15, 8, 3) and np.all(np.isfinite(res.log_prob))
    np.testing.assert_allclose(res.log_prob, post(res.chain.reshape(-1, 3)).reshape(15, 8), rtol=1e-12)
    # single() is bitwise the vectorised value here, so the chains agree exactly
    assert np.array_equal(res.chain, quiet_sample(post, p0, n_steps=15, seed=5).chain)


class Broken(Gaussian):
    def __call__(self, thetas):
        raise RuntimeError("model blew up")


def test_errors_in_the_log_posterior_propagate_with_the_parameters(capsys):
    post = Gaussian(MEAN3, COV3)
    p0 = start(post, 8)
    with pytest.raises(RuntimeError, match="model blew up") as info:
        sample(Broken(MEAN3, COV3), p0, n_steps=3, progress=False)
    if sys.version_info >= (3, 11):
        assert "thetas of shape (8, 3)" in "".join(info.value.__notes__)
    assert capsys.readouterr().out == ""


def test_pool_needs_single():
    class NoSingle:
        n_dim, names = 2, ["a", "b"]

        def __call__(self, t):
            return np.zeros(len(t))

    with pytest.raises(ValueError, match="single"):
        sample(NoSingle(), np.random.default_rng(0).standard_normal((4, 2)), n_steps=2, pool=map_pool())


def map_pool():
    class P:
        map = staticmethod(map)
    return P()


# --------------------------------------------------------------------- initial walkers


def test_initial_walkers_redraws_walkers_outside_the_support():
    # Support |x_i| < 1 and draws N(0, I): a draw is inside with probability
    # 0.683^3 = 0.32, so about 2/3 of the first round needs redrawing.
    post = Boxed(np.zeros(3), np.eye(3), half_width=1.0)
    walkers = initial_walkers(np.zeros(3), np.eye(3), 40, post, seed=3)
    assert walkers.shape == (40, 3)
    assert np.all(np.isfinite(post(walkers))) and np.all(np.abs(walkers) < 1.0)
    assert len(np.unique(walkers[:, 0])) == 40                                # redrawn, not copied
    # a NaN outside the support is taken as -inf
    nan_post = Boxed(np.zeros(3), np.eye(3), half_width=1.0, outside=np.nan)
    walkers = initial_walkers(np.zeros(3), np.eye(3), 40, nan_post, seed=3)
    assert np.all(np.abs(walkers) < 1.0)
    res = quiet_sample(nan_post, walkers, n_steps=30, seed=1)
    assert np.all(np.isfinite(res.log_prob)) and np.all(np.abs(res.chain) < 1.0)


def test_initial_walkers_gives_up_on_an_impossible_support():
    # Support 8 sds away from the centre: P(inside) ~ 1e-15 per draw.
    post = Boxed(np.full(2, 8.0), np.eye(2), half_width=0.1)
    with pytest.raises(ValueError, match=r"walkers still have log_posterior = -inf after 5 rounds.*center itself"):
        initial_walkers(np.zeros(2), np.eye(2), 6, post, seed=1, max_tries=5)


@pytest.mark.parametrize("center, cov, n_walkers, match", [
    (np.zeros(2), np.eye(3), 8, r"center has shape \(2,\)"),
    (np.zeros(3), np.eye(2), 8, r"cov has shape \(2, 2\)"),
    (np.zeros(3), np.array([[1, 0.5, 0], [0, 1, 0], [0, 0, 1.0]]), 8, "not symmetric"),
    (np.zeros(3), np.diag([1.0, -0.1, 1.0]), 8, "not positive semi-definite"),
    (np.zeros(3), np.eye(3), 5, r"n_walkers = 5 is fewer than 2 \* n_dim = 6"),
    (np.array([0, np.nan, 0]), np.eye(3), 8, "center has non-finite"),
])
def test_initial_walkers_rejects_bad_input(center, cov, n_walkers, match):
    post = Gaussian(np.zeros(3), np.eye(3))
    with pytest.raises(ValueError, match=match):
        initial_walkers(center, cov, n_walkers, post, seed=0)


def test_sample_rejects_bad_initial_walkers():
    post = Gaussian(MEAN3, COV3)
    with pytest.raises(ValueError, match=r"n_walkers = 5 is fewer than 2 \* n_dim = 6"):
        sample(post, start(post, 8)[:5], n_steps=2, progress=False)
    with pytest.raises(ValueError, match=r"initial has shape \(8, 2\)"):
        sample(post, start(post, 8)[:, :2], n_steps=2, progress=False)
    boxed = Boxed(MEAN3, COV3, half_width=1.0)
    p0 = start(boxed, 8)
    p0[3] = MEAN3 + 5.0
    with pytest.raises(ValueError, match=r"walkers \[3\] have log_posterior -inf"):
        sample(boxed, p0, n_steps=2, progress=False)
    with pytest.raises(ValueError, match="initial is None"):
        sample(post, None, n_steps=2, progress=False)
    with pytest.raises(ValueError, match="n_steps must be a positive integer"):
        sample(post, start(post, 8), n_steps=0, progress=False)


# --------------------------------------------------------------------- result and moves


def test_burn_in_thin_and_flat_samples():
    chain = np.arange(100 * 4 * 2, dtype=float).reshape(100, 4, 2)

    def result(tau):
        return SampleResult(chain=chain, log_prob=np.zeros((100, 4)), acceptance_fraction=np.ones(4),
                            tau=np.asarray(tau, dtype=float), names=["a", "b"], n_steps=100, converged=False,
                            stop_reason="", backend_path=None, moves="")

    r = result([10.3, 4.9])
    assert r.burn_in == 21 and r.thin == 2                # ceil(2 * 10.3), int(0.5 * 4.9)
    flat = r.flat_samples()
    assert flat.shape == (len(range(21, 100, 2)) * 4, 2)
    np.testing.assert_array_equal(flat[:4], chain[21]) and np.testing.assert_array_equal(flat[4:8], chain[23])
    assert r.flat_samples(burn=0, thin=1).shape == (400, 2)
    assert result([40.0, 30.0]).burn_in == 50              # capped at n_steps // 2
    assert result([1.0, 1.5]).thin == 1
    unknown = result([np.nan, 3.0])
    assert unknown.burn_in == 50 and unknown.thin == 1
    with pytest.raises(ValueError, match="burn"):
        r.flat_samples(burn=101)
    with pytest.raises(ValueError, match="thin"):
        r.flat_samples(thin=0)


def test_default_moves_are_fresh_differential_evolution():
    a, b = default_moves(), default_moves()
    assert [(type(m).__name__, w) for m, w in a] == [("DEMove", 1.0)]
    assert a[0][0] is not b[0][0]
    assert describe_moves(None) == "DEMove(sigma=1e-05, gamma0=None) x1"
    assert describe_moves(StretchMove()) == "StretchMove(a=2.0) x1"
    assert describe_moves([(StretchMove(), 3), (DEMove(), 1)]) == "StretchMove(a=2.0) x0.75 + DEMove(sigma=1e-05, gamma0=None) x0.25"
    res = quiet_sample(EASY, start(EASY, 8), n_steps=3, seed=0)
    assert res.moves == describe_moves(None)
    res = quiet_sample(EASY, start(EASY, 8), n_steps=3, seed=0, moves=[StretchMove()])
    assert res.moves == "StretchMove(a=2.0) x1"


def test_a_walker_above_stop_above_stops_the_chain_at_that_step():
    # The mechanism of sample_from_fit's restart (issue 22 item 5): a level
    # the walkers rise past ends the run after that step, not converged.
    from bayespend.sampling.sample import sample

    class Slope:
        """log p = x0 (to a bound): walkers climb without end."""
        n_dim, names = 2, ["a", "b"]

        def __call__(self, thetas):
            thetas = np.atleast_2d(thetas)
            return np.where(np.abs(thetas).max(axis=1) < 100, thetas[:, 0], -np.inf)

    rng = np.random.default_rng(0)
    initial = 0.1 * rng.standard_normal((8, 2))
    result = sample(Slope(), initial, n_steps=500, seed=1, progress=False, stop_above=5.0)
    assert result.rose_above == 5.0 and not result.converged
    assert np.max(result.log_prob[-1]) > 5.0 and np.max(result.log_prob[:-1]) <= 5.0
    assert result.n_steps < 500 and result.stop_reason.startswith("stopped after")
