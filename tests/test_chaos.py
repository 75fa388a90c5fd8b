"""Chaos diagnostics: Poincaré sections, Lyapunov exponents, sweeps, the reference study."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

import bayespend as bp
from bayespend.simulation import chaos
from bayespend.app.cli import main
from bayespend.data.datasets import REFERENCE_FREQUENCIES, data_path, reference_record
from bayespend.model.parameters import _mass_matrix, damping_matrix, unpack_params

REPO = Path(__file__).resolve().parents[1]

# Baker & Gollub's driven pendulum, theta'' + theta' / 2 + sin(theta) = g cos(2 t / 3)
# (Chaotic Dynamics: An Introduction, 1990): period 1 at g = 0.9, period 2 at
# 1.07, period 4 at 1.47, chaotic at 1.5.
GOLLUB_MU = [1.0, 1.0, 0.5]
GOLLUB_TRANSIENT = 3000.0  # s, about 320 drive periods


def gollub_drive(g):
    return bp.SineWave(g, (2.0 / 3.0) / (2 * np.pi), np.pi / 2)


def state(result):
    return np.concatenate([result.angles[0], result.rates[0]])


# --------------------------------------------------------------------------- Poincaré section

def test_section_is_the_wrapped_state_once_per_drive_period(reference_mu, reference_drive):
    drive = reference_drive(0.67)  # chaotic: the links go over the top
    section = chaos.poincare_section(reference_mu, drive, t_transient=200.0, n_periods=40)
    assert section.points.shape == (40, 6) and section.freq == 0.67
    np.testing.assert_allclose(section.times, 200.0 + np.arange(40) / 0.67, rtol=0, atol=1e-12)
    direct = bp.simulate(reference_mu, drive, section.times, t0=0.0)
    turns = np.round(direct.angles / (2 * np.pi))
    assert np.abs(turns).max() >= 1  # so the wrapping is tested
    np.testing.assert_allclose(section.angles, direct.angles - 2 * np.pi * turns, atol=1e-9)
    np.testing.assert_array_equal(section.rates, direct.rates)
    assert np.all((section.angles > -np.pi) & (section.angles <= np.pi))


def test_counting_distinct_points_and_the_period():
    rng = np.random.default_rng(1)
    cycle = np.array([[np.pi - 2e-4, 0.3, -1.0, 0.5, 0.0, 2.0],
                      [0.1, -0.2, 0.4, -1.5, 1.0, 0.0],
                      [-2.0, 1.0, 2.5, 0.0, -0.7, 1.1]])
    points = np.tile(cycle, (10, 1)) + 1e-5 * rng.standard_normal((30, 6))
    points[3::3, 0] = -np.pi + 1e-4  # the same angle as pi - 2e-4, across the cut
    section = chaos.PoincareSection(np.arange(30.0), points, 1.0)
    assert section.n_distinct() == 3
    assert section.period() == 3 and section.is_periodic()
    assert section.period(max_period=2) is None and not section.is_periodic(max_period=2)
    # A tolerance below the scatter splits every point off.
    assert section.n_distinct(tol=1e-7) == 30 and section.period(tol=1e-7) is None
    # A slow drift, 0.6 tol per period, is neither one point nor periodic:
    # every second point leads a new group.
    chain = np.zeros((20, 6))
    chain[:, 4] = 0.6e-3 * np.arange(20)
    drifting = chaos.PoincareSection(np.arange(20.0), chain, 1.0)
    assert drifting.n_distinct() == 10 and drifting.period() is None


@pytest.mark.parametrize("g, period", [(0.9, 1), (1.07, 2), (1.47, 4)])
def test_count_of_a_periodic_response_is_its_period(g, period):
    section = chaos.poincare_section(GOLLUB_MU, gollub_drive(g), t_transient=GOLLUB_TRANSIENT,
                                     n_periods=48)
    assert section.period(max_period=16) == period
    assert section.n_distinct() == period


def test_chaotic_response_has_a_cloud_of_points_and_a_positive_exponent():
    drive = gollub_drive(1.5)
    section = chaos.poincare_section(GOLLUB_MU, drive, t_transient=GOLLUB_TRANSIENT,
                                     n_periods=48)
    assert section.n_distinct() == 48 and not section.is_periodic()
    lyap = chaos.lyapunov_exponent(GOLLUB_MU, drive, t_transient=GOLLUB_TRANSIENT,
                                   n_periods=48)
    assert lyap.exponent > 0.05  # measured 0.11 /s


# --------------------------------------------------------------------------- Lyapunov exponent

def test_lyapunov_of_a_damped_free_single_pendulum_is_minus_c_over_2b():
    # B theta'' + c theta' + M theta = 0 near rest: every perturbation decays
    # as exp(-c t / (2 B)) (underdamped), so that is the largest exponent.
    lyap = chaos.lyapunov_exponent([1.0, 1.0, 0.2], None, t_transient=0.0, n_periods=200,
                                   period=1.0)
    assert lyap.exponent == pytest.approx(-0.1, abs=0.002)  # measured -0.0996


def test_lyapunov_of_the_damped_free_triple_pendulum_is_its_slowest_mode(reference_mu):
    mu = reference_mu
    B, N, M, c = unpack_params(mu)
    mass = _mass_matrix(B, N, np.zeros(3))
    linear = np.block([[np.zeros((3, 3)), np.eye(3)],
                       [-np.linalg.solve(mass, np.diag(M)),
                        -np.linalg.solve(mass, damping_matrix(c))]])
    slowest = np.linalg.eigvals(linear).real.max()
    assert slowest == pytest.approx(-0.0462, abs=1e-4)
    lyap = chaos.lyapunov_exponent(mu, bp.NoForcing(), t_transient=0.0, n_periods=300,
                                   period=1.0)
    assert lyap.exponent < 0
    assert lyap.exponent == pytest.approx(slowest, abs=0.003)  # measured -0.0471


def test_lyapunov_of_a_periodic_response_is_its_floquet_exponent(reference_mu, drive_04hz):
    mu, drive = reference_mu, drive_04hz
    period = 1 / 0.4

    def period_map(y, t0=400.0):
        return state(bp.simulate(mu, drive, [t0 + period], t0=t0, y0=y))

    # By t = 400 s the response is on its period-1 orbit to 5e-7.
    fixed = state(bp.simulate(mu, drive, [400.0], t0=0.0))
    assert np.abs(period_map(fixed) - fixed).max() < 1e-5
    h = 1e-6
    monodromy = np.column_stack([(period_map(fixed + h * e) - period_map(fixed - h * e)) / (2 * h)
                                 for e in np.eye(6)])
    floquet = np.log(np.abs(np.linalg.eigvals(monodromy)).max()) / period
    assert floquet == pytest.approx(-0.0483, abs=1e-3)
    lyap = chaos.lyapunov_exponent(mu, drive, t_transient=200.0, n_periods=300)
    assert lyap.exponent == pytest.approx(floquet, abs=0.003)  # measured -0.0477
    assert lyap.times.shape == lyap.running.shape == lyap.log_growth.shape == (300,)
    assert lyap.times[-1] == pytest.approx(200.0 + 300 * period)
    assert lyap.running[-1] == lyap.exponent
    assert lyap.running[-1] == pytest.approx(lyap.log_growth.sum() / (300 * period))
    finer = chaos.lyapunov_exponent(mu, drive, t_transient=200.0, n_periods=300,
                                    renormalisations=4)
    assert finer.running.shape == (1200,) and finer.interval == pytest.approx(period / 4)
    assert finer.exponent == pytest.approx(floquet, abs=0.003)


def test_lyapunov_of_a_periodic_single_pendulum_obeys_liouville():
    # The flow contracts phase area at the rate c / B; on a period-1 orbit
    # with complex Floquet multipliers each exponent is half of it.
    lyap = chaos.lyapunov_exponent(GOLLUB_MU, gollub_drive(0.9), t_transient=GOLLUB_TRANSIENT,
                                   n_periods=48)
    assert lyap.exponent == pytest.approx(-0.25, abs=0.005)


# --------------------------------------------------------------------------- reference study

@pytest.mark.parametrize("freq", REFERENCE_FREQUENCIES)
def test_reference_response_is_periodic_over_200_to_300_s(freq, reference_mu, reference_drive):
    n_periods = round(100 * freq)
    drive = reference_drive(freq)
    section = chaos.poincare_section(reference_mu, drive, t_transient=200.0,
                                     n_periods=n_periods)
    assert section.period() == 1 and section.n_distinct() == 1
    lyap = chaos.lyapunov_exponent(reference_mu, drive, t_transient=200.0,
                                   n_periods=n_periods)
    assert -0.1 < lyap.exponent < 0  # measured -0.036 to -0.037 /s


def test_reference_rig_is_chaotic_near_0_7_hz(reference_mu):
    sweep = chaos.bifurcation_sweep(reference_mu, q=2.0, freqs=np.arange(65, 76) / 100,
                                    phase=0.163, t_transient=200.0, n_periods=70,
                                    progress=False)
    chaotic = [p.freq for p in sweep if p.lyapunov > 0.5 and p.poincare_points == 70]
    # Measured: 0.65 to 0.68 Hz, exponents 1.4 to 2.4 /s.
    assert len(chaotic) >= 3, [(p.freq, p.lyapunov, p.poincare_points) for p in sweep]
    assert all(p.lyapunov < 0 for p in sweep if p.periodic)
    assert any(p.periodic for p in sweep)  # the chaotic window ends inside the range


def test_reference_chaos_is_not_a_long_transient(reference_mu):
    sweep = chaos.bifurcation_sweep(reference_mu, q=2.0, freqs=[0.66, 0.67], phase=0.163,
                                    t_transient=600.0, n_periods=300, progress=False)
    for p in sweep:
        assert p.lyapunov > 0.5 and p.poincare_points == 300


# --------------------------------------------------------------------------- sweep

def test_sweep_points(reference_mu, reference_drive):
    sweep = chaos.bifurcation_sweep(reference_mu, q=2.0, freqs=[0.4, 0.67], phase=0.163,
                                    t_transient=200.0, n_periods=30, progress=False)
    assert [p.freq for p in sweep] == [0.4, 0.67]
    assert sweep[0].periodic and sweep[0].period == 1 and sweep[0].poincare_points == 1
    assert not sweep[1].periodic and sweep[1].period is None
    assert sweep[1].poincare_points == 30 and sweep[1].lyapunov > 0.5
    assert sweep[1].section_angles.shape == (30, 3)
    expected = chaos.lyapunov_exponent(reference_mu, reference_drive(0.67),
                                       t_transient=200.0, n_periods=30)
    assert sweep[1].lyapunov == expected.exponent
    as_json = json.loads(json.dumps([p.to_dict() for p in sweep]))
    assert as_json[0] == {"freq": 0.4, "lyapunov": sweep[0].lyapunov, "poincare_points": 1,
                          "periodic": True}


# --------------------------------------------------------------------------- bad input

MU = bp.PAPER_PARAMS  # the parametrisation is built at import, before any fixture


# Each call gets the reference drive at 0.6 Hz.
@pytest.mark.parametrize("call, match", [
    (lambda drive: chaos.poincare_section(MU, bp.NoForcing(), t_transient=1, n_periods=2),
     "periodic drive"),
    (lambda drive: chaos.poincare_section(MU, drive, t_transient=-1, n_periods=2), "t_transient"),
    (lambda drive: chaos.poincare_section(MU, drive, t_transient=1, n_periods=0), "n_periods"),
    (lambda drive: chaos.poincare_section(MU, drive, t_transient=1, n_periods=2.5), "n_periods"),
    (lambda drive: chaos.lyapunov_exponent(MU, drive, t_transient=1, n_periods=2, d0=0), "d0"),
    (lambda drive: chaos.lyapunov_exponent(MU, drive, t_transient=1, n_periods=2, d0=0.1), "d0"),
    (lambda drive: chaos.lyapunov_exponent(MU, drive, t_transient=1, n_periods=2, period=1.0),
     "period"),
    (lambda drive: chaos.lyapunov_exponent(MU, None, t_transient=1, n_periods=2), "period="),
    (lambda drive: chaos.lyapunov_exponent(MU, None, t_transient=1, n_periods=2, period=-1.0),
     "period must be positive"),
    (lambda drive: chaos.lyapunov_exponent(MU, drive, t_transient=1, n_periods=2,
                                     renormalisations=0), "renormalisations"),
    (lambda drive: chaos.lyapunov_exponent(MU, drive, t_transient=1, n_periods=2,
                                     extensions={"forcing_lag": 0.01}), "forcing_lag"),
    (lambda drive: chaos.bifurcation_sweep(MU, q=2, freqs=[], phase=0, t_transient=1, n_periods=2),
     "freqs"),
    (lambda drive: chaos.bifurcation_sweep(MU, q=2, freqs=[0.5, -0.1], phase=0, t_transient=1,
                                     n_periods=2), "freqs"),
    (lambda drive: chaos.bifurcation_sweep(MU, q=2, freqs=[0.5], phase=0, t_transient=1,
                                     n_periods=2, drive="triangle"), "drive"),
    (lambda drive: chaos.bifurcation_sweep(MU, q=2, freqs=[0.5], phase=0, t_transient=1,
                                     n_periods=2, max_period=0), "max_period"),
    (lambda drive: chaos.PoincareSection(np.zeros(2), np.zeros((2, 6)), 1.0).n_distinct(tol=0),
     "tol"),
])
def test_bad_input_raises_a_clear_value_error(call, match, drive_06hz):
    with pytest.raises(ValueError, match=match):
        call(drive_06hz)


def test_failed_simulation_is_an_error_not_a_result(reference_mu, drive_06hz):
    # N12^2 > B1 B2: the mass matrix is singular where psi1 - psi2 is near 0.
    # (A negative inertia is refused before any simulation, a ValueError.)
    bad = np.array(reference_mu)
    bad[3] = 0.25
    with pytest.raises(RuntimeError, match="positive definite"):
        chaos.poincare_section(bad, drive_06hz, t_transient=1.0, n_periods=2)
    with pytest.raises(RuntimeError, match="positive definite"):
        chaos.lyapunov_exponent(bad, drive_06hz, t_transient=1.0, n_periods=2)


# --------------------------------------------------------------------------- CLI sweep

def test_cli_sweep_writes_json_and_diagram(tmp_path, capsys, reference_mu):
    out = tmp_path / "sweep"
    code = main(["sweep", "--freq-min", "0.6", "--freq-max", "0.7", "--n", "3",
                 "--t-transient", "20", "--periods", "10", "--quiet", "--out", str(out)])
    assert code == 0
    table = json.loads((out / "sweep.json").read_text())
    assert [row["freq"] for row in table] == pytest.approx([0.6, 0.65, 0.7])
    for row in table:
        assert set(row) == {"freq", "lyapunov", "poincare_points", "periodic"}
        assert isinstance(row["lyapunov"], float) and isinstance(row["periodic"], bool)
        assert isinstance(row["poincare_points"], int) and 1 <= row["poincare_points"] <= 10
    expected = chaos.bifurcation_sweep(reference_mu, q=2.0, freqs=np.linspace(0.6, 0.7, 3),
                                       phase=0.163, t_transient=20.0, n_periods=10,
                                       progress=False)
    assert table == [p.to_dict() for p in expected]
    assert (out / "bifurcation.png").stat().st_size > 10_000
    assert "wrote" in capsys.readouterr().out


def test_cli_sweep_reads_params_and_drive_flags(tmp_path, reference_mu):
    params = tmp_path / "mu.json"
    mu = np.array(reference_mu)
    mu[9] *= 3  # more damping on joint 1
    params.write_text(json.dumps(bp.params_to_dict(mu)))
    out = tmp_path / "sweep"
    assert main(["sweep", "--freq-min", "0.5", "--freq-max", "0.5", "--n", "1", "--q", "1.5",
                 "--phase", "0.3", "--t-transient", "10", "--periods", "5", "--quiet",
                 "--params", str(params), "--out", str(out)]) == 0
    [row] = json.loads((out / "sweep.json").read_text())
    forcing = bp.SquareWave(1.5, 0.5, 0.3)
    assert row["lyapunov"] == chaos.lyapunov_exponent(mu, forcing, t_transient=10.0,
                                                      n_periods=5).exponent


@pytest.mark.parametrize("flags, message", [
    (["--freq-min", "0.7", "--freq-max", "0.6", "--n", "3"], "--freq-max"),
    (["--freq-min", "0", "--freq-max", "0.6", "--n", "3"], "--freq-min"),
    (["--freq-min", "0.6", "--freq-max", "nan", "--n", "3"], "--freq-max"),
    (["--freq-min", "0.6", "--freq-max", "0.7", "--n", "0"], "--n"),
    (["--freq-min", "0.6", "--freq-max", "0.7", "--n", "2", "--periods", "0"], "--periods"),
    (["--freq-min", "0.6", "--freq-max", "0.7", "--n", "2", "--t-transient", "-5"],
     "--t-transient"),
    (["--freq-min", "0.6", "--freq-max", "0.7", "--n", "2", "--q", "inf"], "--q"),
    (["--freq-min", "0.6", "--freq-max", "0.7", "--n", "2", "--params", "missing.json"],
     "missing.json"),
])
def test_cli_sweep_bad_flags_are_one_line_errors(tmp_path, capsys, flags, message):
    code = main(["sweep", *flags, "--quiet", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("bayespend sweep: error:") and message in err
    assert err.count("\n") == 1
    assert not (tmp_path / "out").exists()


# --------------------------------------------------------------------------- shipped stand-in

def load_generator():
    spec = importlib.util.spec_from_file_location("make_reference_data",
                                                  REPO / "scripts" / "make_reference_data.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("freq", REFERENCE_FREQUENCIES)
def test_shipped_stand_in_follows_its_recipe(freq, reference_mu, reference_drive, noise_sd):
    record = reference_record(freq)
    assert data_path(f"reference/reference_{freq:.1f}Hz.csv").stat().st_size < 2e6
    assert record.n_samples == 30001 and record.n_links == 3 and record.rates is None
    np.testing.assert_allclose(record.times, np.arange(30001) * 0.01, atol=1e-9)
    assert json.loads(record.metadata["forcing"]) == reference_drive(freq).to_dict()
    assert record.metadata["synthetic"].startswith("yes")
    assert "scripts/make_reference_data.py" in record.metadata["generator"]
    assert "coulomb_friction" in record.metadata["planted_effect"]
    assert "0.1 deg" in record.metadata["noise"]
    truth = bp.simulate(reference_mu, reference_drive(freq), record.times,
                        extensions={"coulomb_friction": [0, 0.01, 0]}, max_step=0.0025)
    noise = record.angles - truth.angles
    # 90,003 draws: the sample sd is within 0.5 % of the true one (2 sigma).
    assert noise.std() == pytest.approx(noise_sd, rel=0.01)
    assert abs(np.corrcoef(noise[1:, 0], noise[:-1, 0])[0, 1]) < 0.02  # white
    # The planted effect is there: the baseline model misses by more than the noise.
    baseline = bp.simulate(reference_mu, reference_drive(freq), record.times)
    late = record.times >= 200
    excess = np.mean((record.angles[late] - baseline.angles[late]) ** 2) - noise.var()
    assert np.rad2deg(np.sqrt(excess)) > 0.05  # measured 0.08 to 0.23 deg


#: How far (deg) the regenerated angles may lie from the shipped ones.  The
#: files were written by an earlier version of the kernel: its integration
#: error (1e-5 deg a step) grows through 300 s of chaotic motion, to 0.0035 deg
#: now.  A tenth of the noise sd still catches any change of the recipe: a
#: seed, the drive or the planted friction move the angles by 0.05 deg or more.
REGENERATED_DEG = 0.01


def test_generator_script_reproduces_the_shipped_file(tmp_path):
    generator = load_generator()
    path = tmp_path / "reference_0.6Hz.csv"
    bp.write_record(path, generator.make_record(0.6))
    new, shipped = bp.read_record(path), reference_record(0.6)
    assert new.metadata == shipped.metadata
    np.testing.assert_array_equal(new.times, shipped.times)
    # Not the bytes: a failed bytes comparison of two 1.2 MB files sends
    # pytest's diff into hours of work.
    worst = float(np.rad2deg(np.abs(new.angles - shipped.angles).max()))
    assert worst < REGENERATED_DEG, worst
