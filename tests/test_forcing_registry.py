"""A user's forcing: registered by type_name, run right on the fast path, named right in records.

Before: a PeriodicDrive written as its docstring said ran as zero torque on
the fast path (0.0 deg against 27.9 deg on SciPy), one that defined only
joint_torques(times, n_links) raised a TypeError, a sampled drive ignored
forcing_phase, and a plain Forcing subclass wrote "none" into its records.
"""

import numpy as np
import pytest

import bayespend as bp
from bayespend.model.forcing import FORCING_TYPES, forcing_from_dict, forcing_from_record

TIMES = np.arange(1001) * 0.01


def _triangle(freq, phase, t):
    x = (freq * np.asarray(t, dtype=float) + phase / (2 * np.pi)) % 1.0
    return 4.0 * np.abs(x - 0.5) - 1.0


@pytest.fixture
def registry_kept():
    """The forcings a test registers are removed after it: the registry is global."""
    before = dict(FORCING_TYPES)
    yield
    FORCING_TYPES.clear()
    FORCING_TYPES.update(before)


@pytest.fixture
def drives(registry_kept):
    class TriangleByDrive(bp.PeriodicDrive):
        type_name = "test_triangle"

        def _drive(self, t, phase_shift):
            return self.q * _triangle(self.freq, self.phase + phase_shift, t)

    class TriangleByTorques(bp.PeriodicDrive):
        # CONTRIBUTING's form: joint_torques(times, n_links), no phase_shift.
        def joint_torques(self, times, n_links):
            out = np.zeros(np.shape(times) + (n_links,))
            out[..., self.joint - 1] = self.q * _triangle(self.freq, self.phase, times)
            return out

    return TriangleByDrive(2.0, 0.6, 0.2), TriangleByTorques(2.0, 0.6, 0.2)


def max_deg(a, b):
    return float(np.rad2deg(np.abs(a - b).max()))


@pytest.mark.parametrize("which", ["_drive", "joint_torques"])
def test_a_user_periodic_drive_runs_on_the_fast_path_as_on_scipy(drives, which):
    drive = drives[0] if which == "_drive" else drives[1]
    fast = bp.simulate(bp.PAPER_PARAMS, drive, TIMES)
    scipy = bp.simulate(bp.PAPER_PARAMS, drive, TIMES, backend="scipy")
    batch = bp.simulate_batch(np.tile(bp.PAPER_PARAMS, (3, 1)), drive, TIMES)
    assert np.rad2deg(np.abs(fast.angles).max()) > 10.0  # it drives (27.9 deg), not zero torque
    # Sampled at a quarter step and interpolated: 0.001 deg from DOP853 (measured).
    assert max_deg(fast.angles, scipy.angles) < 0.005
    assert max_deg(batch.angles[1], fast.angles) < 1e-6


def test_forcing_phase_and_delay_act_on_a_sampled_drive_as_on_scipy(drives):
    drive = drives[0]
    plain = bp.simulate(bp.PAPER_PARAMS, drive, TIMES)
    for ext in ({"forcing_phase": 0.3}, {"forcing_delay": 0.05}):
        fast = bp.simulate(bp.PAPER_PARAMS, drive, TIMES, extensions=ext)
        scipy = bp.simulate(bp.PAPER_PARAMS, drive, TIMES, extensions=ext, backend="scipy")
        assert max_deg(fast.angles, plain.angles) > 1.0  # 9.3 and 5.8 deg
        assert max_deg(fast.angles, scipy.angles) < 0.005


def test_what_a_sampled_drive_cannot_carry_is_refused(drives):
    by_drive, by_torques = drives
    with pytest.raises(ValueError, match="forcing_lag acts on the square and sine drives"):
        bp.simulate(bp.PAPER_PARAMS, by_drive, TIMES, extensions={"forcing_lag": 0.01})
    with pytest.raises(ValueError, match="joint_torques takes no phase_shift"):
        bp.simulate(bp.PAPER_PARAMS, by_torques, TIMES, extensions={"forcing_phase": 0.1})
    with pytest.raises(TypeError, match="must define _drive"):
        type("Empty", (bp.PeriodicDrive,), {})


class _Broken(bp.Forcing):
    """A forcing whose joint_torques returns ``self.kind`` of wrong answer."""

    def __init__(self, kind):
        self.kind = kind

    def joint_torques(self, t, n_links):
        t = np.asarray(t, dtype=float)
        if self.kind == "shape":
            return np.zeros(t.shape + (n_links + 1,))
        if self.kind == "scalar":
            return 0.5
        out = np.zeros(t.shape + (n_links,))
        out[..., 1] = np.where(t >= 0.0, np.nan, 0.0)
        return out


@pytest.mark.parametrize("kind, said", [
    # Before, on SciPy: "operands could not be broadcast", "'float' object is not
    # subscriptable", "array must not contain infs or NaNs".
    ("shape", r"got shape \((\d+, )?4,?\)$"),
    ("scalar", r"got shape \(\)$"),
    ("nan", r"got nan in joint 2 at t = 0 s$"),
])
@pytest.mark.parametrize("backend", ["fast", "scipy"])
def test_a_forcing_with_bad_torques_is_refused_alike_on_every_path(kind, said, backend):
    with pytest.raises(ValueError, match=r"^_Broken\.joint_torques\(t, 3\) must return finite torques "
                                         r"of shape \((\d+, )?3,?\) \(that of t, then one per joint\), "
                                         + said):
        bp.simulate(bp.PAPER_PARAMS, _Broken(kind), TIMES[:101], backend=backend)


def test_a_registered_forcing_round_trips_through_a_record(drives, tmp_path):
    drive = drives[0]
    assert drive.to_dict() == {"type": "test_triangle", "q": 2.0, "freq": 0.6, "phase": 0.2,
                               "joint": 1}
    assert type(forcing_from_dict(drive.to_dict())) is type(drive)
    record = bp.synthetic_record(bp.PAPER_PARAMS, drive, TIMES[:201], noise_sd=0.001, seed=1)
    path = tmp_path / "run.csv"
    bp.write_record(path, record)
    back = forcing_from_record(bp.read_record(path))
    assert type(back) is type(drive) and back.to_dict() == drive.to_dict()


def test_an_unregistered_forcing_names_nothing_rather_than_another_forcing(drives, tmp_path):
    unregistered = drives[1]
    with pytest.raises(TypeError, match="not a registered forcing"):
        unregistered.to_dict()
    assert repr(unregistered) == "TriangleByTorques()"
    record = bp.synthetic_record(bp.PAPER_PARAMS, unregistered, TIMES[:201], seed=1)
    assert "forcing" not in record.metadata
    path = tmp_path / "run.csv"
    bp.write_record(path, record)
    assert forcing_from_record(bp.read_record(path)) is None  # unsaid, not "none"

    class Shifted(bp.SquareWave):  # inherits "square" but is not SquareWave
        pass
    with pytest.raises(TypeError, match="not a registered forcing"):
        Shifted(2.0, 0.6).to_dict()


def test_type_names_are_checked_when_the_class_is_made(registry_kept):
    with pytest.raises(ValueError, match="is taken by bayespend.model.forcing.SquareWave"):
        type("MySquare", (bp.PeriodicDrive,), {"type_name": "square",
                                               "_drive": lambda self, t, s: 0.0 * t})
    with pytest.raises(ValueError, match="lower-case letters"):
        type("Bad", (bp.PeriodicDrive,), {"type_name": "Bad Name",
                                          "_drive": lambda self, t, s: 0.0 * t})
