"""Records of rigs the package has never seen, with default flags: a start from the data, honest ends.

The commands run as a user would run them, in this process (``tests/cli_runner.py``).
"""

import json
import re

import numpy as np
import pytest

import bayespend as bp
from bayespend.inference.verdict import POOR_FIT_EXCESS
from bayespend.model.parameters import physical_to_params

from cli_runner import run_bayespend as cli

# A 2-link rig unlike the reference one (masses 1.0 / 0.6 kg, links 25 / 20 cm).
MU2 = physical_to_params([1.0, 0.6], [0.12, 0.1], [0.25, 0.2], [0.01, 0.004],
                         damping=[0.05, 0.01])


def residuals_against_floor(stdout):
    """Per-channel residual rms and noise floor (deg) from the fit's summary line."""
    line = re.search(r"residual rms against the record's noise floor \(deg\): (.*)", stdout)
    assert line, stdout
    pairs = re.findall(r"psi\d+ (\S+) / (\S+?)(?:,|$)", line[1])
    return np.array([[float(r), float(f)] for r, f in pairs]).T


def run_all(commands, *, cwd):
    """:func:`cli` of each command, in turn."""
    return [cli(*argv, cwd=cwd) for argv in commands]


def one_line_error(done):
    """Exit 2, one line on stderr (after any notes), no traceback."""
    assert done.returncode == 2, done.stdout + done.stderr
    assert "Traceback" not in done.stderr
    return done.stderr.strip().splitlines()[-1]


@pytest.fixture(scope="module")
def torque_record(tmp_path_factory):
    """A 2-link rig driven by a measured motor torque in a tau1 column (5 s at 100 Hz).

    0.5 N m swings the links by 44-48 deg, a regular motion (a 0.1 % error in
    mu moves the angles by 0.08 deg over 10 s); at 1 N m the rig turns over
    and is chaotic.  5 s (three drive periods) keep every command on it to
    seconds and still pin mu to 0.1-0.3 % (Laplace sd 0.02-0.14 %).
    """
    folder = tmp_path_factory.mktemp("torque")
    times = np.arange(0, 5.001, 0.01)
    torque = bp.TabulatedTorque(times, 0.5 * np.sign(np.sin(2 * np.pi * 0.7 * times + 0.1)))
    record = bp.synthetic_record(MU2, torque, times, noise_sd=np.deg2rad(0.1), seed=11)
    record = bp.Record(times=record.times, angles=record.angles,
                       torques=torque.joint_torques(times, 2))
    path = folder / "rec.csv"
    bp.write_record(path, record)
    return path


def test_start_writes_an_estimate_within_a_fifth_of_the_truth(torque_record, tmp_path):
    done = cli("start", torque_record, "--forcing", "column", "--out", tmp_path / "s.json",
               cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    written = json.loads((tmp_path / "s.json").read_text())
    mu = np.array([written["mu"][name] for name in bp.param_names(2)])
    # The bound for the start alone (measured: within about 2 %).
    assert np.all(np.abs(mu / MU2 - 1) < 0.2), mu / MU2
    assert written["scale_convention"] is None  # the torque fixes the scale
    assert "equation-error residual of the regression" in done.stdout
    # The mu written is the checked start's, and the output says how it was chosen.
    assert "start: " in done.stdout and written["search"]["chosen"] in done.stdout


def test_a_new_rig_fits_with_default_flags_and_no_start(torque_record, tmp_path):
    # Today's first complaint: "give start (a rough mu) for a chain that is
    # not the reference triple pendulum".  Now the data give the start.
    done = cli("fit", torque_record, "--forcing", "column", "--out", tmp_path / "f",
               cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "converged" in done.stdout and "warning" not in done.stderr
    fitted = json.loads((tmp_path / "f" / "fit.json").read_text())["values"]
    mu = np.array([fitted[name] for name in bp.param_names(2)])
    # 0.1 deg noise on 5 s pins every entry to 0.14 % (Laplace sd) or better:
    # 1 % is 7 sd at the loosest, c2 (measured: within 0.3 %).
    assert np.all(np.abs(mu / MU2 - 1) < 0.01), mu / MU2


def test_a_fit_stuck_on_a_prior_bound_says_so_and_names_the_flag(torque_record, tmp_path):
    # A prior on c2 that ends below its true value (0.01): the fit sits on the bound.
    done = cli("fit", torque_record, "--forcing", "column", "--prior", "c2=0.001:0.005",
               "--out", tmp_path / "f", cwd=tmp_path)
    # Held below its value, c2 leaves a poor fit too (18x the floor): the worse problem's code.
    assert done.returncode == 4, done.stderr
    assert "see the warnings below" in done.stdout
    assert re.search(r"c2 = [0-9.e-]+ is on the upper bound of its prior", done.stderr)
    assert "--prior c2=LOW:HIGH" in done.stderr
    page = (tmp_path / "f" / "report.html").read_text()
    assert "but see the warnings below" in page and "--prior c2=LOW:HIGH" in page


def test_the_real_double_pendulum_fits_with_estimated_states(tmp_path):
    # Once a crash ("Initial guess is outside of provided bounds"): the Normal
    # state priors have infinite bounds.  The first 2 s, at 100 Hz.
    path = tmp_path / "double.csv"
    bp.write_record(path, bp.real_record(2).select(end=2.0, every=10))
    done = cli("fit", path, "--forcing", "none", "--initial-state", "estimate", "--window", "none",
               "--out", tmp_path / "f", cwd=tmp_path)
    # It runs; the viscous model misses the real rig (45x its floor) and says so.
    assert done.returncode == 4, done.stderr
    assert "Traceback" not in done.stderr and "outside its prior" not in done.stderr
    assert "scale: B1 = 1" in done.stdout


def test_a_wrong_drive_on_a_new_rig_gets_one_actionable_line(torque_record, tmp_path):
    # A square drive claimed for a record driven by its tau column: the
    # regression cannot explain the motion with a positive mu.
    done = cli("fit", torque_record, "--forcing", "square", "--q", "5", "--freq", "3.3",
               "--out", tmp_path / "f", cwd=tmp_path)
    line = one_line_error(done)
    assert "start from the data" in line and ("--start" in line or "forcing" in line)
    assert not (tmp_path / "f").exists()


@pytest.mark.slow
def test_a_new_rig_is_diagnosed_from_its_torque_column_with_no_start(torque_record, tmp_path):
    # Once: "give start (a rough mu) for a chain that is not the reference
    # triple pendulum".  The exact command of the issue.  Slow (15-20 s, its
    # ten figures and refits whatever the record's length): the fast tier's
    # fit of the same record goes through the same start from the data.
    done = cli("diagnose", torque_record, "--forcing", "column", "--out", tmp_path / "d",
               cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr and "warning" not in done.stderr
    diagnosis = json.loads((tmp_path / "d" / "diagnosis.json").read_text())
    # A clean synthetic record: the model is right, and the diagnosis says so.
    assert diagnosis["named_cause"] is None, diagnosis["named_cause"]
    assert re.search(r"No discrepancy beyond the noise", done.stdout)
    assert {"fit.json", "run.json", "report.html"} <= {p.name for p in (tmp_path / "d").iterdir()}


def test_a_spinning_rig_gets_one_note_not_a_warning_per_channel(tmp_path):
    # A video-tracked rig whose links turn over: every command printed a
    # DegreesWarning, with a source line, for every channel.  Now: one note
    # from the commands that fit, nothing from the others (bayespend start).
    times = np.arange(0, 2.0005, 0.01)
    record = bp.synthetic_record(MU2, bp.NoForcing(), times, y0=[0, 0, 15, 15],
                                 noise_sd=np.deg2rad(0.1), seed=5)
    assert record.turning_links == (1, 2)
    path = tmp_path / "spin.csv"
    bp.write_record(path, record)
    fitted, started = run_all([["fit", path, "--forcing", "none", "--out", tmp_path / "f"],
                               ["start", path, "--forcing", "none", "--out", tmp_path / "s.json"]],
                              cwd=tmp_path)
    # Two seconds of a spin, its start state estimated, reach the floor (they
    # ended 22x above it from the state read off the record's edge).
    assert fitted.returncode == 0, fitted.stderr
    notes = [line for line in fitted.stderr.splitlines() if "turn over" in line]
    assert notes == ["spin.csv: link(s) 1, 2 turn over (angles unwrapped over more than a "
                     "turn): accepted"], fitted.stderr
    assert not re.search(r"degrees|DegreesWarning|\.py:\d+", fitted.stderr), fitted.stderr
    assert started.returncode == 0 and started.stderr == "", started.stderr


@pytest.mark.files  # the command's exit, words and files
def test_sample_on_4_s_of_the_real_triple_at_100_hz_runs(tmp_path):
    # Once a traceback: "RuntimeError: a simulation failed within a
    # finite-difference step of the optimum", at the fit's Laplace step,
    # before any sampling; ten steps reach past it.
    path = tmp_path / "triple.csv"
    bp.write_record(path, bp.real_record(3).select(end=4.0, every=10))
    assert bp.read_record(path).rates is not None  # with the omega columns
    done = cli("sample", path, "--forcing", "none", "--steps", 10, "--seed", 1, "--quiet",
               "--out", tmp_path / "s", cwd=tmp_path)
    assert done.returncode == 4, done.stderr  # the viscous model's fit is poor (463x), said
    assert "Traceback" not in done.stderr and "outside its prior" not in done.stderr
    assert "scale: B1 = 1" in done.stdout
    # Ten steps, or fewer where the walkers climbed above the fit's optimum
    # (the viscous model's fit stops at its cap short of the mode): said so.
    steps = int(re.search(r"(\d+) steps of \d+ walkers", done.stdout).group(1))
    assert steps == 10 or (steps < 10 and "not a posterior" in done.stdout), done.stdout
    assert (tmp_path / "s" / "chain.h5").is_file() and (tmp_path / "s" / "summary.json").is_file()


def test_a_poor_fit_of_the_real_double_pendulum_says_so(tmp_path):
    # Once: "converged" at 51 deg rms, and failed fits that ended in "sigma
    # = nan is outside its prior".  6 s at 100 Hz with default flags (the
    # free-swing window choice included): the viscous model misses what the
    # real rig does by about 180x its encoders' noise floor, and says so.
    path = tmp_path / "double.csv"
    bp.write_record(path, bp.real_record(2).select(end=6.0, every=10))
    done = cli("fit", path, "--forcing", "none", "--out", tmp_path / "f", cwd=tmp_path)
    assert done.returncode == 4, done.stderr  # once 0: a script took it for a good fit
    assert "Traceback" not in done.stderr
    assert not re.search(r"outside its prior|sigma = nan", done.stdout + done.stderr)
    assert "window auto" in done.stderr and "scale: B1 = 1" in done.stdout
    rms, floor = residuals_against_floor(done.stdout)
    assert np.all(rms / floor > POOR_FIT_EXCESS), (rms, floor)
    assert "see the warnings below" in done.stdout and "converged" not in done.stdout
    excess = re.search(r"warning: converged to a poor fit: residual (\d+)x the noise floor",
                       done.stderr)
    # The same excess as the printed rms and floors (3 digits each): 2 %.
    assert excess and abs(int(excess[1]) / np.max(rms / floor) - 1) < 0.02, done.stderr
    # The page says it too, not "converged" (it did, while the terminal warned).
    page = (tmp_path / "f" / "report.html").read_text()
    assert "but see the warnings below" in page and f"poor fit: residual {excess[1]}x" in page


@pytest.mark.slow
def test_a_failed_fit_says_it_failed_and_not_outside_its_prior(torque_record, tmp_path):
    # Once: "sigma = 1.318 is outside its prior" (or "sigma = nan ...") for a
    # fit that failed; "outside its prior" is kept for a value the user gave.
    # A wrong drive with a start given (so that the start's own check cannot
    # refuse it first): the simulation cannot follow the record.  Slow: half
    # a minute of fitting before the fit gives up.
    start = tmp_path / "start.json"
    start.write_text(json.dumps(dict(zip(bp.param_names(2), MU2))))
    done = cli("fit", torque_record, "--forcing", "square", "--q", "5", "--freq", "3.3",
               "--start", start, "--out", tmp_path / "f", cwd=tmp_path)
    # A result, written, that says what it is, and an exit code that says it too.
    # Since a --start is checked (issue 22), the search from this one finds an
    # optimum the wrong drive fits poorly (exit 4) where the fit from the
    # start itself failed (exit 3); either is said, never as a prior problem.
    assert done.returncode in (3, 4), done.stderr
    assert "Traceback" not in done.stderr
    assert not re.search(r"outside its prior|sigma = nan", done.stdout + done.stderr)
    assert "see the warnings below" in done.stdout
    if done.returncode == 4:
        poor = [line for line in done.stderr.splitlines() if "converged to a poor fit" in line]
        assert len(poor) == 1, done.stderr
        assert "widened to" not in done.stderr  # a poor fit's bounds are not the prior's fault
        return
    # Once a traceback as well ("a simulation failed within a finite-difference
    # step of the optimum").  Where the fit gives up depends on its path (the
    # batched Jacobian of 2026-12-22 ends it where the simulation runs but
    # does not follow; before, where it failed): either is said as the fit's
    # failure, once, with the wrong forcing named.
    failed = [line for line in done.stderr.splitlines() if "the fit failed" in line]
    reasons = ("the simulation fails at its optimum, so its residuals give no noise estimate",
               "its residuals give a noise sigma of ")
    assert len(failed) == 1 and any(reason in failed[0] for reason in reasons), done.stderr
    assert failed[0].endswith("(a wrong forcing, or a chaotic record: try --window)"), failed
    # Where a failed fit left its parameters is no advice to widen their priors.
    assert "--prior" not in done.stderr
    assert json.loads((tmp_path / "f" / "fit.json").read_text())["converged"] is False


@pytest.mark.slow
@pytest.mark.parametrize("n_links", [1, 2, 3])
def test_the_shipped_real_free_swings_fit_with_default_flags(n_links, tmp_path):
    # No start, no fix, no window: the "Done when".  Measured per
    # channel residuals are in the closing note; here: no error, and a fit
    # that says what it is.
    path = tmp_path / "swing.csv"
    bp.write_record(path, bp.real_record(n_links))
    done = cli("fit", path, "--forcing", "none", "--out", tmp_path / "f", cwd=tmp_path)
    assert done.returncode in (0, 4), done.stderr  # checked against what it says below
    assert "Traceback" not in done.stderr
    # Once: "sigma = nan is outside its prior" after five minutes of the triple.
    assert not re.search(r"outside its prior|= nan", done.stdout + done.stderr), done.stderr
    assert "window auto" in done.stderr and "scale: B1 = 1" in done.stdout
    rms, floor = residuals_against_floor(done.stdout)
    assert rms.size == floor.size == n_links
    # "Converged" only for a sane fit: a channel beyond POOR_FIT_EXCESS noise
    # floors must be called a poor fit instead (once: "converged" at 51 deg rms).
    if np.max(rms / floor) > POOR_FIT_EXCESS:
        assert "see the warnings below" in done.stdout and done.returncode == 4
        assert re.search(r"converged to a poor fit: residual \d+x the noise floor", done.stderr)
    else:
        assert "converged" in done.stdout and "poor fit" not in done.stderr
        assert done.returncode == 0
    print(f"{n_links} link(s): residual rms / noise floor (deg): "
          + ", ".join(f"psi{i + 1} {r:.3g} / {f:.3g}" for i, (r, f) in enumerate(zip(rms, floor))))


#: What every report of a free swing says of its scale (bayespend.report.run_sections.scale_note).
SCALE_SAID = re.compile(r"Scale fixed by convention: B1 = 1 \(free swing: mu is known up to a "
                        r"common factor\)\.\s+A free swing cannot tell the scale")


def test_the_report_of_a_free_swing_states_its_scale_convention(tmp_path, capsys):
    # A small synthetic swing and a short chain: the wording, not the posterior
    # (in this process: the commands' start-up would be most of the time).
    # 5 s at 100 Hz: 3 s hold no averaging window of the start's regression.
    from bayespend.app.cli import main

    times = np.arange(0, 5.0005, 0.01)
    mu1 = physical_to_params([1.0], [0.2], [0.4], [0.01], [0.02])
    record = bp.synthetic_record(mu1, bp.NoForcing(), times, y0=[0.8, 0.0],
                                 noise_sd=np.deg2rad(0.1), seed=3)
    path = tmp_path / "swing.csv"
    bp.write_record(path, record)
    run = tmp_path / "s"
    # The wording is checked; the fit, its start state estimated, is good (it
    # ended 8x above the floor from the state read off the record's edge).
    assert main(["sample", str(path), "--forcing", "none", "--steps", "20", "--seed", "1",
                 "--quiet", "--out", str(run)]) == 0
    assert SCALE_SAID.search((run / "report.html").read_text())  # the page of sample
    assert main(["report", str(run)]) == 0
    capsys.readouterr()
    for name in ("report.md", "report.html"):
        assert SCALE_SAID.search((run / name).read_text()), name


@pytest.mark.slow
@pytest.mark.parametrize("n_links", [1, 2, 3])
def test_sample_and_report_run_on_5_s_of_each_real_record(n_links, tmp_path):
    # Issue "Real records", done when: sample and report with default flags
    # on 5 s of each real record (1 kHz, with the omega columns); the seed
    # only makes the run repeatable.
    path = tmp_path / "swing.csv"
    bp.write_record(path, bp.real_record(n_links).select(end=5.0))
    run = tmp_path / "s"
    done = cli("sample", path, "--forcing", "none", "--seed", 1, "--quiet", "--out", run,
               cwd=tmp_path)
    # 4: a poor fit of the real rig by the viscous model, said (as fit says it above).
    assert done.returncode in (0, 4), done.stderr
    assert "Traceback" not in done.stderr and "outside its prior" not in done.stderr
    summary = json.loads((run / "summary.json").read_text())
    # B1 = 1 fixed; the start state estimated, by default for a free swing.
    states = {f"record:{kind}{i + 1}@0" for kind in ("psi", "omega") for i in range(n_links)}
    assert set(summary) == set(bp.param_names(n_links)[1:]) | {"sigma"} | states
    done = cli("report", run, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr
    for name in ("report.md", "report.html", "identifiability.json"):
        assert (run / name).is_file(), name
    for name in ("report.md", "report.html"):
        assert SCALE_SAID.search((run / name).read_text()), name
