"""The model: parameter vector, physical parameters, realisability."""

import numpy as np
import pytest

import bayespend as bp
from bayespend.model.parameters import (
    damping_matrix,
    generalized_forces,
    joint_to_generalized,
    mass_matrix,
    n_params,
    unpack_params,
)


def random_rig(rng, n):
    """Physical parameters of a plausible random n-link rig."""
    masses = rng.uniform(0.2, 2.0, n)
    lengths = rng.uniform(0.1, 0.4, n)
    com = lengths * rng.uniform(0.2, 0.8, n)
    inertias = masses * lengths**2 * rng.uniform(0.02, 0.1, n)
    return masses, com, lengths, inertias


def test_names_and_reference_values():
    assert bp.PARAM_NAMES == ("B1", "B2", "B3", "N12", "N13", "N23",
                              "M1", "M2", "M3", "c1", "c2", "c3")
    assert bp.param_names(1) == ["B1", "M1", "c1"]
    assert bp.param_names(2) == ["B1", "B2", "N12", "M1", "M2", "c1", "c2"]
    assert [n_params(n) for n in (1, 2, 3, 4)] == [3, 7, 12, 18]
    mu = bp.params_to_dict(bp.PAPER_PARAMS)
    assert mu["N13"] == 0.0776 and mu["M2"] == 5.6508 and mu["c3"] == 0.0028
    with pytest.raises(ValueError):
        bp.PAPER_PARAMS[0] = 1.0  # the reference values are read-only


@pytest.mark.parametrize("size, n", [(3, 1), (7, 2), (12, 3), (18, 4)])
def test_number_of_links_from_length(size, n):
    assert bp.n_links_from_params(np.ones(size)) == n


def test_bad_lengths_and_dicts_are_rejected():
    with pytest.raises(ValueError, match="11 entries"):
        bp.n_links_from_params(np.ones(11))
    with pytest.raises(ValueError, match="unknown parameter name.*B4"):
        bp.params_from_dict({"B4": 1.0}, 3, default=bp.PAPER_PARAMS)
    with pytest.raises(ValueError, match="missing parameter"):
        bp.params_from_dict({"B1": 1.0}, 3)
    with pytest.raises(ValueError, match="c2 must be a number"):
        bp.params_from_dict({"c2": "fast"}, 3, default=bp.PAPER_PARAMS)
    mu = bp.params_from_dict({"c2": 0.5}, 3, default=bp.PAPER_PARAMS)
    assert mu[10] == 0.5 and np.array_equal(np.delete(mu, 10), np.delete(bp.PAPER_PARAMS, 10))


def test_matrices_follow_the_design_conventions():
    mu = bp.PAPER_PARAMS
    B, N, M, c = unpack_params(mu)
    psi = np.array([0.3, -0.2, 1.1])
    expected = np.array([
        [B[0], 0.1176 * np.cos(0.5), 0.0776 * np.cos(-0.8)],
        [0.1176 * np.cos(0.5), B[1], 0.0452 * np.cos(-1.3)],
        [0.0776 * np.cos(-0.8), 0.0452 * np.cos(-1.3), B[2]],
    ])
    np.testing.assert_allclose(mass_matrix(mu, psi), expected, rtol=1e-15)
    # Joint j damps the relative rate psi_j' - psi_(j-1)'.
    np.testing.assert_array_equal(damping_matrix([1.0, 2.0, 3.0]),
                                  [[3.0, -2.0, 0.0], [-2.0, 5.0, -3.0], [0.0, -3.0, 3.0]])
    # A torque in joint j acts on link j and, reversed, on link j - 1.
    np.testing.assert_array_equal(joint_to_generalized([0.0, 1.0, 0.0]), [-1.0, 1.0, 0.0])
    # Static balance: at rest the right-hand side is minus gravity.
    np.testing.assert_allclose(generalized_forces(mu, psi, np.zeros(3)), -M * np.sin(psi))


def test_energy_is_the_lagrangian_energy():
    # The potential's gradient is p(psi); the kinetic part is the quadratic form.
    mu = bp.PAPER_PARAMS
    _, _, M, _ = unpack_params(mu)
    psi = np.array([0.3, -0.2, 1.1])
    h = 1e-6
    grad = [(bp.energy(mu, psi + h * e, np.zeros(3)) - bp.energy(mu, psi - h * e, np.zeros(3)))
            / (2 * h) for e in np.eye(3)]
    np.testing.assert_allclose(grad, M * np.sin(psi), rtol=1e-8)
    omega = np.array([1.0, -2.0, 0.5])
    kinetic = bp.energy(mu, psi, omega) - bp.energy(mu, psi, np.zeros(3))
    assert kinetic == pytest.approx(0.5 * omega @ mass_matrix(mu, psi) @ omega, rel=1e-14)


@pytest.mark.parametrize("n", [1, 2, 3])
def test_physical_round_trip(n):
    rng = np.random.default_rng(10 + n)
    masses, com, lengths, inertias = random_rig(rng, n)
    damping = rng.uniform(0.001, 0.1, n)
    mu = bp.physical_to_params(masses, com, lengths, inertias, damping)
    assert mu.shape == (n_params(n),)
    rec = bp.recoverable_combinations(mu)
    below = np.concatenate([np.cumsum(masses[::-1])[::-1][1:], [0.0]])
    for i in range(n - 1):
        for j in range(i + 1, n):
            assert rec[f"l{i + 1}[{i + 1}{j + 1}]"] == pytest.approx(lengths[i], rel=1e-12)
    for i in range(n):
        static = masses[i] * com[i] + lengths[i] * below[i]
        assert rec[f"S{i + 1}"] == pytest.approx(static, rel=1e-12)
        assert rec[f"c{i + 1}"] == damping[i]
    # The last link: S_n = m_n e_n and B_n = J_n + m_n e_n^2.
    assert rec[f"S{n}"] == pytest.approx(masses[-1] * com[-1], rel=1e-12)
    assert rec[f"B{n}"] == pytest.approx(inertias[-1] + masses[-1] * com[-1] ** 2, rel=1e-12)
    assert bp.constraint_residuals(mu)["relative"] < 1e-12
    report = bp.check_realisable(mu)
    assert report.realisable, report.message
    assert report.min_mass_eigenvalue > 0


def test_physical_parameters_hand_computed():
    # Two links: m = (1, 2), e = (0.1, 0.2), l1 = 0.3, J = (0.01, 0.02), g = 10.
    mu = bp.physical_to_params([1.0, 2.0], [0.1, 0.2], [0.3], [0.01, 0.02], g=10.0)
    B1 = 0.01 + 0.01 * 1.0 + 0.09 * 2.0
    B2 = 0.02 + 0.04 * 2.0
    N12 = 0.3 * (2.0 * 0.2)
    M1 = 10.0 * (1.0 * 0.1 + 0.3 * 2.0)
    M2 = 10.0 * (2.0 * 0.2)
    np.testing.assert_allclose(mu, [B1, B2, N12, M1, M2, 0.0, 0.0], rtol=1e-15)


def test_reference_values_satisfy_the_constraint_to_a_quarter_percent():
    rec = bp.recoverable_combinations(bp.PAPER_PARAMS)
    assert rec["l1[12]"] == pytest.approx(9.81 * 0.1176 / 5.6508)
    assert rec["l1[13]"] == pytest.approx(9.81 * 0.0776 / 3.7383)
    assert rec["l2[23]"] == pytest.approx(0.119, abs=5e-4)
    a, b = 0.1176 / 5.6508, 0.0776 / 3.7383
    residuals = bp.constraint_residuals(bp.PAPER_PARAMS)
    assert residuals["N12/M2 - N13/M3"] == pytest.approx(a - b)
    assert residuals["relative"] == pytest.approx(abs(a - b) / (0.5 * (a + b)))
    assert 0.002 < residuals["relative"] < 0.003
    assert bp.check_realisable(bp.PAPER_PARAMS).realisable


def test_constraint_check_flags_a_violation():
    mu = np.array(bp.PAPER_PARAMS)
    mu[4] *= 1.3  # N13: l1 from N13/M3 is now 30 % longer than from N12/M2
    assert bp.constraint_residuals(mu)["relative"] == pytest.approx(0.26, abs=0.01)
    report = bp.check_realisable(mu)
    assert report.constraint_relative > 0.25
    assert "26 %" in report.message


def test_unrealisable_mass_matrix_is_found_with_its_configuration():
    mu = np.array(bp.PAPER_PARAMS)
    mu[3] = 0.22  # N12^2 > B1 B2: M(psi) singular where psi1 - psi2 = 0 or pi
    report = bp.check_realisable(mu)
    assert not report.realisable
    expected = np.linalg.eigvalsh(mass_matrix(mu, report.worst_configuration))[0]
    assert report.min_mass_eigenvalue == pytest.approx(expected)
    assert report.min_mass_eigenvalue < 0
    # The grid and polish find the true minimum: no configuration on a fine
    # grid is lower (to the grid's resolution).
    d = np.linspace(0, 2 * np.pi, 121)
    psi = np.stack(np.meshgrid([0.0], d, d, indexing="ij"), -1).reshape(-1, 3)
    psi[:, 2] += psi[:, 1]
    grid_min = np.linalg.eigvalsh(mass_matrix(mu, psi))[:, 0].min()
    assert report.min_mass_eigenvalue <= grid_min + 1e-12


def test_wrong_signs_are_named():
    mu = np.array(bp.PAPER_PARAMS)
    mu[0] = -0.1
    mu[10] = -0.001
    report = bp.check_realisable(mu)
    assert not report.realisable
    assert report.nonpositive == ["B1", "c2"]
    assert "B1, c2" in report.message
