"""Plots: the figure is returned, holds the expected axes, and draws the data given."""

import subprocess
import sys

import numpy as np
import pytest
from emcee.autocorr import function_1d, integrated_time
from matplotlib.figure import Figure

import bayespend as bp
from bayespend.report.chaos_plots import plot_bifurcation, plot_reference_response
from bayespend.report.diagnosis_plots import plot_causes
from bayespend.report.identifiability_plots import plot_correlation, plot_eigenspectrum
from bayespend.report.posterior_plots import plot_autocorrelation, plot_corner, plot_traces
from bayespend.report.record_plots import plot_predictive, plot_record
from bayespend.report.residual_plots import (
    plot_cross_correlations,
    plot_residual_analysis,
    plot_residual_autocorrelation,
    plot_residual_spectrum,
    plot_residuals,
)
from bayespend.analysis import regressors, whiteness
from bayespend.analysis import residuals as rd
from bayespend.simulation.chaos import SweepPoint

# What is written and where, not numbers.
pytestmark = pytest.mark.files

PNG_HEADER = b"\x89PNG\r\n\x1a\n"
#: The modules of the report layer that hold the figures (docs/design.md §5.2).
PLOT_MODULES = ("figure", "record_plots", "residual_plots", "posterior_plots",
                "identifiability_plots", "diagnosis_plots", "chaos_plots", "calibration_plots")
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
def sweep(rng):
    """Two sweep points drawn by hand: period 1 at 0.4 Hz, a 30-point cloud at 0.67 Hz."""
    periodic = SweepPoint(0.4, -0.04, 1, True, 1, np.tile([0.1, -0.2, 0.3], (30, 1)))
    cloud = SweepPoint(0.67, 1.8, 30, False, None, rng.uniform(-np.pi, np.pi, (30, N_LINKS)))
    return [periodic, cloud]


@pytest.fixture
def builders(record, best, bands, chain, corr, sweep, rng):
    """Each plot function with small inputs, as (draw(fig) -> figure, expected n_axes)."""
    draws = chain.reshape(-1, chain.shape[2])
    residuals = record.angles - best
    return {
        "record": (lambda fig: plot_record(record, fig=fig), N_LINKS),
        "predictive": (lambda fig: plot_predictive(record, best=best, bands=bands, fig=fig),
                       N_LINKS),
        "residuals": (lambda fig: plot_residuals(record, residuals, noise_floor=0.005,
                                                 fig=fig), N_LINKS),
        "corner": (lambda fig: plot_corner(draws, NAMES, truths=[1.0, -2.0, 5.0], fig=fig),
                   len(NAMES) ** 2),
        "traces": (lambda fig: plot_traces(chain, NAMES, burn=50, fig=fig), len(NAMES)),
        "autocorrelation": (lambda fig: plot_autocorrelation(chain, NAMES, fig=fig),
                            len(NAMES)),
        "correlation": (lambda fig: plot_correlation(corr, ["a", "b", "c", "d"], fig=fig),
                        2),  # the matrix and its colorbar
        "eigenspectrum": (lambda fig: plot_eigenspectrum(REL_SDS, EIGEN_LABELS, fig=fig),
                          1),
        "bifurcation": (lambda fig: plot_bifurcation(sweep, fig=fig), N_LINKS + 1),
        "reference_response": (lambda fig: plot_reference_response(
            record, best, t_window=(0.0, 3.0), fig=fig), N_LINKS),
    }


PLOTS = ["record", "predictive", "residuals", "corner", "traces", "autocorrelation",
         "correlation", "eigenspectrum", "bifurcation", "reference_response"]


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


@pytest.mark.parametrize("name", ["record", "traces", "correlation", "eigenspectrum",
                                  "bifurcation"])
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
    modules = ", ".join(f"bayespend.report.{name}" for name in PLOT_MODULES)
    code = f"import sys, bayespend, {modules}; print('matplotlib' in sys.modules)"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            check=True)
    assert result.stdout.strip() == "False"


# --------------------------------------------------------------------------- records

@pytest.fixture(scope="module")
def fine_simulation(reference_mu, drive_04hz):
    """The reference rig at 0.4 Hz over 0-4 s, on a finer grid (401 points) than `record`."""
    return bp.simulate(reference_mu, drive_04hz, np.linspace(0.0, 4.0, 401))


def test_plot_record_draws_measurement_and_simulation_in_degrees(record, fine_simulation):
    # the simulation on a finer grid than the record: only its points in the window are drawn
    simulation = fine_simulation
    fine = simulation.times
    fig = plot_record(record, simulation=simulation)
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
    fig = plot_record(record, t_window=(1.0, 2.0))
    for i, ax in enumerate(fig.axes):
        (measured,) = lines_labelled(ax, "measurement")
        shown = (record.times >= 1.0) & (record.times <= 2.0)
        np.testing.assert_allclose(measured.get_xdata(), record.times[shown])
        np.testing.assert_allclose(measured.get_ydata(), np.rad2deg(record.angles[shown, i]))
    with pytest.raises(ValueError, match="t_window"):
        plot_record(record, t_window=(50.0, 60.0))


def test_plot_predictive_draws_measurement_best_and_quantile_bands(record, best, bands):
    levels = (0.5, 0.9)
    fig = plot_predictive(record, best=best, bands=bands, levels=levels)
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


def test_plot_predictive_about_the_best_fit_shows_bands_of_the_noise_under_the_data(record,
                                                                                   best, rng):
    # Issue 27: on a swing of tens of degrees, bands as wide as the noise
    # (0.1 deg) were invisible under the lines.  About the best fit they
    # fill the panel: the 90 % band of predictive draws with noise spans a
    # good part of the axis, under the measurement.
    noise = np.deg2rad(0.1)
    swing = best + np.deg2rad(60.0) * np.sin(record.times)[:, None]
    measured = bp.Record(times=record.times, angles=swing + rng.normal(0.0, noise, swing.shape))
    draws = swing[None] + rng.normal(0.0, noise, (40,) + swing.shape)
    fig = plot_predictive(measured, best=swing, bands=draws, about_best=True)
    for i, ax in enumerate(fig.axes):
        (points,) = lines_labelled(ax, "measurement")
        np.testing.assert_allclose(points.get_ydata(), np.rad2deg(measured.angles[:, i]
                                                                  - swing[:, i]))
        assert points.get_linestyle() == "None" and points.get_marker() == "."
        shaded = {c.get_label(): c for c in ax.collections}
        low, high = band_edges(shaded["90% band"], record.times)
        expected = np.quantile(np.rad2deg(draws[:, :, i] - swing[None, :, i]), [0.05, 0.95],
                               axis=0)
        np.testing.assert_allclose(low, expected[0])
        np.testing.assert_allclose(high, expected[1])
        assert all(c.get_zorder() < points.get_zorder() for c in ax.collections)
        y_low, y_high = ax.get_ylim()
        assert np.mean(high - low) > 0.3 * (y_high - y_low)
        (zero,) = lines_labelled(ax, "best fit")
        assert np.all(np.asarray(zero.get_ydata()) == 0)
    # Drawn as angles, the same band is under 1 % of the axis: what the page showed before.
    plain = plot_predictive(measured, best=swing, bands=draws).axes[0]
    low, high = band_edges({c.get_label(): c for c in plain.collections}["90% band"],
                           record.times)
    assert np.mean(high - low) < 0.01 * np.ptp(plain.get_ylim())
    with pytest.raises(ValueError, match="about_best"):
        plot_predictive(measured, bands=draws, about_best=True)


def test_plot_predictive_t_window_and_shapes(record, best, bands, fine_simulation):
    fig = plot_predictive(record, best=best, bands=bands, t_window=(0.5, 1.5))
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
    fig = plot_predictive(record, bands=failed, levels=(0.9,))
    low, high = band_edges(fig.axes[1].collections[0], record.times)
    expected = np.quantile(np.rad2deg(bands[1:, :, 1]), [0.05, 0.95], axis=0)
    np.testing.assert_allclose(low, expected[0])
    np.testing.assert_allclose(high, expected[1])
    # a SimulationResult as the best fit, on its own grid
    simulation = fine_simulation
    fine = simulation.times
    fig = plot_predictive(record, best=simulation, t_window=(0.5, 1.5))
    (fitted,) = lines_labelled(fig.axes[2], "best fit")
    in_window = (fine >= 0.5) & (fine <= 1.5)
    np.testing.assert_allclose(fitted.get_xdata(), fine[in_window])
    np.testing.assert_allclose(fitted.get_ydata(), np.rad2deg(simulation.angles[in_window, 2]))
    fig = plot_predictive(record)  # measurement only
    assert [len(ax.lines) for ax in fig.axes] == [1] * N_LINKS
    with pytest.raises(ValueError, match="bands"):
        plot_predictive(record, bands=bands[:, :-1])
    with pytest.raises(ValueError, match="best"):
        plot_predictive(record, best=best[:, :2])
    with pytest.raises(ValueError, match="levels"):
        plot_predictive(record, bands=bands, levels=(0.5, 1.5))


def test_plot_residuals_in_degrees_with_noise_floor_per_channel(record, best):
    residuals = record.angles - best
    floor = np.array([0.001, 0.002, 0.004])
    fig = plot_residuals(record, residuals, noise_floor=floor)
    for i, ax in enumerate(fig.axes):
        (drawn,) = lines_labelled(ax, "residual")
        np.testing.assert_allclose(drawn.get_ydata(), np.rad2deg(residuals[:, i]))
        (upper,) = lines_labelled(ax, "+2 sd")
        (lower,) = lines_labelled(ax, "-2 sd")
        np.testing.assert_allclose(upper.get_ydata(), 2 * np.rad2deg(floor[i]))
        np.testing.assert_allclose(lower.get_ydata(), -2 * np.rad2deg(floor[i]))
    fig = plot_residuals(record, residuals)
    assert all(not lines_labelled(ax, "+2 sd") for ax in fig.axes)
    with pytest.raises(ValueError, match="residuals"):
        plot_residuals(record, residuals[:-1])


# --------------------------------------------------------------------------- chaos

def test_plot_bifurcation_section_points_and_exponents(sweep):
    fig = plot_bifurcation(sweep)
    assert len(fig.axes) == N_LINKS + 1
    for i, ax in enumerate(fig.axes[:-1]):
        section_y = np.concatenate([line.get_ydata() for line in ax.lines])
        np.testing.assert_allclose(np.sort(section_y), np.sort(np.rad2deg(np.concatenate(
            [p.section_angles[:, i] for p in sweep]))))
    (periodic,) = lines_labelled(fig.axes[-1], "periodic")
    (cloud,) = lines_labelled(fig.axes[-1], "not periodic")
    np.testing.assert_array_equal(periodic.get_xdata(), [0.4])
    np.testing.assert_array_equal(periodic.get_ydata(), [sweep[0].lyapunov])
    np.testing.assert_array_equal(cloud.get_ydata(), [sweep[1].lyapunov])
    with pytest.raises(ValueError, match="empty"):
        plot_bifurcation([])


def test_plot_reference_response_draws_simulation_over_measurement(reference_run_06hz):
    record, simulated = reference_run_06hz
    fig = plot_reference_response(record, simulated, title="0.6 Hz")
    assert len(fig.axes) == 3
    for i, ax in enumerate(fig.axes):
        measured, model = ax.lines
        assert measured.get_label() == "measurement" and model.get_label() == "simulation"
        assert model.get_zorder() >= measured.get_zorder()
        x = model.get_xdata()
        assert x[0] == pytest.approx(200.0) and x[-1] == pytest.approx(300.0)
        np.testing.assert_allclose(model.get_ydata(), np.rad2deg(simulated[20000:, i]))
    assert fig.axes[0].get_title(loc="left") == "0.6 Hz"
    with pytest.raises(ValueError, match="simulated_angles"):
        plot_reference_response(record, simulated[:, :2])


# --------------------------------------------------------------------------- samples

def test_plot_corner_labels_truths_and_ranges(chain):
    draws = chain.reshape(-1, 3)
    truths = [1.0, -2.0, 5.0]
    fig = plot_corner(draws, NAMES, truths=truths)
    axes = np.array(fig.axes).reshape(3, 3)
    assert [axes[-1, j].get_xlabel() for j in range(3)] == NAMES
    assert [axes[i, 0].get_ylabel() for i in range(1, 3)] == NAMES[1:]
    for j in range(3):
        # the 1-d histograms span the data, and the truth is marked on them
        np.testing.assert_allclose(axes[j, j].get_xlim(), [draws[:, j].min(), draws[:, j].max()])
        assert any(np.allclose(line.get_xdata(), truths[j]) for line in axes[j, j].lines)
    with pytest.raises(ValueError, match="names"):
        plot_corner(draws, NAMES[:2])


def test_a_narrow_posterior_gets_no_tick_offset_over_its_neighbours():
    # The demo's N12 (sd 9e-6 about 0.1176) printed "1e-5+1.176e-1" over the
    # label of the panel below.
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    draws = np.random.default_rng(8).normal([0.11764, 3.0, -2.0], [9e-6, 0.1, 0.2], (2000, 3))
    fig = plot_corner(draws, NAMES)
    FigureCanvasAgg(fig).draw()
    offsets = [axis.get_offset_text().get_text() for ax in fig.axes
               for axis in (ax.xaxis, ax.yaxis)]
    assert offsets == [""] * len(offsets)
    axes = np.array(fig.axes).reshape(3, 3)
    labels = [t.get_text() for t in axes[-1, 0].get_xticklabels() if t.get_text()]
    # The labels are the values themselves, not their distance from an offset.
    values = [float(label.replace("\N{MINUS SIGN}", "-")) for label in labels]
    assert labels and all(abs(v - 0.11764) < 1e-4 for v in values), labels


def test_plot_traces_one_line_per_walker(chain):
    n_steps, n_walkers, n_dim = chain.shape
    fig = plot_traces(chain, NAMES)
    assert len(fig.axes) == n_dim
    for d, ax in enumerate(fig.axes):
        (walkers,) = ax.collections
        segments = walkers.get_segments()
        assert len(segments) == n_walkers
        for w, segment in enumerate(segments):
            np.testing.assert_array_equal(segment[:, 0], np.arange(n_steps))
            np.testing.assert_array_equal(segment[:, 1], chain[:, w, d])
        assert ax.get_ylabel() == NAMES[d]
        # The axes are scaled to the walkers (a collection is not autoscaled by itself).
        lo, hi = ax.get_ylim()
        assert lo <= chain[:, :, d].min() and hi >= chain[:, :, d].max()
        assert hi - lo < 2 * np.ptp(chain[:, :, d])
    fig = plot_traces(chain, NAMES, burn=40)
    for ax in fig.axes:
        assert len(ax.lines) == 1
        (burn,) = lines_labelled(ax, "burn-in")
        np.testing.assert_array_equal(burn.get_xdata(), [40, 40])
    with pytest.raises(ValueError, match="chain"):
        plot_traces(chain[:, :, 0], NAMES)


def test_stacked_y_labels_line_up_clear_of_every_tick_label(chain):
    # Tick labels of very different widths (0.0000 against 0): the labels
    # still share one x, left of the widest tick label of all the panels,
    # after constrained layout has placed the axes.
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    scaled = chain * np.logspace(-5, 1, chain.shape[2])
    fig = plot_traces(scaled, NAMES)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    labels = [ax.yaxis.label.get_window_extent(renderer) for ax in fig.axes]
    ticks = [min(t.get_window_extent(renderer).x0 for t in ax.get_yticklabels() if t.get_text())
             for ax in fig.axes]
    assert max(ticks) - min(ticks) > 10  # widths differ: a test of the alignment
    right_edges = [box.x1 for box in labels]
    assert max(right_edges) - min(right_edges) < 0.5  # pixels
    assert max(right_edges) <= min(ticks)


def test_plot_autocorrelation_walker_mean_function_and_tau(chain):
    n_steps, n_walkers, n_dim = chain.shape
    taus = integrated_time(chain, tol=0)
    fig = plot_autocorrelation(chain, NAMES, max_lag=40)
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
               for ax in plot_autocorrelation(chain, NAMES, log_lag=True).axes)
    default = plot_autocorrelation(chain, NAMES)
    assert len(default.axes[0].lines[0].get_xdata()) - 1 == min(
        n_steps - 1, max(50, int(np.ceil(10 * taus.max()))))
    with pytest.raises(ValueError, match="max_lag"):
        plot_autocorrelation(chain, NAMES, max_lag=n_steps)
    # A parameter that never moved has no tau (NaN): the others still set the lags.
    stuck = chain.copy()
    stuck[:, :, 0] = 1.0
    fig = plot_autocorrelation(stuck, NAMES)
    assert len(fig.axes[1].lines[0].get_xdata()) - 1 == min(
        n_steps - 1, max(50, int(np.ceil(10 * np.nanmax(taus[1:])))))
    # None moved: the shortest default, not a crash (it once raised "cannot
    # convert float NaN to integer").
    fig = plot_autocorrelation(np.ones_like(chain), NAMES)
    assert len(fig.axes[0].lines[0].get_xdata()) - 1 == min(n_steps - 1, 50)


# --------------------------------------------------------------------------- covariance

def test_plot_correlation_image_is_the_matrix_on_a_fixed_scale(corr):
    names = ["a", "b", "c", "d"]
    fig = plot_correlation(corr, names)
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
        fig = plot_correlation(np.eye(n), [f"p{i}" for i in range(n)])
        assert len(fig.axes[0].texts) == n_texts
    with pytest.raises(ValueError, match="square"):
        plot_correlation(np.ones((2, 3)), ["a", "b"])


def test_plot_eigenspectrum_log_points_stiffest_first():
    fig = plot_eigenspectrum(REL_SDS, EIGEN_LABELS)
    (ax,) = fig.axes
    assert ax.get_yscale() == "log"
    points = ax.lines[0]
    order = np.argsort(REL_SDS)
    np.testing.assert_array_equal(points.get_xdata(), np.arange(REL_SDS.size))
    np.testing.assert_array_equal(points.get_ydata(), REL_SDS[order])
    # each label stays with its own value
    assert [t.get_text() for t in ax.get_xticklabels()] == [EIGEN_LABELS[k] for k in order]
    unlabelled = plot_eigenspectrum(np.sort(REL_SDS)).axes[0]
    np.testing.assert_array_equal(unlabelled.lines[0].get_ydata(), np.sort(REL_SDS))
    assert [t.get_text() for t in unlabelled.get_xticklabels()] == ["1", "2", "3", "4"]
    with pytest.raises(ValueError, match="positive"):
        plot_eigenspectrum([1.0, 0.0])


# --------------------------------------------------------------------------- residual diagnostics

DIAG_DT = 0.01
DIAG_N = 1500
DRIVE_FREQ = 1.25
FLOOR_SD = 0.002  # rad


@pytest.fixture
def diagnostics():
    """A misfit fit: times, residuals, record angles, simulated angles, drive (3 links).

    The residuals are white noise of sd FLOOR_SD plus, in channel 1 only, a
    sinusoid at the drive frequency: the analysis detects it and flags
    harmonic 1 there.
    """
    rng = np.random.default_rng(7)
    times = np.arange(DIAG_N) * DIAG_DT
    phase = 2 * np.pi * DRIVE_FREQ * times
    sim = np.column_stack([0.3 * np.sin(phase + k) for k in range(N_LINKS)])
    noise = rng.normal(0.0, FLOOR_SD, sim.shape)
    misfit = np.zeros_like(sim)
    misfit[:, 0] = 0.004 * np.sin(phase)
    angles = sim + misfit + noise
    return times, angles - sim, angles, sim, np.sin(phase)


@pytest.fixture
def analysis(diagnostics):
    times, residuals, angles, sim, drive = diagnostics
    return rd.analyse_residuals(times, residuals, record_angles=angles, angles_sim=sim,
                                drive=drive, drive_freq=DRIVE_FREQ)


CAUSES = [
    {"effect": "coulomb_friction", "where": "joint 2", "score": 40.0, "delta_bic": -120.5,
     "explained_fraction": 0.8},
    {"effect": "forcing_lag", "where": "drive", "score": 3.0, "delta_bic": None,
     "explained_fraction": 0.3},
    {"effect": "quadratic_drag", "where": "link 3", "score": 0.2, "delta_bic": 4.2,
     "explained_fraction": 0.05},
]


@pytest.fixture
def diagnostic_builders(diagnostics, analysis):
    times, residuals = diagnostics[:2]
    return {
        "residual_autocorrelation": (
            lambda fig: plot_residual_autocorrelation(residuals, fig=fig), N_LINKS),
        "residual_spectrum": (
            lambda fig: plot_residual_spectrum(times, residuals, drive_freq=DRIVE_FREQ,
                                               noise_floor=FLOOR_SD, fig=fig), N_LINKS),
        "cross_correlations": (
            lambda fig: plot_cross_correlations(analysis.cross, fig=fig), N_LINKS),
        "residual_analysis": (
            lambda fig: plot_residual_analysis(times, residuals, analysis, fig=fig),
            3 * N_LINKS),
        "causes": (lambda fig: plot_causes(CAUSES, fig=fig), 2),
    }


DIAGNOSTIC_PLOTS = ["residual_autocorrelation", "residual_spectrum", "cross_correlations",
                    "residual_analysis", "causes"]


@pytest.mark.parametrize("name", DIAGNOSTIC_PLOTS)
def test_diagnostic_plots_new_and_given_figures(diagnostic_builders, name, tmp_path):
    from matplotlib import pyplot

    before = pyplot.get_fignums()
    draw, n_axes = diagnostic_builders[name]
    fig = draw(None)
    assert isinstance(fig, Figure)
    assert len(fig.axes) == n_axes
    given = Figure(layout="constrained")
    assert draw(given) is given
    assert draw(given) is given  # drawn into again: the axes are reused, not stacked
    assert len(given.axes) == n_axes
    path = tmp_path / f"{name}.png"
    fig.savefig(path, dpi=30)
    assert path.read_bytes()[:8] == PNG_HEADER
    crowded = Figure()
    crowded.subplots(5, 5)
    with pytest.raises(ValueError, match="axes"):
        draw(crowded)
    assert pyplot.get_fignums() == before


def test_plot_residual_autocorrelation_curve_and_white_band(diagnostics):
    residuals = diagnostics[1]
    n = residuals.shape[0]
    fig = plot_residual_autocorrelation(residuals, max_lag=30)
    assert len(fig.axes) == N_LINKS
    for i, ax in enumerate(fig.axes):
        (curve,) = lines_labelled(ax, "autocorrelation")
        np.testing.assert_array_equal(curve.get_xdata(), np.arange(31))
        np.testing.assert_allclose(curve.get_ydata(),
                                   whiteness.autocorrelation(residuals[:, i], max_lag=30))
        (upper,) = lines_labelled(ax, "+1.96/sqrt(n)")
        (lower,) = lines_labelled(ax, "-1.96/sqrt(n)")
        np.testing.assert_allclose(upper.get_ydata(), 1.96 / np.sqrt(n))
        np.testing.assert_allclose(lower.get_ydata(), -1.96 / np.sqrt(n))
    # the misfit channel is outside the band at lag 1, a white one inside
    acf = [lines_labelled(ax, "autocorrelation")[0].get_ydata() for ax in fig.axes]
    assert acf[0][1] > 1.96 / np.sqrt(n) and abs(acf[1][1]) < 1.96 / np.sqrt(n)
    # default lags, a single channel, bad input
    assert len(plot_residual_autocorrelation(residuals).axes[0].lines[-1].get_xdata()) == 51
    assert len(plot_residual_autocorrelation(residuals[:20, 0]).axes) == 1
    short = plot_residual_autocorrelation(residuals[:20])
    assert len(lines_labelled(short.axes[0], "autocorrelation")[0].get_xdata()) == 20
    for bad in (0, n, 2.5, True):
        with pytest.raises(ValueError, match="max_lag"):
            plot_residual_autocorrelation(residuals, max_lag=bad)
    with pytest.raises(ValueError, match="residuals"):
        plot_residual_autocorrelation(residuals[None])
    with pytest.raises(ValueError, match="finite"):
        plot_residual_autocorrelation(np.full((10, 2), np.nan))


def test_white_noise_psd_level_matches_the_spectrum_of_white_noise():
    # 4096 samples -> Welch with 7 half-overlapping segments of 1024.  The mean
    # of the PSD over the 511 interior bins estimates 2 s^2 dt with a relative
    # sd of 2.5 % (measured on 600 simulated channels; about sqrt(2 / n), the
    # precision of a variance from n samples): 10 % is 4 sd.  A level off by
    # the factor 2 of a two-sided density would be off by 50 %.
    n, dt, sd = 4096, 0.01, np.array([0.01, 0.003])
    times = np.arange(n) * dt
    noise = np.random.default_rng(1).normal(0.0, sd, (n, 2))
    np.testing.assert_allclose(whiteness.white_noise_psd(sd, dt), 2 * sd ** 2 * dt)
    _, power = whiteness.residual_spectrum(noise, times)
    np.testing.assert_allclose(power[1:-1].mean(axis=0), whiteness.white_noise_psd(sd, dt), rtol=0.1)
    fig = plot_residual_spectrum(times, noise, noise_floor=sd)
    for i, ax in enumerate(fig.axes):
        (level,) = lines_labelled(ax, "white noise at floor")
        (spectrum,) = lines_labelled(ax, "spectrum")
        np.testing.assert_allclose(level.get_ydata(), 2 * np.rad2deg(sd[i]) ** 2 * dt)
        np.testing.assert_allclose(np.mean(spectrum.get_ydata()[:-1]), level.get_ydata()[0],
                                   rtol=0.1)
    with pytest.raises(ValueError, match="dt"):
        whiteness.white_noise_psd(0.01, 0.0)


def test_plot_residual_spectrum_draws_welch_power_harmonics_and_floor(diagnostics):
    times, residuals = diagnostics[:2]
    floor = np.array([0.001, 0.002, 0.003])
    fig = plot_residual_spectrum(times, residuals, drive_freq=DRIVE_FREQ, noise_floor=floor)
    # the segments of analyse_residuals: 8 drive periods at the median spacing
    dt = float(np.median(np.diff(times)))
    nperseg = min(DIAG_N, max(256, DIAG_N // 4, int(np.ceil(8 / (DRIVE_FREQ * dt)))))
    freqs, power = whiteness.residual_spectrum(residuals, times, nperseg=nperseg)
    nyquist = 0.5 / DIAG_DT
    expected_harmonics = [h * DRIVE_FREQ for h in range(1, 11) if h * DRIVE_FREQ <= nyquist]
    for i, ax in enumerate(fig.axes):
        assert ax.get_yscale() == "log"
        (spectrum,) = lines_labelled(ax, "spectrum")
        np.testing.assert_allclose(spectrum.get_xdata(), freqs[1:])
        np.testing.assert_allclose(spectrum.get_ydata(), np.rad2deg(np.rad2deg(power[1:, i])))
        marks = lines_labelled(ax, "drive harmonic")
        np.testing.assert_allclose([m.get_xdata()[0] for m in marks], expected_harmonics)
        (level,) = lines_labelled(ax, "white noise at floor")
        np.testing.assert_allclose(level.get_ydata(), 2 * np.rad2deg(floor[i]) ** 2 * dt)
    # harmonics beyond Nyquist are not drawn, nor anything without drive_freq / floor
    fig = plot_residual_spectrum(times, residuals, drive_freq=20.0)
    assert [m.get_xdata()[0] for m in lines_labelled(fig.axes[0], "drive harmonic")] == [20.0,
                                                                                         40.0]
    bare = plot_residual_spectrum(times, residuals)
    assert [line.get_label() for line in bare.axes[0].lines] == ["spectrum"]
    flagged = np.zeros((10, N_LINKS), bool)
    flagged[1, 2] = True
    fig = plot_residual_spectrum(times, residuals, drive_freq=DRIVE_FREQ, flagged=flagged)
    (mark,) = lines_labelled(fig.axes[2], "flagged harmonic")
    assert mark.get_xdata()[0] == 2 * DRIVE_FREQ and not lines_labelled(fig.axes[0],
                                                                        "flagged harmonic")
    with pytest.raises(ValueError, match="residuals"):
        plot_residual_spectrum(times[:-1], residuals)
    with pytest.raises(ValueError, match="noise_floor"):
        plot_residual_spectrum(times, residuals, noise_floor=[0.1, 0.2])
    with pytest.raises(ValueError, match="noise_floor"):
        plot_residual_spectrum(times, residuals, noise_floor=-0.1)
    with pytest.raises(ValueError, match="drive_freq"):
        plot_residual_spectrum(times, residuals, drive_freq=0.0)
    with pytest.raises(ValueError, match="flagged"):
        plot_residual_spectrum(times, residuals, flagged=flagged)
    with pytest.raises(ValueError, match="times"):
        plot_residual_spectrum(times[::-1], residuals)


def _cross(max_abs, value, lag, names, n_samples=400):
    return regressors.CrossCorrelations(names=names, max_abs=np.array(max_abs, float),
                                        value=np.array(value, float), lag=np.array(lag),
                                        max_lag=5, n_samples=n_samples)


def test_plot_cross_correlations_top_regressors_by_max_abs():
    names = ["drive", "omega1", "psi1", "const", "sign(omega1)"]
    cross = _cross(max_abs=[[0.1, 0.5, 0.3, np.nan, 0.05], [0.02, 0.01, 0.03, np.nan, 0.9]],
                   value=[[0.1, -0.5, 0.3, np.nan, -0.05], [0.02, -0.01, 0.03, np.nan, 0.9]],
                   lag=[[0, 2, 0, 0, 0], [0, 0, -1, 0, 0]], names=names)
    fig = plot_cross_correlations(cross, top=3)
    assert len(fig.axes) == 2
    expected = [(["omega1 (lag +2)", "psi1", "drive"], [-0.5, 0.3, 0.1]),
                (["sign(omega1)", "psi1 (lag -1)", "drive"], [0.9, 0.03, 0.02])]
    for ax, (labels, values) in zip(fig.axes, expected):
        (bars,) = ax.containers
        assert bars.get_label() == "correlation"
        # largest on top: y from top - 1 down to 0, in the order of max_abs
        ys = [p.get_y() + p.get_height() / 2 for p in bars.patches]
        np.testing.assert_allclose(ys, [2, 1, 0])
        np.testing.assert_allclose([p.get_width() for p in bars.patches], values)
        ticks = dict(zip(ax.get_yticks(), (t.get_text() for t in ax.get_yticklabels())))
        assert [ticks[y] for y in (2, 1, 0)] == labels
        (upper,) = lines_labelled(ax, "+white level")
        (lower,) = lines_labelled(ax, "-white level")
        np.testing.assert_allclose(upper.get_xdata(), cross.white_level)
        np.testing.assert_allclose(lower.get_xdata(), -cross.white_level)
        assert cross.white_level == pytest.approx(4 / np.sqrt(400))
    # beyond the white level dark, within it grey
    colors = [p.get_facecolor() for p in fig.axes[1].containers[0].patches]
    assert colors[0] != colors[1] == colors[2]
    # fewer non-constant regressors than top; lags in seconds
    fig = plot_cross_correlations(cross, top=10, dt=0.01)
    assert len(fig.axes[0].containers[0].patches) == 4
    assert "psi1 (lag -0.01 s)" in [t.get_text() for t in fig.axes[1].get_yticklabels()]
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="top"):
            plot_cross_correlations(cross, top=bad)
    with pytest.raises(ValueError, match="CrossCorrelations"):
        plot_cross_correlations({"names": names})


def test_plot_residual_analysis_combines_the_three_diagnostics(diagnostics, analysis):
    times, residuals, angles = diagnostics[:3]
    assert analysis.discrepancy_detected and analysis.harmonics.flagged[0, 0]
    fig = plot_residual_analysis(times, residuals, analysis)
    assert len(fig.subfigs) == 3 and [len(s.axes) for s in fig.subfigs] == [N_LINKS] * 3
    acf_axes, spectrum_axes, cross_axes = (s.axes for s in fig.subfigs)
    assert all(lines_labelled(ax, "autocorrelation") for ax in acf_axes)
    for i, ax in enumerate(spectrum_axes):
        (level,) = lines_labelled(ax, "white noise at floor")
        np.testing.assert_allclose(level.get_ydata(),
                                   2 * np.rad2deg(analysis.noise_floor[i]) ** 2 * analysis.dt)
        flagged = [m.get_xdata()[0] for m in lines_labelled(ax, "flagged harmonic")]
        harmonics = analysis.harmonics
        np.testing.assert_allclose(flagged, harmonics.freqs[harmonics.flagged[:, i]])
    assert lines_labelled(spectrum_axes[0], "flagged harmonic")
    for i, ax in enumerate(cross_axes):
        strongest = analysis.cross.strongest(i)
        (bars,) = ax.containers
        assert bars.patches[0].get_width() == pytest.approx(strongest[1])
    assert "discrepancy detected in channel(s) 1" in fig.get_suptitle()
    # without regressors or drive frequency: two columns, no harmonic marks
    plain = rd.analyse_residuals(times, residuals, record_angles=angles)
    fig = plot_residual_analysis(times, residuals, plain)
    assert len(fig.subfigs) == 2 and len(fig.axes) == 2 * N_LINKS
    assert not lines_labelled(fig.subfigs[1].axes[0], "drive harmonic")
    with pytest.raises(ValueError, match="subfigures"):  # a figure of the other layout
        plot_residual_analysis(times, residuals, analysis, fig=fig)
    with pytest.raises(ValueError, match="shape"):
        plot_residual_analysis(times, residuals[:, :2], analysis)
    with pytest.raises(ValueError, match="ResidualAnalysis"):
        plot_residual_analysis(times, residuals, analysis.cross)


def test_plot_causes_bars_in_the_order_given():
    fig = plot_causes(CAUSES)
    ax_fraction, ax_score = fig.axes
    labels = [f"{c['effect']} @ {c['where']}" for c in CAUSES]
    ticks = dict(zip(ax_fraction.get_yticks(), (t.get_text() for t in
                                                 ax_fraction.get_yticklabels())))
    assert [ticks[y] for y in (2, 1, 0)] == labels  # the first given on top
    for ax, key, label in ((ax_fraction, "explained_fraction", "explained fraction"),
                           (ax_score, "score", "score")):
        (bars,) = ax.containers
        assert bars.get_label() == label
        np.testing.assert_allclose([p.get_y() + p.get_height() / 2 for p in bars.patches],
                                   [2, 1, 0])
        np.testing.assert_allclose([p.get_width() for p in bars.patches],
                                   [c[key] for c in CAUSES])
    assert ax_score.get_xscale() == "log"
    # the delta BIC of the refitted candidates, at their bars
    annotations = {t.get_position()[1]: t.get_text() for t in ax_fraction.texts}
    assert annotations == {2: "ΔBIC = -120", 0: "ΔBIC = 4.2"}
    # refitted and not refitted bars differ
    colors = [p.get_facecolor() for p in ax_fraction.containers[0].patches]
    assert colors[0] == colors[2] != colors[1]
    with pytest.raises(ValueError, match="empty"):
        plot_causes([])
    with pytest.raises(ValueError, match="delta_bic"):
        plot_causes([{k: v for k, v in CAUSES[0].items() if k != "delta_bic"}])
    with pytest.raises(ValueError, match="score"):
        plot_causes([dict(CAUSES[0], score="high")])
    with pytest.raises(ValueError, match="dict"):
        plot_causes([("coulomb_friction", "joint 2")])


def test_a_slow_drift_under_the_noise_shows_in_the_residual_figure():
    # A 300-s record at 100 Hz, noise 0.1 deg, and a drift of 0.05 deg (a
    # slow sine) that a line through 30,001 samples hides in a solid block.
    # The figure's running mean must follow the drift: its window of 150
    # samples leaves 0.1 / sqrt(150) = 0.008 deg of noise.  Its rms error is
    # then 0.008 (bound 0.012, 1.5x); its largest error, over the 200
    # independent windows of the record, stays under 4 such sd (0.033 deg,
    # exceeded with probability 200 * 6e-5 = 1 %).
    rng = np.random.default_rng(11)
    times = np.arange(30001) * 0.01
    drift = 0.05 * np.sin(2 * np.pi * times / 100.0)  # deg
    residuals = np.deg2rad(drift[:, None] + rng.normal(0.0, 0.1, (times.size, N_LINKS)))
    record = bp.Record(times=times, angles=np.zeros((times.size, N_LINKS)))
    fig = plot_residuals(record, residuals, noise_floor=np.deg2rad(0.1))
    for i, ax in enumerate(fig.axes):
        (raw,) = lines_labelled(ax, "residual")
        np.testing.assert_allclose(raw.get_ydata(), np.rad2deg(residuals[:, i]))
        (mean,) = lines_labelled(ax, "running mean")
        t, m = mean.get_xdata(), mean.get_ydata()
        assert 500 < t.size < 2000  # a light line, not the 30,001 samples again
        expected = 0.05 * np.sin(2 * np.pi * t / 100.0)
        assert np.sqrt(np.mean((m - expected) ** 2)) < 0.012
        assert np.max(np.abs(m - expected)) < 0.033
        assert np.ptp(m) > 0.08  # the drift's 0.1 deg swing is resolved
        # The band: one running sd, about the noise's 0.1 deg.
        (band,) = [c for c in ax.collections if c.get_label() == "running sd"]
        lower, upper = band.get_paths()[0].vertices[:, 1].min(), band.get_paths()[0].vertices[:, 1].max()
        assert lower < np.min(m) - 0.08 and upper > np.max(m) + 0.08
    # A short series is one plain line, as before.
    short = bp.Record(times=times[:500], angles=np.zeros((500, N_LINKS)))
    fig = plot_residuals(short, residuals[:500])
    assert all(not lines_labelled(ax, "running mean") for ax in fig.axes)


def test_running_mean_and_sd_equal_the_windows_computed_directly():
    values = np.random.default_rng(5).normal(3.0, 0.2, 400)  # an offset the sums must not lose
    centre, mean, sd = whiteness.running_mean_sd(values, 25)
    windows = np.lib.stride_tricks.sliding_window_view(values, 25)
    np.testing.assert_array_equal(centre, np.arange(windows.shape[0]) + 12)
    np.testing.assert_allclose(mean, windows.mean(axis=1), rtol=0, atol=1e-13)
    np.testing.assert_allclose(sd, windows.std(axis=1, ddof=1), rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="window"):
        whiteness.running_mean_sd(values, 1)
