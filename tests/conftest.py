"""Inputs several test files share: the reference drive, its noise level, reference records.

The drives are immutable and the records are made read-only, so the costly
ones are built once per session; a test that needs to change one copies it.
"""

import numpy as np
import pytest

import bayespend as bp

#: The reference study's square drive: q = 2 N m on joint 1, initial phase 0.163 rad.
REFERENCE_Q = 2.0
REFERENCE_PHASE = 0.163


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
    def drive(freq):
        return bp.SquareWave(REFERENCE_Q, freq, REFERENCE_PHASE)
    return drive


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
    from bayespend.extensions import EXTENSION_NAMES, is_torque_term, unregister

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
