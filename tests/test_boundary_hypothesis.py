"""Fuzz of the library's boundary: ``simulate``, ``LogPosterior`` and ``fit`` (issue 26).

Random mu (physical, unphysical, zero, tiny, huge, not finite), forcings
(square, sine, none; amplitudes, frequencies and phases of every sign and
size) and time grids.  Whatever comes in, each call either refuses it with
a ``ValueError`` (``RecordError`` is one) or returns a result that is what
it says: a simulation that reports success has finite angles, a log
posterior is a number or -inf (never NaN), a fit that reports convergence
has a finite F.  A hang fails the example's deadline.  ``read_record`` has
its own fuzz (tests/test_read_record_hypothesis.py).

The budgets: a simulation here is a few milliseconds and a fit of 1 s of
record with 400 evaluations a fraction of a second, so 300 + 120 + 25
examples stay within about half a minute; the deadlines (5 and 20 s per
example) are far beyond a normal example and far short of a hang.
"""

import math
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import bayespend as bp
from reference import reference_drive
from bayespend.inference.experiment import Experiment
from bayespend.inference.likelihood import LogPosterior

#: Values a parameter can take here: near the reference, every sign and
#: size, and the values no parameter has.
ODD = st.sampled_from([0.0, -0.0, 1e-300, -1e-300, 1e300, -1e300, math.inf, -math.inf, math.nan])


def entry(reference):
    close = st.floats(-3.0, 3.0).map(lambda x: reference * math.exp(x))
    return st.one_of(close, close.map(lambda x: -x), ODD)


def near(reference, spread):
    return st.floats(-spread, spread).map(lambda x: reference * math.exp(x))


#: A rig near the reference (each entry within a factor 1.5: its mass matrix
#: stays definite), the same with one entry anything, or every entry anything.
PHYSICAL = st.tuples(*[near(float(v), 0.4) for v in bp.PAPER_PARAMS]).map(np.array)


@st.composite
def one_bad(draw):
    mu = draw(PHYSICAL)
    mu[draw(st.integers(0, mu.size - 1))] = draw(st.one_of(ODD, st.floats(-1e3, 1e3)))
    return mu


MU = st.one_of(PHYSICAL, one_bad(), st.tuples(*[entry(float(v)) for v in bp.PAPER_PARAMS])
               .map(np.array))
FINITE_OR_ODD = st.one_of(st.floats(-1e3, 1e3), ODD)


@st.composite
def forcings(draw):
    kind = draw(st.sampled_from(["none", "square", "sine"]))
    if kind == "none":
        return bp.NoForcing()
    plain = st.floats(-10.0, 10.0)
    q, phase = draw(st.one_of(plain, plain, FINITE_OR_ODD)), draw(st.one_of(plain, FINITE_OR_ODD))
    freq = draw(st.one_of(st.floats(1e-3, 50.0), st.floats(1e-3, 50.0), ODD))
    wave = bp.SquareWave if kind == "square" else bp.SineWave
    try:
        return wave(q, freq, phase)
    except ValueError:  # a refused drive: refused where it is made, as it should be
        return bp.NoForcing()


@st.composite
def time_grids(draw):
    n = draw(st.integers(1, 120))
    dt = draw(st.one_of(st.floats(1e-3, 0.1), st.floats(1e-3, 0.1), ODD))
    with np.errstate(all="ignore"):
        times = np.arange(n) * dt
    if n > 2 and draw(st.integers(0, 3)) == 0:
        times[draw(st.integers(1, n - 1))] = draw(FINITE_OR_ODD)  # out of order or not finite
    return times


@pytest.fixture(scope="module", autouse=True)
def compiled():
    """Every kernel these tests reach, compiled or loaded before the first example.

    On a fresh installation the first call of each kind compiles (tens of
    seconds) and would fail its example's deadline: the deadlines are for
    hangs, not for numba.
    """
    times = np.arange(5) * 0.01
    record = bp.synthetic_record(bp.PAPER_PARAMS, bp.SquareWave(2.0, 0.4, 0.0), times,
                                 noise_sd=0.01, seed=0)
    for forcing in (bp.NoForcing(), bp.SquareWave(2.0, 0.4, 0.0), bp.SineWave(2.0, 0.4, 0.0)):
        bp.simulate(bp.PAPER_PARAMS, forcing, times)
        bp.simulate(bp.PAPER_PARAMS, forcing, times, y0=np.zeros(6))
        lp = LogPosterior(Experiment(record, forcing))
        lp(np.tile(lp.to_theta(), (2, 1)))


def refused_or(call):
    """``call()``'s result, or None where it refused with a ValueError."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # warnings are told to users; outcomes are checked here
        with np.errstate(all="ignore"):
            try:
                return call()
            except ValueError:  # RecordError is one
                return None


@settings(max_examples=300, deadline=5000, suppress_health_check=[HealthCheck.too_slow])
@given(mu=MU, forcing=st.one_of(forcings(), st.none()), times=time_grids(),
       y0=st.one_of(st.none(), st.tuples(*[st.floats(-3.0, 3.0)] * 6).map(np.array),
                    st.tuples(*[FINITE_OR_ODD] * 6).map(np.array)))
def test_simulate_refuses_or_reports_what_it_did(mu, forcing, times, y0):
    result = refused_or(lambda: bp.simulate(mu, forcing, times, y0=y0))
    if result is None:
        return
    assert result.angles.shape == (times.size, 3)
    if result.success:
        assert np.all(np.isfinite(result.angles)) and np.all(np.isfinite(result.rates))
    else:
        assert result.status != 0 and result.message


@pytest.fixture(scope="module")
def short_record():
    times = np.arange(101) * 0.01
    return bp.synthetic_record(bp.PAPER_PARAMS, reference_drive(0.4), times,
                               noise_sd=np.deg2rad(0.2), seed=1)


@settings(max_examples=120, deadline=5000,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(forcing=forcings(), mus=st.lists(MU, min_size=1, max_size=4),
       log_sigmas=st.lists(st.one_of(st.floats(-12.0, 2.0), ODD), min_size=4, max_size=4))
def test_the_log_posterior_is_a_number_or_minus_infinity(short_record, forcing, mus, log_sigmas):
    lp = refused_or(lambda: LogPosterior(Experiment(short_record, forcing)))
    if lp is None:
        return
    # Points in the sampling space: log of mu where the prior is log-uniform (NaN for a
    # negative entry), then log sigma.
    with np.errstate(all="ignore"):
        thetas = np.array([np.r_[np.where(lp.log_scale[:12], np.log(mu), mu), s]
                           for mu, s in zip(mus, log_sigmas)])
    values = refused_or(lambda: lp(thetas))
    if values is None:
        return
    assert values.shape == (thetas.shape[0],)
    assert not np.any(np.isnan(values)) and not np.any(values == np.inf)


@settings(max_examples=25, deadline=20000,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(start=st.one_of(PHYSICAL, one_bad()),
       forcing=st.one_of(st.just(reference_drive(0.4)), forcings()))
def test_a_fit_refuses_or_says_how_it_ended(short_record, start, forcing):
    # The record's own drive in about half the cases, so that some fits
    # converge (about 10 in 25 here) and their F is checked too.
    lp = refused_or(lambda: LogPosterior(Experiment(short_record, forcing)))
    if lp is None:
        return
    result = refused_or(lambda: bp.fit(lp, dict(zip(bp.PARAM_NAMES, start)), max_evaluations=400,
                                       continuation=False))
    if result is None:
        return
    assert isinstance(result.converged, bool) and result.message
    if result.converged:
        assert np.isfinite(result.F) and np.all(np.isfinite(result.mu))
