"""Driven records in the chaotic band, fitted as a new user would: ``bayespend fit REC.csv`` (issue 22).

The search finds that such a record does not follow from one start and the
fit goes to windows whose start states are estimated
(:func:`bayespend.inference.windows.in_windows`): states read off the record
carry the smoothing's error, which each window's divergence amplifies
(sigma-hat 1.7-2x the noise before, bench_nostart rows 6, 21 and 27).  At
50 Hz, where the record-state windows stay 8 floors up, the search used to
call the record predictable and the fit ended 1000 floors above the noise.
"""

import json

import numpy as np
import pytest

import bayespend as bp
from cli_runner import run_bayespend

#: sigma-hat within this of the true sd: the issue's criterion.  A record of
#: N residuals gives sigma-hat a relative sd of 1 / sqrt(2 N) (under 1 % for
#: the records here), and the states' and mu's degrees of freedom bias it low
#: by p / (2 N) (under 2 %).
SIGMA_TOLERANCE = 0.05


def chaotic_record(folder, *, freq, rate, duration, noise_deg, seed):
    """The reference rig under its square drive in the chaotic band, written as a CSV."""
    times = np.arange(round(duration * rate) + 1) / rate
    drive = bp.SquareWave(2.0, freq, 0.163)
    record = bp.synthetic_record(bp.PAPER_PARAMS, drive, times, noise_sd=np.radians(noise_deg),
                                 seed=seed)
    path = folder / f"chaotic_{seed}.csv"
    bp.write_record(path, record)
    return path


def fitted(path, out):
    """``bayespend fit PATH --out OUT``: exit code, stderr, fit.json and run.json."""
    done = run_bayespend("fit", path, "--out", out, cwd=path.parent)
    return (done.returncode, done.stderr, json.loads((out / "fit.json").read_text()),
            json.loads((out / "run.json").read_text()))


def test_a_coarse_chaotic_record_is_fitted_in_windows_of_estimated_states(tmp_path):
    path = chaotic_record(tmp_path, freq=0.68, rate=50.0, duration=20.0, noise_deg=0.25, seed=3)
    code, err, fit, run = fitted(path, tmp_path / "fit")
    experiment, = run["posterior"]["experiments"]
    # The search's windows (halved from 1 s to the 0.5 s that still hold 20 samples at 50 Hz):
    # 40 of them hold 234 states, within MAX_ESTIMATED_STATES.
    assert experiment["window_states"] == "estimate" and experiment["window"] == 0.5
    assert "each window's start state estimated" in err
    assert code == 0, err
    assert abs(np.degrees(np.mean(fit["sigma"])) / 0.25 - 1) < SIGMA_TOLERANCE


@pytest.mark.slow
def test_driven_chaotic_records_reach_their_noise_with_default_flags(tmp_path):
    # A seeded family over the band, the rates, lengths and noise of bench_nostart's
    # chaotic rows: every one must reach the noise (the Done-when).  Up to
    # 40 000 samples (100 s at 400 Hz): such records need windows many times the
    # search's within MAX_ESTIMATED_STATES, which the fit grows (test_within_windows).
    rng = np.random.default_rng(20261225)
    misses = []
    for k in range(10):
        rate = float(rng.choice([50.0, 100.0, 200.0, 400.0, 1000.0]))
        duration = float(rng.choice([d for d in (5.0, 10.0, 30.0, 100.0) if d * rate <= 40_000]))
        noise = float(rng.uniform(0.05, 0.5))
        path = chaotic_record(tmp_path, freq=float(rng.uniform(0.65, 0.70)), rate=rate,
                              duration=duration, noise_deg=noise, seed=k)
        code, err, fit, _ = fitted(path, tmp_path / f"fit{k}")
        ratio = np.degrees(np.mean(fit["sigma"])) / noise
        if code != 0 or abs(ratio - 1) >= SIGMA_TOLERANCE:
            misses.append((k, rate, duration, round(noise, 3), round(float(ratio), 3), code))
    assert misses == []
