"""The optimum of F and the Laplace approximation."""

import json

import numpy as np
import pytest

import bayespend as bp
from reference import reference_drive
from bayespend.inference.fit import fit
from bayespend.inference.laplace import laplace_covariance, sensitivities
from bayespend.inference.experiment import Experiment
from bayespend.inference.likelihood import LogPosterior

DRIVE = reference_drive(0.4)
NOISE = np.deg2rad(0.2)


@pytest.fixture(scope="module")
def reference_fit():
    """The issue's case: 100 s at 0.01 s, 0.2 deg noise, a start 25 % off every parameter."""
    times = np.arange(10001) * 0.01
    record = bp.synthetic_record(bp.PAPER_PARAMS, DRIVE, times, noise_sd=NOISE, seed=1)
    lp = LogPosterior(Experiment(record, DRIVE))
    signs = np.random.default_rng(0).choice([-1.0, 1.0], 12)
    start = bp.PAPER_PARAMS * (1 + 0.25 * signs)
    return lp, fit(lp, start), record


def test_start_25_percent_off_reaches_every_parameter(reference_fit):
    lp, result, record = reference_fit
    assert result.converged, result.message
    sd = np.sqrt(np.diag(result.covariance))[:12]  # log-parameters
    z = (np.log(result.mu) - np.log(bp.PAPER_PARAMS)) / sd
    assert np.all(np.abs(z) < 3), dict(zip(bp.PARAM_NAMES, z.round(2)))
    # At the optimum the misfit is the noise: F / N within 3 % of sigma^2
    # (N = 30003 residuals: the sd of F / (N sigma^2) is sqrt(2 / N) = 0.8 %).
    N = record.angles.size
    assert result.F / (N * NOISE**2) == pytest.approx(1.0, abs=0.03)
    np.testing.assert_allclose(result.sigma, np.sqrt(result.F / N), rtol=1e-12)
    # The continuation ended on the whole record, then Nelder-Mead confirmed it.
    assert result.stages[-1]["method"] == "nelder-mead" and result.stages[-1]["horizon"] == 100.0
    assert result.stages[-1]["F"] <= result.stages[-2]["F"] * (1 + 1e-9)


def test_laplace_covariance_matches_the_curvature_of_the_log_posterior(reference_fit):
    # Along each axis the log posterior falls by 1/2 at one Laplace sd
    # (quadratic to about 1 %, the Gauss-Newton and finite-difference error).
    lp, result, _ = reference_fit
    sd = np.sqrt(np.diag(result.covariance))
    base = lp(result.theta[None])[0]
    for i in (0, 6, 9, 11, 12):  # B1, M1, c1, c3, sigma
        precision_i = 1.0 / np.linalg.inv(result.covariance)[i, i]
        step = np.zeros(lp.n_dim)
        step[i] = np.sqrt(precision_i)  # conditional sd
        drop = base - 0.5 * (lp((result.theta + step)[None])[0] + lp((result.theta - step)[None])[0])
        assert drop == pytest.approx(0.5, rel=0.05), (lp.names[i], drop)
    assert np.all(sd > 0)


def test_fit_result_serialises(reference_fit, tmp_path):
    _, result, _ = reference_fit
    path = tmp_path / "fit.json"
    result.save(path)
    data = json.loads(path.read_text())
    assert set(data) >= {"mu", "F", "sigma", "n_evaluations", "converged"}
    assert list(data["mu"]) == list(bp.PARAM_NAMES)
    assert data["mu"]["c1"] == pytest.approx(result.mu[9])
    assert data["sigma"] == pytest.approx(float(result.sigma[0]))
    assert np.array(data["covariance"]).shape == (13, 13)


def test_start_outside_the_prior_is_rejected():
    record = bp.synthetic_record(bp.PAPER_PARAMS, DRIVE, np.arange(101) * 0.01, noise_sd=NOISE,
                                 seed=2)
    lp = LogPosterior(Experiment(record, DRIVE))
    start = np.array(bp.PAPER_PARAMS)
    start[10] = 1.0  # c2 400 times its reference value; the prior reaches 10 times
    with pytest.raises(ValueError, match="c2 = 1.0 is outside its prior"):
        fit(lp, start)
    with pytest.raises(ValueError, match="method must be"):
        fit(lp, method="powell")


def test_a_posterior_with_only_the_noise_free_is_refused_clearly():
    # It raised ZeroDivisionError inside Nelder-Mead.
    record = bp.synthetic_record(bp.PAPER_PARAMS, DRIVE, np.arange(101) * 0.01, noise_sd=NOISE,
                                 seed=2)
    lp = LogPosterior(Experiment(record, DRIVE), fixed=bp.params_to_dict(bp.PAPER_PARAMS))
    assert lp.names == ["sigma"]
    with pytest.raises(ValueError, match="every model parameter is fixed"):
        fit(lp)


def test_multi_start_and_nelder_mead_on_a_small_problem():
    times = np.arange(501) * 0.01
    record = bp.synthetic_record(bp.PAPER_PARAMS, DRIVE, times, noise_sd=NOISE, seed=5)
    names = list(bp.PARAM_NAMES)
    fixed = {k: v for k, v in zip(names, bp.PAPER_PARAMS) if k not in ("M1", "c1")}
    lp = LogPosterior(Experiment(record, DRIVE), fixed=fixed)
    assert lp.names == ["M1", "c1", "sigma"]
    result = fit(lp, {"M1": 10.0, "c1": 0.15}, method="nelder-mead", n_starts=3, seed=1)
    assert len(result.starts) == 3
    assert result.F == pytest.approx(min(s["F"] for s in result.starts), rel=1e-6)
    sd = np.sqrt(np.diag(result.covariance))
    assert abs(np.log(result.mu[6] / bp.PAPER_PARAMS[6])) < 3 * sd[0]
    assert abs(np.log(result.mu[9] / bp.PAPER_PARAMS[9])) < 3 * sd[1]
    # The Laplace covariance agrees with a direct call.
    np.testing.assert_allclose(laplace_covariance(lp, result.theta), result.covariance, rtol=1e-8)


def test_the_batched_jacobian_reaches_the_optimum_of_scipys_own_loop():
    # fit's least-squares stage builds its finite-difference Jacobian from one
    # batch of simulations (the lanes); least_squares over bp.simulate, with
    # SciPy's own 2-point differences at the same step, is what a user would
    # write.  Both stop at ftol = 1e-8 of F, so F agrees to about that and
    # mu to a small part of its standard error (a wrong column, a wrong step
    # or sign, costs whole standard errors).
    from scipy.optimize import least_squares

    times = np.arange(1001) * 0.01
    record = bp.synthetic_record(bp.PAPER_PARAMS, DRIVE, times, noise_sd=NOISE, seed=5)
    start = bp.PAPER_PARAMS * np.exp(np.random.default_rng(5).uniform(-0.1, 0.1, 12))
    lp = LogPosterior(Experiment(record, DRIVE))
    ours = fit(lp, dict(zip(bp.PARAM_NAMES, start)), continuation=False, final_nelder_mead=False)

    def residuals(z):
        return (record.angles - bp.simulate(np.exp(z), DRIVE, times).angles).ravel()

    theirs = least_squares(residuals, np.log(start), method="lm", diff_step=1e-5)
    assert ours.converged and theirs.status > 0
    assert abs(ours.F - np.sum(theirs.fun ** 2)) < 1e-6 * ours.F
    sd = np.sqrt(np.diag(ours.covariance))[:12]
    assert np.all(np.abs(np.log(ours.mu) - theirs.x) < 0.05 * sd)


@pytest.mark.parametrize("method", ["least-squares", "bounded-least-squares"])
def test_max_evaluations_caps_simulations_jacobians_included(method):
    # SciPy's max_nfev leaves out the (n + 1) simulations of each
    # finite-difference Jacobian; passed through as it was, a cap of 60 let a
    # 13-parameter fit run 60 iterations, 800 simulations.
    times = np.arange(301) * 0.01
    record = bp.synthetic_record(bp.PAPER_PARAMS, DRIVE, times, noise_sd=NOISE, seed=2)
    lp = LogPosterior(Experiment(record, DRIVE))
    result = fit(lp, bp.PAPER_PARAMS * 1.2, method=method, continuation=False,
                 final_nelder_mead=False, max_evaluations=60)
    n = lp.n_dim - 1  # the structural parameters the solver moves (sigma is estimated after)
    # The start's Jacobian and one iteration past the cap at most, the
    # put-back point and the start's check.
    assert result.n_evaluations <= 60 + 2 * (n + 1) + 2, result.n_evaluations
    start = lp.to_theta({**bp.params_to_dict(bp.PAPER_PARAMS * 1.2), "sigma": 0.01})
    assert result.F < sum(np.sum(r ** 2) for r in lp.residuals(start))  # and it moved on


def test_strongly_correlated_noise_gets_its_ar1_within_the_prior():
    # Ornstein-Uhlenbeck noise with lag-one correlation 0.998 (a 5 s
    # correlation time at 0.01 s): the estimate must be the likelihood's, not
    # a clipped moment estimate, and the Laplace sds finite.
    times = np.arange(2001) * 0.01
    drive = reference_drive(0.4)
    clean = bp.simulate(bp.PAPER_PARAMS, drive, times).angles
    rng = np.random.default_rng(5)
    rho, sd = 0.998, np.deg2rad(0.2)
    noise = np.empty_like(clean)
    noise[0] = sd * rng.standard_normal(3)
    for k in range(1, times.size):
        noise[k] = rho * noise[k - 1] + sd * np.sqrt(1 - rho**2) * rng.standard_normal(3)
    record = bp.Record(times=times, angles=clean + noise)
    lp = LogPosterior(Experiment(record, drive), ar1=True)
    result = fit(lp, bp.PAPER_PARAMS, continuation=False, final_nelder_mead=False)
    ar1 = result.values["ar1"]
    # sd of the estimate about (1 - rho^2) / sqrt(n) ~ 1e-4 per channel.
    assert abs(ar1 - rho) < 1e-3, ar1
    assert all(np.isfinite(v) and v > 0 for v in result.sd.values())


def test_sensitivities_are_one_sided_at_the_edge_of_the_model():
    # A friction fitted to zero: the minus step would be a negative friction,
    # which the model refuses; the column is then the forward difference.
    times = np.arange(301) * 0.01
    record = bp.synthetic_record(bp.PAPER_PARAMS, DRIVE, times, noise_sd=NOISE, seed=2)
    lp = LogPosterior(Experiment(record, DRIVE), free_extensions=["coulomb_friction[2]"])
    theta = lp.to_theta({**bp.params_to_dict(bp.PAPER_PARAMS), "sigma": NOISE})
    index, (J,) = sensitivities(lp, theta, step=1e-5)
    i = lp.names.index("coulomb_friction[2]")
    column = list(index).index(i)
    up = theta.copy()
    up[i] += 1e-5
    forward = (lp.predict(up[None])[0][0][0] - lp.predict(theta[None])[0][0][0]) / 1e-5
    np.testing.assert_allclose(J[..., column], forward, rtol=1e-10, atol=1e-12)
    assert np.abs(forward).max() > 0.1  # rad per N m: the friction does move the links


def test_estimated_initial_states_with_normal_priors_are_fitted():
    # The states' normal priors are unbounded: the solver's start and its
    # bounds must stay finite on the bounded side and open on the other
    # (a fraction of an infinite width is NaN, and the solver refused it).
    times = np.arange(301) * 0.01
    y0 = np.array([0.4, -0.2, 0.3, 0.0, 0.5, -0.5])
    record = bp.synthetic_record(bp.PAPER_PARAMS, None, times, y0=y0, noise_sd=NOISE, seed=4,
                                 include_rates=False)
    fixed = {k: v for k, v in zip(bp.PARAM_NAMES, bp.PAPER_PARAMS) if k not in ("B1", "c1")}
    lp = LogPosterior(Experiment(record, initial_state="estimate"), fixed=fixed)
    states = [name for name in lp.names if name.startswith("record:")]
    assert len(states) == 6 and all(lp.priors[s].bounds() == (-np.inf, np.inf) for s in states)
    result = fit(lp, {"B1": 0.26, "c1": 0.13})
    assert result.converged, result.message
    for name, truth in zip(states, y0):
        assert abs(result.values[name] - truth) < 4 * result.sd[name], (name, result.values[name])
    assert abs(np.log(result.mu[0] / bp.PAPER_PARAMS[0])) < 4 * result.sd["B1"] / result.mu[0]
    assert result.values["sigma"] == pytest.approx(NOISE, rel=0.1)


def test_a_record_that_never_moved_is_refused_by_the_library_as_by_the_cli(tmp_path):
    # bp.fit said converged=True with every parameter on a prior bound.
    times = np.arange(201) * 0.01
    still = bp.Record(times=times, angles=np.zeros((times.size, 3)))
    lp = LogPosterior(Experiment(still, DRIVE))
    with pytest.raises(ValueError, match="^record record: every angle is constant over the record"):
        fit(lp)
    # Noise alone (3 s at 100 Hz, 0.1 deg) under a 2 N m drive: said converged, before.
    noise = np.deg2rad(0.1) * np.random.default_rng(3).standard_normal((301, 3))
    bp.write_record(tmp_path / "still.csv", bp.Record(times=np.arange(301) * 0.01, angles=noise))
    lp = LogPosterior(Experiment(bp.read_record(tmp_path / "still.csv"), DRIVE))
    with pytest.raises(ValueError, match=r"^still\.csv: the record does not move: no angle spans more "
                                         r"than 10 times its noise sd .*: there is nothing to identify$"):
        fit(lp)


def test_held_values_no_pendulum_has_are_refused_by_the_posterior():
    # N12^2 > B1 B2: M(psi) is not definite at psi1 = psi2, whatever the free parameters.
    record = bp.synthetic_record(bp.PAPER_PARAMS, DRIVE, np.arange(101) * 0.01, noise_sd=NOISE,
                                 seed=2)
    with pytest.raises(ValueError, match="no physical pendulum has these values"):
        LogPosterior(Experiment(record, DRIVE), fixed={"B1": 0.1, "B2": 0.1, "N12": 0.2})


def test_the_least_squares_whitening_is_the_gauss_newton_covariance():
    # A linear model with its Jacobian given: least_squares's Jacobian is A
    # exactly, so L L^T must be inv(A^T A) RSS / (N - p) to rounding.
    from scipy.optimize import least_squares

    from bayespend.inference.fit import least_squares_whitening

    rng = np.random.default_rng(3)
    A = rng.standard_normal((200, 4)) * [1.0, 10.0, 0.1, 3.0]
    A[:, 3] += 0.9 * A[:, 1]  # correlated columns, as the pendulum's parameters are
    y = A @ [1.0, -2.0, 0.5, 3.0] + 0.1 * rng.standard_normal(200)
    res = least_squares(lambda x: A @ x - y, np.zeros(4), jac=lambda x: A, method="lm")
    L = least_squares_whitening(res)
    rss = np.sum((A @ res.x - y) ** 2)
    np.testing.assert_allclose(L @ L.T, np.linalg.inv(A.T @ A) * rss / (200 - 4), rtol=1e-9)
    assert np.allclose(L, np.tril(L))
    # No covariance without more residuals than parameters, or with a singular J.
    few = least_squares(lambda x: A[:4] @ x - y[:4], np.zeros(4), jac=lambda x: A[:4],
                        method="lm")
    assert least_squares_whitening(few) is None
    B = np.c_[A[:, :3], np.zeros(200)]  # a parameter the residuals do not depend on
    assert least_squares_whitening(least_squares(lambda x: B @ x - y, np.zeros(4),
                                                 jac=lambda x: B, method="lm")) is None


def test_the_whitened_polish_reaches_the_optimum_of_a_nelder_mead_fit():
    # The final Nelder-Mead works in coordinates whitened by the least-squares
    # covariance.  It must end where Nelder-Mead from 5 % steps in the plain
    # coordinates ends (method="nelder-mead", every stage), within 0.1 Laplace
    # sd: both stop within about 1e-3 units of log-likelihood of the optimum,
    # which is 0.05 sd along the worst direction.
    times = np.arange(501) * 0.01
    record = bp.synthetic_record(bp.PAPER_PARAMS, DRIVE, times, noise_sd=NOISE, seed=2)
    lp = LogPosterior(Experiment(record, DRIVE))
    start = bp.PAPER_PARAMS * np.exp(np.random.default_rng(4).uniform(-0.05, 0.05, 12))
    polished = fit(lp, start)
    plain = fit(lp, start, method="nelder-mead", continuation=False)
    assert polished.converged and plain.converged
    assert polished.stages[-1]["method"] == "nelder-mead"
    sd = np.sqrt(np.diag(polished.covariance))
    gap = (polished.theta - plain.theta) / sd
    assert np.max(np.abs(gap)) < 0.1, dict(zip(lp.names, gap.round(3)))
    assert polished.F <= plain.F * (1 + 1e-6)


def test_fit_verdict_names_the_worst_problem_of_a_fit():
    # The CLI's exit code is the verdict's: "the fit failed" and "converged to a
    # poor fit" once both exited 0.
    from bayespend.inference.verdict import fit_verdict
    from bayespend.model.priors import LogUniform

    times = np.arange(301) * 0.01
    record = bp.synthetic_record(bp.PAPER_PARAMS, DRIVE, times, noise_sd=NOISE, seed=2)
    lp = LogPosterior(Experiment(record, DRIVE))
    capped = fit(lp, bp.PAPER_PARAMS * 1.2, continuation=False, final_nelder_mead=False,
                 max_evaluations=60)
    verdict = fit_verdict(lp, capped)
    assert verdict.verdict == "failed" and not verdict.good
    assert verdict.lines[0].startswith("the fit failed")
    good = fit(lp, bp.PAPER_PARAMS, continuation=False)
    assert fit_verdict(lp, good).good and fit_verdict(lp, good).lines == []
    # The same optimum against another drive: converged, to a poor fit.
    wrong = LogPosterior(Experiment(record, bp.SquareWave(2.0, 0.5, 0.163)))
    verdict = fit_verdict(wrong, good)
    assert verdict.verdict == "poor" and verdict.lines[0].startswith("converged to a poor fit")
    # A prior that ends at the optimum's c3: on its bound, and nothing worse.
    c3 = good.values["c3"]
    pinned = lp.derive(priors={"c3": LogUniform(c3, 10 * c3)})
    verdict = fit_verdict(pinned, good)
    assert verdict.verdict == "on_bound", verdict.lines
    assert verdict.lines == [f"c3 = {c3:.4g} is on the lower bound of its prior "
                             f"{pinned.priors['c3'].to_dict()}: widen it with --prior c3=LOW:HIGH"]


def test_a_poor_fit_without_a_drive_points_to_the_forcing():
    # A driven record read as a free swing ("# forcing: none" where the rig was
    # driven): once, the hints named --window, --start and diagnose, never the
    # forcing, which alone mends it.
    from bayespend.inference.verdict import fit_verdict

    times = np.arange(301) * 0.01
    record = bp.synthetic_record(bp.PAPER_PARAMS, DRIVE, times, noise_sd=NOISE, seed=5)
    free = LogPosterior(Experiment(record, bp.NoForcing(), initial_state="rest"))
    result = fit(free, bp.PAPER_PARAMS)
    verdict = fit_verdict(free, result)
    assert verdict.verdict in ("poor", "failed"), verdict.lines
    assert any("--forcing if the rig was driven" in line for line in verdict.lines), verdict.lines
    # With the drive given the same record fits, and no hint names the forcing.
    driven = LogPosterior(Experiment(record, DRIVE))
    lines = fit_verdict(driven, fit(driven, bp.PAPER_PARAMS)).lines
    assert not any("--forcing" in line for line in lines), lines


def test_a_default_bound_the_fit_ends_on_is_widened_and_a_given_one_is_kept():
    # Issue 22 item 2, in the library: c2 started 15x too high puts the truth
    # (1.5x below the default prior's lower bound) outside the prior.
    from bayespend.inference.prior_bounds import widen_default_bounds
    from bayespend.inference.verdict import on_bounds

    drive = reference_drive(0.4)
    record = bp.synthetic_record(bp.PAPER_PARAMS, drive, np.arange(0, 10, 0.01),
                                 noise_sd=np.deg2rad(0.2), seed=8)
    start = bp.PAPER_PARAMS.copy()
    k = bp.PARAM_NAMES.index("c2")
    start[k] *= 15
    lp = LogPosterior(Experiment(record, drive), start=start)
    result = fit(lp, start)
    assert on_bounds(lp, result) == [("c2", "lower")]
    widening = widen_default_bounds(lp, result)
    assert [(w["name"], w["side"]) for w in widening.widened] == [("c2", "lower")]
    assert widening.priors == {"c2": pytest.approx((start[k] / 100, start[k] * 10))}
    assert on_bounds(widening.log_posterior, widening.result) == []
    assert widening.result.F < result.F
    # A prior the user gave is the user's: kept, and the fit stays on it.
    kept = widen_default_bounds(lp, result, kept={"c2"})
    assert kept.widened == [] and kept.result is result and kept.log_posterior is lp
