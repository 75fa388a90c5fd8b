"""One place for model checks (issue 21): ``bp.fit`` refuses what the command line refuses.

The rules are :func:`bayespend.inference.fit.check_fittable`'s; the command
line only words them for its flags, so each case here is refused by the
library and by ``bayespend fit`` with the same substance, the CLI's message
being the library's with its flag in front.
"""

import json

import numpy as np
import pytest

import bayespend as bp
from bayespend.inference.fit import MIN_WINDOW_SAMPLES, UnfittableError, check_fittable
from bayespend.inference.windows import choose_window
from reference import reference_drive

from cli_runner import run_bayespend as cli

DRIVE = reference_drive(0.4)


def error_line(done):
    """The one ``error:`` line of a refused command (exit 2, no traceback)."""
    assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr
    errors = [line for line in done.stderr.splitlines() if ": error: " in line]
    assert len(errors) == 1, done.stderr
    return errors[0]


@pytest.fixture(scope="module")
def place(tmp_path_factory):
    """3 s of the reference drive at 100 Hz (rec.csv), its first 2 rows (two.csv), and
    101 samples 3e4 s apart (long.csv): 3e6 s, 3e8 steps of 0.01 s, over MAX_STEPS (2e8)."""
    folder = tmp_path_factory.mktemp("checks")
    record = bp.synthetic_record(bp.PAPER_PARAMS, DRIVE, np.arange(301) * 0.01,
                                 noise_sd=np.deg2rad(0.2), seed=1)
    bp.write_record(folder / "rec.csv", record)
    bp.write_record(folder / "two.csv", record.select(0, 0.01))
    phase = 2 * np.pi * np.arange(101) / 25  # moves, so that no other rule refuses it first
    angles = 0.3 * np.stack([np.sin(phase), np.sin(phase + 1), np.sin(phase + 2)], axis=1)
    bp.write_record(folder / "long.csv", bp.Record(times=np.arange(101) * 3e4, angles=angles))
    (folder / "reference.json").write_text(json.dumps(dict(zip(bp.PARAM_NAMES, bp.PAPER_PARAMS))))
    return folder


def posterior(path, forcing=DRIVE, **options):
    return bp.LogPosterior(bp.Experiment(bp.read_record(path), forcing, **options),
                           start=bp.PAPER_PARAMS)


def test_a_window_under_ten_samples_is_refused_by_bp_fit_and_by_the_window_flag(place, tmp_path):
    said = ("a window of 0.05 s spans 5 samples of rec.csv (one every 0.01 s); it must span at "
            f"least {MIN_WINDOW_SAMPLES} (0.1 s)")
    with pytest.raises(UnfittableError) as refused:
        bp.fit(posterior(place / "rec.csv", window=0.05))
    assert str(refused.value) == said
    assert (refused.value.rule, refused.value.experiment) == ("window", 0)
    done = cli("fit", "rec.csv", "--window", "0.05", "--out", tmp_path / "run", cwd=place)
    assert error_line(done) == f"bayespend fit: error: --window 0.05: {said}"
    # Ten samples exactly pass, though 10 * dt is 0.1 + 9e-17 s.
    check_fittable(posterior(place / "rec.csv", window=0.1))


# long.csv's 3e4 s between smooth samples is what a time column in ms looks like, as warned.
@pytest.mark.filterwarnings("ignore::bayespend.data.record_reader.TimeUnitWarning")
def test_a_record_over_the_simulation_budget_is_refused_by_bp_fit_and_by_the_cli(place, tmp_path):
    said = "long.csv: the simulation would take 3e+08 integration steps over 3e+06 s; at most 2e+08"
    with pytest.raises(UnfittableError) as refused:
        bp.fit(posterior(place / "long.csv", forcing=None))
    assert str(refused.value) == said
    assert (refused.value.rule, refused.value.experiment) == ("budget", 0)
    done = cli("fit", "long.csv", "--forcing", "none", "--start", "reference.json",
               "--out", tmp_path / "run", cwd=place)
    assert error_line(done) == f"bayespend fit: error: the forcing none on {said}"
    # A record not read from a file is named by its experiment; the steps of a fast square
    # drive's jumps count too (its 6e9 jumps in 3 s).
    record = bp.read_record(place / "rec.csv")
    record = bp.Record(times=record.times, angles=record.angles)
    lp = bp.LogPosterior(bp.Experiment(record, bp.SquareWave(2.0, 1e9, 0.163), name="fast"),
                         start=bp.PAPER_PARAMS)
    with pytest.raises(UnfittableError, match=r"^record fast: the simulation would take 6e\+09 "
                                              r"integration steps over 3 s \(the square drive at "
                                              r"1e\+09 Hz jumps 6e\+09 times\); at most 2e\+08$"):
        bp.fit(lp)


def test_records_too_short_are_named_with_their_rows_by_bp_fit_and_the_cli_alike(place, tmp_path):
    said = ("the records are too short to fit: 6 angle samples (two.csv: 2 rows) for 13 free "
            "parameters; need at least 65 (5 per parameter)")
    with pytest.raises(UnfittableError, match=f"^{said}$".replace("(", r"\(").replace(")", r"\)")):
        bp.fit(posterior(place / "two.csv"))
    done = cli("fit", "two.csv", "--start", "reference.json", "--out", tmp_path / "run", cwd=place)
    assert error_line(done) == f"bayespend fit: error: {said}"


def test_the_auto_windows_first_fit_of_a_coarse_record_is_not_refused():
    # At 15 Hz the first fit's 0.5 s windows would span 7.5 samples: they are
    # widened to the fewest a fit takes, and the choice is made.
    record = bp.synthetic_record(bp.PAPER_PARAMS, None, np.arange(301) / 15,
                                 y0=[1.0, 0.5, -0.5, 0, 0, 0], noise_sd=np.deg2rad(0.2), seed=1)
    choice = choose_window(bp.LogPosterior(bp.Experiment(record), start=bp.PAPER_PARAMS))
    assert "one trajectory" in choice.reason or "windows of" in choice.reason
