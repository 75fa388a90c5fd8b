"""The rounding probe: CI's second pass of the fast tier moves mu by an ulp (issue 28).

A test that passes plain and fails under the probe depends on the last bits
of a floating-point sum, which differ from one processor to the next.
"""

import io
import os
import subprocess
import sys

import numpy as np
import pytest

import bayespend as bp
from reference import reference_drive
from bayespend.simulation.simulate import ROUNDING_PROBE_VARIABLE, probed

from rounding import lane_bounds


def test_the_probe_moves_every_finite_nonzero_value_by_its_ulps_the_same_way_each_time():
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.normal(0.0, 1.0, 10_000), np.exp(rng.uniform(-700, 700, 10_000)),
                        [0.0, -0.0, np.inf, -np.inf, np.nan, 5e-324]])
    for ulps in (1, 3):
        moved = probed(x, ulps)
        steps = np.abs(moved.view(np.int64) - x.view(np.int64))
        finite = np.isfinite(x) & (x != 0.0)
        np.testing.assert_array_equal(steps[finite], ulps)
        np.testing.assert_array_equal(moved[~finite & ~np.isnan(x)], x[~finite & ~np.isnan(x)])
        assert np.isnan(moved[np.isnan(x)]).all()
        np.testing.assert_array_equal(probed(x, ulps), moved)  # deterministic
        up = moved[finite] > x[finite]
        assert 0.45 < up.mean() < 0.55  # both ways, about evenly
    assert probed(x, 0) is x


def _simulate_in_child(setting):
    code = ("import numpy as np, bayespend as bp; "
            "r = bp.simulate(bp.PAPER_PARAMS, bp.SquareWave(2.0, 0.6, 0.163), np.arange(1001) * 0.01); "
            "import sys; np.save(sys.stdout.buffer, r.angles)")
    env = {**os.environ, ROUNDING_PROBE_VARIABLE: setting}
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True)


def _angles_in_child(setting):
    child = _simulate_in_child(setting)
    assert child.returncode == 0, child.stderr.decode()
    return np.load(io.BytesIO(child.stdout))


def test_a_probed_simulation_differs_from_the_plain_one_by_rounding_alone():
    # Both in children, whose setting is theirs whatever this process runs with.
    plain = bp.simulate(bp.PAPER_PARAMS, reference_drive(0.6), np.arange(1001) * 0.01)
    difference = np.abs(_angles_in_child("1") - _angles_in_child("0")).max()
    # It moves the results (or it would probe nothing) by no more than
    # rounding could (an ulp of mu is a relative 1.1e-16, as an ulp of sin is).
    assert 0.0 < difference <= lane_bounds(bp.PAPER_PARAMS, plain)[0]


@pytest.mark.parametrize("setting", ["one", "-1", "5000"])
def test_a_probe_setting_that_is_no_count_of_ulps_is_refused(setting):
    child = _simulate_in_child(setting)
    assert child.returncode != 0
    assert ROUNDING_PROBE_VARIABLE in child.stderr.decode()
