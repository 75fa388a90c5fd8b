"""F(mu), the Gaussian and AR(1) likelihoods, priors and the log posterior."""

import dataclasses

import numpy as np
import pytest
from scipy.stats import multivariate_normal

import bayespend as bp
from reference import reference_drive
from bayespend.inference.experiment import Experiment, state_from_record
from bayespend.inference.likelihood import LogPosterior
from bayespend.model.priors import LogUniform, Normal, Uniform

from rounding import lane_bounds, log_likelihood_bound

TIMES = np.arange(1001) * 0.01
DRIVE = reference_drive(0.4)
NOISE = np.deg2rad(0.2)


@pytest.fixture(scope="module")
def record():
    return bp.synthetic_record(bp.PAPER_PARAMS, DRIVE, TIMES, noise_sd=NOISE, seed=3)


def true_theta(lp, **extra):
    return lp.to_theta({**bp.params_to_dict(bp.PAPER_PARAMS), **extra})


def test_sum_of_squares_is_the_reference_criterion(record):
    lp = LogPosterior(Experiment(record, DRIVE))
    mu = bp.PAPER_PARAMS * 1.01
    theta = lp.to_theta({**bp.params_to_dict(mu), "sigma": NOISE})
    direct = np.sum((bp.simulate(mu, DRIVE, TIMES).angles - record.angles) ** 2)
    assert lp.sum_of_squares(theta[None])[0] == pytest.approx(direct, rel=1e-12)
    np.testing.assert_allclose(lp.residuals(theta)[0],
                               record.angles - bp.simulate(mu, DRIVE, TIMES).angles, atol=1e-15)


def test_shared_sigma_log_likelihood_closed_form(record):
    lp = LogPosterior(Experiment(record, DRIVE))
    assert lp.names == list(bp.PARAM_NAMES) + ["sigma"]
    theta = true_theta(lp, sigma=0.004)
    F = lp.sum_of_squares(theta[None])[0]
    N = record.angles.size
    expected = -N * np.log(0.004) - F / (2 * 0.004**2) - 0.5 * N * np.log(2 * np.pi)
    assert lp.log_likelihood_pointwise(theta[None])["record"].sum() == pytest.approx(expected, rel=1e-12)
    # The posterior adds the log-uniform prior densities (flat in log x).
    prior = sum(-np.log(np.log(100.0)) for _ in range(12)) - np.log(np.log(1e5))
    assert lp(theta[None])[0] == pytest.approx(expected + prior, rel=1e-12)


def test_per_channel_and_known_noise(record):
    per = LogPosterior(Experiment(record, DRIVE), noise="per_channel")
    assert per.names[-3:] == ["sigma1", "sigma2", "sigma3"]
    sig = [0.003, 0.004, 0.005]
    theta = true_theta(per, sigma1=sig[0], sigma2=sig[1], sigma3=sig[2])
    r = per.residuals(theta)[0]
    expected = sum(-r.shape[0] * np.log(s) - np.sum(r[:, i] ** 2) / (2 * s * s)
                   for i, s in enumerate(sig)) - 0.5 * r.size * np.log(2 * np.pi)
    assert per.log_likelihood_pointwise(theta[None])["record"].sum() == pytest.approx(expected, rel=1e-12)
    known = LogPosterior(Experiment(record, DRIVE), noise="known", noise_sd=sig)
    assert known.names == list(bp.PARAM_NAMES)
    theta_known = true_theta(known)
    assert known.log_likelihood_pointwise(theta_known[None])["record"].sum() == pytest.approx(
        expected, rel=1e-12)


def test_ar1_likelihood_is_the_gaussian_process_density():
    # On an irregular grid the AR(1)/Ornstein-Uhlenbeck factorisation must
    # equal the multivariate normal with covariance sigma^2 a^(|t_i - t_j| / dt).
    rng = np.random.default_rng(0)
    times = np.sort(rng.uniform(0, 2, 60))
    record = bp.synthetic_record(bp.PAPER_PARAMS, DRIVE, times, noise_sd=NOISE, seed=1)
    lp = LogPosterior(Experiment(record, DRIVE), ar1=True)
    assert lp.names[-2:] == ["sigma", "ar1"]
    theta = true_theta(lp, sigma=0.004, ar1=0.7)
    r = lp.residuals(theta)[0]
    dt = np.median(np.diff(times))
    cov = 0.004**2 * 0.7 ** (np.abs(times[:, None] - times[None, :]) / dt)
    expected = sum(multivariate_normal(np.zeros(times.size), cov).logpdf(r[:, i]) for i in range(3))
    assert lp.log_likelihood_pointwise(theta[None])["record"].sum() == pytest.approx(expected, rel=1e-10)


def test_joint_likelihood_is_the_sum_over_records():
    runs = []
    for k, freq in enumerate((0.4, 0.6)):
        drive = bp.SquareWave(2.0, freq, 0.163)
        runs.append(Experiment(bp.synthetic_record(bp.PAPER_PARAMS, drive, TIMES[:301],
                                                   noise_sd=NOISE, seed=k), drive, name=f"f{freq}"))
    joint = LogPosterior(runs)
    theta = true_theta(joint, sigma=NOISE)
    parts = [LogPosterior(e) for e in runs]
    pointwise = joint.log_likelihood_pointwise(theta[None])
    assert set(pointwise) == {"f0.4", "f0.6"}
    total = sum(p.log_likelihood_pointwise(theta[None])[e.name].sum() for p, e in zip(parts, runs))
    assert sum(v.sum() for v in pointwise.values()) == pytest.approx(total, rel=1e-12)
    assert joint.sum_of_squares(theta[None])[0] == pytest.approx(
        sum(p.sum_of_squares(theta[None])[0] for p in parts), rel=1e-12)
    with pytest.raises(ValueError, match="names must differ"):
        LogPosterior([Experiment(runs[0].record, DRIVE), Experiment(runs[1].record, DRIVE)])


def test_priors_fixed_parameters_and_support(record):
    lp = LogPosterior(Experiment(record, DRIVE), fixed={"c3": 0.0028, "B1": 0.2705},
                      priors={"c1": LogUniform(0.01, 1.0)})
    assert "c3" not in lp.names and "B1" not in lp.names and lp.n_dim == 11
    theta = true_theta(lp, sigma=NOISE)
    assert np.isfinite(lp(theta[None])[0])
    np.testing.assert_allclose(lp.mu(theta), bp.PAPER_PARAMS)
    outside = theta.copy()
    outside[lp.names.index("c1")] = np.log(2.0)
    assert lp(outside[None])[0] == -np.inf
    with pytest.raises(ValueError, match="c1 = 5.0 is outside its prior"):
        lp.to_theta({"c1": 5.0})
    with pytest.raises(ValueError, match="cannot fix unknown parameter 'X1'"):
        LogPosterior(Experiment(record, DRIVE), fixed={"X1": 1.0})


def test_unrealisable_mu_has_zero_density_without_simulating(record):
    lp = LogPosterior(Experiment(record, DRIVE))
    bad = dict(bp.params_to_dict(bp.PAPER_PARAMS), N12=0.22, sigma=NOISE)  # N12^2 > B1 B2
    theta = lp.to_theta(bad)
    evaluations = lp.n_failed
    assert lp(np.stack([theta, true_theta(lp, sigma=NOISE)]))[0] == -np.inf
    assert lp.n_failed == evaluations  # rejected by the prior, not by a failed simulation
    assert not bp.check_realisable(lp.mu(theta)).realisable


def test_vectorised_equals_single(record):
    lp = LogPosterior(Experiment(record, DRIVE))
    rng = np.random.default_rng(2)
    thetas = true_theta(lp, sigma=NOISE) + 0.001 * rng.standard_normal((5, lp.n_dim))
    batch = lp(thetas)
    single = np.array([lp.single(t) for t in thetas])
    # The batch runs in the lanes, single through the scalar kernel: they
    # differ by rounding alone, bounded from the arithmetic (tests/rounding.py),
    # not from one processor's run (1.1e-12 relative on one, 1e-15 on another).
    sigma = lp.to_natural(thetas)["sigma"]
    for k, theta in enumerate(thetas):
        mu = lp.mu(theta[None])[0]
        alone = bp.simulate(mu, DRIVE, TIMES)
        angle_bound, _ = lane_bounds(mu, alone)
        pointwise = lp.log_likelihood_pointwise(theta[None])["record"]
        bound = log_likelihood_bound(lp.residuals(theta)[0], sigma[k], angle_bound, pointwise)
        assert abs(batch[k] - single[k]) <= bound, (k, batch[k] - single[k], bound)
        # Rounding's share, below what a wrong simulation (1e-6 rad or more) costs.
        assert angle_bound < 1e-7
    with pytest.raises(ValueError, match="13 columns"):
        lp(thetas[:, :5])


def test_free_swing_initial_state_from_record_or_estimated():
    y0 = np.array([0.4, -0.2, 0.3, 0.0, 0.5, -0.5])
    record = bp.synthetic_record(bp.PAPER_PARAMS, None, TIMES[:501], y0=y0, noise_sd=NOISE,
                                 seed=4, include_rates=False)
    read = state_from_record(record, 0)
    # A quadratic through the first 11 samples, read at the first: the
    # least-squares sd of its value is 0.76 sigma and of its slope
    # 0.35 sigma / dt = 0.12 rad/s; bounds of 3 sd.
    assert np.max(np.abs(read[:3] - y0[:3])) < 3 * 0.76 * NOISE
    assert np.max(np.abs(read[3:] - y0[3:])) < 3 * 0.12
    with_rates = bp.Record(times=record.times, angles=record.angles,
                           rates=np.tile(y0[3:], (record.n_samples, 1)))
    np.testing.assert_array_equal(state_from_record(with_rates, 0)[3:], y0[3:])
    # By default a free swing's start state is estimated (about the value read off).
    auto = LogPosterior(Experiment(record, bp.NoForcing(), name="swing"))
    assert auto.experiments[0].initial_state == "estimate" and len(auto.state_names) == 6
    read_only = LogPosterior(Experiment(record, bp.NoForcing(), initial_state="record",
                                        name="swing"))
    assert read_only.state_names == []
    estimated = LogPosterior(Experiment(record, bp.NoForcing(), initial_state="estimate",
                                        name="swing"))
    assert estimated.state_names == ["swing:psi1@0", "swing:psi2@0", "swing:psi3@0",
                                     "swing:omega1@0", "swing:omega2@0", "swing:omega3@0"]
    assert isinstance(estimated.priors["swing:omega2@0"], Normal)
    exact = estimated.to_theta({**bp.params_to_dict(bp.PAPER_PARAMS), "sigma": NOISE,
                                **dict(zip(estimated.state_names, y0))})
    F_exact = estimated.sum_of_squares(exact[None])[0]
    # At the true state the misfit is the noise alone.
    assert F_exact / (record.angles.size * NOISE**2) == pytest.approx(1.0, abs=0.1)


def test_windowed_likelihood_restarts_each_window():
    # A free swing at large amplitude is chaotic: a 0.1 % error in M1 leaves
    # the whole-record simulation far off, while 2 s windows restarted from
    # the record stay close to the data.  (Scaling all of mu would change
    # nothing: the free swing is homogeneous in mu.)
    y0 = np.array([1.2, -1.5, 2.0, 0.0, 0.0, 0.0])
    times = np.arange(2001) * 0.01
    record = bp.synthetic_record(bp.PAPER_PARAMS, None, times, y0=y0, noise_sd=NOISE, seed=6,
                                 include_rates=True)
    mu = dict(bp.params_to_dict(bp.PAPER_PARAMS), M1=bp.PAPER_PARAMS[6] * 1.001)
    whole = LogPosterior(Experiment(record, bp.NoForcing(), initial_state=y0))
    windows = LogPosterior(Experiment(record, bp.NoForcing(), initial_state=y0, window=2.0))
    assert list(windows.experiments[0].window_starts) == list(range(0, 2000, 200))
    F_whole = whole.sum_of_squares(whole.to_theta({**mu, "sigma": NOISE})[None])[0]
    F_windows = windows.sum_of_squares(windows.to_theta({**mu, "sigma": NOISE})[None])[0]
    noise_F = record.angles.size * NOISE**2
    # Measured: 20 and 1.6 times the noise alone.
    assert F_whole > 10 * noise_F
    assert F_windows < 2 * noise_F
    estimated = LogPosterior(Experiment(record, bp.NoForcing(), initial_state=y0, window=5.0,
                                        window_states="estimate"))
    assert len(estimated.state_names) == 3 * 6
    assert estimated.state_names[0] == "record:psi1@5"


# -- free extension coefficients ------------------------------------------------------------

def test_free_extensions_predict_what_the_simulator_gives(record):
    free = ["coulomb_friction[2]", "forcing_phase", "sensor_offset[1]", "sensor_gain[3]"]
    lp = LogPosterior(Experiment(record, DRIVE), free_extensions=free,
                      extensions={"quadratic_drag": [0.0, 0.0, 1e-3]})
    assert lp.names == list(bp.PARAM_NAMES) + free + ["sigma"]
    values = {"coulomb_friction[2]": 0.01, "forcing_phase": 0.05, "sensor_offset[1]": 0.01,
              "sensor_gain[3]": -0.02}
    other = {**values, "forcing_phase": -0.1}
    thetas = np.stack([true_theta(lp, **values), true_theta(lp, **other)])
    predictions, ok = lp.predict(thetas)
    assert ok.all()
    for row, chosen in enumerate((values, other)):
        run = bp.simulate(bp.PAPER_PARAMS, DRIVE, TIMES, extensions={
            "coulomb_friction": [0, chosen["coulomb_friction[2]"], 0],
            "forcing_phase": chosen["forcing_phase"],
            "sensor_offset": [chosen["sensor_offset[1]"], 0, 0],
            "sensor_gain": [0, 0, chosen["sensor_gain[3]"]],
            "quadratic_drag": [0.0, 0.0, 1e-3]})
        np.testing.assert_allclose(predictions[0][row], run.measured_angles, rtol=0, atol=1e-14)
    # The states behind the measured angles are the simulator's, before the sensors.
    angles, rates = lp.trajectories(thetas[0])[0]
    np.testing.assert_allclose(angles * [1, 1, 0.98] + [0.01, 0, 0], predictions[0][0], atol=1e-14)


def test_a_negative_friction_is_outside_the_model(record):
    lp = LogPosterior(Experiment(record, DRIVE), free_extensions=["coulomb_friction[1]"])
    theta = true_theta(lp, sigma=NOISE)
    theta[lp.names.index("coulomb_friction[1]")] = -1e-3
    _, ok = lp.predict(theta[None])
    assert not ok[0]
    assert lp(theta[None])[0] == -np.inf


def test_a_negative_damping_within_a_widened_prior_has_zero_density_not_an_exception(record):
    # The simulators refuse c1 < 0; a walker (or an optimiser's step) there gets -inf.
    lp = LogPosterior(Experiment(record, DRIVE), priors={"c1": Uniform(-1.0, 1.0)})
    theta = true_theta(lp, sigma=NOISE)
    theta[lp.names.index("c1")] = -0.5
    failed = lp.n_failed
    assert lp(np.stack([theta, true_theta(lp, sigma=NOISE)]))[0] == -np.inf
    assert np.isfinite(lp(true_theta(lp, sigma=NOISE)[None])[0])
    assert lp.n_failed == failed  # refused before any simulation
    predictions, ok = lp.predict(theta[None])
    assert not ok[0] and np.isnan(predictions[0]).all()
    assert lp.sum_of_squares(theta[None])[0] == np.inf


@pytest.mark.parametrize("fixed, match", [
    ({"c1": -0.5}, "c1=-0.5: a damping c_i must not be negative"),
    ({"B2": 0.0}, "B2=0: an inertia B_i must be positive"),
    ({"M1": np.nan}, "M1=nan: must be a finite number"),
])
def test_unphysical_fixed_values_are_refused_naming_them(record, fixed, match):
    with pytest.raises(ValueError, match=match):
        LogPosterior(Experiment(record, DRIVE), fixed=fixed)


def test_free_extension_names_are_checked(record):
    for bad in ("coulomb_friction[4]", "friction[1]", "forcing_lag[1]", "sensor_gain"):
        with pytest.raises(ValueError, match="not an extension parameter"):
            LogPosterior(Experiment(record, DRIVE), free_extensions=[bad])


def test_restricted_keeps_the_free_extensions(record):
    lp = LogPosterior(Experiment(record, DRIVE), free_extensions=["forcing_lag"])
    short = lp.restricted(2.0)
    assert short.names == lp.names
    assert short.experiments[0].record.times[-1] <= 2.0


# -- deriving posteriors --------------------------------------------------------------------

def test_derive_changes_only_the_options_given(record):
    lp = LogPosterior(Experiment(record, DRIVE), noise="per_channel", fixed={"c3": 0.0028},
                      priors={"c1": LogUniform(0.01, 1.0)}, max_step=0.005)
    wide = lp.derive(free_extensions=["forcing_lag"], max_step=0.0025)
    assert wide.names == [n for n in lp.names if not n.startswith("sigma")] + [
        "forcing_lag", "sigma1", "sigma2", "sigma3"]
    assert wide.max_step == 0.0025 and wide.fixed == lp.fixed
    assert wide.priors["c1"] == lp.priors["c1"]
    assert wide.options == {**lp.options, "free_extensions": ["forcing_lag"], "max_step": 0.0025}
    direct = LogPosterior(Experiment(record, DRIVE), noise="per_channel", fixed={"c3": 0.0028},
                          priors={"c1": LogUniform(0.01, 1.0)}, max_step=0.0025,
                          free_extensions=["forcing_lag"])
    theta = wide.to_theta({**bp.params_to_dict(bp.PAPER_PARAMS), "forcing_lag": 0.01,
                           "sigma1": NOISE, "sigma2": NOISE, "sigma3": NOISE})
    assert wide(theta[None])[0] == direct(theta[None])[0]
    short = lp.derive(experiments=[Experiment(record.select(end=3.0), DRIVE, name="short")])
    assert [e.name for e in short.experiments] == ["short"] and short.names == lp.names
    with pytest.raises(TypeError, match="unknown option.*noise_level"):
        lp.derive(noise_level=0.1)


def test_options_are_a_copy(record):
    lp = LogPosterior(Experiment(record, DRIVE), fixed={"c3": 0.0028})
    options = lp.options
    options["max_step"] = 1.0
    assert lp.options["max_step"] is None and lp.derive().max_step is None


def test_restricted_selects_the_records_and_drops_what_they_no_longer_have(record):
    experiment = Experiment(record, DRIVE, initial_state="estimate", window=2.0,
                            window_states="estimate")
    late = ["record:psi1@4", "record:omega2@6"]
    lp = LogPosterior(experiment, fixed={late[1]: 0.1, "c3": 0.0028},
                      priors={late[0]: Normal(0.0, 0.5), "record:psi1@0": Normal(0.0, 0.2)})
    short = lp.restricted(3.0)
    cut = short.experiments[0].record
    selected = record.select(end=3.0)
    np.testing.assert_array_equal(cut.times, selected.times)
    np.testing.assert_array_equal(cut.angles, selected.angles)
    assert cut.source == record.source and cut.metadata == record.metadata
    assert not any(name.endswith(("@4", "@6", "@8")) for name in short.names_all)
    assert short.fixed == {"c3": 0.0028}
    assert short.priors["record:psi1@0"] == Normal(0.0, 0.2)
    assert short.names == [n for n in lp.names if n in short.names_all]
    with pytest.raises(ValueError, match="fewer than 3 samples"):
        lp.restricted(0.015)


def test_the_likelihood_refuses_a_mass_matrix_that_is_not_definite_somewhere():
    # The check of model.mass_matrix_definite against the eigenvalues on a fine grid.
    rng = np.random.default_rng(11)
    mus = bp.PAPER_PARAMS * np.exp(rng.uniform(-1.0, 1.0, (400, 12)))
    d = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    psi = np.stack(np.meshgrid([0.0], d, d, indexing="ij"), -1).reshape(-1, 3)
    psi[:, 2] += psi[:, 1]
    smallest = np.array([np.linalg.eigvalsh(bp.model.parameters.mass_matrix(mu, psi))[:, 0].min()
                         for mu in mus])
    definite = bp.mass_matrix_definite(mus)
    assert 0.2 < definite.mean() < 0.8  # both kinds are tried
    clear = np.abs(smallest) > 1e-3  # away from the grid's resolution
    np.testing.assert_array_equal(definite[clear], smallest[clear] > 0)
    # Two links: exact (the minimum is at a difference of 0 or pi).
    two = np.array([[1.0, 1.0, 0.999, 1.0, 1.0, 0.1, 0.1], [1.0, 1.0, 1.001, 1.0, 1.0, 0.1, 0.1]])
    np.testing.assert_array_equal(bp.mass_matrix_definite(two), [True, False])
    # An entry of B or N that is not finite gives no definite matrix, whatever the rest.
    bad = np.tile(bp.PAPER_PARAMS, (4, 1))
    bad[0, 0], bad[1, 3], bad[2, 5] = np.inf, np.nan, -np.inf
    np.testing.assert_array_equal(bp.mass_matrix_definite(bad), [False, False, False, True])


def test_points_beyond_the_simulation_cap_run_in_batches_under_it(record, monkeypatch):
    # Once the end of the README's loop: a posterior's 224 draws of a 300-s
    # record asked one simulate_batch for 2.02e7 values, over its cap of 2e7.
    import importlib

    # The modules, not the functions bayespend exports under the same names.
    likelihood_module = importlib.import_module("bayespend.inference.likelihood")
    simulate_module = importlib.import_module("bayespend.simulation.simulate")

    lp = LogPosterior(Experiment(record, DRIVE))
    rng = np.random.default_rng(3)
    thetas = true_theta(lp, sigma=NOISE) + 0.001 * rng.standard_normal((5, lp.n_dim))
    # Each batch run alone, before the cap is lowered: what the chunks must give, bit for bit.
    expected = np.concatenate([lp(thetas[0:2]), lp(thetas[2:4]), lp(thetas[4:5])])
    cap = 2 * TIMES.size * 3  # two simulations of the record
    monkeypatch.setattr(simulate_module, "MAX_SAMPLES", cap)
    monkeypatch.setattr(likelihood_module, "MAX_SAMPLES", cap)
    with pytest.raises(ValueError, match="at most"):
        bp.simulate_batch(lp.mu(thetas), DRIVE, TIMES)
    sizes = []
    real = likelihood_module.simulate_batch

    def counted(mus, *args, **kwargs):
        sizes.append(len(mus))
        return real(mus, *args, **kwargs)

    monkeypatch.setattr(likelihood_module, "simulate_batch", counted)
    np.testing.assert_array_equal(lp(thetas), expected)
    assert sizes == [2, 2, 1]


def test_a_value_fixed_outside_its_prior_is_refused_by_the_posterior_itself(record):
    # The CLI refused --fix M1=-11 ("outside M1's prior"); the library took
    # B1 = 1e6 and a fit of it said "converged".  Now both refuse, in one place.
    from bayespend.inference.likelihood import FixedOutsidePriorError

    experiment = Experiment(record, DRIVE)
    with pytest.raises(FixedOutsidePriorError, match=r"B1=1e\+06: outside B1's prior, which allows"):
        LogPosterior([experiment], fixed={"B1": 1e6})
    # Inside its prior, or inside a prior the caller widened, it is taken.
    assert LogPosterior([experiment], fixed={"B1": bp.PAPER_PARAMS[0]}).fixed["B1"] == bp.PAPER_PARAMS[0]
    wide = LogPosterior([experiment], fixed={"B1": 1e6}, priors={"B1": LogUniform(1.0, 1e7)})
    assert wide.fixed["B1"] == 1e6


def test_a_posterior_estimates_nothing_itself(record, monkeypatch):
    """The start and the smoothed states are made beforehand (issue 21 item 7).

    The Experiment smooths its record once, when it is made; a LogPosterior,
    its derived posteriors and copies of the experiment with other windows
    read off that smoothing. Made to raise, neither the smoother nor the
    regression is called again.
    """
    from bayespend.inference import experiment as experiment_module
    from bayespend.inference import smoothing as smoothing_module
    from bayespend.inference import start as start_module

    free = Experiment(record, bp.NoForcing(), initial_state="estimate", window_states="estimate")
    start = bp.start_from_data(free)
    smoothing = free.smoothed

    def refuse(*args, **kwargs):
        raise AssertionError("estimated again")

    monkeypatch.setattr(experiment_module, "smoothed_states", refuse)
    monkeypatch.setattr(smoothing_module, "smoothed_states", refuse)
    monkeypatch.setattr(start_module, "start_from_data", refuse)
    lp = LogPosterior(free, start=start)
    windowed = lp.derive(experiments=[dataclasses.replace(free, window=2.0)])
    assert windowed.experiments[0].smoothed is smoothing
    assert len(windowed.state_names) == 5 * 6  # 5 windows of 2 s, 6 states each
    # The estimated states are centred on the smoothing's values at each window's start.
    first = windowed.experiments[0].window_starts[1]
    assert windowed.defaults["record:psi2@2"] == smoothing.angles[first, 1]
    assert lp.start_estimate is start
    # The fit's continuation in time: shorter pieces read the whole record's states.
    early = windowed.restricted(5.0)
    assert early.defaults["record:omega3@4"] == windowed.defaults["record:omega3@4"]


def test_a_copy_with_another_record_is_smoothed_again(record):
    e = Experiment(record, DRIVE, initial_state="record")
    shorter = dataclasses.replace(e, record=record.select(end=5.0))
    assert shorter.smoothed is not e.smoothed
    assert shorter.smoothed.times is shorter.record.times
    # Where no state is read off the record, there is nothing to smooth.
    assert Experiment(record, DRIVE).smoothed is None


def test_a_smoothing_of_ones_own_is_what_the_states_are_read_off(record):
    from bayespend.inference.smoothing import smoothed_states

    mine = smoothed_states(record, smoothing=0.25)
    default = Experiment(record, DRIVE, initial_state="record")
    given = Experiment(record, DRIVE, initial_state="record", smoothed=mine)
    assert given.smoothed is mine
    np.testing.assert_array_equal(given.read_states()[0][0, :3], mine.angles[0])
    assert not np.allclose(given.read_states()[0], default.read_states()[0])
    with pytest.raises(TypeError, match="SmoothedStates"):
        Experiment(record, DRIVE, smoothed=np.zeros(3))


def test_a_start_from_the_data_is_made_before_the_posterior(record):
    with pytest.raises(ValueError, match="search_start"):
        LogPosterior(Experiment(record, DRIVE), start="data")
    double_mu = bp.physical_to_params([1.0, 0.6], [0.12, 0.1], [0.25, 0.2], [0.01, 0.004],
                                      [0.002, 0.001])
    double = bp.synthetic_record(double_mu, reference_drive(0.4), TIMES[:300], noise_sd=NOISE, seed=4)
    with pytest.raises(ValueError, match="2 links has no reference values"):
        LogPosterior(Experiment(double, reference_drive(0.4)))
    estimate = bp.equation_error_start(Experiment(double, reference_drive(0.4)))
    lp = LogPosterior(Experiment(double, reference_drive(0.4)), start=estimate)
    assert lp.start_estimate is estimate
