"""Every effect of the registry three ways: ``simulate_batch`` equals ``simulate``, and both match SciPy.

The cases come from the registry itself, not from a hand-written list, so
an effect added to it (built in, or out of tree as a torque term) is held
to the same three paths without a new test.  Before, the lane kernel read
an unknown term code as a torque-basis term: a new built-in effect gave a
right ``simulate`` and a ``simulate_batch`` 56 deg off with status OK.
"""

import numpy as np
import pytest

import bayespend as bp
from reference import reference_drive
from bayespend.model._compiled import joint_rel
from bayespend.simulation._terms import (
    LANE_CODES,
    TERM_TABLE,
    BuiltinTerm,
    builtin_term,
    check_table,
    switching_rate,
)
from bayespend.model.extensions import EXTENSION_NAMES, get_effect
from bayespend.model.torque_terms import BasisFactor, register_torque_term

from rounding import lane_bounds

TIMES = np.arange(301) * 0.01
DRIVE = reference_drive(0.6)
Y0 = np.array([0.1, -0.1, 0.2, 0.0, 0.0, 0.0])
#: Coefficients of each case, in secant steps (the score test's unit of the
#: effect): large enough to move the angles 0.2-15 deg in 3 s, far above
#: the fast path's 0.002 deg from SciPy.
SCALE = 25.0
#: Out-of-tree torque terms: one smooth (the lanes take it), one with a sign (it switches).
OUT_OF_TREE = {"sin1_psi2_psi1": BasisFactor("sin", 2, 1, 1), "sign_rate_psi2": BasisFactor("sign", 2, 0)}


def coefficients(name, n_links=3):
    effect = get_effect(name)
    value = SCALE * effect.secant_step
    second = value / 2 if effect.non_negative else -value / 2
    return [value, second, value / 3] if effect.per_placement else value


def max_deg(a, b):
    return float(np.rad2deg(np.abs(a - b).max()))


@pytest.fixture(scope="module")
def out_of_tree():
    known = set(EXTENSION_NAMES)
    names = {key: register_torque_term(factor).name for key, factor in OUT_OF_TREE.items()}
    yield names
    for name in names.values():
        if name not in known:
            bp.model.extensions.unregister(name)


def check_three_ways(name):
    ext = {name: coefficients(name)}
    mu = np.array(bp.PAPER_PARAMS)
    alone = bp.simulate(mu, DRIVE, TIMES, y0=Y0, extensions=ext)
    plain = bp.simulate(mu, DRIVE, TIMES, y0=Y0)
    scipy = bp.simulate(mu, DRIVE, TIMES, y0=Y0, extensions=ext, backend="scipy")
    # Three lanes: the effect, none, the effect (the batch's union of terms).
    batch = bp.simulate_batch(np.tile(mu, (3, 1)), DRIVE, TIMES, y0=Y0, extensions=[ext, {}, ext])
    assert alone.status == 0 and batch.status.tolist() == [0, 0, 0]
    moved = max_deg(alone.measured_angles, plain.measured_angles)
    # The fast path's error is a small part of the effect: 0.002 deg at most
    # over these 3 s (measured), the effects 0.2 deg or more.
    assert max_deg(alone.measured_angles, scipy.measured_angles) < min(0.01, 0.1 * moved), moved
    bound = np.rad2deg(lane_bounds(mu, alone)[0])
    assert max_deg(batch.measured_angles[0], alone.measured_angles) <= bound
    assert max_deg(batch.measured_angles[2], alone.measured_angles) <= bound
    np.testing.assert_allclose(batch.measured_angles[1], plain.measured_angles, rtol=0,
                               atol=lane_bounds(mu, plain)[0])


@pytest.mark.parametrize("name", EXTENSION_NAMES)
def test_every_built_in_effect_runs_alike_on_every_path(name):
    check_three_ways(name)


@pytest.mark.parametrize("key", OUT_OF_TREE)
def test_an_out_of_tree_torque_term_runs_alike_on_every_path(key, out_of_tree):
    check_three_ways(out_of_tree[key])


def test_every_built_in_code_is_dispatched_to_its_own_term(out_of_tree):
    # builtin_term and switching_rate are written from TERM_TABLE: code k is
    # row k's term and row k's switching rule; a code past the table is NaN
    # (a failed simulation), not another term's value.
    rng = np.random.default_rng(0)
    # Each term with the settings of an effect that uses it (the torque-basis
    # term with an out-of-tree factor's: a sign factor, which switches).
    settings = {}
    for name in EXTENSION_NAMES:
        effect = get_effect(name)
        if effect.kernel_term is not None:
            settings.setdefault(effect.kernel_term, np.array(effect.settings or [0.0], dtype=float))
    scalars = [row.scalar for row in TERM_TABLE]
    assert set(settings) >= set(scalars), "a built-in term no effect uses"
    for code, row in enumerate(TERM_TABLE):
        par = settings[row.scalar]
        for _ in range(5):
            y = rng.normal(0.0, 1.0, 7)
            j, coef, t, drive = int(rng.integers(3)), float(rng.uniform(0.1, 1.0)), 1.3, 0.7
            got = builtin_term(code, t, y, 3, j, coef, par, drive)
            assert got == row.scalar(t, y, 3, j, coef, par, drive), (code, row.scalar.__name__)
            rate = switching_rate(code, y, 3, j, par)
            if row.switches_with == "joint_rate":
                assert rate == joint_rel(y, 3, j)[1]
            elif row.switches_with is None:
                assert np.isnan(rate)
    assert np.isnan(builtin_term(len(TERM_TABLE), 1.3, y, 3, 0, 0.5, np.zeros(1), 0.7))
    assert np.isnan(switching_rate(len(TERM_TABLE), y, 3, 0, np.zeros(1)))
    assert LANE_CODES == {k for k, row in enumerate(TERM_TABLE) if row.lane is not None}


def test_a_table_row_the_dispatch_could_not_take_is_refused():
    first = TERM_TABLE[0]
    with pytest.raises(ValueError, match="switches_with must be one of"):
        check_table(TERM_TABLE + (BuiltinTerm(lambda *args: 0.0, None, "sign_of_the_weather"),))
    with pytest.raises(ValueError, match="has two rows"):
        check_table(TERM_TABLE + (first,))
    assert check_table(TERM_TABLE) is TERM_TABLE
