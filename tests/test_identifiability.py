"""What the data determine: contraction, classes, directions, scale degeneracy, constraint.

Two kinds of test:

- unit tests feed :func:`analyse` Gaussian "posterior draws" with a planted
  covariance, for a real :class:`LogPosterior` on a tiny record (it supplies
  names, priors and forcing; its likelihood is never evaluated), so every
  expected number is known in closed form;
- pipeline tests fit short synthetic records and analyse draws of the
  Laplace approximation (``N(fit.theta, fit.covariance)``).  Those draws
  are used instead of emcee because a sample long enough to be trusted
  (50 autocorrelation times, about 4000 steps of 52 walkers) costs 40-90 s
  per record here, and the posteriors of the 20 s forced records are
  Gaussian to high accuracy: every relative sd is below 3 %, over which the
  log transform and the model are close to linear.  Where Laplace is not
  accurate (test (c)) the test says so and why its verdict is still safe.
"""

import json
import math

import numpy as np
import pytest
from scipy.stats import norm

import bayespend as bp
from reference import reference_drive
from bayespend.analysis import identifiability as bi
from bayespend.inference.fit import fit
from bayespend.inference.laplace import fisher_information
from bayespend.inference.experiment import Experiment
from bayespend.inference.likelihood import LogPosterior
from bayespend.sampling.posterior import hdi
from bayespend.model.priors import LogNormal, LogUniform, Normal

DRIVE = reference_drive(0.4)
NOISE = np.deg2rad(0.2)
MU_NAMES = list(bp.PARAM_NAMES)
#: Prior variance of log x under the default log-uniform prior (a factor 10 either side).
DEFAULT_PRIOR_VAR = (2 * np.log(10.0)) ** 2 / 12  # 1.767, sd 1.33


def tiny_lp(forcing=DRIVE, **options):
    """A real LogPosterior on an 11-sample record: names, priors, forcing."""
    times = np.arange(11) * 0.01
    y0 = None if forcing is DRIVE else [0.3, -0.2, 0.4, 0, 0, 0]
    record = bp.synthetic_record(bp.PAPER_PARAMS, forcing, times, y0=y0, noise_sd=NOISE, seed=0)
    return LogPosterior(Experiment(record, forcing), **options)


# -- planted posterior ---------------------------------------------------------------------------

#: Stiff combination planted in the (log N12, log N13) plane: N12 - 0.5 N13.
STIFF = np.array([1.0, -0.5]) / np.hypot(1.0, 0.5)
SLOPPY = np.array([0.5, 1.0]) / np.hypot(1.0, 0.5)
STIFF_SD, SLOPPY_SD = 0.005, 0.5
C2_PRIOR = Normal(0.0025, 0.001)  # c2 sampled as is: exercises the sd / |mean| branch
C2_SD = 1e-4


def planted(n=100_000, seed=0):
    """(lp, draws, cov): B1 well determined, N12 and N13 known only as N12 - 0.5 N13,
    c3 as wide as its prior, c2 (normal prior) well determined, the rest well determined
    with distinct sds (so that the eigenvectors are unambiguous)."""
    lp = tiny_lp(priors={"c2": C2_PRIOR})
    names = lp.names
    sd = np.array([0.02 + 0.001 * i for i in range(len(names))])
    sd[names.index("B1")] = 0.03
    sd[names.index("c2")] = C2_SD
    sd[names.index("c3")] = math.sqrt(DEFAULT_PRIOR_VAR)
    cov = np.diag(sd**2)
    block = [names.index("N12"), names.index("N13")]
    cov[np.ix_(block, block)] = (STIFF_SD**2 * np.outer(STIFF, STIFF)
                                 + SLOPPY_SD**2 * np.outer(SLOPPY, SLOPPY))
    rng = np.random.default_rng(seed)
    draws = rng.multivariate_normal(lp.to_theta(), cov, size=n)
    return lp, draws, cov


@pytest.fixture(scope="module")
def planted_case():
    lp, draws, cov = planted()
    return lp, draws, cov, bi.analyse(draws, lp)


def test_prior_variance_of_each_prior_kind():
    lp = tiny_lp(ar1=True, priors={"B1": LogNormal(0.27, 0.1), "c2": Normal(0.0025, 0.001)})
    var = dict(zip(lp.names, bi.prior_variance(lp)))
    assert var["B2"] == pytest.approx(DEFAULT_PRIOR_VAR, rel=1e-12)       # LogUniform, log bounds
    assert var["sigma"] == pytest.approx(np.log(1e5) ** 2 / 12, rel=1e-12)  # LogUniform(1e-5, 1)
    assert var["ar1"] == pytest.approx(0.999**2 / 12, rel=1e-12)           # Uniform(0, 0.999)
    assert var["B1"] == pytest.approx(0.01, rel=1e-12)                     # LogNormal log_sd^2
    assert var["c2"] == pytest.approx(1e-6, rel=1e-12)                     # Normal sd^2


def test_contraction_and_relative_sd_match_the_planted_covariance(planted_case):
    lp, _, cov, res = planted_case
    prior_var = bi.prior_variance(lp)
    # n = 100 000 draws: a sample variance is off by sqrt(2 / n) = 0.45 % (sd),
    # a sample sd by 0.22 %; the tolerances are about 6 of those sds.
    for i, name in enumerate(lp.names):
        assert res.contraction[name] == pytest.approx(1 - cov[i, i] / prior_var[i],
                                                      abs=0.03 * cov[i, i] / prior_var[i]), name
    assert res.contraction["c3"] == pytest.approx(0.0, abs=0.03)
    assert res.contraction["N13"] == pytest.approx(1 - 0.2 / DEFAULT_PRIOR_VAR, abs=0.005)
    assert res.rel_sd["B1"] == pytest.approx(0.03, rel=0.015)           # log-scale: sd of log x
    assert res.rel_sd["N12"] == pytest.approx(math.sqrt(cov[3, 3]), rel=0.015)
    assert res.rel_sd["c2"] == pytest.approx(C2_SD / 0.0025, rel=0.015)  # sd / |mean|
    # Conditional sd 1 / sqrt(P_ii) of the planted block, in closed form.
    precision = np.linalg.inv(cov)
    assert res.conditional_rel_sd["N12"] == pytest.approx(precision[3, 3] ** -0.5, rel=0.015)
    assert res.conditional_rel_sd["N12"] < 0.02 < 0.2 < res.rel_sd["N12"]
    np.testing.assert_allclose(res.correlation[3, 4], cov[3, 4] / math.sqrt(cov[3, 3] * cov[4, 4]),
                               atol=0.01)
    assert res.correlation.shape == (lp.n_dim, lp.n_dim)


def test_directions_recover_the_planted_stiff_combination(planted_case):
    lp, _, _, res = planted_case
    assert len(res.directions) == 12
    sds = [d.rel_sd for d in res.directions]
    assert sds == sorted(sds)  # stiffest first
    stiff = res.directions[0]
    # The other parameters mix in at about sqrt(lam1 lam2 / n) / (lam2 - lam1) < 1e-3,
    # far below the 0.05 cut, so exactly the two planted weights remain.
    assert list(stiff.coefficients) == ["N12", "N13"]
    assert stiff.coefficients["N12"] == pytest.approx(1.0)
    assert stiff.coefficients["N13"] == pytest.approx(-0.5, abs=0.01)
    assert stiff.label == "N12 - 0.5 N13"
    assert stiff.rel_sd == pytest.approx(STIFF_SD, rel=0.03)
    assert res.sloppiest.label == "c3"
    assert res.sloppiest.rel_sd == pytest.approx(math.sqrt(DEFAULT_PRIOR_VAR), rel=0.02)
    # The planted sloppy partner: 0.5 N12 + N13 at sd 0.5.
    sloppy = next(d for d in res.directions if set(d.coefficients) == {"N12", "N13"}
                  and d is not stiff)
    assert sloppy.label == "0.5 N12 + N13"
    assert sloppy.rel_sd == pytest.approx(SLOPPY_SD, rel=0.02)


def test_label_signs_and_rounding():
    label = bi._label
    assert label({"N12": 1.0, "N13": -1.0, "M3": 0.98}) == "N12 - N13 + 0.98 M3"
    assert label({"c1": 1.0, "c3": 0.9}) == "c1 + 0.9 c3"
    assert label({"B1": -0.25, "B2": 1.0}) == "-0.25 B1 + B2"
    d = bi._direction(np.array([0.3, -0.9, 0.01]), ["a", "b", "c"], 4.0, 0.05)
    assert d.coefficients == pytest.approx({"a": -1 / 3, "b": 1.0})  # largest made +1, c cut
    assert d.label == "-0.33 a + b" and d.rel_sd == 2.0


def test_classes_follow_the_thresholds(planted_case):
    lp, draws, _, res = planted_case
    expected = {name: "well_determined" for name in lp.names}
    expected.update(N12="combination_only", N13="combination_only", c3="not_determined")
    assert res.classes == expected
    # N12: contraction 0.97, rel sd 0.22; N13: contraction 0.887, rel sd 0.45.
    loose = bi.analyse(draws, lp, thresholds={"rel_sd": 0.5})
    assert loose.classes["N12"] == "well_determined"
    assert loose.classes["N13"] == "combination_only"  # contraction below 0.9
    assert loose.classes["c3"] == "not_determined"
    strict = bi.analyse(draws, lp, thresholds={"rel_sd": 0.005})
    assert strict.classes["B1"] == "not_determined"  # rel sd 0.03, uncorrelated
    assert strict.classes["N12"] == "not_determined"  # conditional rel sd 0.0056
    assert res.thresholds == bi.THRESHOLDS and loose.thresholds["rel_sd"] == 0.5
    with pytest.raises(ValueError, match="unknown key"):
        bi.analyse(draws, lp, thresholds={"relsd": 0.1})
    text = " ".join(res.cannot_determine)
    assert "c3: the posterior is hardly narrower than its prior" in text
    assert "N12 on its own" in text and "combination with N13" in text


def test_a_tight_prior_alone_is_not_determination():
    # Data that say nothing (posterior = a tight normal prior of 5 % sd): small
    # relative sd, but no contraction, so not determined.
    lp = tiny_lp(priors={"c2": Normal(0.0025, 0.000125)})
    rng = np.random.default_rng(3)
    theta = lp.to_theta()
    sd = np.full(lp.n_dim, 0.01)
    sd[lp.names.index("c2")] = 0.000125
    draws = theta + sd * rng.standard_normal((20_000, lp.n_dim))
    res = bi.analyse(draws, lp)
    assert res.rel_sd["c2"] == pytest.approx(0.05, rel=0.03)
    assert abs(res.contraction["c2"]) < 0.05
    assert res.classes["c2"] == "not_determined"
    assert res.classes["c1"] == "well_determined"


def test_fisher_comparison(planted_case):
    lp, draws, cov, res = planted_case
    prior_precision = 1 / bi.prior_variance(lp)
    fisher = np.linalg.inv(cov) - np.diag(prior_precision)  # c3 row: zero information
    assert fisher[11, 11] == pytest.approx(0.0, abs=1e-9)
    out = bi.analyse(draws, lp, fisher=fisher)
    for name, row in out.fisher.items():
        assert row["ratio"] == pytest.approx(1.0, abs=0.015), name  # sample sd to 0.22 %
    assert out.fisher["c3"]["fisher_sd"] == pytest.approx(math.sqrt(DEFAULT_PRIOR_VAR), rel=1e-9)
    half = bi.analyse(draws, lp, fisher=4 * np.linalg.inv(cov) - np.diag(prior_precision))
    assert half.fisher["B1"]["ratio"] == pytest.approx(2.0, rel=0.015)
    assert res.fisher is None
    with pytest.raises(ValueError, match="fisher must be"):
        bi.analyse(draws, lp, fisher=np.eye(3))


def test_scale_degeneracy_from_the_draws():
    lp = tiny_lp()  # forced: not degenerate by analysis, only by the draws
    rng = np.random.default_rng(4)
    theta = lp.to_theta()
    base = np.diag((0.01 + 0.001 * np.arange(lp.n_dim)) ** 2)
    ones = np.zeros(lp.n_dim)
    ones[:12] = 1 / math.sqrt(12)

    def run(direction, sd):
        cov = base + sd**2 * np.outer(direction, direction)
        return bi.analyse(rng.multivariate_normal(theta, cov, size=20_000), lp)

    scaled = run(ones, 1.0)  # sd 1.0 against at most 0.021: ratio about 48
    assert scaled.scale_degenerate and scaled.remedy == bi.SCALE_REMEDY
    assert scaled.scale_angle < 1.0 and scaled.scale_ratio > 10
    assert set(scaled.sloppiest.coefficients) == set(MU_NAMES)
    assert "deg from the all-equal direction" in scaled.scale_reason
    assert any("overall scale of mu" in s for s in scaled.cannot_determine)
    weak = run(ones, 0.1)  # the right direction, but only 5 times the next: not degenerate
    assert weak.scale_angle < 2.0 and weak.scale_ratio < 10
    assert not weak.scale_degenerate and weak.remedy is None
    pair = np.zeros(lp.n_dim)
    pair[:2] = 1 / math.sqrt(2)  # B1 + B2: sloppy, but 66 deg from the all-equal direction
    other = run(pair, 1.0)
    assert other.scale_angle == pytest.approx(math.degrees(math.acos(2 / math.sqrt(24))), abs=1.0)
    assert not other.scale_degenerate


def test_scale_degeneracy_of_a_free_swing_by_analysis():
    # Isotropic draws, nothing degenerate in them: rule (a) alone decides.
    rng = np.random.default_rng(5)
    free = tiny_lp(forcing=bp.NoForcing())
    draws = free.to_theta() + 0.01 * rng.standard_normal((2000, free.n_dim))
    res = bi.analyse(draws, free)
    assert res.scale_degenerate and "free swing" in res.scale_reason
    assert res.scale_angle > 10  # the draws alone would not say so
    fixed = tiny_lp(forcing=bp.NoForcing(), fixed={"M1": 11.02})
    res = bi.analyse(fixed.to_theta() + 0.01 * rng.standard_normal((2000, fixed.n_dim)), fixed)
    assert not res.scale_degenerate and "M1 fixed" in res.scale_reason
    assert "M1" not in res.mu_names and len(res.directions) == 11


def test_physical_reading_and_constraint(planted_case):
    lp, draws, _, res = planted_case
    x = np.exp(draws)
    c = x[:, 3] / x[:, 7] - x[:, 4] / x[:, 8]  # N12/M2 - N13/M3 from the columns directly
    assert res.constraint["expression"] == "N12/M2 - N13/M3"
    assert res.constraint["mean"] == pytest.approx(c.mean(), rel=1e-9)
    assert (res.constraint["hdi_3%"], res.constraint["hdi_97%"]) == pytest.approx(hdi(c), rel=1e-9)
    # N13 planted with sd 0.45 in log: the constraint is wide and covers 0.
    assert res.constraint_covers_zero is True
    l1 = bp.GRAVITY * x[:, 3] / x[:, 7]
    assert res.physical["l1[12]"]["mean"] == pytest.approx(l1.mean(), rel=1e-9)
    assert set(res.physical) == set(bp.recoverable_combinations(bp.PAPER_PARAMS))
    assert "centre-of-mass positions and inertias" in res.cannot_determine[0]


def test_two_links_have_no_constraint():
    mu = bp.physical_to_params([1.0, 0.5], [0.1, 0.1], [0.2], [0.01, 0.005], [0.01, 0.002])
    record = bp.synthetic_record(mu, DRIVE, np.arange(11) * 0.01, noise_sd=NOISE, seed=0)
    lp = LogPosterior(Experiment(record, DRIVE), start=mu)
    draws = lp.to_theta() + 0.01 * np.random.default_rng(6).standard_normal((2000, lp.n_dim))
    res = bi.analyse(draws, lp)
    assert res.constraint is None and res.constraint_covers_zero is None
    assert res.to_dict()["constraint"] is None
    assert set(res.physical) == {"l1[12]", "S1", "S2", "B1", "B2", "c1", "c2"}


def test_to_dict_is_the_identifiability_json(planted_case):
    lp, draws, cov, _ = planted_case
    res = bi.analyse(draws, lp, fisher=np.linalg.inv(cov))
    data = json.loads(json.dumps(res.to_dict(), allow_nan=False))
    assert {"parameters", "directions", "scale_degenerate", "constraint", "physical",
            "thresholds", "fisher", "cannot_determine", "remedy"} <= set(data)
    assert list(data["parameters"]) == lp.names
    assert data["parameters"]["N12"]["class"] == "combination_only"
    assert data["parameters"]["c3"]["contraction"] == pytest.approx(res.contraction["c3"])
    assert data["directions"][0]["label"] == "N12 - 0.5 N13"
    assert data["directions"][0]["coefficients"]["N13"] == pytest.approx(-0.5, abs=0.01)
    assert data["scale_degenerate"] is False
    assert set(data["constraint"]) >= {"expression", "mean", "hdi_3%", "hdi_97%"}
    assert data["constraint"]["expression"] == "N12/M2 - N13/M3"
    assert set(data["physical"]["S1"]) == {"mean", "hdi_3%", "hdi_97%"}
    assert data["thresholds"]["contraction"] == 0.9
    lines = res.summary_lines()
    assert all(isinstance(line, str) for line in lines)
    text = "\n".join(lines)
    assert "| N12 | combination only |" in text and "| c3 | not determined |" in text
    assert "| 1 | N12 - 0.5 N13 |" in text
    assert "`N12/M2 - N13/M3`" in text and "covers 0" in text
    assert "contraction >= 0.9 and relative sd <= 0.1" in text


def test_bad_draws_are_rejected():
    lp = tiny_lp()
    with pytest.raises(ValueError, match=r"draws must have shape \(n_draws, 13\)"):
        bi.analyse(np.zeros((100, 12)), lp)
    with pytest.raises(ValueError, match="need more than 14 draws"):
        bi.analyse(np.tile(lp.to_theta(), (14, 1)), lp)
    bad = np.tile(lp.to_theta(), (100, 1))
    bad[3, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        bi.analyse(bad, lp)


def test_hdi_is_the_highest_density_interval():
    rng = np.random.default_rng(7)
    low, high = hdi(rng.standard_normal(200_000))
    z = norm.ppf(0.97)  # 1.8808: symmetric, so the HDI is the central interval
    # Quantile estimates at n = 2e5 have an sd of about 0.006.
    assert (low, high) == pytest.approx((-z, z), abs=0.03)
    # Skewed: the HDI of an exponential starts at 0 and ends at -log(0.06) = 2.81,
    # where the equal-tailed interval would be [0.030, 3.51].
    low, high = hdi(rng.exponential(size=200_000))
    assert low == pytest.approx(0.0, abs=0.01) and high == pytest.approx(-np.log(0.06), abs=0.03)
    # At 50 % the width is what is well defined (the position of so flat an optimum is not).
    low, high = hdi(rng.standard_normal(50_000), prob=0.5)
    assert high - low == pytest.approx(2 * norm.ppf(0.75), abs=0.02)
    with pytest.raises(ValueError, match="1-D"):
        hdi(np.zeros((10, 2)))
    with pytest.raises(ValueError, match="prob"):
        hdi(np.arange(10.0), prob=1.0)


def test_run_length_warning():
    assert bi.run_length_warning([10.0, 20.0], 1000) is None  # exactly 50 tau
    message = bi.run_length_warning([10.0, 20.0], 999, names=["a", "b"])
    assert "999 steps" in message and "20.0 steps (b)" in message and "1000 steps" in message
    assert "could not be estimated for b" in bi.run_length_warning([1.0, np.nan], 10**6,
                                                                  names=["a", "b"])
    with pytest.raises(ValueError):
        bi.run_length_warning([], 10)


# -- the real pipeline -------------------------------------------------------------------------

def laplace_analysis(lp, start, *, seed=0, n_draws=20_000):
    result = fit(lp, start, final_nelder_mead=False)  # LM optimum; NM only re-polishes it
    assert result.converged, result.message
    fisher = fisher_information(lp, result.theta)
    draws = bi.laplace_draws(result, n_draws, seed=seed)
    return result, fisher, bi.analyse(draws, lp, fisher=fisher)


@pytest.fixture(scope="module")
def free_swing():
    times = np.arange(1001) * 0.01  # 10 s
    record = bp.synthetic_record(bp.PAPER_PARAMS, bp.NoForcing(), times,
                                 y0=[0.3, -0.2, 0.4, 0, 0, 0], noise_sd=NOISE, seed=3)
    lp = LogPosterior(Experiment(record, bp.NoForcing(), initial_state="record"))
    return (lp,) + laplace_analysis(lp, bp.PAPER_PARAMS)


@pytest.fixture(scope="module")
def forced():
    times = np.arange(2001) * 0.01  # 20 s of the reference experiment
    record = bp.synthetic_record(bp.PAPER_PARAMS, DRIVE, times, noise_sd=NOISE, seed=4)
    lp = LogPosterior(Experiment(record, DRIVE))
    return (lp,) + laplace_analysis(lp, bp.PAPER_PARAMS)


def test_free_swing_is_scale_degenerate(free_swing):
    lp, result, fisher, res = free_swing
    assert res.scale_degenerate and "free swing" in res.scale_reason
    assert res.remedy == bi.SCALE_REMEDY
    sloppy = res.sloppiest
    # All 12 weights equal (measured 1 +- 0.002): the common scale of mu.
    assert list(sloppy.coefficients) == MU_NAMES
    np.testing.assert_allclose(list(sloppy.coefficients.values()), 1.0, atol=0.05)
    # Its label names every entry (weights that round to 0.99 or 1.01 show).
    assert [term.split()[-1] for term in sloppy.label.split(" + ")] == MU_NAMES
    assert res.scale_angle < 2.0
    # Only the prior bounds it: along the unit direction the sd is the prior's 1.33.
    assert sloppy.rel_sd == pytest.approx(math.sqrt(DEFAULT_PRIOR_VAR), rel=0.05)
    # The data information itself is singular along that direction (equations homogeneous in mu).
    info = fisher[:12, :12]
    u = np.ones(12) / math.sqrt(12)
    assert u @ info @ u < 1e-8 * np.linalg.eigvalsh(info)[-1]
    # Each entry is known only relative to the others; ratios such as l1 = g N12 / M2 are
    # scale-free and determined, the static moment S1 = M1 / g is not.
    assert all(res.classes[name] == "combination_only" for name in MU_NAMES)
    l1 = res.physical["l1[12]"]
    assert 0.19 < l1["hdi_3%"] < 0.204 < l1["hdi_97%"] < 0.22
    assert res.physical["S1"]["hdi_97%"] / res.physical["S1"]["hdi_3%"] > 3
    assert any("overall scale" in item for item in res.cannot_determine)


def test_forced_reference_record_determines_every_parameter(forced):
    lp, result, fisher, res = forced
    assert set(res.classes.values()) <= set(bi.CLASSES)
    assert set(res.classes) == set(lp.names)
    undetermined = {name for name, c in res.classes.items() if c == "not_determined"}
    assert undetermined <= {"c2", "c3"}
    assert not res.scale_degenerate
    # The Fisher information rebuilt here is exactly the data part of fit's Laplace precision.
    laplace = np.linalg.inv(fisher + np.diag(1 / bi.prior_variance(lp)))
    np.testing.assert_allclose(laplace, result.covariance, rtol=1e-6,
                               atol=1e-9 * np.abs(result.covariance).max())
    # Laplace draws have that covariance: posterior sd / Fisher sd = 1 to the sample
    # error of an sd from 20 000 draws (0.5 %).
    for name, row in res.fisher.items():
        assert row["ratio"] == pytest.approx(1.0, abs=0.03), name


def test_a_short_noisy_record_does_not_determine_c3():
    # 1.5 s at the reference 0.2 deg noise still pins c3 to 9 % (measured: joint-3 damping
    # is visible within a second when the drive whips the light last link), so the record
    # is also noisier, 1 deg: then the joint-3 damping is below the noise.  Laplace gives
    # log c3 an sd of 0.36 (conditional 0.22); an emcee run of 4000 steps on this record
    # gave 1.32 with a tail to the prior bound 1e-5.  The Laplace width is the smaller one
    # (its curvature is taken where the damping acts most), so its "not determined" is
    # the safe side of the verdict.
    times = np.arange(151) * 0.01
    record = bp.synthetic_record(bp.PAPER_PARAMS, DRIVE, times, noise_sd=np.deg2rad(1.0), seed=5)
    lp = LogPosterior(Experiment(record, DRIVE), priors={"c3": LogUniform(1e-5, 1.0)})
    _, _, res = laplace_analysis(lp, bp.PAPER_PARAMS)
    assert res.classes["c3"] == "not_determined"
    assert res.conditional_rel_sd["c3"] > 0.15  # 0.22, well above the 0.1 threshold
    assert any(item.startswith("c3:") for item in res.cannot_determine)
    assert res.classes["M1"] == "well_determined"  # the record is not useless


#: A rig built from masses and lengths (close to the reference mu), so N12/M2 = N13/M3 exactly.
PHYSICAL_MU = bp.physical_to_params(masses=[2.0, 1.0, 3.2], com=[0.133, 0.195, 0.119],
                                    lengths=[0.204, 0.119], inertias=[0.0603, 0.0714, 0.0027],
                                    damping=[0.1203, 0.0025, 0.0028])


@pytest.mark.parametrize("raise_n13, covers", [(1.0, True), (1.3, False)])
def test_constraint_interval_separates_physical_from_unphysical(raise_n13, covers):
    mu = PHYSICAL_MU.copy()
    mu[4] *= raise_n13
    assert bp.constraint_residuals(mu)["N12/M2 - N13/M3"] == pytest.approx(
        0.0 if covers else -0.3 * mu[3] / mu[7], abs=1e-12)
    record = bp.synthetic_record(mu, DRIVE, np.arange(2001) * 0.01, noise_sd=NOISE, seed=11)
    lp = LogPosterior(Experiment(record, DRIVE), start=mu)
    _, _, res = laplace_analysis(lp, mu)
    c = res.constraint
    assert res.constraint_covers_zero is covers
    half_width = (c["hdi_97%"] - c["hdi_3%"]) / 2  # about 4e-5 s^2
    truth = bp.constraint_residuals(mu)["N12/M2 - N13/M3"]
    # The interval holds the truth (a 94 % interval: 6 % risk for a given seed, fixed here);
    # the unphysical offset -0.0062 s^2 lies about 150 half-widths from 0.
    assert c["hdi_3%"] <= truth <= c["hdi_97%"]
    assert half_width < 1e-4
