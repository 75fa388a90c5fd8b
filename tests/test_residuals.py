"""Residual diagnostics: noise floor, whiteness, spectrum, cross-correlations, the verdict.

The reference record is the paper's rig under the 0.4 Hz square drive,
sampled at 0.01 s for 100 s (10,001 samples).  Tolerances are in units of the
sampling sd of the quantity tested (measured over seeds, see the comments);
every test uses fixed seeds.
"""

import json
import math

import numpy as np
import pytest
from scipy.special import comb

import bayespend
from bayespend.analysis import regressors, whiteness
from bayespend.analysis import residuals as R
import bayespend.data.noise_floor as noise_floor_module
from bayespend.data.noise_floor import noise_floor

DRIVE_FREQ = 0.4
DT = 0.01


@pytest.fixture(scope="module")
def reference(reference_mu, drive_04hz):
    """Noise-free simulated angles, rates and drive of the reference record (100 s at 0.4 Hz)."""
    times = np.arange(0.0, 100.0 + 1e-9, DT)
    forcing = drive_04hz
    assert forcing.freq == DRIVE_FREQ
    rec = bayespend.synthetic_record(reference_mu, forcing, times, include_rates=True)
    return {"times": times, "clean": np.array(rec.angles), "rates": np.array(rec.rates),
            "drive": forcing.joint_torques(times, 3)[:, 0], "forcing": forcing}


def _analyse(ref, residuals, record_angles, **kw):
    return R.analyse_residuals(ref["times"], residuals, record_angles=record_angles, rates=ref["rates"],
                               angles_sim=ref["clean"], drive=ref["drive"], drive_freq=DRIVE_FREQ, **kw)


# -- noise floor --------------------------------------------------------------------------------

def test_divided_difference_weights_reduce_to_binomial_on_a_uniform_grid():
    w = noise_floor_module._difference_weights(np.linspace(0.0, 1.3, 20), 4)
    expected = np.array([1, -4, 6, -4, 1]) / math.sqrt(comb(8, 4))
    assert np.allclose(np.abs(w), np.abs(expected), atol=1e-12)
    assert np.allclose(w * np.sign(w[:, :1]), expected * np.sign(expected[0]), atol=1e-12)
    # and the two code paths (uniform np.diff, general weights) agree
    rng = np.random.default_rng(0)
    y = rng.standard_normal((20, 2))
    general = np.einsum("ilj,ij->il", np.lib.stride_tricks.sliding_window_view(y, 5, axis=0), w)
    assert np.allclose(np.abs(general), np.abs(noise_floor_module._normalised_differences(y, np.linspace(0, 1.3, 20), 4)))


@pytest.mark.parametrize("noise_deg,seed", [(0.2, 11), (0.05, 12)])
def test_noise_floor_recovers_the_noise_sd_of_a_simulated_record(reference, reference_mu,
                                                                 noise_deg, seed):
    # synthetic_record exactly as the brief says (same as clean + seeded noise).
    sd = np.deg2rad(noise_deg)
    rec = bayespend.synthetic_record(reference_mu, reference["forcing"], reference["times"],
                                     noise_sd=sd, seed=seed)
    angles = np.array(rec.angles)
    # Relative sd of the estimate over 40 seeds: 0.8-1.3 % ("difference"),
    # 0.9-1.2 % ("rms"), 1.2-1.8 % ("mad") -> tolerances of >= 3 sd.
    for method, tol in (("difference", 0.04), ("rms", 0.04), ("mad", 0.06)):
        ratio = noise_floor(angles, reference["times"], method=method) / sd
        assert np.all(np.abs(ratio - 1) < tol), (method, ratio)
    # The first difference sees the swing itself (2-16x too large here): the
    # test above is not passing by accident.
    assert np.all(noise_floor(angles, reference["times"], order=1) / sd > 1.5)


def test_noise_floor_on_a_non_uniform_grid(reference, reference_mu):
    rng = np.random.default_rng(5)
    times = reference["times"] + rng.uniform(-0.3, 0.3, reference["times"].size) * DT
    times[0] = 0.0
    sd = np.deg2rad(0.05)
    rec = bayespend.synthetic_record(reference_mu, reference["forcing"], times, noise_sd=sd, seed=6)
    angles = np.array(rec.angles)
    ratio = noise_floor(angles, times) / sd
    assert np.all(np.abs(ratio - 1) < 0.04), ratio
    # Treating the jittered grid as uniform is badly wrong (jitter x rate >> noise).
    naive = np.sqrt(np.mean((np.diff(angles, n=4, axis=0) / math.sqrt(70)) ** 2, axis=0)) / sd
    assert np.all(naive > 1.5), naive


def test_noise_floor_is_robust_to_sparse_glitches(reference):
    rng = np.random.default_rng(7)
    sd = np.deg2rad(0.1)
    angles = reference["clean"] + sd * rng.standard_normal(reference["clean"].shape)
    spikes = rng.choice(angles.shape[0], size=20, replace=False)
    angles[spikes] += 50 * sd
    robust = noise_floor(angles, reference["times"]) / sd
    plain = noise_floor(angles, reference["times"], method="rms") / sd
    assert np.all(np.abs(robust - 1) < 0.04), robust
    assert np.all(plain > 1.2), plain  # 20 spikes of 50 sd: rms inflated ~1.7x


def test_noise_floor_rejects_bad_input():
    t = np.arange(10.0)
    with pytest.raises(ValueError):
        noise_floor(np.zeros((5, 2)), t[:5])                     # fewer than order + 2
    with pytest.raises(ValueError):
        noise_floor(np.zeros((10, 2)), t, method="wavelet")
    with pytest.raises(ValueError):
        noise_floor(np.zeros((10, 2)), t[::-1])
    with pytest.raises(ValueError):
        noise_floor(np.zeros((10, 2)), t, order=0)


# -- whiteness ----------------------------------------------------------------------------------

def _ar1(phi, n, rng):
    e = rng.standard_normal(n)
    x = np.empty(n)
    x[0] = e[0] / math.sqrt(1 - phi ** 2)
    for t in range(1, n):
        x[t] = phi * x[t - 1] + e[t]
    return x


def test_autocorrelation():
    rng = np.random.default_rng(1)
    x = _ar1(0.5, 5000, rng)
    rho = whiteness.autocorrelation(x, max_lag=100)       # FFT path
    direct = whiteness.autocorrelation(x, max_lag=10)     # direct path
    assert rho[0] == pytest.approx(1.0)
    assert np.allclose(rho[:11], direct, atol=1e-10)
    # sd of rho_1 for AR(1): sqrt((1 - phi^2) / n) = 0.012; of rho_2 about 0.017.
    assert rho[1] == pytest.approx(0.5, abs=0.04)
    assert rho[2] == pytest.approx(0.25, abs=0.06)
    assert np.all(np.isnan(whiteness.autocorrelation(np.ones(10), max_lag=3)))


def test_ljung_box_statistic_by_hand():
    x = np.array([1.0, -2.0, 0.5, 3.0, -1.0, 0.0, 2.0, -0.5])
    y = x - x.mean()
    n = x.size
    rho = [np.sum(y[:-k] * y[k:]) / np.sum(y * y) for k in (1, 2, 3)]
    q_hand = n * (n + 2) * sum(r ** 2 / (n - k) for k, r in zip((1, 2, 3), rho))
    q, p = whiteness.ljung_box(x, lags=3)
    assert q == pytest.approx(q_hand)
    from scipy.stats import chi2
    assert p == pytest.approx(chi2.sf(q_hand, 3))


def test_ljung_box_calibrated_under_white_noise_and_powerful_against_ar1():
    rng = np.random.default_rng(2024)
    p = np.array([whiteness.ljung_box(rng.standard_normal(500), lags=20)[1] for _ in range(200)])
    # Binomial(200, 0.05): 10 +- 3.1 rejections; [4, 18] is about -2 .. +2.6 sd.
    assert 0.02 <= np.mean(p < 0.05) <= 0.09
    # and not piled up anywhere: each half of [0, 1] holds a binomial(200, 0.5) share
    assert 0.38 <= np.mean(p < 0.5) <= 0.62
    # AR(1) with phi = 0.5: Q ~ n sum rho_k^2 ~ 500/3, p ~ 1e-25
    q, p_ar = whiteness.ljung_box(_ar1(0.5, 500, rng), lags=20)
    assert p_ar < 1e-10


def test_ljung_box_lags():
    assert whiteness.ljung_box_lags(10001) == 20
    assert whiteness.ljung_box_lags(50) == 10
    assert whiteness.ljung_box_lags(3) == 1


# -- spectrum -----------------------------------------------------------------------------------

def test_white_noise_spectrum_level_and_no_harmonics(reference):
    rng = np.random.default_rng(3)
    sd = 1e-3
    r = sd * rng.standard_normal((reference["times"].size, 2))
    freqs, power = whiteness.residual_spectrum(r, reference["times"])
    assert power.shape == (freqs.size, 2)
    assert freqs[-1] == pytest.approx(0.5 / DT)
    # one-sided PSD of white noise: 2 sd^2 dt; the mean over ~1250 bins is within ~1 %
    assert np.allclose(power[1:-1].mean(axis=0), whiteness.white_noise_psd(sd, DT), rtol=0.05)
    assert whiteness.white_noise_psd(sd, DT) == pytest.approx(2 * sd ** 2 * DT)
    peaks = whiteness.harmonic_peaks(freqs, power, DRIVE_FREQ)
    assert not peaks.flagged.any()
    assert np.nanmax(peaks.ratio) < 4     # measured maximum over 10 harmonics x 3 channels: 2.2


def test_harmonic_peaks_flags_a_line_at_twice_the_drive(reference):
    rng = np.random.default_rng(4)
    sd = 1e-3
    t = reference["times"]
    r = sd * rng.standard_normal((t.size, 3))
    r[:, 0] += 0.5 * sd * np.sin(2 * np.pi * 2 * DRIVE_FREQ * t + 0.3)
    peaks = whiteness.harmonic_peaks(*whiteness.residual_spectrum(r, t), DRIVE_FREQ)
    assert peaks.flagged_harmonics(0) == [2]
    assert peaks.flagged_harmonics(1) == [] and peaks.flagged_harmonics(2) == []
    assert peaks.ratio[1, 0] > 30  # expected ~ A^2 fs / (6 df sd^2) ~ 100
    # harmonics above Nyquist are NaN, not flagged
    far = whiteness.harmonic_peaks(*whiteness.residual_spectrum(r, t), 20.0, n_harmonics=4)
    assert np.isnan(far.ratio[3]).all() and not far.flagged[3].any()


def test_spectrum_on_a_non_uniform_grid_still_finds_the_line():
    rng = np.random.default_rng(8)
    t = np.cumsum(rng.uniform(0.5, 1.5, 8000)) * DT
    r = 1e-3 * rng.standard_normal(t.size) + 1e-3 * np.sin(2 * np.pi * 1.2 * t)
    peaks = whiteness.harmonic_peaks(*whiteness.residual_spectrum(r, t), 0.6, n_harmonics=4)
    assert peaks.flagged_harmonics(0) == [2]


# -- cross-correlations -------------------------------------------------------------------------

def test_spectrum_segments_hold_eight_drive_periods():
    assert whiteness.spectrum_nperseg(10001, 0.01) == 2500                 # n // 4
    assert whiteness.spectrum_nperseg(500, 0.01) == 256                    # at least 256
    assert whiteness.spectrum_nperseg(100, 0.01) == 100                    # at most n
    assert whiteness.spectrum_nperseg(10001, 0.01, 0.1) == 8000            # 8 periods of 10 s
    assert whiteness.spectrum_nperseg(10001, 0.01, 0.4) == 2500            # 8 periods fit in n // 4


def test_ranked_regressors_by_correlation_constant_ones_left_out():
    cc = regressors.CrossCorrelations(names=["a", "b", "c", "d"],
                             max_abs=np.array([[0.2, np.nan, 0.5, 0.2]]),
                             value=np.array([[-0.2, np.nan, 0.5, 0.2]]),
                             lag=np.zeros((1, 4), dtype=int), max_lag=0, n_samples=100)
    np.testing.assert_array_equal(cc.ranked(0), [2, 0, 3])         # ties keep column order
    np.testing.assert_array_equal(cc.ranked(0, top=2), [2, 0])
    assert cc.strongest(0) == ("c", 0.5, 0)


def test_cross_correlation_lag_convention_and_sign():
    rng = np.random.default_rng(9)
    x = rng.standard_normal(4000)
    r = np.zeros((4000, 2))
    r[3:, 0] = x[:-3]            # residual follows the regressor 3 samples later
    r[:, 1] = -x + 0.5 * rng.standard_normal(4000)
    cc = regressors.cross_correlations(r, {"x": x, "const": np.ones(4000)}, max_lag=10)
    assert cc.lag[0, 0] == 3 and cc.value[0, 0] == pytest.approx(1.0, abs=0.01)
    assert cc.lag[1, 0] == 0 and cc.value[1, 0] == pytest.approx(-1 / math.sqrt(1.25), abs=0.02)
    assert np.isnan(cc.max_abs[:, 1]).all()
    assert cc.strongest(0) == ("x", pytest.approx(cc.value[0, 0]), 3)
    json.dumps(cc.to_dict(), allow_nan=False)


def test_rates_are_differentiated_from_the_simulated_angles_when_missing(reference):
    regs = regressors.build_regressors(angles_sim=reference["clean"], times=reference["times"])
    for i in range(3):
        c = np.corrcoef(regs[f"omega{i + 1}"], reference["rates"][:, i])[0, 1]
        assert c > 0.999
    assert "sign(omega3 - omega2)" in regs and "drive" not in regs


def test_regressor_hints():
    # Derived from the registry: every effect whose signature the regressor is.
    assert regressors.regressor_hint("sign(omega2 - omega1)") == (
        "coulomb_friction in joint 2 or stribeck_friction in joint 2")
    assert regressors.regressor_hint("sign(omega1)").startswith("coulomb_friction in joint 1")
    assert regressors.regressor_hint("omega3|omega3|") == "quadratic_drag in link 3"
    assert regressors.regressor_hint("psi3 - psi2") == "joint_stiffness in joint 3"
    assert regressors.regressor_hint("psi2") == "sensor_gain in channel 2"
    assert regressors.regressor_hint("psi1") == "joint_stiffness in joint 1 or sensor_gain in channel 1"
    assert regressors.regressor_hint("omega2 - omega1") == "a wrong viscous damping c2"
    assert "forcing_lag" in regressors.regressor_hint("drive")
    assert regressors.regressor_hint("something else") is None


# -- the analysis -------------------------------------------------------------------------------

def test_white_residuals_raise_no_discrepancy(reference):
    rng = np.random.default_rng(21)
    sd = np.deg2rad(0.2)
    noise = sd * rng.standard_normal(reference["clean"].shape)
    a = _analyse(reference, noise, reference["clean"] + noise)
    assert not a.discrepancy_detected and a.detected_channels == []
    assert a.white.all()
    # sd of rms / sd is 1 / sqrt(2N) = 0.7 %, of the floor ~1.2 %: the ratio
    # has sd ~1.4 %, so 0.05 is 3.5 sd.
    assert np.all(np.abs(a.excess - 1) < 0.05), a.excess
    assert np.all(a.misfit_beyond_noise < 0.35 * sd)   # sqrt(1.05^2 - 1) = 0.32
    assert not a.harmonics.flagged.any()
    assert a.findings[-1].startswith("no discrepancy")
    assert a.cross is not None and np.nanmax(a.cross.max_abs) < a.cross.white_level


def test_a_coulomb_like_signature_is_detected_and_named(reference):
    rng = np.random.default_rng(22)
    sd = np.deg2rad(0.2)
    noise = sd * rng.standard_normal(reference["clean"].shape)
    w = reference["rates"]
    planted = 2 * sd * np.sign(w[:, 1] - w[:, 0])
    # The record is truth + noise; the model misses the planted term, so it is in the residual only.
    r = noise.copy()
    r[:, 1] += planted
    a = _analyse(reference, r, reference["clean"] + noise)
    assert a.discrepancy_detected and a.detected_channels == [2]
    assert list(a.white) == [True, False, True]
    assert a.excess[1] == pytest.approx(math.sqrt(5), rel=0.05)         # sqrt(1 + 2^2)
    assert a.misfit_beyond_noise[1] == pytest.approx(2 * sd, rel=0.08)
    name, value, lag = a.cross.strongest(1)
    assert name == "sign(omega2 - omega1)" and lag == 0 and value > 0.8  # expected 2/sqrt(5) = 0.89
    assert "sign(omega2 - omega1)" in a.findings[1] and "coulomb_friction in joint 2" in a.findings[1]
    assert a.findings[-1].startswith("discrepancy detected in channel(s) 2")


def test_a_small_line_at_twice_the_drive_is_structured_but_not_a_discrepancy(reference):
    rng = np.random.default_rng(23)
    sd = np.deg2rad(0.2)
    noise = sd * rng.standard_normal(reference["clean"].shape)
    r = noise.copy()
    r[:, 0] += 0.15 * sd * np.sin(2 * np.pi * 2 * DRIVE_FREQ * reference["times"] + 0.3)
    a = _analyse(reference, r, reference["clean"] + noise)
    assert a.harmonics.flagged_harmonics(0) == [2]
    assert not a.harmonics.flagged[:, 1:].any()
    # excess sqrt(1 + 0.15^2 / 2) = 1.006 < 1.02: correlated yet below the rule
    assert not a.white[0] and a.excess[0] < 1.02
    assert not a.discrepancy_detected
    assert "harmonic(s) 2" in a.findings[0] and "too small to count" in a.findings[0]


def test_white_but_excessive_residuals_are_not_a_discrepancy(reference):
    # The rule needs both: 1.5x the floor but white is not a model error.
    rng = np.random.default_rng(24)
    sd = np.deg2rad(0.1)
    noise = sd * rng.standard_normal(reference["clean"].shape)
    extra = 1.5 * sd * rng.standard_normal(reference["clean"].shape)
    a = _analyse(reference, extra, reference["clean"] + noise)
    assert np.all(a.excess > 1.4) and a.white.all()
    assert not a.discrepancy_detected


def test_to_dict_is_json(reference):
    rng = np.random.default_rng(25)
    sd = np.deg2rad(0.2)
    noise = sd * rng.standard_normal(reference["clean"].shape)
    r = noise.copy()
    r[:, 2] += 3 * sd * np.sign(reference["rates"][:, 2])
    a = _analyse(reference, r, reference["clean"] + noise)
    d = json.loads(json.dumps(a.to_dict(), allow_nan=False))
    assert d["discrepancy_detected"] is True and d["detected_channels"] == [3]
    assert len(d["noise_floor"]) == 3 and all(isinstance(x, float) for x in d["excess"])
    assert d["ljung_box"][2]["p"] < 1e-10 and d["findings"] == a.findings
    assert d["harmonics"]["flagged"][0] == [bool(b) for b in a.harmonics.flagged[0]]
    assert d["cross"]["names"] == a.cross.names


def test_free_swing_without_drive_or_states():
    rng = np.random.default_rng(26)
    t = np.arange(2000) * 0.001
    angles = np.column_stack([0.3 * np.cos(2 * np.pi * t), 0.2 * np.sin(3 * t)])
    noise = 1e-4 * rng.standard_normal(angles.shape)
    a = R.analyse_residuals(t, noise, record_angles=angles + noise)
    assert a.harmonics is None and a.cross is None and not a.discrepancy_detected
    json.dumps(a.to_dict(), allow_nan=False)
    with pytest.raises(ValueError):
        R.analyse_residuals(t, noise, record_angles=angles[:-1])
    with pytest.raises(ValueError):
        R.analyse_residuals(t, noise, record_angles=angles, thresholds={"nonsense": 1})
