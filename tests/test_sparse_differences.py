"""Finite differences that perturb windows' start states together (laplace.difference_groups).

A window's estimated start state moves that window's samples only, so the
states of different windows can be stepped in one simulation.  The
Jacobians must be the ones a difference per parameter gives, bit for bit
(the kernel's lanes are independent), with fewer simulations.
"""

import numpy as np
import pytest

import bayespend as bp
from bayespend.inference import fit as fit_module
from bayespend.inference.experiment import Experiment
from bayespend.inference.laplace import difference_groups, sensitivities, structural_index
from bayespend.inference.likelihood import LogPosterior

TIMES = np.arange(1001) * 0.01
RELEASE = np.array([1.2, -1.5, 2.0, 0.0, 0.0, 0.0])
DRIVE = bp.SineWave(1.0, 0.6, 0.0)


@pytest.fixture(scope="module")
def windowed():
    """A chaotic free swing (first state estimated too) and a driven record, both in windows."""
    swing = bp.synthetic_record(bp.PAPER_PARAMS, None, TIMES, y0=RELEASE, noise_sd=0.002, seed=6)
    driven = bp.synthetic_record(bp.PAPER_PARAMS, DRIVE, TIMES, noise_sd=0.002, seed=7)
    return LogPosterior([
        Experiment(swing, bp.NoForcing(), initial_state="estimate", window=2.0,
                   window_states="estimate", name="swing"),
        Experiment(driven, DRIVE, window=2.5, window_states="estimate", name="driven")],
        free_extensions=["coulomb_friction[2]"])


def test_each_window_state_moves_its_own_window_and_the_rest_move_everything(windowed):
    lp = windowed
    spans = dict(zip(lp.names, lp.sample_spans()))
    assert spans["c1"] is None and spans["coulomb_friction[2]"] is None and spans["sigma"] is None
    assert spans["swing:psi1@0"] == (0, 0, 200)
    assert spans["swing:omega3@8"] == (0, 800, 1001)
    assert spans["driven:psi2@2.5"] == (1, 250, 500)
    assert "driven:psi1@0" not in spans  # its first window starts as the record says
    groups, _ = difference_groups(lp, structural_index(lp))
    # 12 mu and the friction alone; the 6 components of the 5 + 3 windowed states together.
    assert sorted(len(g) for g in groups) == [1] * 13 + [8] * 6


def test_grouped_sensitivities_are_those_of_one_parameter_at_a_time(windowed):
    lp = windowed
    theta = lp.to_theta({**bp.params_to_dict(bp.PAPER_PARAMS), "coulomb_friction[2]": 1e-3})
    index, jacobians = sensitivities(lp, theta, step=1e-5)
    points = np.repeat(theta[None, :], 2 * index.size, axis=0)
    for k, i in enumerate(index):
        points[2 * k, i] += 1e-5
        points[2 * k + 1, i] -= 1e-5
    predictions, ok = lp.predict(points)
    assert ok.all()
    for J, p in zip(jacobians, predictions):
        np.testing.assert_array_equal(J, np.moveaxis((p[0::2] - p[1::2]) / 2e-5, 0, -1))


def test_a_fit_of_windowed_states_takes_the_same_path_with_fewer_simulations(monkeypatch):
    record = bp.synthetic_record(bp.PAPER_PARAMS, None, TIMES, y0=RELEASE, noise_sd=0.002, seed=6)
    lp = LogPosterior(Experiment(record, bp.NoForcing(), initial_state="estimate", window=2.0,
                                 window_states="estimate"), fixed={"B1": bp.PAPER_PARAMS[0]})
    start = bp.params_to_dict(bp.PAPER_PARAMS * 1.02)
    grouped = fit_module.fit(lp, start, final_nelder_mead=False, continuation=False)
    # One simulation per parameter, as before the groups.
    monkeypatch.setattr(fit_module, "difference_groups", lambda lp, index: (
        [np.array([k]) for k in range(index.size)], [None] * index.size))
    single = fit_module.fit(lp, start, final_nelder_mead=False, continuation=False)
    np.testing.assert_array_equal(grouped.theta, single.theta)
    assert grouped.F == single.F
    # 41 columns in 17 simulations: measured 217 against 385, the Laplace step included.
    assert grouped.n_evaluations < 0.7 * single.n_evaluations


def test_a_problem_too_large_for_dense_steps_reaches_the_same_optimum_on_the_sparse_jacobian(
        monkeypatch):
    record = bp.synthetic_record(bp.PAPER_PARAMS, DRIVE, TIMES, noise_sd=0.002, seed=8)
    lp = LogPosterior(Experiment(record, DRIVE, window=1.0, window_states="estimate"))
    start = bp.params_to_dict(bp.PAPER_PARAMS * 1.01)
    dense = fit_module.fit(lp, start, final_nelder_mead=False, continuation=False)
    monkeypatch.setattr(fit_module, "DENSE_LM_LIMIT", 0)
    sparse = fit_module.fit(lp, start, final_nelder_mead=False, continuation=False)
    assert dense.converged and sparse.converged
    # Both solvers stop at their default tolerances (1e-8 relative): F agrees far
    # closer than its own sampling error (sqrt(2 / N) = 2 %).
    assert abs(sparse.F / dense.F - 1) < 1e-6
    sd = np.sqrt(np.diag(dense.covariance))
    assert np.max(np.abs(sparse.theta - dense.theta) / sd) < 0.01
