"""Every figure a page shows has text a person can read at the page's width (issue 27).

Each plot is drawn at the size of a real run (the triple's 12 parameters and
sigma, three links, a diagnosis of a dozen candidates) and measured with
:func:`bayespend.report.html.smallest_text`: the text's height as the page
shows it, after a figure wider than the column is shrunk to it.  The floor
is 9 pt, 12 CSS px (:data:`~bayespend.report.html.MIN_TEXT_PX`).  A plot that
is drawn wider, or labelled smaller, fails here by name.
"""

import numpy as np
import pytest

import bayespend as bp
from bayespend.analysis import residuals as rd
from bayespend.analysis.diagnosis_power import PowerResult
from bayespend.analysis.sbc import SBCResult
from bayespend.report.calibration_plots import plot_power_curves, plot_rank_histograms
from bayespend.report.chaos_plots import plot_bifurcation, plot_reference_response
from bayespend.report.diagnosis_plots import plot_causes, plot_heldout, plot_path
from bayespend.report.html import COLUMN_PX, DPI, MIN_TEXT_PX, smallest_text
from bayespend.report.identifiability_plots import (
    plot_correlation,
    plot_eigenspectrum,
    plot_identifiability,
)
from bayespend.report.posterior_plots import plot_autocorrelation, plot_corner, plot_traces
from bayespend.report.record_plots import plot_fit, plot_predictive, plot_record
from bayespend.report.residual_plots import plot_residual_analysis, plot_residuals
from bayespend.simulation.chaos import SweepPoint

pytestmark = pytest.mark.files

#: The labels a run of the triple gives the corner plot: its 12 parameters and sigma, with units.
NAMES = ["B1 (kg m^2)", "B2 (kg m^2)", "B3 (kg m^2)", "N12 (kg m^2)", "N13 (kg m^2)",
         "N23 (kg m^2)", "M1 (kg m^2/s^2)", "M2 (kg m^2/s^2)", "M3 (kg m^2/s^2)",
         "c1 (kg m^2/s)", "c2 (kg m^2/s)", "c3 (kg m^2/s)", "sigma (deg)"]
SHORT = [name.split(" ")[0] for name in NAMES]
N_LINKS = 3


@pytest.fixture(scope="module")
def inputs():
    rng = np.random.default_rng(27)
    n = len(NAMES)
    times = np.arange(30_000) * 0.01  # a 300-s record at 100 Hz
    angles = np.sin(np.outer(times, [0.6, 0.9, 1.3]))
    record = bp.Record(times=times, angles=angles + rng.normal(0.0, 0.003, angles.shape))
    chain = 1.0 + np.cumsum(rng.standard_normal((300, 2 * n, n)), axis=0) * 1e-3
    draws = chain[-40:].reshape(-1, n)  # 1040 draws: corner's contours of 5000 took 6 s
    residuals = record.angles - angles
    analysis = rd.analyse_residuals(times, residuals, record_angles=record.angles,
                                    angles_sim=angles, drive=np.sin(0.6 * times),
                                    drive_freq=0.6 / (2 * np.pi))
    causes = [{"effect": effect, "where": where, "score": 10.0 ** -k, "delta_bic": -10.0 * k,
               "explained_fraction": 0.9 / (k + 1)}
              for k, (effect, where) in enumerate(
                  [(e, f"joint {j}") for e in ("coulomb_friction", "quadratic_drag",
                                               "stiction_band", "torque_bias") for j in (1, 2, 3)])]
    path = [{"parameter": p, "misfit": 30.0 / (k + 1), "heldout_rms": [0.004 / (k + 1)] * 3}
            for k, p in enumerate([None, "coulomb_friction[2]", "forcing_lag",
                                   "quadratic_drag[1]", "torque_bias[3]", "stiction_band[2]"])]
    ranks = rng.integers(0, 100, size=(200, n))
    sbc = SBCResult(names=SHORT, ranks=ranks, cdf=(ranks + 0.5) / 100, n_draws=99, settings={})
    cells = [{"duration": 20.0, "noise_deg": 0.1, "parameter": p, "magnitude": m, "n": 20,
              "named_right": k, "named_equivalent": 0, "named_wrong": 0, "detected": k,
              "errors": 0, "power": k / 20, "exact_power": k / 20, "detection_rate": k / 20,
              "wrong_name_rate": 0.0}
             for p in ("torque_bias[1]", "torque_bias[2]", "forcing_lag", "coulomb_friction[1]",
                       "coulomb_friction[2]", "quadratic_drag[3]", "start_angle_error[1]")
             for m, k in ((0.001, 2), (0.003, 9), (0.01, 20))]
    sweep = [SweepPoint(f, 0.1, 1, True, 1, np.tile([0.1, -0.2, 0.3], (30, 1)))
             for f in np.linspace(0.3, 0.9, 25)]
    return dict(record=record, angles=angles, chain=chain, draws=draws, residuals=residuals,
                analysis=analysis, causes=causes, path=path, sbc=sbc,
                power=PowerResult(cells=cells, clean=[], settings={}), sweep=sweep,
                corr=np.corrcoef(draws, rowvar=False))


def _eigen_labels(n):
    # What write_report passes: the rank of the direction in the page's table.
    return [f"#{k}" for k in range(1, n + 1)]


FIGURES = {
    "record": lambda d: plot_record(d["record"]),
    "fit": lambda d: plot_fit(d["record"], d["angles"], d["residuals"], noise_sd=0.003),
    "predictive": lambda d: plot_predictive(d["record"], best=d["angles"],
                                            bands=d["angles"][None] + 0.001 * np.arange(8)[:, None, None],
                                            t_window=(280.0, 300.0), about_best=True),
    "residuals": lambda d: plot_residuals(d["record"], d["residuals"], noise_floor=0.003),
    "residual_analysis": lambda d: plot_residual_analysis(d["record"].times, d["residuals"],
                                                          d["analysis"]),
    "corner": lambda d: plot_corner(d["draws"], NAMES),
    "traces": lambda d: plot_traces(d["chain"], SHORT, burn=100),
    "autocorrelation": lambda d: plot_autocorrelation(d["chain"], SHORT),
    "correlation": lambda d: plot_correlation(d["corr"], SHORT),
    "eigenspectrum": lambda d: plot_eigenspectrum(np.logspace(-4, 0, len(NAMES)),
                                                  _eigen_labels(len(NAMES))),
    "classes": lambda d: plot_identifiability(
        SHORT, dict.fromkeys(SHORT, "well_determined"), dict.fromkeys(SHORT, 0.01)),
    "causes": lambda d: plot_causes(d["causes"]),
    "heldout": lambda d: plot_heldout([0.004] * 3, [0.002] * 3, noise_floor=[0.0017] * 3,
                                      labels=("baseline", "coulomb_friction[2] free")),
    "path": lambda d: plot_path(d["path"], noise_floor=[0.0017] * 3),
    "rank_histograms": lambda d: plot_rank_histograms(d["sbc"]),
    "power_curves": lambda d: plot_power_curves(d["power"]),
    "bifurcation": lambda d: plot_bifurcation(d["sweep"]),
    "reference_response": lambda d: plot_reference_response(d["record"], d["angles"],
                                                            t_window=(200.0, 300.0)),
}


@pytest.mark.parametrize("name", FIGURES)
def test_every_text_is_at_least_9_pt_at_the_page_width(inputs, name):
    figure = FIGURES[name](inputs)
    size, text = smallest_text(figure)
    width_px = figure.get_figwidth() * DPI
    assert size >= MIN_TEXT_PX, (
        f"{name}: {text!r} is {size:.1f} px on the page (figure {width_px:.0f} px wide, "
        f"column {COLUMN_PX} px)")


def test_the_measure_sees_a_shrunk_figure():
    # The measure itself: 8 pt is 12.2 px at 110 dpi; a figure twice the
    # column's width halves it.
    from bayespend.report.figure import new_figure

    narrow = new_figure((COLUMN_PX / DPI, 2.0))
    narrow.text(0.5, 0.5, "eight points", fontsize=8)
    wide = new_figure((2 * COLUMN_PX / DPI, 2.0))
    wide.text(0.5, 0.5, "eight points", fontsize=8)
    assert smallest_text(narrow) == (pytest.approx(8 * DPI / 72), "eight points")
    assert smallest_text(wide)[0] == pytest.approx(4 * DPI / 72)
    # Text outside the figure is not on the page.
    narrow.text(5.0, 0.5, "off the page", fontsize=4)
    assert smallest_text(narrow)[1] == "eight points"
