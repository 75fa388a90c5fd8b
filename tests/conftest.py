"""Inputs several test files share: the reference drive, its noise level, reference records.

The drives are immutable and the records are made read-only, so the costly
ones are built once per session; a test that needs to change one copies it.
"""

import hashlib
import os
import pickle
import sys
from pathlib import Path

import numpy as np
import pytest

import bayespend as bp
from bayespend.simulation.simulate import set_batch_threads

import reference

# One core per test worker: pytest-xdist runs a worker per core already, and
# a batch kernel's second thread would only contend with the other worker.
if os.environ.get("PYTEST_XDIST_WORKER"):
    set_batch_threads(1)


# The SciPy reference path, remembered across test runs when
# BAYESPEND_REFERENCE_CACHE names a folder (a plain pass stores, a
# rounding-probe pass after it reads; docs/design.md, "Rounding").  The probe
# moves only the fast path, so the probe pass would compute the same
# references again: a sixth of its time.  A result is keyed by the exact bytes of its
# inputs and of the package's and the tests' source, so it is never stale; a
# call that raises, or whose inputs cannot be pickled, is not remembered.
REFERENCE_CACHE_VARIABLE = "BAYESPEND_REFERENCE_CACHE"


def _remember_references(folder):
    module = sys.modules["bayespend.simulation.simulate"]
    compute = module._simulate_scipy
    # The tests' own files too: a term or forcing a test defines is pickled by name.
    package = Path(module.__file__).parents[1]
    files = [*package.rglob("*.py"), *Path(__file__).parent.rglob("*.py")]
    source = hashlib.sha256(b"".join(p.read_bytes() for p in sorted(files)))

    def remembered(*args):
        try:
            key = hashlib.sha256(source.digest() + pickle.dumps(args)).hexdigest()
        except (pickle.PicklingError, AttributeError, TypeError):
            return compute(*args)
        path = folder / f"{key}.pickle"
        if path.exists():
            return pickle.loads(path.read_bytes())
        result = compute(*args)
        partial = path.with_suffix(f".{os.getpid()}.partial")
        partial.write_bytes(pickle.dumps(result))
        os.replace(partial, path)  # whole or absent for the other worker
        return result

    folder.mkdir(parents=True, exist_ok=True)
    module._simulate_scipy = remembered


if os.environ.get(REFERENCE_CACHE_VARIABLE):
    _remember_references(Path(os.environ[REFERENCE_CACHE_VARIABLE]))



def _read_only(record):
    """`record` with its arrays locked, so that one test cannot change another's input."""
    for array in (record.times, record.angles, record.rates):
        if array is not None:
            array.setflags(write=False)
    return record


@pytest.fixture(scope="session")
def reference_mu():
    """The reference parameters ``bp.PAPER_PARAMS``, shape (12,), read-only."""
    mu = np.array(bp.PAPER_PARAMS, dtype=float)
    mu.setflags(write=False)
    return mu


@pytest.fixture(scope="session")
def reference_drive():
    """``reference_drive(freq)``: the reference study's SquareWave at ``freq`` (Hz)."""
    return reference.reference_drive


@pytest.fixture(scope="session")
def drive_04hz(reference_drive):
    """The reference drive at 0.4 Hz, where the rig's response is periodic."""
    return reference_drive(0.4)


@pytest.fixture(scope="session")
def drive_06hz(reference_drive):
    """The reference drive at 0.6 Hz, the frequency of the hidden-effect records."""
    return reference_drive(0.6)


@pytest.fixture(scope="session")
def noise_sd():
    """0.1 deg in rad: the measurement noise of the reference study's stand-in records."""
    return float(np.deg2rad(0.1))


@pytest.fixture(scope="session")
def reference_run_06hz(reference_mu, drive_06hz, noise_sd):
    """300 s of the reference experiment at 0.6 Hz on a 0.01 s grid (30001 samples).

    Returns
    -------
    record : Record
        Simulated angles plus 0.1 deg white noise (seed 3), read-only.
    simulated : ndarray, shape (30001, 3)
        The noise-free simulated angles (rad), read-only.
    """
    times = np.arange(30001) * 0.01
    record = bp.synthetic_record(reference_mu, drive_06hz, times, noise_sd=noise_sd, seed=3)
    simulated = bp.simulate(reference_mu, drive_06hz, times).angles
    simulated.setflags(write=False)
    return _read_only(record), simulated


@pytest.fixture
def no_new_torque_terms():
    """Torque terms a test registers are removed after it: the registry is global."""
    from bayespend.model.extensions import EXTENSION_NAMES, unregister
    from bayespend.model.torque_terms import is_torque_term

    before = set(EXTENSION_NAMES)
    yield
    for name in set(EXTENSION_NAMES) - before:
        if is_torque_term(name):
            unregister(name)


@pytest.fixture
def small_disk(tmp_path):
    """``small_disk(size)``: a tmpfs of ``size`` (``"200k"``) mounted in ``tmp_path``, a real full disk.

    ``small_disk.grow(size)`` remounts it larger (space freed).  Skipped
    without root or mount(8).
    """
    import os
    import shutil
    import subprocess

    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("a real full disk needs root and mount(8), for a small tmpfs")
    mounted = []

    def mount(size):
        where = tmp_path / f"disk{len(mounted)}"
        where.mkdir()
        done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
                              capture_output=True, text=True)
        if done.returncode:
            pytest.skip(f"cannot mount a tmpfs: {done.stderr.strip()}")
        mounted.append(where)
        return where

    def grow(where, size):
        subprocess.run(["mount", "-o", f"remount,size={size}", str(where)], check=True)

    mount.grow = grow
    yield mount
    for where in mounted:
        subprocess.run(["umount", str(where)], check=True)
