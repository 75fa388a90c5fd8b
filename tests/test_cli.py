"""The command line: files in, files out, one-line errors with exit code 2."""

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

import bayespend as bp
from reference import reference_drive
from bayespend.app.cli import main

# The command line: its flags, messages, exit codes and the files it writes.
# The numbers are the library's, held by its own tests.
pytestmark = pytest.mark.files


def run_cli(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_line_error(code, err, *fragments):
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


def test_simulate_writes_the_reference_experiment(tmp_path, capsys):
    out = tmp_path / "ref.csv"
    plot = tmp_path / "ref.png"
    code, stdout, _ = run_cli(capsys, "simulate", "--t-end", 20, "--out", out, "--plot", plot)
    assert code == 0 and "10001" not in stdout and "2001 samples" in stdout
    record = bp.read_record(out)
    expected = bp.simulate(bp.PAPER_PARAMS, reference_drive(0.4), record.times)
    np.testing.assert_array_equal(record.angles, expected.angles)
    np.testing.assert_array_equal(record.rates, expected.rates)  # noise-free: rates written
    assert json.loads(record.metadata["forcing"]) == {
        "type": "square", "q": 2.0, "freq": 0.4, "phase": 0.163, "joint": 1}
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_simulate_noise_params_and_initial_state(tmp_path, capsys):
    params = tmp_path / "params.json"
    params.write_text(json.dumps({"mu": {"c1": 0.2, "M3": 3.5}}))
    out = tmp_path / "noisy.csv"
    code, _, _ = run_cli(capsys, "simulate", "--params", params, "--forcing", "none",
                         "--t-end", 5, "--dt", 0.02, "--y0", "0.3,0,0,0,0,0",
                         "--noise-deg", 0.5, "--seed", 4, "--out", out)
    assert code == 0
    record = bp.read_record(out)
    mu = np.array(bp.PAPER_PARAMS)
    mu[9], mu[8] = 0.2, 3.5
    clean = bp.simulate(mu, None, record.times, y0=[0.3, 0, 0, 0, 0, 0])
    residual = np.rad2deg(record.angles - clean.angles)
    # 753 residuals of sd 0.5 deg: the sample sd is within 10 % of it.
    assert residual.std() == pytest.approx(0.5, rel=0.1)
    assert record.rates is None
    # The same seed gives the same record.
    again = tmp_path / "again.csv"
    run_cli(capsys, "simulate", "--params", params, "--forcing", "none", "--t-end", 5,
            "--dt", 0.02, "--y0", "0.3,0,0,0,0,0", "--noise-deg", 0.5, "--seed", 4,
            "--out", again)
    assert again.read_text() == out.read_text()


def test_simulate_two_links_needs_params(tmp_path, capsys):
    code, _, err = run_cli(capsys, "simulate", "--links", 2, "--out", tmp_path / "x.csv")
    assert_one_line_error(code, err, "--params is required")
    params = tmp_path / "double.json"
    params.write_text(json.dumps(dict(zip(bp.param_names(2), [0.1, 0.05, 0.03, 3.0, 1.0, 0.01, 0.01]))))
    code, _, _ = run_cli(capsys, "simulate", "--links", 2, "--params", params, "--t-end", 1,
                         "--out", tmp_path / "double.csv")
    assert code == 0 and bp.read_record(tmp_path / "double.csv").n_links == 2


@pytest.mark.parametrize("content, fragment", [
    ("{not json", "not valid JSON"),
    ('{"B9": 1.0}', "unknown parameter name(s) B9"),
    ('[1, 2, 3]', "expected a JSON object"),
    ('{"c1": "x"}', "c1 must be a number"),
])
def test_simulate_bad_params_file(tmp_path, capsys, content, fragment):
    params = tmp_path / "p.json"
    params.write_text(content)
    code, _, err = run_cli(capsys, "simulate", "--params", params, "--out", tmp_path / "x.csv")
    assert_one_line_error(code, err, fragment, "p.json")


@pytest.mark.parametrize("flags, fragment", [
    (["--y0", "0.1,0.2"], "--y0: expected 6"),
    (["--freq", "-1"], "freq must be positive"),
    (["--dt", "0"], "must be positive"),
    (["--noise-deg", "-1"], "--noise-deg"),
    (["--params", "missing.json"], "cannot read parameter file"),
])
def test_simulate_bad_flags(tmp_path, capsys, flags, fragment):
    code, _, err = run_cli(capsys, "simulate", *flags, "--out", tmp_path / "x.csv")
    assert_one_line_error(code, err, fragment)


def test_inspect_describes_a_record(tmp_path, capsys):
    path = tmp_path / "r.csv"
    bp.write_record(path, bp.Record(times=np.arange(5) * 0.1, angles=np.zeros((5, 2)),
                                    metadata={"forcing": "none"}))
    code, out, _ = run_cli(capsys, "inspect", path)
    assert code == 0
    assert "links:       2" in out and "10 Hz" in out and "t, psi1, psi2" in out


@pytest.mark.parametrize("text, fragments", [
    ("", ["empty"]),
    ("t,psi1\n0,0.1\n0,0.2\n", ["line 3", "t"]),
    ("t,psi1,theta\n0,0.1,1\n0.1,0.2,1\n", ["theta"]),
    ("t,psi1\n0,0.1\n0.1,nan\n", ["line 3", "psi1"]),
    ("t,psi1\n0,0.1\n0.1,abc\n", ["line 3", "abc"]),
    ("t,psi2\n0,0.1\n0.1,0.2\n", ["psi1"]),
])
def test_inspect_rejects_bad_records_in_one_line(tmp_path, capsys, text, fragments):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    code, _, err = run_cli(capsys, "inspect", path)
    assert_one_line_error(code, err, *fragments)


def test_console_script_is_installed_and_exits_2_without_traceback(tmp_path):
    exe = shutil.which("bayespend") or str(
        __import__("pathlib").Path(sys.executable).with_name("bayespend"))
    bad = tmp_path / "bad.csv"
    bad.write_text("t,psi1\n0,0.1\n0,0.2\n")
    proc = subprocess.run([exe, "inspect", str(bad)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    proc = subprocess.run([exe, "--version"], capture_output=True, text=True)
    assert proc.returncode == 0 and bp.__version__ in proc.stdout


def test_unknown_flag_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "--out", "x.csv", "--frequency", "2"])
    assert exc.value.code == 2
    assert "unrecognized arguments: --frequency" in capsys.readouterr().err


@pytest.fixture(scope="module")
def short_record(tmp_path_factory):
    """10 s of the reference experiment with 0.2 deg noise, written by the CLI."""
    path = tmp_path_factory.mktemp("records") / "ref10.csv"
    assert main(["simulate", "--t-end", "10", "--noise-deg", "0.2", "--seed", "8",
                 "--out", str(path)]) == 0
    return path


def test_fit_writes_fit_json(short_record, tmp_path, capsys):
    start = tmp_path / "start.json"
    start.write_text(json.dumps({"mu": bp.params_to_dict(bp.PAPER_PARAMS * 1.1)}))
    code, out, _ = run_cli(capsys, "fit", short_record, "--forcing", "square", "--q", 2,
                           "--freq", 0.4, "--phase", 0.163, "--start", start,
                           "--out", tmp_path / "fit")
    assert code == 0, out
    data = json.loads((tmp_path / "fit" / "fit.json").read_text())
    assert set(data) >= {"mu", "F", "sigma", "n_evaluations", "converged"}
    assert data["converged"] is True
    assert data["sigma"] == pytest.approx(np.deg2rad(0.2), rel=0.05)
    mu = np.array([data["mu"][k] for k in bp.PARAM_NAMES])
    sd = np.array([data["sd"][k] for k in bp.PARAM_NAMES])
    assert np.all(np.abs(mu - bp.PAPER_PARAMS) < 4 * sd)


def test_sample_writes_chain_posterior_summary_and_resumes(short_record, tmp_path, capsys):
    from bayespend.sampling.posterior import load

    out = tmp_path / "run"
    code, _, _ = run_cli(capsys, "sample", short_record, "--out", out, "--walkers", 28,
                         "--steps", 30, "--seed", 3, "--quiet")
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) == set(bp.PARAM_NAMES) | {"sigma"}
    assert set(summary["c1"]) >= {"mean", "sd", "hdi_3%", "hdi_97%", "ess_bulk", "r_hat", "tau"}
    assert summary["c1"]["hdi_3%"] < summary["c1"]["mean"] < summary["c1"]["hdi_97%"]
    idata = load(out / "posterior.nc")
    assert {"posterior", "sample_stats", "log_likelihood", "observed_data"} <= set(idata.groups())
    assert idata.posterior["M1"].shape[0] == 28
    import emcee

    first = emcee.backends.HDFBackend(str(out / "chain.h5"), read_only=True).get_chain()
    code, _, _ = run_cli(capsys, "sample", short_record, "--out", out, "--walkers", 28,
                         "--steps", 50, "--seed", 3, "--resume", "--quiet")
    assert code == 0
    both = emcee.backends.HDFBackend(str(out / "chain.h5"), read_only=True).get_chain()
    assert both.shape == (50, 28, 13)
    np.testing.assert_array_equal(both[:30], first)
    # Resuming with other parameters is refused.
    code, _, err = run_cli(capsys, "sample", short_record, "--out", out, "--fix", "c3=0.0028",
                           "--steps", 5, "--resume", "--quiet")
    assert_one_line_error(code, err, "--resume: fix differs")


@pytest.mark.parametrize("flags, fragment", [
    (["--forcing", "none"], "the record says its forcing was"),
    (["--freq", "0.6"], "freq = 0.4"),
    (["--forcing", "none", "--q", "3"], "--q set a square or sine drive, but --forcing none"),
    (["--forcing", "column"], "needs tau columns"),
    (["--forcing", "square", "--freq", "0.4,0.6"], "2 frequencies for 1 records"),
    (["--fix", "c3"], "--fix: expected NAME=VALUE"),
    (["--noise", "known"], "--noise known needs --noise-deg"),
])
def test_fit_rejects_inconsistent_flags(short_record, tmp_path, capsys, flags, fragment):
    code, _, err = run_cli(capsys, "fit", short_record, *flags, "--out", tmp_path / "x")
    assert_one_line_error(code, err, fragment)


def test_record_commands_take_each_records_own_forcing(tmp_path, capsys):
    # Without --forcing, the drive is the record's own: its '# forcing:' line,
    # else its tau columns; a record that says neither is refused with the flags to give.
    from bayespend.app.posterior_settings import PosteriorSettings, posterior_from_settings

    times = np.arange(0.0, 3.0, 0.01)
    drive = bp.SineWave(1.0, 0.7, 0.3)
    swing = bp.synthetic_record(bp.PAPER_PARAMS, bp.NoForcing(), times, y0=[0.4, 0, 0, 0, 0, 0])
    driven = bp.synthetic_record(bp.PAPER_PARAMS, drive, times)
    tabled = bp.Record(times=times, angles=driven.angles,
                       torques=drive.joint_torques(times, 3))
    silent = bp.Record(times=times, angles=swing.angles)
    paths = {}
    for name, record in (("swing", swing), ("driven", driven), ("tabled", tabled),
                         ("silent", silent)):
        paths[name] = tmp_path / f"{name}.csv"
        bp.write_record(paths[name], record)
    forcings = [e.forcing for e in posterior_from_settings(PosteriorSettings(
        data=[paths["swing"], paths["driven"], paths["tabled"]], window=None)).experiments]
    assert isinstance(forcings[0], bp.NoForcing)
    assert forcings[1].to_dict() == drive.to_dict()
    assert isinstance(forcings[2], bp.TabulatedTorque)
    code, out, err = run_cli(capsys, "start", paths["swing"], "--out", tmp_path / "s.json")
    assert code == 0, err
    code, _, err = run_cli(capsys, "fit", paths["silent"], "--out", tmp_path / "x")
    assert_one_line_error(code, err, "has no tau columns and no '# forcing:' line",
                          "give --forcing none for a free swing")


def test_fit_rejects_a_start_outside_the_prior(short_record, tmp_path, capsys):
    # The default priors are centred on the start; a --prior can still exclude it.
    start = tmp_path / "start.json"
    start.write_text(json.dumps({"c2": 1.0}))
    code, _, err = run_cli(capsys, "fit", short_record, "--start", start, "--prior",
                           "c2=0.001:0.01", "--out", tmp_path / "x")
    assert_one_line_error(code, err, "c2 = 1.0 is outside its prior")


def test_report_writes_identifiability_plots_and_summary(short_record, tmp_path, capsys):
    out = tmp_path / "run"
    code, _, _ = run_cli(capsys, "sample", short_record, "--out", out, "--walkers", 28,
                         "--steps", 40, "--seed", 2, "--quiet")
    assert code == 0
    code, stdout, _ = run_cli(capsys, "report", out)
    assert code == 0, stdout
    data = json.loads((out / "identifiability.json").read_text())
    assert set(data) >= {"parameters", "directions", "scale_degenerate", "constraint", "physical"}
    assert set(data["parameters"]) == set(bp.PARAM_NAMES) | {"sigma"}
    classes = {row["class"] for row in data["parameters"].values()}
    assert classes <= {"well_determined", "combination_only", "not_determined"}
    assert data["scale_degenerate"] is False  # a driven record fixes the scale
    assert data["constraint"]["expression"] == "N12/M2 - N13/M3"
    assert data["constraint"]["hdi_3%"] < data["constraint"]["hdi_97%"]
    rel = [d["rel_sd"] for d in data["directions"]]
    assert rel == sorted(rel)  # stiffest first
    for name in ("corner", "traces", "autocorrelation", "correlation", "eigenspectrum",
                 "predictive"):
        assert (out / f"{name}.png").read_bytes()[:4] == b"\x89PNG"
    page = (out / "report.md").read_text()
    assert "well_determined" in page or "well determined" in page
    assert "![predictive](predictive.png)" in page


def test_report_on_an_unfinished_folder(tmp_path, capsys):
    code, _, err = run_cli(capsys, "report", tmp_path)
    assert_one_line_error(code, err, "is not a finished sample run: it holds no run of bayespend")
    # Once "missing run.json" for a folder that is not there at all.
    code, _, err = run_cli(capsys, "report", tmp_path / "typo")
    assert_one_line_error(code, err, "typo: no such folder")


# --------------------------------------------------------------------- exit codes

DRIVE = ["--forcing", "square", "--q", 2, "--freq", 0.4, "--phase", 0.163]
SAMPLE = ["--walkers", 28, "--steps", 4, "--seed", 1, "--quiet"]


@pytest.fixture
def capped_fit(monkeypatch):
    """Every fit stops at 20 simulations (one Jacobian), short of its optimum: "the fit failed".

    The start search's fits too: uncapped, they would hand the final fit its optimum.
    """
    import importlib

    module = importlib.import_module("bayespend.inference.fit")
    real = module.fit

    def capped(lp, start=None, **options):
        return real(lp, start, **{**options, "continuation": False, "final_nelder_mead": False,
                                  "max_evaluations": 20})

    for name in ("start_search", "fit_store"):  # the modules that call it
        monkeypatch.setattr(importlib.import_module(f"bayespend.inference.{name}"), "fit", capped)
    monkeypatch.setattr(module, "fit", capped)


@pytest.mark.parametrize("command, flags", [
    ("fit", []), ("sample", SAMPLE),
    ("diagnose", ["--candidates", "sensor_offset", "--confirm", 1])])
def test_a_failed_fit_exits_3(short_record, tmp_path, capsys, capped_fit, command, flags):
    # Once 0: a script that checks the exit code took "the fit failed" for a success.
    code, out, err = run_cli(capsys, command, short_record, *DRIVE, "--quiet", *flags,
                             "--out", tmp_path / "run")
    assert code == 3, err
    assert "warning: the fit failed" in err and "Traceback" not in err
    assert (tmp_path / "run" / "fit.json").is_file()  # the result is written all the same


def test_a_fit_on_a_prior_bound_exits_5_and_a_poor_one_4(short_record, tmp_path, capsys):
    # c3 is 0.00274 in truth: a prior from 0.0028 holds the fit on its lower bound,
    # 2 % from the truth, with residuals at the noise floor still.
    code, _, err = run_cli(capsys, "fit", short_record, *DRIVE, "--prior", "c3=0.0028:0.01",
                           "--quiet", "--out", tmp_path / "bound")
    assert code == 5, err
    assert "c3 = 0.0028 is on the lower bound" in err and "poor fit" not in err
    # The joint-1 damping held at 2.5 times its value: converged, to a poor fit.
    code, _, err = run_cli(capsys, "fit", short_record, *DRIVE, "--fix", "c1=0.3", "--quiet",
                           "--out", tmp_path / "poor")
    assert code == 4, err
    assert "warning: converged to a poor fit" in err


def test_a_chain_stopped_at_max_steps_exits_6_and_one_of_the_steps_asked_for_0(
        short_record, tmp_path, capsys):
    code, out, err = run_cli(capsys, "sample", short_record, *DRIVE, "--walkers", 28,
                             "--max-steps", 4, "--seed", 1, "--quiet", "--out", tmp_path / "capped")
    assert code == 6, err
    assert "hit the step cap max_steps = 4 without converging" in out
    code, out, err = run_cli(capsys, "sample", short_record, *DRIVE, *SAMPLE,
                             "--out", tmp_path / "asked")
    assert code == 0, err  # 4 steps asked for, 4 run: the length is the user's choice


def test_a_misfit_diagnose_leaves_unexplained_exits_4(short_record, tmp_path, capsys,
                                                      monkeypatch):
    import dataclasses

    import bayespend.analysis.discrepancy

    real = bayespend.analysis.discrepancy.diagnose

    def unexplained(*args, **options):  # as if no candidate reached the noise floor
        return dataclasses.replace(real(*args, **options), unexplained=True)

    monkeypatch.setattr(bayespend.analysis.discrepancy, "diagnose", unexplained)
    code, out, err = run_cli(capsys, "diagnose", short_record, *DRIVE, "--candidates",
                             "sensor_offset", "--confirm", 1, "--quiet", "--out", tmp_path / "d")
    assert code == 4, err
    assert "The misfit remains unexplained" in out


def test_help_lists_the_exit_codes(capsys):
    from bayespend.app.exit_codes import EXIT_CODES

    with pytest.raises(SystemExit):
        main(["--help"])
    text = capsys.readouterr().out
    for code, words in EXIT_CODES.items():
        assert f"  {code:<5d}{words}\n" in text


def test_every_option_of_every_command_says_what_it_is():
    # Once --out DIR of fit, sample and diagnose had no description in --help.
    import argparse

    from bayespend.app.cli import build_parser

    def commands(parser, prefix):
        for action in parser._actions:  # argparse keeps no public list of them
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    yield from commands(sub, f"{prefix} {name}")
        yield prefix, parser

    missing = [f"{name}: {'/'.join(action.option_strings) or action.dest}"
               for name, parser in commands(build_parser(), "bayespend")
               for action in parser._actions
               if not isinstance(action, (argparse._HelpAction, argparse._SubParsersAction,
                                          argparse._VersionAction))
               and not action.help]
    assert missing == []


@pytest.mark.parametrize("command, hint", [
    ("fit", "interrupted; nothing of it is kept to resume: run the command again"),
    ("sample", "interrupted; no step of the chain was run: run the command again")])
def test_an_interrupt_before_any_result_says_what_is_kept(short_record, tmp_path, capsys,
                                                          monkeypatch, command, hint):
    # Once a bare "interrupted", with no word of what was kept or how to go on.
    import importlib

    module = importlib.import_module("bayespend.inference.fit")

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(module, "fit", interrupted)
    # The CLI's fit is made through the store of fits (a diagnosis's resume).
    monkeypatch.setattr(importlib.import_module("bayespend.inference.fit_store"), "fit",
                        interrupted)
    code, _, err = run_cli(capsys, command, short_record, *DRIVE, "--quiet",
                           "--out", tmp_path / "run")
    assert code == 130
    assert err.strip().splitlines()[-1] == f"bayespend {command}: {hint}"


def test_a_fit_on_a_default_bound_widens_it_refits_and_a_resume_keeps_it(short_record, tmp_path,
                                                                          capsys):
    # Issue 22 item 2: a --start 15x too high in c2 still follows the record
    # (the damping of joint 2 acts slowly; 20x does not, and is searched
    # from), so it is kept, and the truth is outside its default prior (a
    # factor of 10 about the start): the fit ends on the lower bound, which is
    # widened, and the refit goes past it.
    start = tmp_path / "start.json"
    mu = bp.PAPER_PARAMS.copy()
    k = bp.PARAM_NAMES.index("c2")
    mu[k] *= 15
    start.write_text(json.dumps({"mu": bp.params_to_dict(mu)}))
    out = tmp_path / "run"
    code, stdout, err = run_cli(capsys, "sample", short_record, "--start", start, "--out", out,
                                "--walkers", 28, "--steps", 30, "--seed", 2, "--quiet")
    assert code == 0, stdout + err
    assert "searched from it" not in err
    assert "c2 = " in err and "was on the lower bound of its default prior" in err, err
    fitted = json.loads((out / "fit.json").read_text())
    # Off the old bound (the truth is 1.5 times below it), and where the record puts c2.
    assert fitted["mu"]["c2"] < 0.8 * mu[k] / 10
    assert abs(fitted["mu"]["c2"] - bp.PAPER_PARAMS[k]) < 4 * fitted["sd"]["c2"]
    settings = json.loads((out / "run.json").read_text())["settings"]
    assert settings["widened_priors"] == ["c2"]
    low, high = settings["priors"]["c2"]
    assert low == pytest.approx(mu[k] / 100) and high == pytest.approx(mu[k] * 10)
    # The same command resumed: the stored run's widened prior, not a refusal.
    code, stdout, err = run_cli(capsys, "sample", short_record, "--start", start, "--out", out,
                                "--walkers", 28, "--steps", 40, "--seed", 2, "--quiet",
                                "--resume")
    assert code == 0, stdout + err
    assert json.loads((out / "sample.json").read_text())["n_steps"] == 40


def test_a_resume_takes_the_stored_widening_unless_a_flag_gives_that_prior(short_record):
    from bayespend.app.posterior_settings import PosteriorSettings

    stored = PosteriorSettings(data=[short_record]).with_widened({"c1": (0.1, 10.0)})
    assert stored.priors == {"c1": [0.1, 10.0]} and stored.widened_priors == ("c1",)
    assert PosteriorSettings(data=[short_record]).stored_widening(stored) == stored
    given = PosteriorSettings(data=[short_record], priors={"c1": [0.2, 5.0]})
    assert given.stored_widening(stored) == given
    assert PosteriorSettings.from_dict(stored.to_dict()) == stored
    with pytest.raises(ValueError, match="no bounds in priors"):
        PosteriorSettings(data=[short_record], widened_priors=("c2",))


def test_data_path_gives_the_shipped_records_from_any_folder(tmp_path, capsys, monkeypatch):
    # Issue 27: `data/...` in the README worked only from the repository's root.
    monkeypatch.chdir(tmp_path)
    code, out, _ = run_cli(capsys, "data", "path")
    names = out.split()
    assert code == 0 and "reference/reference_0.6Hz.csv" in names
    assert "real/multiarm/triple_free_swing.csv" in names
    code, out, _ = run_cli(capsys, "data", "path", "reference/reference_0.6Hz.csv")
    path = out.strip()
    assert code == 0 and path.endswith("reference_0.6Hz.csv")
    assert bp.read_record(path).n_samples == bp.reference_record(0.6).n_samples
    assert str(bp.data_path("reference/reference_0.6Hz.csv")) == path
    code, _, err = run_cli(capsys, "data", "path", "nope.csv")
    assert_one_line_error(code, err, "no shipped data file 'nope.csv'", "bayespend data path")
