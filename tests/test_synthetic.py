"""Synthetic records."""

import json

import numpy as np
import pytest

import bayespend as bp
from reference import reference_drive

TIMES = np.arange(2001) * 0.01
DRIVE = reference_drive(0.4)


def test_noise_is_seeded_and_has_the_requested_sd():
    noise_sd = np.deg2rad([0.1, 0.2, 0.4])
    a = bp.synthetic_record(bp.PAPER_PARAMS, DRIVE, TIMES, noise_sd=noise_sd, seed=5)
    b = bp.synthetic_record(bp.PAPER_PARAMS, DRIVE, TIMES, noise_sd=noise_sd, seed=5)
    c = bp.synthetic_record(bp.PAPER_PARAMS, DRIVE, TIMES, noise_sd=noise_sd, seed=6)
    np.testing.assert_array_equal(a.angles, b.angles)
    assert not np.array_equal(a.angles, c.angles)
    residual = a.angles - bp.simulate(bp.PAPER_PARAMS, DRIVE, TIMES).angles
    # 2001 draws per channel: the sample sd is within 5 % (3.2 standard errors).
    np.testing.assert_allclose(residual.std(axis=0), noise_sd, rtol=0.05)
    assert abs(np.corrcoef(residual[:-1, 0], residual[1:, 0])[0, 1]) < 0.1  # white


def test_metadata_describe_how_the_record_was_made(tmp_path):
    record = bp.synthetic_record(bp.PAPER_PARAMS, DRIVE, TIMES, noise_sd=0.001, seed=2,
                                 extensions={"sensor_offset": [0.0, 0.01, 0.0]})
    bp.write_record(tmp_path / "s.csv", record)
    meta = bp.read_record(tmp_path / "s.csv").metadata
    assert bp.params_from_dict(json.loads(meta["mu"]), 3).tolist() == bp.PAPER_PARAMS.tolist()
    assert bp.forcing_from_dict(json.loads(meta["forcing"])).to_dict() == DRIVE.to_dict()
    assert json.loads(meta["extensions"]) == {"sensor_offset": [0.0, 0.01, 0.0]}
    assert meta["seed"] == "2"


def test_sensor_offset_and_tabulated_torque_reach_the_record():
    table = bp.TabulatedTorque(TIMES, DRIVE.joint_torques(TIMES + 0.005, 3))
    record = bp.synthetic_record(bp.PAPER_PARAMS, table, TIMES,
                                 extensions={"sensor_offset": [0.0, 0.01, 0.0]},
                                 include_rates=True)
    np.testing.assert_array_equal(record.torques, table.torques)
    clean = bp.simulate(bp.PAPER_PARAMS, table, TIMES)
    np.testing.assert_allclose(record.angles - clean.angles, [[0.0, 0.01, 0.0]] * TIMES.size,
                               atol=1e-15)
    np.testing.assert_array_equal(record.rates, clean.rates)


def test_failed_simulation_is_an_error():
    bad = np.array(bp.PAPER_PARAMS)
    bad[3] = 0.25
    with pytest.raises(RuntimeError, match="positive definite"):
        bp.synthetic_record(bad, DRIVE, TIMES)
