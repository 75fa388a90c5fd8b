"""The chain file survives Ctrl-C and kills at any moment, keeps its moves, and has one writer.

A child process samples a cheap Gaussian with the package's ``sample()``
into ``chain.h5``; the test sends it SIGINT or SIGKILL at seeded random
moments, then checks that whatever is left resumes, and that the resumed
chain is bit for bit the chain of one uninterrupted run with the same seed.
"""

import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
import warnings

import h5py
import numpy as np
import pytest
from emcee.moves import DEMove, StretchMove

from bayespend.sampling.chain_file import ChainLockedError, read_chain, writer_lock
from bayespend.sampling.sample import sample

# What is written and where, not numbers.
pytestmark = pytest.mark.files

# The posterior and the run, shared by the child and the test (same code, so
# the same floating-point results).
POSTERIOR = textwrap.dedent("""
    import numpy as np
    from emcee.moves import DEMove
    from bayespend.sampling.moves import LaplaceMove

    class Gaussian:
        n_dim = 4
        names = ["a", "b", "c", "d"]
        sd = np.array([1.0, 0.1, 10.0, 3.0])
        started = False

        def __call__(self, thetas):
            if not self.started:
                print("started", flush=True)  # the run is under way (the handler installed)
                self.started = True
            return -0.5 * np.sum((np.asarray(thetas) / self.sd) ** 2, axis=1)

    def moves():
        sd = Gaussian.sd
        return [(DEMove(), 0.5), (LaplaceMove(np.zeros(4), np.diag(sd ** 2)), 0.5)]

    N_STEPS = 150
    SEED = 5
    INITIAL = np.random.default_rng(0).standard_normal((12, 4)) * Gaussian.sd
""")

CHILD = POSTERIOR + textwrap.dedent("""
    import signal, sys, time, warnings
    from bayespend.sampling.sample import sample

    # Ctrl-C as an interactive run gets it: a test run started in the
    # background (bash without job control) hands its children SIGINT ignored.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    warnings.simplefilter("ignore")
    path, resume = sys.argv[1], sys.argv[2] == "resume"
    clock = time.perf_counter()
    result = sample(Gaussian(), INITIAL, n_steps=N_STEPS, seed=SEED, moves=moves(),
                    backend_path=path, progress=False)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a signal after the run is not the run's
    print(f"seconds {time.perf_counter() - clock}", flush=True)
    sys.exit(130 if result.interrupted else 0)
""")


def posterior_namespace():
    namespace = {}
    exec(POSTERIOR, namespace)
    return namespace


NS = posterior_namespace()


def quiet(*args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return sample(*args, progress=False, **kwargs)


@pytest.fixture(scope="module")
def reference():
    """The uninterrupted chain (in memory: the backend does not change the numbers)."""
    return quiet(NS["Gaussian"](), NS["INITIAL"], n_steps=NS["N_STEPS"], seed=NS["SEED"],
                 moves=NS["moves"]())


@pytest.fixture(scope="module")
def child_script(tmp_path_factory):
    path = tmp_path_factory.mktemp("child") / "child.py"
    path.write_text(CHILD)
    return path


def start_child(script, chain):
    return subprocess.Popen([sys.executable, str(script), str(chain), "new"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def run_time(script, tmp_path):
    """Seconds of sampling in an uninterrupted child (after 'started')."""
    child = start_child(script, tmp_path / "timing.h5")
    out, err = child.communicate(timeout=300)
    assert child.returncode == 0, err
    return float(out.split("seconds")[1])


def interrupt_and_resume(script, folder, how, delay, reference):
    """Start a run, send ``how`` after ``delay`` s of sampling; check the chain and resume it."""
    folder.mkdir()
    chain = folder / "chain.h5"
    child = start_child(script, chain)
    assert child.stdout.readline().strip() == "started"
    time.sleep(delay)
    child.send_signal(how)
    out, err = child.communicate(timeout=300)
    assert "Traceback" not in err and "Exception ignored" not in err, err
    if how == signal.SIGINT:
        # The run ends after the step under way is stored (exit 130), or it had finished.
        assert child.returncode in (130, 0), err
    else:
        assert child.returncode in (-signal.SIGKILL, 0), err
    if chain.exists():
        stored, log_prob, _ = read_chain(chain)
        k = stored.shape[0]
        np.testing.assert_array_equal(stored, reference.chain[:k])
        np.testing.assert_array_equal(log_prob, reference.log_prob[:k])
    else:  # killed before the file was first written
        k = 0
    if how == signal.SIGINT and child.returncode == 130:
        assert k >= 1 or "seconds" in out
    # Resume with the moves stored in the file (moves=None), to the full length.
    more = quiet(NS["Gaussian"](), NS["INITIAL"], n_steps=NS["N_STEPS"], seed=NS["SEED"],
                 backend_path=chain, resume=True) if k < NS["N_STEPS"] else None
    chain_now, log_prob_now, acceptance = read_chain(chain)
    np.testing.assert_array_equal(chain_now, reference.chain)
    np.testing.assert_array_equal(log_prob_now, reference.log_prob)
    np.testing.assert_allclose(acceptance, reference.acceptance_fraction, rtol=0, atol=1e-12)
    assert more is None or not more.interrupted
    # Nothing left beside the chain: no half-written copy, and no lock unless a
    # SIGKILL hit a finished run before it removed its lock (nothing resumed to
    # remove it); such a lock is stale, and the next writer takes it.
    left = sorted(p.name for p in folder.iterdir())
    if more is None and how == signal.SIGKILL and left == [".chain.h5.lock", "chain.h5"]:
        with writer_lock(folder / ".chain.h5.lock", what="the chain"):
            pass
        left = sorted(p.name for p in folder.iterdir())
    assert left == ["chain.h5"]
    return k


def moments(n, duration, seed):
    """``n`` seeded moments in the run, SIGINT and SIGKILL alternately."""
    delays = np.random.default_rng(seed).uniform(0.0, duration, n)
    return [(signal.SIGINT if i % 2 == 0 else signal.SIGKILL, float(d)) for i, d in enumerate(delays)]


def test_three_interrupts_and_kills_leave_chains_that_resume_bit_for_bit(child_script, tmp_path,
                                                                          reference):
    duration = run_time(child_script, tmp_path)
    stored = [interrupt_and_resume(child_script, tmp_path / f"m{i}", how, delay, reference)
              for i, (how, delay) in enumerate(moments(3, duration, seed=1))]
    assert any(0 < k < NS["N_STEPS"] for k in stored), stored  # some really were cut short


@pytest.mark.slow
def test_twenty_interrupts_and_kills_each_leave_chains_that_resume_bit_for_bit(child_script, tmp_path,
                                                                                reference):
    duration = run_time(child_script, tmp_path)
    for i, (how, delay) in enumerate(moments(40, duration, seed=2)):
        interrupt_and_resume(child_script, tmp_path / f"m{i}", how, delay, reference)


@pytest.fixture
def interactive_sigint():
    """SIGINT as an interactive process has it.

    A test run started in the background (bash without job control, as a CI
    script may be) ignores SIGINT, and sample leaves an ignored SIGINT
    alone, as a background job wants: the deferral would never arm.
    """
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def test_sigint_inside_the_log_posterior_ends_the_run_after_that_step(tmp_path, capsys,
                                                                      interactive_sigint):
    """Ctrl-C is deferred to the end of the step: the step under way is stored, then the run ends."""
    class SelfInterrupting(NS["Gaussian"]):
        calls = 0

        def __call__(self, thetas):
            self.calls += 1
            if self.calls == 21:  # call 1: the initial walkers; calls 20, 21: step 10
                os.kill(os.getpid(), signal.SIGINT)
            return super().__call__(thetas)

    path = tmp_path / "chain.h5"
    result = quiet(SelfInterrupting(), NS["INITIAL"], n_steps=40, seed=3, moves=StretchMove(),
                   backend_path=path)
    assert result.interrupted and result.n_steps == 10
    assert "Traceback" not in capsys.readouterr().err
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored
    whole = quiet(NS["Gaussian"](), NS["INITIAL"], n_steps=40, seed=3, moves=StretchMove())
    more = quiet(NS["Gaussian"](), None, n_steps=40, backend_path=path, resume=True)
    np.testing.assert_array_equal(more.chain, whole.chain)


def test_resumed_chain_keeps_its_moves(tmp_path):
    """Stopped at step 200 and resumed with moves=None: the same chain, so the same tau."""
    straight = quiet(NS["Gaussian"](), NS["INITIAL"], n_steps=300, seed=NS["SEED"], moves=NS["moves"]())
    path = tmp_path / "chain.h5"
    quiet(NS["Gaussian"](), NS["INITIAL"], n_steps=200, seed=NS["SEED"], moves=NS["moves"](),
          backend_path=path)
    resumed = quiet(NS["Gaussian"](), None, n_steps=300, backend_path=path, resume=True)
    np.testing.assert_array_equal(resumed.chain, straight.chain)
    np.testing.assert_array_equal(resumed.tau, straight.tau)
    assert resumed.moves == straight.moves and "LaplaceMove" in resumed.moves
    # Resumed with DE alone (what a resume without the stored moves ran), the
    # chain differs: the stored moves, not the default, made the equality.
    other = tmp_path / "other.h5"
    quiet(NS["Gaussian"](), NS["INITIAL"], n_steps=200, seed=NS["SEED"], moves=NS["moves"](),
          backend_path=other)
    with h5py.File(other, "a") as f:  # as if the moves had not been stored
        f["mcmc"].attrs["moves"] = json.dumps(None)
    with pytest.raises(ValueError, match="moves of .* were not stored"):
        quiet(NS["Gaussian"](), None, n_steps=300, backend_path=other, resume=True)
    default = quiet(NS["Gaussian"](), None, n_steps=300, backend_path=other, resume=True,
                    moves=DEMove())
    assert not np.array_equal(default.chain, straight.chain)


def test_resume_with_other_moves_is_refused(tmp_path):
    path = tmp_path / "chain.h5"
    quiet(NS["Gaussian"](), NS["INITIAL"], n_steps=20, seed=1, moves=NS["moves"](), backend_path=path)
    with pytest.raises(ValueError, match="moves given .* differ from the chain's"):
        quiet(NS["Gaussian"](), None, n_steps=5, backend_path=path, resume=True, moves=DEMove())
    same = quiet(NS["Gaussian"](), None, n_steps=25, backend_path=path, resume=True, moves=NS["moves"]())
    assert same.n_steps == 25


def test_a_second_writer_is_refused(tmp_path):
    path = tmp_path / "chain.h5"
    quiet(NS["Gaussian"](), NS["INITIAL"], n_steps=5, seed=1, backend_path=path)
    before = path.read_bytes()
    with writer_lock(tmp_path / ".chain.h5.lock", what="test"):
        for resume in (True, False):
            with pytest.raises(ChainLockedError, match=rf"the chain {path} is being written by "
                                                       rf"another process \(pid {os.getpid()}\)"):
                quiet(NS["Gaussian"](), NS["INITIAL"], n_steps=5, seed=1, backend_path=path,
                      resume=resume)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["chain.h5"]


def test_a_chain_longer_than_the_first_room_grows_without_loss(tmp_path):
    """The file doubles its room when full (64, 128, 256 steps): every step is kept."""
    path = tmp_path / "chain.h5"
    first = quiet(NS["Gaussian"](), NS["INITIAL"], n_steps=150, seed=2, backend_path=path)
    chain, _, _ = read_chain(path)
    np.testing.assert_array_equal(chain, first.chain)
    more = quiet(NS["Gaussian"](), None, n_steps=300, backend_path=path, resume=True)
    whole = quiet(NS["Gaussian"](), NS["INITIAL"], n_steps=300, seed=2)
    np.testing.assert_array_equal(more.chain, whole.chain)


@pytest.mark.slow  # two CLI runs at once, 8 s; test_a_second_writer_is_refused is the fast tier's
def test_two_sample_runs_into_one_folder_one_refuses_the_other_finishes(tmp_path):
    import dataclasses

    import bayespend as bp
    from reference import reference_drive

    times = np.arange(301) * 0.01
    record = bp.synthetic_record(bp.PAPER_PARAMS, reference_drive(0.4), times,
                                 noise_sd=np.deg2rad(0.2), seed=0)
    bp.write_record(tmp_path / "rec.csv", dataclasses.replace(record, metadata={}))
    command = [sys.executable, "-m", "bayespend", "sample", "rec.csv", "--forcing", "square",
               "--out", "run", "--walkers", "28", "--steps", "4", "--seed", "1", "--quiet"]
    first = subprocess.Popen(command, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
    deadline = time.monotonic() + 120
    while not (tmp_path / "run" / ".lock").exists():  # the first holds the folder
        assert first.poll() is None and time.monotonic() < deadline, first.communicate()
        time.sleep(0.05)
    second = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    out, err = first.communicate(timeout=300)
    assert first.returncode == 0, err
    assert second.returncode == 2 and "Traceback" not in second.stderr
    (line,) = [line for line in second.stderr.splitlines() if "error:" in line]
    assert re.fullmatch(rf"bayespend sample: error: the run folder run is being written by another "
                        rf"process \(pid {first.pid}\); wait for it to finish or stop it", line), line
    run = tmp_path / "run"
    names = sorted(p.name for p in run.iterdir())
    assert {"run.json", "fit.json", "chain.h5", "sample.json", "summary.json"} <= set(names)
    assert not [n for n in names if "lock" in n or "partial" in n]
    chain, _, _ = read_chain(run / "chain.h5")
    assert chain.shape == (4, 28, 13)
    assert json.loads((run / "run.json").read_text())["command"][:3] == ["bayespend", "sample", "rec.csv"]


# --------------------------------------------------------------------- a full disk


def fail_chain_write_at(monkeypatch, step):
    """Make the write of row ``step`` of the chain file on disk raise ENOSPC, as a full disk would."""
    import errno

    write = h5py.Dataset.__setitem__

    def full_disk(self, key, value):
        if self.name == "/mcmc/chain" and self.file.driver != "core" and key == step:
            raise OSError(errno.ENOSPC, "No space left on device")
        write(self, key, value)

    monkeypatch.setattr(h5py.Dataset, "__setitem__", full_disk)


def test_a_full_disk_at_step_k_stops_the_run_keeping_k_steps_and_resume_is_bit_for_bit(
        tmp_path, monkeypatch, reference):
    import errno

    from bayespend.sampling.chain_file import ChainWriteError

    path = tmp_path / "chain.h5"
    fail_chain_write_at(monkeypatch, 37)
    with pytest.raises(ChainWriteError) as caught:
        quiet(NS["Gaussian"](), NS["INITIAL"], n_steps=NS["N_STEPS"], seed=NS["SEED"],
              moves=NS["moves"](), backend_path=path)
    assert caught.value.errno == errno.ENOSPC and caught.value.steps == 37
    assert str(caught.value) == (f"cannot write the chain {path}: No space left on device; its 37 "
                                 "finished steps are kept")
    stored, log_prob, _ = read_chain(path)
    np.testing.assert_array_equal(stored, reference.chain[:37])
    np.testing.assert_array_equal(log_prob, reference.log_prob[:37])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["chain.h5"]  # the lock is gone
    monkeypatch.undo()  # room again
    more = quiet(NS["Gaussian"](), None, n_steps=NS["N_STEPS"], backend_path=path, resume=True)
    np.testing.assert_array_equal(more.chain, reference.chain)
    np.testing.assert_array_equal(more.log_prob, reference.log_prob)


def test_a_real_full_disk_stops_the_run_in_one_line_and_resume_is_bit_for_bit(small_disk,
                                                                              reference):
    # In a child process, as a user runs it: a full disk once printed an h5py
    # traceback per step, went on sampling and crashed (SIGSEGV) at the end.
    # The Gaussian's chain files take 48 KiB (room for 64 steps), 80 KiB (128)
    # and 140 KiB (256); in 256 KiB a filler leaves 100 KiB: room for the
    # first, not for the second written beside it.  Without the filler the
    # last two fit together.
    disk = small_disk("256k")
    chain = disk / "chain.h5"
    (disk / "filler").write_bytes(b"\0" * 156 * 1024)
    script = disk.parent / "child.py"
    script.write_text(POSTERIOR + textwrap.dedent("""
        import sys, warnings
        from bayespend.sampling.chain_file import ChainWriteError
        from bayespend.sampling.sample import sample

        warnings.simplefilter("ignore")
        try:
            sample(Gaussian(), INITIAL, n_steps=N_STEPS, seed=SEED, moves=moves(),
                   backend_path=sys.argv[1], progress=False)
        except ChainWriteError as exc:
            print(exc, file=sys.stderr)
            sys.exit(2)
    """))
    child = subprocess.run([sys.executable, str(script), str(chain)], capture_output=True,
                           text=True, timeout=300)
    assert child.returncode == 2, child.stderr
    assert child.stderr == (f"cannot write the chain {chain}: No space left on device; its 64 "
                            "finished steps are kept\n")
    stored, _, _ = read_chain(chain)
    np.testing.assert_array_equal(stored, reference.chain[:64])
    (disk / "filler").unlink()  # space freed
    more = quiet(NS["Gaussian"](), None, n_steps=NS["N_STEPS"], backend_path=chain, resume=True)
    np.testing.assert_array_equal(more.chain, reference.chain)
    np.testing.assert_array_equal(more.log_prob, reference.log_prob)
    assert sorted(p.name for p in disk.iterdir()) == ["chain.h5"]
