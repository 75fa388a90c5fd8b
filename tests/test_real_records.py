"""Records of rigs the package has never seen, with default flags: a start from the data, honest ends."""

import json
import re
import subprocess
import sys

import numpy as np
import pytest

import bayespend as bp
from bayespend.model import physical_to_params

# A 2-link rig unlike the reference one (masses 1.0 / 0.6 kg, links 25 / 20 cm).
MU2 = physical_to_params([1.0, 0.6], [0.12, 0.1], [0.25, 0.2], [0.01, 0.004],
                         damping=[0.05, 0.01])


def cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "bayespend", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd)


def one_line_error(done):
    """Exit 2, one line on stderr (after any notes), no traceback."""
    assert done.returncode == 2, done.stdout + done.stderr
    assert "Traceback" not in done.stderr
    return done.stderr.strip().splitlines()[-1]


@pytest.fixture(scope="module")
def torque_record(tmp_path_factory):
    """A 2-link rig driven by a measured motor torque in a tau1 column (20 s at 100 Hz).

    0.5 N m swings the links by 44-48 deg, a regular motion (a 0.1 % error in
    mu moves the angles by 0.08 deg over 10 s); at 1 N m the rig turns over
    and is chaotic, and one trajectory cannot hold 20 s of it.
    """
    folder = tmp_path_factory.mktemp("torque")
    times = np.arange(0, 20.001, 0.01)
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
    assert "equation-error residual" in done.stdout


def test_a_new_rig_fits_with_default_flags_and_no_start(torque_record, tmp_path):
    # Today's first complaint: "give start (a rough mu) for a chain that is
    # not the reference triple pendulum".  Now the data give the start.
    done = cli("fit", torque_record, "--forcing", "column", "--out", tmp_path / "f",
               cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "converged" in done.stdout and "warning" not in done.stderr
    fitted = json.loads((tmp_path / "f" / "fit.json").read_text())["values"]
    mu = np.array([fitted[name] for name in bp.param_names(2)])
    # 0.1 deg noise on 20 s pins every entry to well under 1 %.
    assert np.all(np.abs(mu / MU2 - 1) < 0.01), mu / MU2


def test_a_fit_stuck_on_a_prior_bound_says_so_and_names_the_flag(torque_record, tmp_path):
    # A prior on c2 that ends below its true value (0.01): the fit sits on the bound.
    done = cli("fit", torque_record, "--forcing", "column", "--prior", "c2=0.001:0.005",
               "--out", tmp_path / "f", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "see the warnings below" in done.stdout
    assert re.search(r"c2 = [0-9.e-]+ is on the upper bound of its prior", done.stderr)
    assert "--prior c2=LOW:HIGH" in done.stderr


def test_the_real_double_pendulum_fits_with_estimated_states(tmp_path):
    # Once a crash ("Initial guess is outside of provided bounds"): the Normal
    # state priors have infinite bounds.  The first 2 s, at 100 Hz.
    path = tmp_path / "double.csv"
    bp.write_record(path, bp.real_record(2).select(end=2.0, every=10))
    done = cli("fit", path, "--forcing", "none", "--initial-state", "estimate", "--window", "none",
               "--out", tmp_path / "f", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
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
@pytest.mark.parametrize("n_links", [1, 2, 3])
def test_the_shipped_real_free_swings_fit_with_default_flags(n_links, tmp_path):
    # No start, no fix, no window: the "Done when".  Measured per
    # channel residuals are in the closing note; here: no error, and a fit
    # that says what it is.
    path = tmp_path / "swing.csv"
    bp.write_record(path, bp.real_record(n_links))
    done = cli("fit", path, "--forcing", "none", "--out", tmp_path / "f", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr
    assert "window auto" in done.stderr and "scale: B1 = 1" in done.stdout
