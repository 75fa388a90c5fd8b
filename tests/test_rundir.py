"""Run folders: the run identity, refusals that leave the folder as it was, atomic writes.

The CLI tests run the command as a user would, in this process
(``tests/cli_runner.py``), and check its exit code,
its one-line message and that the folder's files are byte for byte (and
mtime for mtime) what they were.
"""

import dataclasses
import json
import os

import numpy as np
import pytest

import bayespend as bp
from reference import reference_drive
from bayespend._io import MANIFEST, ForeignFileError, atomic_write, file_sha256
from bayespend.app.identity import run_identity
from bayespend.app.posterior_settings import PosteriorSettings, posterior_from_settings
from bayespend.app.rundir import RunFolder, RunFolderError, check_identity
from bayespend.sampling.chain_file import read_chain

from cli_runner import run_bayespend as cli

# What is written and where, not numbers: left out of the rounding probe's pass (.ci/run).
pytestmark = pytest.mark.files

#: The records here say nothing of their drive (as measured records): the flags give it.
DRIVE = ["--forcing", "square"]
SAMPLE = [*DRIVE, "--walkers", "28", "--steps", "4", "--seed", "1", "--quiet"]


def assert_refused(done, *fragments):
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert "Traceback" not in done.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


def snapshot(folder):
    """Bytes and mtime of every file under ``folder``."""
    return {p.relative_to(folder): (p.read_bytes(), p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def plain_record(path, *, seed=0):
    """3 s at 100 Hz of the reference drive, without forcing metadata (as a measured record)."""
    times = np.arange(301) * 0.01
    record = bp.synthetic_record(bp.PAPER_PARAMS, reference_drive(0.4), times,
                                 noise_sd=np.deg2rad(0.2), seed=seed)
    bp.write_record(path, dataclasses.replace(record, metadata={}))
    return path


def finished_run(folder):
    """A record and a finished 4-step sample run beside it in ``folder``."""
    plain_record(folder / "rec.csv")
    done = cli("sample", "rec.csv", "--out", "run", *SAMPLE, cwd=folder)
    assert done.returncode == 0, done.stderr
    return folder / "run"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return finished_run(tmp_path_factory.mktemp("finished"))


@pytest.fixture(scope="module")
def changed_run(tmp_path_factory):
    """A finished run whose record was changed afterwards (one angle, by 1e-6 rad)."""
    out = finished_run(tmp_path_factory.mktemp("changed"))
    path = out.parent / "rec.csv"
    record = bp.read_record(path)
    angles = record.angles.copy()
    angles[10, 0] += 1e-6
    bp.write_record(path, dataclasses.replace(record, angles=angles))
    return out


def test_run_json_holds_the_identity(run):
    identity = json.loads((run / "run.json").read_text())
    assert identity["kind"] == "sample"
    assert identity["command"][:3] == ["bayespend", "sample", "rec.csv"]
    assert identity["bayespend_version"] == bp.__version__
    assert identity["settings"]["freq"] == [0.4] and identity["settings"]["noise"] == "shared"
    (record,) = identity["records"]
    assert record["path"] == str(run.parent / "rec.csv")
    assert record["sha256"] == file_sha256(run.parent / "rec.csv")
    posterior = identity["posterior"]
    assert posterior["names"] == [*bp.PARAM_NAMES, "sigma"]
    assert posterior["experiments"][0]["forcing"] == {
        "type": "square", "q": 2.0, "freq": 0.4, "phase": 0.163, "joint": 1}
    assert posterior["experiments"][0]["initial_state"] == "rest"
    assert posterior["priors"]["c1"]["type"] == "loguniform"


def test_the_folder_loads_back(run):
    folder = RunFolder(run)
    fit_result = folder.load_fit()
    samples = folder.load_sample()
    assert isinstance(fit_result, bp.FitResult) and isinstance(samples, bp.SampleResult)
    assert samples.chain.shape == (4, 28, 13) and samples.names == fit_result.names
    assert samples.tau.shape == (13,)
    assert set(folder.load_summary()) == set(samples.names)


def test_resume_with_another_freq_is_refused(run):
    before = snapshot(run)
    done = cli("sample", "rec.csv", "--out", "run", *SAMPLE, "--resume", "--freq", "0.6",
               cwd=run.parent)
    assert_refused(done, "--resume: freq differs: run has 0.4, now 0.6")
    assert snapshot(run) == before


def test_resume_after_the_record_changed_is_refused(changed_run):
    before = snapshot(changed_run)
    done = cli("sample", "rec.csv", "--out", "run", *SAMPLE, "--resume", cwd=changed_run.parent)
    assert_refused(done, "--resume: the record rec.csv has changed since the run (sha256 differs)")
    assert snapshot(changed_run) == before


def test_report_after_the_record_changed_is_refused(changed_run):
    before = snapshot(changed_run)
    done = cli("report", "run", cwd=changed_run.parent)
    assert_refused(done, "the record rec.csv has changed since the run (sha256 differs)")
    assert snapshot(changed_run) == before


def test_a_fresh_sample_over_a_finished_chain_is_refused(run):
    before = snapshot(run)
    done = cli("sample", "rec.csv", "--out", "run", *SAMPLE, cwd=run.parent)
    assert_refused(done, "holds a chain of 4 steps", "--resume", "--force")
    assert snapshot(run) == before


def test_fit_into_a_sample_folder_is_refused(run):
    before = snapshot(run)
    done = cli("fit", "rec.csv", *DRIVE, "--out", "run", cwd=run.parent)
    assert_refused(done, "holds a run of kind sample", "--force")
    assert snapshot(run) == before


@pytest.mark.parametrize("flags, fragment", [
    (["--steps", "0"], "--steps: must be a positive integer"),
    (["--max-steps", "0"], "--max-steps: must be a positive integer"),
    (["--walkers", "1"], "1 walkers are fewer than 2 * 13"),
])
def test_bad_sampler_options_are_refused_before_anything_is_written(run, flags, fragment):
    before = snapshot(run)
    options = [f for f in SAMPLE if f not in ("--steps", "4")]
    done = cli("sample", "rec.csv", "--out", "run", "--force", *options, *flags, cwd=run.parent)
    assert_refused(done, fragment)
    assert snapshot(run) == before  # fit.json and run.json included


def test_an_output_folder_that_cannot_be_made_fails_at_once(run):
    done = cli("sample", "rec.csv", "--out", "/proc/bayespend-test", *SAMPLE, cwd=run.parent)
    assert_refused(done, "cannot write to /proc/bayespend-test")
    assert "F = " not in done.stdout  # refused before the fit


def test_the_same_record_twice_is_refused(run, tmp_path):
    done = cli("fit", run.parent / "rec.csv", "rec.csv", *DRIVE, "--out", tmp_path / "x", cwd=run.parent)
    assert_refused(done, "rec.csv is given twice")
    copy = tmp_path / "copy.csv"
    copy.write_bytes((run.parent / "rec.csv").read_bytes())
    done = cli("fit", "rec.csv", copy, *DRIVE, "--out", tmp_path / "x", cwd=run.parent)
    assert_refused(done, "rec.csv and copy.csv are the same record")
    assert not (tmp_path / "x").exists()


def test_negative_numbers_are_taken_as_values(tmp_path):
    done = cli("simulate", "--forcing", "none", "--t-end", "0.5", "--y0", "-0.5,0,0,0,0,0",
               "--out", "swing.csv", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert bp.read_record(tmp_path / "swing.csv").angles[0, 0] == -0.5


def test_version(tmp_path):
    done = cli("--version", cwd=tmp_path)
    assert done.returncode == 0 and done.stdout.strip() == f"bayespend {bp.__version__}"


def test_warnings_are_one_line(tmp_path):
    # Degrees read as radians: beyond 2 pi, at 200 "rad/s".
    bp.write_record(tmp_path / "deg.csv", bp.Record(times=np.arange(5) * 0.1,
                                                    angles=20.0 * np.arange(5)[:, None]))
    done = cli("inspect", "deg.csv", cwd=tmp_path)
    assert done.returncode == 0
    assert done.stderr.startswith("warning: ") and done.stderr.count("\n") == 1, done.stderr


def test_atomic_write_leaves_nothing_behind_on_failure(tmp_path):
    target = tmp_path / "out.json"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_write(target) as temporary:
            temporary.write_text("half")
            raise RuntimeError("killed")
    assert target.read_text() == "old" and sorted(tmp_path.iterdir()) == [target]
    with atomic_write(target) as temporary:
        assert temporary.parent == tmp_path and temporary.suffix == ".json"
        temporary.write_text("new")
    assert target.read_text() == "new" and sorted(tmp_path.iterdir()) == [target]


def test_a_written_file_has_the_mode_open_would_give_it(tmp_path):
    # A temporary file is 0600: results in a lab's shared folder were unreadable to others.
    import os
    import stat
    plain = tmp_path / "plain.txt"
    plain.write_text("x")  # 0666 less the umask
    target = tmp_path / "atomic.txt"
    with atomic_write(target) as temporary:
        temporary.write_text("x")
    assert stat.S_IMODE(os.stat(target).st_mode) == stat.S_IMODE(os.stat(plain).st_mode)


def test_every_file_of_a_run_folder_has_the_mode_open_would_give_it(run, tmp_path):
    # chain.h5 was 0600 whatever the umask (a temporary file renamed), so a lab's
    # shared folder could not read the chain.
    import os
    import stat
    plain = tmp_path / "plain.txt"
    plain.write_text("x")  # 0666 less the umask
    mode = stat.S_IMODE(os.stat(plain).st_mode)
    modes = {p.name: stat.S_IMODE(os.stat(p).st_mode) for p in run.iterdir() if p.is_file()}
    assert "chain.h5" in modes and modes == dict.fromkeys(modes, mode), modes


def test_a_full_disk_stops_sample_in_one_line_and_resume_continues_bit_for_bit(run, tmp_path,
                                                                              monkeypatch):
    # Once: an h5py traceback per step, the run going on, and a crash at the end.
    import errno

    import h5py

    write = h5py.Dataset.__setitem__

    def full_disk(self, key, value):
        if self.name == "/mcmc/chain" and self.file.driver != "core" and key == 2:
            raise OSError(errno.ENOSPC, "No space left on device")
        write(self, key, value)

    plain_record(tmp_path / "rec.csv")
    monkeypatch.setattr(h5py.Dataset, "__setitem__", full_disk)
    done = cli("sample", "rec.csv", "--out", "run", *SAMPLE, cwd=tmp_path)
    assert_refused(done, "cannot write the chain run/chain.h5: No space left on device; its 2 "
                         "finished steps are kept: make room (or make the folder writable), then "
                         "run the same command with --resume to continue")
    assert not (tmp_path / "run" / "summary.json").exists()
    monkeypatch.undo()
    done = cli("sample", "rec.csv", "--out", "run", *SAMPLE, "--resume", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "4 steps of 28 walkers: ran 2 steps after the 2 stored" in done.stdout
    chain = read_chain(tmp_path / "run" / "chain.h5")[0]
    np.testing.assert_array_equal(chain, read_chain(run / "chain.h5")[0])


def test_sample_into_a_real_full_disk_exits_2_in_one_line_and_resumes_once_it_has_room(
        run, tmp_path, small_disk):
    # The case, in a process of its own: 200 KiB, too little for the
    # first chain file (about 210 KiB for 28 walkers).  Once 55 h5py
    # tracebacks, the run going on, and a crash (exit 139).
    import subprocess
    import sys

    disk = small_disk("200k")
    plain_record(tmp_path / "rec.csv")
    command = [sys.executable, "-m", "bayespend", "sample", "rec.csv", "--out", disk / "run",
               *SAMPLE]
    done = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert done.returncode == 2, done.stderr
    assert done.stderr.splitlines() == [
        f"bayespend sample: error: cannot write the chain {disk / 'run' / 'chain.h5'}: No space "
        "left on device; its 0 finished steps are kept: make room (or make the folder "
        "writable), then run the same command with --resume to continue"], done.stderr
    small_disk.grow(disk, "4m")
    done = subprocess.run([*command, "--resume"], cwd=tmp_path, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    np.testing.assert_array_equal(read_chain(disk / "run" / "chain.h5")[0],
                                  read_chain(run / "chain.h5")[0])


def test_a_full_disk_while_the_posterior_is_written_keeps_the_chain_for_a_resume(tmp_path,
                                                                                 monkeypatch):
    # Once a crash (SIGSEGV) at exit: HDF5 had failed inside its own write of posterior.nc.
    import errno
    from pathlib import Path

    write_bytes = Path.write_bytes

    def full_disk(self, data):
        if self.name.startswith(".posterior."):
            raise OSError(errno.ENOSPC, "No space left on device")
        return write_bytes(self, data)

    plain_record(tmp_path / "rec.csv")
    monkeypatch.setattr(Path, "write_bytes", full_disk)
    done = cli("sample", "rec.csv", "--out", "run", *SAMPLE, cwd=tmp_path)
    assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr
    *warned, line = done.stderr.strip().splitlines()
    assert all(w.startswith("warning: the chain has 4 steps") for w in warned), done.stderr
    assert line.startswith("bayespend sample: error: run/posterior.nc: No space left on device; "
                           "run/chain.h5 keeps every finished step: make room"), line
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == [
        MANIFEST, "chain.h5", "fit.json", "model.json", "run.json"]


def test_steps_count_the_whole_chain_so_a_resume_of_a_full_chain_runs_none(run, tmp_path):
    # Once: --steps 400, interrupted at 61 steps and resumed as the message said,
    # ran 400 more (461 in the chain).  The resume after a fault, above, runs
    # the steps the chain lacks; a chain that holds --steps already gets none.
    import shutil

    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    chain = read_chain(copy / "chain.h5")[0]
    done = cli("sample", run.parent / "rec.csv", "--out", copy, *SAMPLE, "--resume", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert ("4 steps of 28 walkers: ran no step: the chain held 4 steps already, n_steps = 4"
            in done.stdout), done.stdout
    np.testing.assert_array_equal(read_chain(copy / "chain.h5")[0], chain)


def test_a_resume_without_the_drive_flags_continues_the_stored_drive(run, tmp_path):
    # Once refused: "--resume: forcing differs: run has square, now record".
    import shutil

    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    flags = [f for f in SAMPLE if f not in DRIVE]
    done = cli("sample", run.parent / "rec.csv", "--out", copy, *flags, "--resume", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "ran no step: the chain held 4 steps already" in done.stdout, done.stdout
    # A drive flag that differs from the run's is still refused, before any work.
    done = cli("sample", run.parent / "rec.csv", "--out", copy, *flags, "--forcing", "sine",
               "--resume", cwd=tmp_path)
    assert_refused(done, "--resume: forcing differs: run has square, now sine")


def test_a_folder_that_is_not_a_run_is_written_into_only_with_force_and_never_over_a_file(
        tmp_path):
    # Once: the first sample into it replaced the user's summary.json and
    # report.html without a word, and exited 0.
    plain_record(tmp_path / "rec.csv")
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "summary.json").write_text('{"mine":1}\n')
    before = snapshot(tmp_path / "o")
    done = cli("sample", "rec.csv", "--out", "o", *SAMPLE, cwd=tmp_path)
    assert_refused(done, "o is neither a new folder nor a run folder: it holds summary.json, "
                         "which bayespend did not write", "--force")
    assert "F = " not in done.stdout  # refused before the fit
    assert snapshot(tmp_path / "o") == before
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == ["summary.json"]
    # --force writes beside it, never over it: a sample run writes summary.json.
    done = cli("sample", "rec.csv", "--out", "o", *SAMPLE, "--force", cwd=tmp_path)
    assert_refused(done, "o/summary.json was not written by bayespend, and a sample run writes "
                         "that name: it is never replaced")
    assert snapshot(tmp_path / "o") == before
    done = cli("fit", "rec.csv", *DRIVE, "--out", "o", "--force", "--quiet", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "o" / "summary.json").read_text() == '{"mine":1}\n'
    assert json.loads((tmp_path / "o" / MANIFEST).read_text()) == [
        "fit.json", "model.json", "report.html", "run.json"]


def test_a_file_bayespend_did_not_write_in_a_run_folder_is_never_replaced(run, tmp_path):
    # A name no kind of run writes whatever happens (the report's, here) is
    # checked as it is written: the report refuses it, whatever it computed.
    import shutil

    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    (copy / "report.md").write_text("my notes\n")
    before = snapshot(copy)
    done = cli("report", copy, cwd=tmp_path)
    assert_refused(done, f"{copy / 'report.md'} was not written by bayespend: it is not "
                         "replaced; move it away")
    after = snapshot(copy)  # the figures written before it are new files
    assert {k: after[k] for k in before if k.name != MANIFEST} == \
        {k: v for k, v in before.items() if k.name != MANIFEST}
    # The same directly: a file the manifest lists is replaced, another is not.
    with atomic_write(copy / "summary.json") as temporary:
        temporary.write_text("{}\n")
    with pytest.raises(ForeignFileError), atomic_write(copy / "report.md") as temporary:
        temporary.write_text("replaced\n")
    assert (copy / "report.md").read_text() == "my notes\n"


def test_a_run_folder_of_a_bayespend_before_manifests_is_taken_over_whole(run, tmp_path):
    import shutil

    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    (copy / MANIFEST).unlink()
    done = cli("sample", run.parent / "rec.csv", "--out", copy, *SAMPLE, "--resume", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert set(json.loads((copy / MANIFEST).read_text())) == {
        p.name for p in copy.iterdir() if p.name != MANIFEST}


@pytest.mark.parametrize("where", ["root", "home", "package", "inside the package"])
def test_out_at_the_root_the_home_folder_or_the_package_is_refused(where, run, tmp_path,
                                                                   monkeypatch):
    # Once: fit --out / and --out into the source tree wrote there without a word.
    from pathlib import Path

    package = Path(bp.__file__).resolve().parent
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    out, reason = {"root": ("/", "is the root of the file system"),
                   "home": ("~", "is your home folder"),
                   "package": (package, "is bayespend's own source folder"),
                   "inside the package": (package / "runs", "is inside bayespend's own source "
                                                            f"folder ({package})")}[where]
    if out == "~":
        out = home
    watched = [Path("/"), home, package]
    before = {folder: sorted(os.listdir(folder)) for folder in watched}
    record = run.parent / "rec.csv"
    for command in (["fit", record, *DRIVE], ["sample", record, *SAMPLE],
                    ["sweep", "--freq-min", "0.6", "--freq-max", "0.7", "--n", "1", "--quiet"],
                    ["calibrate", "posterior", "--datasets", "1", "--quiet"]):
        done = cli(*command, "--out", out, cwd=tmp_path)
        assert_refused(done, f"--out {out} {reason}: a run is written into a folder of its own")
        assert "F = " not in done.stdout
    assert {folder: sorted(os.listdir(folder)) for folder in watched} == before


def test_check_identity_names_the_first_difference(tmp_path):
    path = plain_record(tmp_path / "rec.csv")
    settings = PosteriorSettings(data=[path], forcing="square")
    identity = run_identity("fit", posterior_from_settings(settings), settings=settings)
    check_identity(identity, identity, context="test")
    other = dataclasses.replace(settings, fix={"c3": 0.0028})
    changed = run_identity("fit", posterior_from_settings(other), settings=other)
    with pytest.raises(RunFolderError, match=r'test: fix differs: run has \{\}, now \{"c3": 0.0028\}'):
        check_identity(identity, changed, context="test")
    newer = dict(identity, bayespend_version="99")
    with pytest.raises(RunFolderError, match="made by bayespend 99"):
        check_identity(newer, identity, context="test")


@pytest.mark.parametrize("options, fragment", [
    (dict(data=[]), "at least one record"),
    (dict(freq=(0.4, 0.6)), "2 frequencies for 1 records"),
    (dict(noise="known"), "--noise known needs --noise-deg"),
    # Ignored before, and stored in run.json all the same.
    (dict(noise_deg=0.1), "--noise-deg 0.1 gives a known noise sd, but --noise shared estimates it"),
    (dict(noise="per_channel", noise_deg=0.1), "but --noise per_channel estimates it"),
    (dict(window=0.0), "--window must be a positive"),
    (dict(forcing="triangle"), "--forcing must be one of"),
])
def test_settings_are_checked_before_any_record_is_read(options, fragment):
    with pytest.raises(ValueError, match=fragment):
        PosteriorSettings(**{"data": ["missing.csv"], **options})


def test_the_records_are_read_within_the_limit_given(tmp_path):
    path = plain_record(tmp_path / "rec.csv")
    settings = PosteriorSettings(data=[path], forcing="square", start={})
    size = path.stat().st_size
    with pytest.raises(bp.RecordError, match="rec.csv: the file .* is larger than"):
        posterior_from_settings(settings, max_record_bytes=size - 1)
    assert posterior_from_settings(settings, max_record_bytes=size).n_links == 3
