"""Plots: the figure is returned, holds the expected axes, and draws the data given."""

import subprocess
import sys

import numpy as np
import pytest
from emcee.autocorr import function_1d, integrated_time
from matplotlib.figure import Figure

import bayespend as bp
from bayespend import plots

PNG_HEADER = b"\x89PNG\r\n\x1a\n"
N_LINKS = 3


# --------------------------------------------------------------------------- inputs

@pytest.fixture
def rng():
    return np.random.default_rng(20240611)


@pytest.fixture
def record(rng):
    times = np.arange(60) * 0.05
    angles = np.cumsum(rng.normal(0.0, 0.02, (times.size, N_LINKS)), axis=0)
    return bp.Record(times=times, angles=angles)


@pytest.fixture
def best(record, rng):
    return record.angles + rng.normal(0.0, 0.005, record.angles.shape)


@pytest.fixture
def bands(best, rng):
    return best[None] + rng.normal(0.0, 0.01, (25,) + best.shape)


@pytest.fixture
def chain(rng):
    """An AR(1) chain, shape (n_steps, n_walkers, n_dim) = (300, 6, 3)."""
    x = np.zeros((300, 6, 3))
    for t in range(1, x.shape[0]):
        x[t] = 0.8 * x[t - 1] + rng.standard_normal(x.shape[1:])
    return x + np.array([1.0, -2.0, 5.0])


NAMES = ["B1", "M1", "c1"]


@pytest.fixture
def corr(rng):
    cov = np.cov(rng.standard_normal((4, 20)))
    sd = np.sqrt(np.diag(cov))
    return cov / np.outer(sd, sd)


REL_SDS = np.array([3e-2, 1e-4, 2.0, 5e-3])
EIGEN_LABELS = ["a", "b", "c", "d"]


@pytest.fixture
def builders(record, best, bands, chain, corr, rng):
    """Each plot function with small inputs, as (draw(fig) -> figure, expected n_axes)."""
    draws = chain.reshape(-1, chain.shape[2])
    residuals = record.angles - best
    return {
        "record": (lambda fig: plots.plot_record(record, fig=fig), N_LINKS),
        "predictive": (lambda fig: plots.plot_predictive(record, best=best, bands=bands, fig=fig),
                       N_LINKS),
        "residuals": (lambda fig: plots.plot_residuals(record, residuals, noise_floor=0.005,
                                                       fig=fig), N_LINKS),
        "corner": (lambda fig: plots.plot_corner(draws, NAMES, truths=[1.0, -2.0, 5.0], fig=fig),
                   len(NAMES) ** 2),
        "traces": (lambda fig: plots.plot_traces(chain, NAMES, burn=50, fig=fig), len(NAMES)),
        "autocorrelation": (lambda fig: plots.plot_autocorrelation(chain, NAMES, fig=fig),
                            len(NAMES)),
        "correlation": (lambda fig: plots.plot_correlation(corr, ["a", "b", "c", "d"], fig=fig),
                        2),  # the matrix and its colorbar
        "eigenspectrum": (lambda fig: plots.plot_eigenspectrum(REL_SDS, EIGEN_LABELS, fig=fig),
                          1),
    }


PLOTS = ["record", "predictive", "residuals", "corner", "traces", "autocorrelation",
         "correlation", "eigenspectrum"]


def lines_labelled(ax, label):
    return [line for line in ax.lines if line.get_label() == label]


def band_edges(collection, times):
    """Lower and upper edge of a fill_between polygon at each of `times`."""
    vertices = np.concatenate([p.vertices for p in collection.get_paths()])
    low = np.array([vertices[vertices[:, 0] == t, 1].min() for t in times])
    high = np.array([vertices[vertices[:, 0] == t, 1].max() for t in times])
    return low, high


# --------------------------------------------------------------------------- every plot

@pytest.mark.parametrize("name", PLOTS)
def test_returns_a_new_figure_with_the_expected_axes(builders, name):
    draw, n_axes = builders[name]
    fig = draw(None)
    assert isinstance(fig, Figure)
    assert len(fig.axes) == n_axes


@pytest.mark.parametrize("name", PLOTS)
def test_draws_into_the_figure_given(builders, name):
    draw, n_axes = builders[name]
    given = Figure()
    assert draw(given) is given
    assert len(given.axes) == n_axes
    # and again into the same figure: its axes are reused, not stacked
    assert draw(given) is given
    assert len(given.axes) == n_axes


@pytest.mark.parametrize("name", PLOTS)
def test_saves_a_png(builders, name, tmp_path):
    path = tmp_path / f"{name}.png"
    builders[name][0](None).savefig(path, dpi=40)
    assert path.read_bytes()[:8] == PNG_HEADER


@pytest.mark.parametrize("name", ["record", "traces", "correlation", "eigenspectrum"])
def test_a_figure_with_other_axes_is_refused(builders, name):
    crowded = Figure()
    crowded.subplots(5, 5)
    with pytest.raises(ValueError, match="axes"):
        builders[name][0](crowded)


def test_no_pyplot_state_is_left(builders):
    from matplotlib import pyplot

    before = pyplot.get_fignums()
    for name in PLOTS:
        builders[name][0](None)
    assert pyplot.get_fignums() == before


def test_importing_bayespend_plots_does_not_import_matplotlib():
    code = "import sys, bayespend, bayespend.plots; print('matplotlib' in sys.modules)"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            check=True)
    assert result.stdout.strip() == "False"


# --------------------------------------------------------------------------- records

def test_plot_record_draws_measurement_and_simulation_in_degrees(record):
    # the simulation on a finer grid than the record: only its points in the window are drawn
    fine = np.linspace(0.0, 4.0, 401)
    simulation = bp.simulate(bp.PAPER_PARAMS, bp.SquareWave(2.0, 0.4, 0.163), fine)
    fig = plots.plot_record(record, simulation=simulation)
    assert len(fig.axes) == N_LINKS
    in_record = fine <= record.times[-1]
    for i, ax in enumerate(fig.axes):
        (measured,) = lines_labelled(ax, "measurement")
        (simulated,) = lines_labelled(ax, "simulation")
        np.testing.assert_allclose(measured.get_xdata(), record.times)
        np.testing.assert_allclose(measured.get_ydata(), np.rad2deg(record.angles[:, i]))
        np.testing.assert_allclose(simulated.get_xdata(), fine[in_record])
        np.testing.assert_allclose(simulated.get_ydata(),
                                   np.rad2deg(simulation.angles[in_record, i]))
        assert measured.get_color() != simulated.get_color()


def test_plot_record_t_window(record):
    fig = plots.plot_record(record, t_window=(1.0, 2.0))
    for i, ax in enumerate(fig.axes):
        (measured,) = lines_labelled(ax, "measurement")
        shown = (record.times >= 1.0) & (record.times <= 2.0)
        np.testing.assert_allclose(measured.get_xdata(), record.times[shown])
        np.testing.assert_allclose(measured.get_ydata(), np.rad2deg(record.angles[shown, i]))
    with pytest.raises(ValueError, match="t_window"):
        plots.plot_record(record, t_window=(50.0, 60.0))


def test_plot_predictive_draws_measurement_best_and_quantile_bands(record, best, bands):
    levels = (0.5, 0.9)
    fig = plots.plot_predictive(record, best=best, bands=bands, levels=levels)
    assert len(fig.axes) == N_LINKS
    for i, ax in enumerate(fig.axes):
        (measured,) = lines_labelled(ax, "measurement")
        (fitted,) = lines_labelled(ax, "best fit")
        np.testing.assert_allclose(measured.get_ydata(), np.rad2deg(record.angles[:, i]))
        np.testing.assert_allclose(fitted.get_ydata(), np.rad2deg(best[:, i]))
        np.testing.assert_allclose(fitted.get_xdata(), record.times)
        shaded = {c.get_label(): c for c in ax.collections}
        assert set(shaded) == {"50% band", "90% band"}
        for p in levels:
            low, high = band_edges(shaded[f"{100 * p:g}% band"], record.times)
            expected = np.quantile(np.rad2deg(bands[:, :, i]), [(1 - p) / 2, (1 + p) / 2],
                                   axis=0)
            np.testing.assert_allclose(low, expected[0])
            np.testing.assert_allclose(high, expected[1])
        # the narrower band is drawn over the wider one, the best fit over both
        assert shaded["50% band"].get_zorder() >= shaded["90% band"].get_zorder()
        assert ax.collections.index(shaded["50% band"]) > ax.collections.index(
            shaded["90% band"])
        assert fitted.get_zorder() > shaded["50% band"].get_zorder()


def test_plot_predictive_t_window_and_shapes(record, best, bands):
    fig = plots.plot_predictive(record, best=best, bands=bands, t_window=(0.5, 1.5))
    shown = (record.times >= 0.5) & (record.times <= 1.5)
    for i, ax in enumerate(fig.axes):
        (fitted,) = lines_labelled(ax, "best fit")
        np.testing.assert_allclose(fitted.get_xdata(), record.times[shown])
        np.testing.assert_allclose(fitted.get_ydata(), np.rad2deg(best[shown, i]))
        low, high = band_edges(ax.collections[0], record.times[shown])
        assert low.size == shown.sum()
    # a failed simulation (NaN) among the draws is left out of the quantiles
    failed = bands.copy()
    failed[0] = np.nan
    fig = plots.plot_predictive(record, bands=failed, levels=(0.9,))
    low, high = band_edges(fig.axes[1].collections[0], record.times)
    expected = np.quantile(np.rad2deg(bands[1:, :, 1]), [0.05, 0.95], axis=0)
    np.testing.assert_allclose(low, expected[0])
    np.testing.assert_allclose(high, expected[1])
    # a SimulationResult as the best fit, on its own grid
    fine = np.linspace(0.0, 4.0, 401)
    simulation = bp.simulate(bp.PAPER_PARAMS, bp.SquareWave(2.0, 0.4, 0.163), fine)
    fig = plots.plot_predictive(record, best=simulation, t_window=(0.5, 1.5))
    (fitted,) = lines_labelled(fig.axes[2], "best fit")
    in_window = (fine >= 0.5) & (fine <= 1.5)
    np.testing.assert_allclose(fitted.get_xdata(), fine[in_window])
    np.testing.assert_allclose(fitted.get_ydata(), np.rad2deg(simulation.angles[in_window, 2]))
    fig = plots.plot_predictive(record)  # measurement only
    assert [len(ax.lines) for ax in fig.axes] == [1] * N_LINKS
    with pytest.raises(ValueError, match="bands"):
        plots.plot_predictive(record, bands=bands[:, :-1])
    with pytest.raises(ValueError, match="best"):
        plots.plot_predictive(record, best=best[:, :2])
    with pytest.raises(ValueError, match="levels"):
        plots.plot_predictive(record, bands=bands, levels=(0.5, 1.5))


def test_plot_residuals_in_degrees_with_noise_floor_per_channel(record, best):
    residuals = record.angles - best
    floor = np.array([0.001, 0.002, 0.004])
    fig = plots.plot_residuals(record, residuals, noise_floor=floor)
    for i, ax in enumerate(fig.axes):
        (drawn,) = lines_labelled(ax, "residual")
        np.testing.assert_allclose(drawn.get_ydata(), np.rad2deg(residuals[:, i]))
        (upper,) = lines_labelled(ax, "+2 sd")
        (lower,) = lines_labelled(ax, "-2 sd")
        np.testing.assert_allclose(upper.get_ydata(), 2 * np.rad2deg(floor[i]))
        np.testing.assert_allclose(lower.get_ydata(), -2 * np.rad2deg(floor[i]))
    fig = plots.plot_residuals(record, residuals)
    assert all(not lines_labelled(ax, "+2 sd") for ax in fig.axes)
    with pytest.raises(ValueError, match="residuals"):
        plots.plot_residuals(record, residuals[:-1])


# --------------------------------------------------------------------------- samples

def test_plot_corner_labels_truths_and_ranges(chain):
    draws = chain.reshape(-1, 3)
    truths = [1.0, -2.0, 5.0]
    fig = plots.plot_corner(draws, NAMES, truths=truths)
    axes = np.array(fig.axes).reshape(3, 3)
    assert [axes[-1, j].get_xlabel() for j in range(3)] == NAMES
    assert [axes[i, 0].get_ylabel() for i in range(1, 3)] == NAMES[1:]
    for j in range(3):
        # the 1-d histograms span the data, and the truth is marked on them
        np.testing.assert_allclose(axes[j, j].get_xlim(), [draws[:, j].min(), draws[:, j].max()])
        assert any(np.allclose(line.get_xdata(), truths[j]) for line in axes[j, j].lines)
    with pytest.raises(ValueError, match="names"):
        plots.plot_corner(draws, NAMES[:2])


def test_plot_traces_one_line_per_walker(chain):
    n_steps, n_walkers, n_dim = chain.shape
    fig = plots.plot_traces(chain, NAMES)
    assert len(fig.axes) == n_dim
    for d, ax in enumerate(fig.axes):
        assert len(ax.lines) == n_walkers
        for w, line in enumerate(ax.lines):
            np.testing.assert_array_equal(line.get_xdata(), np.arange(n_steps))
            np.testing.assert_array_equal(line.get_ydata(), chain[:, w, d])
        assert ax.get_ylabel() == NAMES[d]
    fig = plots.plot_traces(chain, NAMES, burn=40)
    for ax in fig.axes:
        assert len(ax.lines) == n_walkers + 1
        (burn,) = lines_labelled(ax, "burn-in")
        np.testing.assert_array_equal(burn.get_xdata(), [40, 40])
    with pytest.raises(ValueError, match="chain"):
        plots.plot_traces(chain[:, :, 0], NAMES)


def test_plot_autocorrelation_walker_mean_function_and_tau(chain):
    n_steps, n_walkers, n_dim = chain.shape
    taus = integrated_time(chain, tol=0)
    fig = plots.plot_autocorrelation(chain, NAMES, max_lag=40)
    assert len(fig.axes) == n_dim
    for d, ax in enumerate(fig.axes):
        expected = np.mean([function_1d(chain[:, w, d]) for w in range(n_walkers)], axis=0)
        curve = ax.lines[0]
        np.testing.assert_array_equal(curve.get_xdata(), np.arange(41))
        np.testing.assert_allclose(curve.get_ydata(), expected[:41])
        (tau,) = lines_labelled(ax, "tau")
        np.testing.assert_allclose(tau.get_xdata(), [taus[d], taus[d]])
        assert ax.get_xscale() == "linear"
    assert all(ax.get_xscale() == "log"
               for ax in plots.plot_autocorrelation(chain, NAMES, log_lag=True).axes)
    default = plots.plot_autocorrelation(chain, NAMES)
    assert len(default.axes[0].lines[0].get_xdata()) - 1 == min(
        n_steps - 1, max(50, int(np.ceil(10 * taus.max()))))
    with pytest.raises(ValueError, match="max_lag"):
        plots.plot_autocorrelation(chain, NAMES, max_lag=n_steps)


# --------------------------------------------------------------------------- covariance

def test_plot_correlation_image_is_the_matrix_on_a_fixed_scale(corr):
    names = ["a", "b", "c", "d"]
    fig = plots.plot_correlation(corr, names)
    ax = fig.axes[0]
    (image,) = ax.images
    np.testing.assert_array_equal(image.get_array(), corr)
    assert image.get_clim() == (-1.0, 1.0)
    cmap = image.get_cmap()
    assert np.allclose(cmap(0.5)[:3], [0.97, 0.97, 0.97], atol=0.05)  # diverging: pale middle
    assert [t.get_text() for t in ax.get_xticklabels()] == names
    assert [t.get_text() for t in ax.get_yticklabels()] == names
    written = sorted(t.get_text() for t in ax.texts)
    assert written == sorted(f"{v:.2f}" for v in corr.ravel())


def test_plot_correlation_values_written_only_up_to_14(rng):
    for n, n_texts in ((14, 14 * 14), (15, 0)):
        fig = plots.plot_correlation(np.eye(n), [f"p{i}" for i in range(n)])
        assert len(fig.axes[0].texts) == n_texts
    with pytest.raises(ValueError, match="square"):
        plots.plot_correlation(np.ones((2, 3)), ["a", "b"])


def test_plot_eigenspectrum_log_points_stiffest_first():
    fig = plots.plot_eigenspectrum(REL_SDS, EIGEN_LABELS)
    (ax,) = fig.axes
    assert ax.get_yscale() == "log"
    points = ax.lines[0]
    order = np.argsort(REL_SDS)
    np.testing.assert_array_equal(points.get_xdata(), np.arange(REL_SDS.size))
    np.testing.assert_array_equal(points.get_ydata(), REL_SDS[order])
    # each label stays with its own value
    assert [t.get_text() for t in ax.get_xticklabels()] == [EIGEN_LABELS[k] for k in order]
    unlabelled = plots.plot_eigenspectrum(np.sort(REL_SDS)).axes[0]
    np.testing.assert_array_equal(unlabelled.lines[0].get_ydata(), np.sort(REL_SDS))
    assert [t.get_text() for t in unlabelled.get_xticklabels()] == ["1", "2", "3", "4"]
    with pytest.raises(ValueError, match="positive"):
        plots.plot_eigenspectrum([1.0, 0.0])
