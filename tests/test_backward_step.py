"""The backward step refits each drop from several starts (issue 23 item 3).

One start, the extended optimum with the term zeroed, can land in a worse
optimum or fail; the path's own earlier model whose terms are all kept is a
start near the dropped model's optimum.
"""

import dataclasses

import numpy as np
import pytest

import bayespend as bp
from reference import reference_drive
from bayespend.analysis.path_search import PathSearch
from bayespend.analysis.refit import analyse_records
from bayespend.inference.experiment import Experiment
from bayespend.inference.fit import fit
from bayespend.inference.likelihood import LogPosterior

KEPT, SPURIOUS = "sensor_offset[2]", "quadratic_drag[2]"


@pytest.fixture(scope="module")
def path():
    """A path baseline -> one planted term -> that term and one not planted (10 s at 0.6 Hz)."""
    drive = reference_drive(0.6)
    record = bp.synthetic_record(bp.PAPER_PARAMS, drive, np.arange(1001) * 0.01,
                                 noise_sd=np.radians(0.1), seed=3,
                                 extensions={"sensor_offset": [0.0, 0.02, 0.0]})
    lp = LogPosterior([Experiment(record, drive)], start=bp.PAPER_PARAMS)
    base = fit(lp, final_nelder_mead=False)
    search = PathSearch.start(lp, analyse_records(lp, base.theta)[0])
    steps, values = [search.state(lp, base, [], analyse_records(lp, base.theta)[0], step=0,
                                  cause=None)], base.values
    for k, chosen in enumerate([[KEPT], [KEPT, SPURIOUS]], 1):
        model = lp.derive(free_extensions=chosen)
        result = fit(model, values, final_nelder_mead=False, continuation=False)
        steps.append(search.state(model, result, chosen, analyses_of(model, result), step=k,
                                  cause=None))
        values = result.values
    return search, steps


def analyses_of(model, result):
    return analyse_records(model, result.theta)[0]


def misled(step):
    """``step`` with its optimum's mu moved where a refit from it without continuation fails."""
    values = dict(step.fit.values)
    values.update(B3=values["B3"] * 0.15, M3=values["M3"] * 8, c3=values["c3"] * 8)
    return dataclasses.replace(step, fit=dataclasses.replace(step.fit, values=values))


def test_the_drop_is_refitted_from_the_paths_earlier_model_too(path):
    search, (base, one, both) = path
    removed = []
    final = search.backward(misled(both), removed, [base, one, both])
    assert final.chosen == [KEPT]
    drop, = removed
    assert drop["parameter"] == SPURIOUS and drop["n_starts"] == 2
    # The best of the starts is the earlier model's own optimum.
    assert final.log_likelihood == pytest.approx(one.log_likelihood, abs=1e-6)


def test_from_the_zeroed_optimum_alone_the_misled_drop_is_lost(path):
    # The rule before: one start.  From the misled optimum its refit fails and
    # the spurious term stays, so the test above is one the old rule fails.
    search, (base, one, both) = path
    removed = []
    final = search.backward(misled(both), removed)
    assert final.chosen == [KEPT, SPURIOUS] and removed == []


def test_an_honest_optimum_drops_the_same_term_from_either_start(path):
    search, (base, one, both) = path
    removed = []
    final = search.backward(both, removed, [base, one, both])
    assert final.chosen == [KEPT]
    assert removed[0]["n_ended"] == 2 and removed[0]["start_spread"] < 1e-3
