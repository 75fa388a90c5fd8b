"""Hostile input: each bad value is refused with one line naming the flag or the line, exit 2.

Every case runs the command as a user would, through ``bayespend.app.cli.main``
in this process (``tests/cli_runner.py``: a subprocess would add seconds of
start-up to refusals that take milliseconds), and checks its exit code, its
error line, that no traceback was printed, and what the folder holds
afterwards.  The records are tiny (3 s at 100 Hz) and shared.
"""

import dataclasses
import json
import re

import numpy as np
import pytest

import bayespend as bp
from reference import reference_drive

from cli_runner import run_bayespend as cli

REFERENCE = ",".join(f"{k}={v}" for k, v in zip(bp.PARAM_NAMES, bp.PAPER_PARAMS))


def run_all(commands, *, cwd):
    """:func:`cli` of each command, in turn."""
    return [cli(*argv, cwd=cwd) for argv in commands]


def assert_refused(done, *fragments):
    """Exit 2, no traceback, and exactly one error line holding every fragment.

    Other lines on stderr (progress, warnings about the start) are allowed: the
    error is the one line that says ``error:``.
    """
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr and "Exception ignored" not in done.stderr, done.stderr
    errors = [line for line in done.stderr.splitlines() if ": error: " in line]
    assert len(errors) == 1, done.stderr
    for fragment in fragments:
        assert fragment in errors[0], errors[0]
    return errors[0]


def files(folder):
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())


@pytest.fixture(scope="module")
def place(tmp_path_factory):
    """A folder with a 3 s record (forcing metadata in JSON) and variants of it."""
    folder = tmp_path_factory.mktemp("hostile")
    times = np.arange(301) * 0.01
    record = bp.synthetic_record(bp.PAPER_PARAMS, reference_drive(0.4), times,
                                 noise_sd=np.deg2rad(0.2), seed=1)
    bp.write_record(folder / "rec.csv", record)
    plain = dataclasses.replace(record, metadata={})
    bp.write_record(folder / "plain.csv", plain)
    for name, said in [("text", "square q=2 freq=0.4"),
                       ("abc", '{"type": "square", "q": 2.0, "freq": "abc", "phase": 0.163}'),
                       ("null", '{"type": "square", "q": 2.0, "freq": null, "phase": 0.163}'),
                       ("deep", "[" * 100_000 + "]" * 100_000)]:
        bp.write_record(folder / f"{name}.csv", dataclasses.replace(record, metadata={"forcing": said}))
    bp.write_record(folder / "two.csv", plain.select(0, 0.01))
    bp.write_record(folder / "six.csv", plain.select(0, 0.05))
    bp.write_record(folder / "zeros.csv", bp.Record(times=times, angles=np.zeros((301, 3))))
    noise = np.deg2rad(0.2) * np.random.default_rng(2).standard_normal((301, 3))
    bp.write_record(folder / "noise.csv", bp.Record(times=times, angles=noise))
    # The sed: a 1e300 in the psi1 field of line 250.
    lines = (folder / "rec.csv").read_text().splitlines()
    fields = lines[249].split(",")
    lines[249] = ",".join([fields[0], "1e300", *fields[2:]])
    (folder / "spike.csv").write_text("\n".join(lines) + "\n")
    for name, params in [("M1", {"M1": -11}), ("c1", {"c1": -1}), ("B1", {"B1": 0}),
                         ("N12", {"N12": 5})]:
        (folder / f"{name}.json").write_text(json.dumps(params))
    (folder / "reference.json").write_text(json.dumps(dict(zip(bp.PARAM_NAMES, bp.PAPER_PARAMS))))
    return folder


# ------------------------------------------------------------------- simulate


SIMULATE = [
    (["--params", "M1.json"], ["--params M1.json", "wrong sign: M1"]),
    (["--params", "c1.json"], ["--params c1.json", "wrong sign: c1"]),
    (["--params", "B1.json"], ["--params B1.json", "wrong sign: B1", "mass matrix not positive"]),
    (["--params", "N12.json"], ["--params N12.json", "mass matrix not positive definite"]),
    (["--y0", "0,0,0,1e6,0,0"], ["diverged", "--y0 0,0,0,1e6,0,0"]),
    (["--seed", "-1"], ["argument --seed: must be a non-negative integer, got '-1'"]),
    (["--t-end", "4e5"], ["--t-end 400000", "1.2e+08 values", "at most 2e+07"]),
    (["--freq", "1e9"], ["--freq 1e9", "2e+09 integration steps", "jumps 2e+09 times"]),
    (["--freq", "1e9", "--forcing", "sine"], ["--freq 1e9", "beyond what a step of 0.01 s resolves"]),
    # Before: "Record.times: need at least 2 samples, got 1".
    (["--t-end", "0.005"], ["--t-end 0.005 is shorter than --dt 0.01"]),
]


def test_simulate_refuses(place, tmp_path):
    commands = [["simulate", "--t-end", 1, *args, "--out", tmp_path / f"out{k}.csv"]
                for k, (args, _) in enumerate(SIMULATE)]
    for (_, said), done in zip(SIMULATE, run_all(commands, cwd=place)):
        assert_refused(done, *said)
    assert files(tmp_path) == []


# ------------------------------------------------------------------- fit: flags and records


#: plain.csv and the records made from it say nothing of their drive: the flags give it.
DRIVE = ["--forcing", "square"]

FIT = [
    ("rec.csv", ["--noise", "known", "--noise-deg", "nan"], ["--noise-deg must be positive, got nan"]),
    ("rec.csv", ["--fix", "M1=nan"], ["--fix M1=nan: must be a finite number"]),
    # Before: "--fix: expected NAME=VALUE, got 'B1=abc'".
    ("rec.csv", ["--fix", "B1=abc"], ["--fix B1=abc: 'abc' is not a number"]),
    # Before: accepted, the sd estimated all the same, and noise_deg stored in run.json.
    ("rec.csv", ["--noise", "shared", "--noise-deg", "0.1"],
     ["--noise-deg 0.1 gives a known noise sd, but --noise shared estimates it", "--noise known"]),
    ("rec.csv", ["--noise-deg", "0.1"], ["--noise-deg 0.1", "but --noise shared estimates it"]),
    ("rec.csv", ["--noise", "per_channel", "--noise-deg", "0.1"], ["but --noise per_channel"]),
    ("spike.csv", [], ["spike.csv, line 250, column 'psi1': 1e+300 is", "faster than 10000 rad/s"]),
    ("rec.csv", ["--max-record-mb", "0.001"],
     ["rec.csv: the file (", "MB) is larger than the 0.001 MB", "--max-record-mb"]),
    ("rec.csv", ["--fix", "M1=-11"], ["--fix M1=-11: outside M1's prior"]),
    ("rec.csv", ["--fix", "B1=0"], ["--fix B1=0: an inertia B_i must be positive"]),
    ("rec.csv", ["--fix", "c2=-0.01"], ["--fix c2=-0.01: a damping c_i must not be negative"]),
    ("rec.csv", ["--fix", REFERENCE], ["--fix holds every model parameter fixed", "sigma"]),
    ("rec.csv", ["--fix", REFERENCE + ",sigma=0.0035"], ["--fix holds all 13 parameters fixed"]),
    ("rec.csv", ["--window", "0.001"], ["--window 0.001", "at least 10"]),
    ("plain.csv", ["--forcing", "square", "--freq", "1e9"],
     ["plain.csv", "square q=2 freq=1e+09 phase=0.163", "integration steps"]),
    ("text.csv", ["--forcing", "square", "--freq", "0.6"],
     ["text.csv", "forcing had freq = 0.4", "--freq 0.6"]),
    ("abc.csv", [], ["abc.csv", 'freq = "abc", not a finite number']),
    ("null.csv", [], ["null.csv", "freq = null, not a finite number"]),
    ("deep.csv", [], ["deep.csv", "nested too deeply"]),
    ("two.csv", DRIVE, ["too short to fit", "two.csv: 2 rows", "need at least 65"]),
    ("six.csv", DRIVE, ["too short to fit", "six.csv: 6 rows"]),
    ("zeros.csv", DRIVE, ["zeros.csv: every angle is constant"]),
    # B1 B2 < N12^2: no mass matrix is definite at psi1 = psi2, whatever M and c.
    ("rec.csv", ["--fix", "B1=0.2705,B2=0.1547,N12=0.3"],
     ["--fix B1=0.2705,B2=0.1547,N12=0.3: no physical pendulum has these values, whatever the "
      "free parameters: mass matrix not positive definite", "the chain of links 1, 2 alone"]),
    ("noise.csv", DRIVE, ["noise.csv: the record does not move", "there is nothing to identify"]),
    # With a start, no smoothing for one: the fit's own check (bp.fit says the same).
    ("noise.csv", DRIVE + ["--start", "reference.json"],
     ["noise.csv: the record does not move", "there is nothing to identify"]),
    ("zeros.csv", DRIVE + ["--start", "reference.json"],
     ["zeros.csv: every angle is constant", "there is nothing to identify"]),
]


def test_fit_refuses_at_once(place, tmp_path):
    commands = [["fit", name, *args, "--out", tmp_path / f"run{k}"]
                for k, (name, args, _) in enumerate(FIT)]
    # At once: a fit that had started would have made its folder.
    for (_, _, said), done in zip(FIT, run_all(commands, cwd=place)):
        assert_refused(done, *said)
    assert files(tmp_path) == []  # nothing written, not even the folders


def test_inspect_refuses_a_spike_and_a_file_over_the_limit_and_the_flag_lifts_it(place, tmp_path):
    # Before: the spike was "accepted" (link 1 turning over) and crashed the fit's start;
    # a 2 GB file was read whole (15.6 GB of memory).
    assert_refused(cli("inspect", "spike.csv", cwd=place),
                   "inspect: error: spike.csv, line 250, column 'psi1': 1e+300")
    huge = tmp_path / "huge.csv"
    huge.write_bytes((place / "rec.csv").read_bytes())
    with open(huge, "r+b") as handle:
        handle.truncate(2 * 10**9)  # sparse: no disk is written, and none must be read
    assert_refused(cli("inspect", huge, cwd=place), "huge.csv: the file (2000 MB) is larger than "
                   "the 200 MB", "--max-record-mb")
    size_mb = (place / "rec.csv").stat().st_size / 1e6
    assert_refused(cli("inspect", "rec.csv", "--max-record-mb", size_mb / 2, cwd=place),
                   "--max-record-mb")
    done = cli("inspect", "rec.csv", "--max-record-mb", size_mb * 2, cwd=place)
    assert done.returncode == 0 and "samples:     301" in done.stdout, done.stderr


def test_a_record_over_the_limit_is_refused_by_start_and_report(finished, tmp_path):
    place = finished.parent
    assert_refused(cli("start", "rec.csv", "--max-record-mb", "0.001", "--out", tmp_path / "s.json",
                       cwd=place), "rec.csv: the file", "larger than the 0.001 MB")
    assert_refused(cli("report", finished, "--max-record-mb", "0.001", cwd=place),
                   "plain.csv: the file", "larger than the 0.001 MB")
    assert files(tmp_path) == []


def test_sample_refuses_a_negative_seed(place, tmp_path):
    done = cli("sample", "rec.csv", "--seed", "-1", "--out", tmp_path / "run", cwd=place)
    assert_refused(done, "argument --seed: must be a non-negative integer")
    assert files(tmp_path) == []


@pytest.mark.parametrize("name, said", [
    ("noise.csv", r"noise\.csv: the record does not move: no angle spans more than 10 times "
                  r"its noise sd \(the widest, psi\d, spans [0-9.]+ deg, [0-9.]+ times its "
                  r"noise sd of 0\.\d+ deg\): there is nothing to identify"),
    ("zeros.csv", r"zeros\.csv: every angle is constant over the record")])
def test_diagnose_refuses_a_record_with_nothing_to_identify_in_seconds(place, tmp_path, name,
                                                                      said):
    # Once: about a minute of fitting, then "the fit failed" (or an IndexError).
    # The refusal comes before any fit: none of a fit's progress lines is
    # printed (a wall-clock bound said the same on one machine only).
    done = cli("diagnose", name, *DRIVE, "--out", tmp_path / "run", cwd=place)
    line = assert_refused(done)
    assert re.search(said, line), line
    said_all = done.stdout + done.stderr
    assert "fit: stage" not in said_all and "fitting the baseline" not in said_all, said_all
    assert files(tmp_path) == []


def test_fixed_values_a_free_parameter_can_repair_are_not_refused():
    # N12 = 0.3 with B1 fixed and B2 free: a large B2 makes the mass matrix
    # definite, so the values are refused only by a fit that finds them wrong.
    from bayespend.app.cli_flags import check_fix_realisable
    from bayespend.app.exit_codes import CLIError

    check_fix_realisable({"B1": 0.2705, "N12": 0.3})
    check_fix_realisable({"B1": 0.2705, "B2": 0.1547, "N12": 0.1176, "N13": 5.0})
    with pytest.raises(CLIError, match="links 1, 2"):
        check_fix_realisable({"B1": 0.2705, "B2": 0.1547, "N12": 0.3, "M1": 11.0})


def test_control_characters_of_a_record_are_escaped(place, tmp_path):
    path = tmp_path / "ansi.csv"
    path.write_text("# \x1b[31mred\x1b[0m comment\n# note: \x1b]0;title\x07\nt,psi1\n0,0\n0.1,x\x1b[2J\n")
    done = cli("inspect", path, cwd=place)
    line = assert_refused(done, "line 5", "x\\x1b[2J")
    assert "\x1b" not in done.stderr and "\\x1b" in line
    path.write_text("# \x1b[31mred\x1b[0m comment\n# note: \x1b]0;title\x07\nt,psi1\n0,0\n0.1,0.1\n")
    done = cli("inspect", path, cwd=place)
    assert done.returncode == 0, done.stderr
    assert "\x1b" not in done.stdout and "\x07" not in done.stdout
    assert "\\x1b[31mred" in done.stdout and "\\x07" in done.stdout


# ------------------------------------------------------------------- a finished run, damaged


@pytest.fixture(scope="module")
def finished(place):
    """A finished 4-step sample run of rec.csv."""
    done = cli("sample", "plain.csv", *DRIVE, "--out", "run", "--walkers", 28, "--steps", 4, "--seed", 1,
               "--quiet", cwd=place)
    assert done.returncode == 0, done.stderr
    return place / "run"


def copy_run(run, tmp_path):
    import shutil

    target = tmp_path / "run"
    shutil.copytree(run, target)
    return target


@pytest.mark.parametrize("key", ["settings", "kind", "records", "posterior", "bayespend_version"])
def test_a_run_json_missing_a_key_is_refused(finished, tmp_path, key):
    run = copy_run(finished, tmp_path)
    identity = json.loads((run / "run.json").read_text())
    del identity[key]
    (run / "run.json").write_text(json.dumps(identity))
    before = files(run)
    commands = [["report", run], ["sample", finished.parent / "plain.csv", *DRIVE, "--out", run, "--resume",
                                  "--steps", 1, "--quiet"]]
    for done in run_all(commands, cwd=finished.parent):
        assert_refused(done, "run.json is damaged", f"no {key!r}")
    assert files(run) == before


def test_report_and_resume_on_a_truncated_chain_are_refused(finished, tmp_path):
    run = copy_run(finished, tmp_path)
    chain = run / "chain.h5"
    chain.write_bytes(chain.read_bytes()[: chain.stat().st_size // 2])
    before = {name: (run / name).read_bytes() for name in files(run)}
    report, resume = run_all([["report", run],
                              ["sample", finished.parent / "plain.csv", *DRIVE, "--out", run, "--resume",
                               "--steps", 1, "--quiet"]], cwd=finished.parent)
    assert_refused(report, "chain.h5 is damaged")
    assert_refused(resume, "chain.h5 is damaged", "--force")
    assert {name: (run / name).read_bytes() for name in files(run)} == before


def test_a_finished_run_holds_no_lock_or_partial_file(finished):
    assert not [name for name in files(finished) if re.search(r"lock|partial", name)]
