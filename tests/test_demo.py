"""The main job on the shipped records: every stage runs and finds the planted friction."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bayespend.app.demo import QUICK, run_demo


@pytest.fixture(scope="module", params=["quick", pytest.param("full", marks=pytest.mark.slow)])
def demo(request, tmp_path_factory):
    """A finished demo: ``--quick`` in the fast tier, the README's full one in the slow tier."""
    # CI runs the quick demo as its main job just before the tests (.ci/run)
    # and names its folder here: check that run instead of a second one.
    finished = os.environ.get("BAYESPEND_DEMO_DIR")
    if finished and request.param == "quick":
        out = Path(finished)
        assert (out / "summary.md").is_file(), f"BAYESPEND_DEMO_DIR={finished} holds no finished demo"
        return out, None
    out = tmp_path_factory.mktemp("demo")
    written = run_demo(out, progress=False, **(QUICK if request.param == "quick" else {}))
    return out, written


def test_the_demo_writes_every_stage(demo):
    out, written = demo
    for name in ("fit.json", "chain.h5", "posterior.nc", "summary.json", "summary.md",
                 "response_0.6Hz.png", "posterior/report.md", "posterior/identifiability.json",
                 "diagnosis/diagnosis.json", "diagnosis/diagnosis.md", "diagnosis/causes.png",
                 "extended/summary.json"):
        assert (out / name).stat().st_size > 0, name
    page = (out / "summary.md").read_text()
    for link in ("posterior/report.md", "diagnosis/diagnosis.md", "response_0.6Hz.png"):
        assert f"({link})" in page


def test_the_demo_names_the_planted_friction(demo):
    out, _ = demo
    diagnosis = json.loads((out / "diagnosis" / "diagnosis.json").read_text())
    named = diagnosis["named_cause"]
    assert (named["effect"], named["where"]) == ("coulomb_friction", "joint 2")
    value = named["parameters"]["coulomb_friction[2]"]
    low, high = named["interval"]["coulomb_friction[2]"]
    # Planted 0.01 N m (scripts/make_reference_data.py); 4 sd of the 95 % interval.
    assert abs(value - 0.01) < 4 * (high - low) / (2 * 1.96)
    assert diagnosis["gain"]["delta_bic"] > 10
    assert np.mean(diagnosis["gain"]["heldout_rms_after"]) < np.mean(
        diagnosis["gain"]["heldout_rms_before"])
    extended = json.loads((out / "extended" / "summary.json").read_text())
    assert "coulomb_friction[2]" in extended


def test_cli_demo_refuses_a_bad_seed(tmp_path):
    done = subprocess.run([sys.executable, "-m", "bayespend", "demo", "--out", str(tmp_path),
                           "--seed", "x"], capture_output=True, text=True)
    assert done.returncode == 2 and "--seed" in done.stderr


def test_run_demo_checks_its_options(tmp_path):
    with pytest.raises(ValueError, match="duration"):
        run_demo(tmp_path, duration=1.0)
    with pytest.raises(ValueError, match="n_steps"):
        run_demo(tmp_path, n_steps=5)


def test_run_demo_refuses_a_folder_of_another_run(tmp_path):
    from bayespend.app.rundir import RunFolderError

    (tmp_path / "run.json").write_text('{"kind": "sample", "bayespend_version": "0.1.0", '
                                       '"settings": null, "records": [], "posterior": null}')
    before = (tmp_path / "run.json").stat().st_mtime_ns
    with pytest.raises(RunFolderError, match="holds a run of kind sample"):
        run_demo(tmp_path, duration=20.0, n_steps=10, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.json"]
    assert (tmp_path / "run.json").stat().st_mtime_ns == before


def test_the_demo_page_holds_everything_in_one_file(demo):
    from test_report_page import assert_self_contained, parse_page

    out, _ = demo
    page = parse_page(out / "report.html")
    assert_self_contained(page)
    for title in ("What was run", "Does the baseline fit match the data?", "The posterior",
                  "Which parameters are pinned down?", "The physical reading",
                  "What was missing?", "Did it help?", "Timings"):
        assert title in page["sections"], title
    captions = " ".join(page["captions"])
    for question in ("Which parameters are pinned down?", "What was missing?", "Did it help?"):
        assert question in captions, question
    assert captions.count("the measured angles (grey) and the fitted model") == 3  # one per record
    identity = json.loads((out / "run.json").read_text())
    for record in identity["records"]:
        assert record["sha256"] in page["text"]
    # sigma in degrees in the posterior table too (0.1 deg planted), never radians.
    summary = json.loads((out / "summary.json").read_text())
    assert f"{np.rad2deg(summary['sigma']['mean']):.4g}" in page["text"]
    assert f"{summary['sigma']['mean']:.4g}" not in page["text"]
    md = (out / "summary.md").read_text()
    assert "| sigma | deg |" in md and "(report.html)" in md
