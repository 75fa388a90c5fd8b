"""A diagnosis that stops (Ctrl-C, its time limit) resumes to the path of one that did not (issue 27).

The case: 6 s of the reference triple at 0.6 Hz with two hidden effects
(Coulomb friction in joint 3, a torque bias in joint 1), so that the path
has two steps and a stop can fall between them.  The stop is made at the
k-th fit the diagnosis begins (the first, the middle and the last one here,
every other in the slow tier) by a store whose deadline check counts: a time limit that falls there, without
depending on the machine's speed.
"""

import json
import time

import numpy as np
import pytest

import bayespend as bp
from bayespend.analysis.discrepancy import DiagnosisInterrupted, diagnose
from bayespend.analysis.refit import Heartbeat
from bayespend.inference.experiment import Experiment
from bayespend.inference.fit_store import FitStore, TimeLimitReached, stored_fit
from bayespend.inference.likelihood import LogPosterior
from bayespend.app.cli import main
from cli_runner import write_cli_inputs

# Resume runs and their files: the same path whatever the last bits.
pytestmark = pytest.mark.files

HIDDEN = {"coulomb_friction": [0.0, 0.0, 0.015], "torque_bias": [0.01, 0.0, 0.0]}
CANDIDATES = ["coulomb_friction", "torque_bias"]


class StopAt(FitStore):
    """A store whose time runs out when the diagnosis begins its ``stop_at``-th new fit."""

    def __init__(self, folder, stop_at, *, interrupt=False):
        super().__init__(folder)
        self.stop_at, self.interrupt, self.begun = stop_at, interrupt, 0

    def check_deadline(self):
        self.begun += 1
        if self.begun == self.stop_at:
            raise KeyboardInterrupt if self.interrupt else TimeLimitReached("test")


@pytest.fixture(scope="module")
def case(reference_mu, drive_06hz, noise_sd):
    record = bp.synthetic_record(reference_mu, drive_06hz, np.arange(0.0, 6.0, 0.01),
                                 noise_sd=noise_sd, seed=5, extensions=HIDDEN)
    lp = LogPosterior(Experiment(record, drive_06hz))
    baseline = bp.fit(lp, reference_mu)
    return lp, baseline


def test_a_fit_under_way_stops_at_the_deadline_and_keeps_nothing(case, tmp_path):
    # A refit of the real double swing ran for minutes past --max-time: the
    # limit was checked only before each fit.
    lp, baseline = case
    start = baseline.mu * 1.3
    with pytest.raises(TimeLimitReached):
        bp.fit(lp, start, deadline=time.monotonic() - 1.0)
    clock = time.monotonic()
    bp.fit(lp, start)
    whole = time.monotonic() - clock
    store = FitStore(tmp_path / "fits", deadline=time.monotonic() + 0.1 * whole)
    clock = time.monotonic()
    with store.active(), pytest.raises(TimeLimitReached):
        stored_fit(lp, start)
    # Stopped at the next batch of simulations after a tenth of the fit's time
    # (a batch is milliseconds here), not at its end.
    assert time.monotonic() - clock < 0.5 * whole, (time.monotonic() - clock, whole)
    assert store.made == 0 and not list((tmp_path / "fits").glob("[0-9a-f]*.json"))


def _path(diagnosis):
    return [(s.parameter, dict(s.fit.values), s.delta_bic) for s in diagnosis.path]


@pytest.fixture(scope="module")
def uninterrupted(case, tmp_path_factory):
    lp, baseline = case
    store = FitStore(tmp_path_factory.mktemp("whole"))
    return diagnose(lp, baseline, candidates=CANDIDATES, seed=0, store=store), store


def test_the_case_has_a_path_of_two_steps(uninterrupted):
    diagnosis, store = uninterrupted
    # Two planted terms, both found: the stops below fall before, between and after them.
    assert [s.parameter for s in diagnosis.path[1:]] == ["coulomb_friction[3]", "torque_bias[1]"]
    assert store.made >= 6 and store.hits == 0


def check_stops(case, uninterrupted, tmp_path, stops):
    """Stop at each fit of ``stops`` (1-based), resume, and compare with the uninterrupted run."""
    lp, baseline = case
    whole, whole_store = uninterrupted
    expected = _path(whole)
    models_so_far = 0
    for k in stops:
        folder = tmp_path / f"stop{k}"
        stopping = StopAt(folder, k, interrupt=k % 2 == 0)
        with pytest.raises(DiagnosisInterrupted) as stopped:
            diagnose(lp, baseline, candidates=CANDIDATES, seed=0, store=stopping)
        partial = stopped.value.partial
        assert partial.reason == ("interrupted" if k % 2 == 0 else "time limit")
        assert stopping.made == k - 1  # every fit that finished is kept
        # What the partial diagnosis holds is the start of the whole path.
        assert [s.parameter for s in partial.path] == [s.parameter for s in
                                                       whole.path[:len(partial.path)]]
        assert json.loads(json.dumps(partial.to_dict()))["partial"] is True
        if len(partial.path) > 1:  # the model so far, to predict with
            from bayespend.report.pages import write_partial_diagnosis

            (tmp_path / f"page{k}").mkdir()
            write_partial_diagnosis(tmp_path / f"page{k}", lp, partial)
            model = bp.load_model(tmp_path / f"page{k}")
            assert model.source == "diagnose (stopped)"
            assert model.free_extensions == tuple(partial.path[-1].model.extension_names)
            models_so_far += 1
        resumed_store = FitStore(folder)  # a new process: the fits are read from the folder
        resumed = diagnose(lp, baseline, candidates=CANDIDATES, seed=0, store=resumed_store)
        assert _path(resumed) == expected, k
        assert resumed_store.hits == k - 1 and resumed_store.made == whole_store.made - (k - 1)
        assert resumed.named_causes == whole.named_causes and resumed.gain == whole.gain
    # The last stop (in the gain) comes after the path's first step.
    assert models_so_far >= 1


def _fast_stops(n_fits):
    # The first fit (in the first refits), one in the middle of the path, the last (in the gain).
    return sorted({1, (n_fits + 1) // 2, n_fits})


def test_a_resume_after_a_stop_ends_with_the_same_path(case, uninterrupted, tmp_path):
    check_stops(case, uninterrupted, tmp_path, _fast_stops(uninterrupted[1].made))


@pytest.mark.slow
def test_a_resume_after_a_stop_at_any_fit_ends_with_the_same_path(case, uninterrupted, tmp_path):
    n_fits = uninterrupted[1].made
    check_stops(case, uninterrupted, tmp_path,
                [k for k in range(1, n_fits + 1) if k not in _fast_stops(n_fits)])


def test_a_fit_from_the_store_is_the_fit_made(case, tmp_path):
    lp, baseline = case
    store = FitStore(tmp_path)
    with store.active():
        made = stored_fit(lp, baseline.values, continuation=False, final_nelder_mead=False)
    with FitStore(tmp_path).active() as again:
        taken = stored_fit(lp, baseline.values, continuation=False, final_nelder_mead=False,
                           progress=True)  # progress only prints: the same fit
        assert again.hits == 1 and again.made == 0
        # Another start is another fit.
        other = dict(baseline.values, B1=baseline.values["B1"] * 1.01)
        stored_fit(lp, other, continuation=False, final_nelder_mead=False, max_evaluations=5)
        assert again.made == 1
    assert taken.to_dict() == made.to_dict()
    # A file cut short (a crash while it was written) is made again, not trusted.
    options = {"continuation": False, "final_nelder_mead": False}
    (tmp_path / f"{FitStore.key(lp, baseline.values, options)}.json").write_text("{\"mu\": ")
    with FitStore(tmp_path).active() as cut:
        again = stored_fit(lp, baseline.values, **options)
    assert (cut.made, cut.hits) == (1, 0) and again.to_dict() == made.to_dict()


def test_the_time_limit_stops_between_fits(case):
    lp, baseline = case
    with pytest.raises(DiagnosisInterrupted) as stopped:
        diagnose(lp, baseline, candidates=CANDIDATES, seed=0, max_time=1e-6)
    assert stopped.value.partial.reason == "time limit"
    assert stopped.value.partial.stage == "refits"  # the first fit after the score test
    with pytest.raises(ValueError, match="max_time"):
        diagnose(lp, baseline, candidates=CANDIDATES, max_time=0)


def test_a_silent_stage_gets_a_line_every_so_often(capsys):
    import time

    with Heartbeat(True, lambda: "refits", every=0.2):
        time.sleep(1.5)
    lines = [line for line in capsys.readouterr().err.splitlines() if "still in the refits" in line]
    # Silence is checked every 0.2 s (every, at most 1 s), and each check after
    # 0.2 s of it prints: about 7 lines in 1.5 s; none, or more than one per check, fails.
    assert 1 <= len(lines) <= 8
    with Heartbeat(False, lambda: "refits", every=0.2):
        time.sleep(0.5)
    assert capsys.readouterr().err == ""


def _cli(case, tmp_path, drive, mu, capsys):
    """The diagnose flags of the case's record in ``tmp_path``, and a runner of the CLI in this process."""
    lp, _ = case
    data, params = write_cli_inputs(tmp_path, lp.experiments[0].record, drive, mu)
    flags = ["diagnose", data, "--freq", "0.6", "--start", params, "--out", tmp_path / "diag",
             "--candidates", ",".join(CANDIDATES), "--quiet"]

    def bayespend(*argv):
        code = main([str(a) for a in argv])
        return code, *capsys.readouterr()
    return flags, bayespend


def test_cli_diagnose_stopped_at_max_time_writes_a_partial_diagnosis(case, tmp_path, drive_06hz,
                                                                     reference_mu, capsys):
    flags, bayespend = _cli(case, tmp_path, drive_06hz, reference_mu, capsys)
    out = tmp_path / "diag"
    code, _, err = bayespend(*flags, "--max-time", "0.001")
    assert code == 7, err
    partial = json.loads((out / "diagnosis.json").read_text())
    assert partial["partial"] is True and partial["reason"] == "time limit"
    assert "--resume" in err
    assert "the diagnosis stopped before its end" in (out / "report.html").read_text()
    # A resume with another drive is refused before any work.
    code, _, err = bayespend(*[("0.5" if f == "0.6" else f) for f in flags], "--resume")
    assert code == 2 and "--resume" in err and "differs" in err
    with pytest.raises(SystemExit):
        bayespend(*flags, "--max-time", "soon")


@pytest.mark.slow  # 12 s of CI's ten minutes; the library's resume above is the fast tier's
def test_cli_diagnose_resumes_to_a_whole_diagnosis(case, tmp_path, drive_06hz, reference_mu,
                                                   capsys):
    flags, bayespend = _cli(case, tmp_path, drive_06hz, reference_mu, capsys)
    out = tmp_path / "diag"
    assert bayespend(*flags, "--max-time", "0.001")[0] == 7
    code, _, err = bayespend(*flags, "--resume")
    assert code == 0, err
    result = json.loads((out / "diagnosis.json").read_text())
    assert "partial" not in result and result["named_cause"]["effect"] == "coulomb_friction"
    # A finished run resumed again makes no fit: the CLI's resume takes its
    # posterior's fits (the baseline, a widening, the path's) from the folder.
    # Given no drive flag, it takes the run's drive (as sample's resume does).
    no_drive = [f for f in flags if f not in ("--freq", "0.6")]
    code, out_text, _ = bayespend(*no_drive, "--resume")
    assert code == 0 and "made 0" in out_text, out_text
    assert json.loads((out / "diagnosis.json").read_text())["path"] == result["path"]
