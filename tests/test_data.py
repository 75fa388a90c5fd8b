"""Tests for bayespend.data.record and record_reader: reading, validating and writing records."""

import dataclasses
import json
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

import bayespend as bp
from reference import reference_drive
from bayespend.data.record import Record, RecordError, write_record
from bayespend.data.record_reader import DegreesWarning, read_record

# The real recordings ship with the package's data folder.
REAL_DATA = Path(__file__).resolve().parents[1] / "data" / "real" / "multiarm"

HEADER = "t,psi1,psi2"
GOOD_ROWS = ["0,0.1,0.2", "0.01,0.11,0.21", "0.02,0.12,0.22"]


def write_text(tmp_path, lines, name="record.csv"):
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


def make_record(n_samples=50, n_links=3, seed=0):
    rng = np.random.default_rng(seed)
    # Irregular but increasing times, and values that need all 17 digits.
    times = np.cumsum(rng.uniform(1e-3, 2e-3, n_samples)) + np.pi
    torques = rng.normal(size=(n_samples, n_links))
    torques[:, 1] = 0.0
    return Record(
        times=times,
        angles=rng.normal(size=(n_samples, n_links)),
        rates=rng.normal(size=(n_samples, n_links)) * 1e-7,
        torques=torques,
        metadata={"forcing": "tabulated", "rig": "bench 2, encoders: optical"},
        comments=("measured by hand", ""),
    )


# --- round trips and conversions -------------------------------------------


def test_round_trip_is_exact(tmp_path):
    record = make_record()
    path = tmp_path / "trip.csv"
    write_record(path, record)
    back = read_record(path, n_links=3)
    for name in ("times", "angles", "rates", "torques"):
        np.testing.assert_array_equal(getattr(back, name), getattr(record, name))
    assert back.metadata == record.metadata
    assert back.comments == record.comments
    assert back.source == str(path)
    assert back.columns == ["t", "psi1", "psi2", "psi3", "omega1", "omega2", "omega3",
                            "tau1", "tau2", "tau3"]


def test_write_layout_and_comment_override(tmp_path):
    record = Record(times=[0.0, 0.5], angles=[[1.0], [2.0]], metadata={"forcing": "none"})
    path = tmp_path / "small.csv"
    write_record(path, record, comments=["replaced"])
    assert path.read_text().splitlines() == [
        "# forcing: none", "# replaced", "t,psi1", "0.0,1.0", "0.5,2.0",
    ]
    assert read_record(path).comments == ("replaced",)


def test_degrees_columns_are_converted(tmp_path):
    degrees = np.array([[10.0, -370.0], [20.0, 45.5], [30.0, 720.0]])
    lines = ["t,psi1_deg,psi2_deg"] + [f"{i},{a},{b}" for i, (a, b) in enumerate(degrees.tolist())]
    with warnings.catch_warnings():
        # Degree columns are beyond 2 pi on purpose; no DegreesWarning allowed.
        warnings.simplefilter("error")
        record = read_record(write_text(tmp_path, lines))
    np.testing.assert_array_equal(record.angles, np.deg2rad(degrees))
    assert record.columns == ["t", "psi1", "psi2"]


def test_columns_in_any_order_and_partial_torques(tmp_path):
    lines = ["tau2,psi2,omega1,t,psi1_deg,omega2", "5,0.2,1,0,90,2", "6,0.3,3,1,180,4"]
    record = read_record(write_text(tmp_path, lines))
    np.testing.assert_array_equal(record.times, [0, 1])
    np.testing.assert_array_equal(record.angles, [[np.pi / 2, 0.2], [np.pi, 0.3]])
    np.testing.assert_array_equal(record.rates, [[1, 2], [3, 4]])
    # Joint 1 has no torque column, so it reads as zero torque.
    np.testing.assert_array_equal(record.torques, [[0, 5], [0, 6]])


def test_metadata_comments_and_properties(tmp_path):
    lines = [
        "# forcing: none",
        "# started 10:30, see http://example.org",
        "#",
        "# units : s, rad",
        HEADER,
        "0,0.1,0.2",
        "0.01,0.11,0.21",
        "0.03,0.12,0.22",
        "",
    ]
    record = read_record(write_text(tmp_path, lines))
    assert record.metadata == {"forcing": "none", "units": "s, rad"}
    assert record.comments == ("started 10:30, see http://example.org", "")
    assert record.rates is None and record.torques is None
    assert (record.n_links, record.n_samples) == (2, 3)
    assert record.duration == pytest.approx(0.03)
    assert record.sample_interval == pytest.approx(0.015)
    assert not record.is_uniform
    summary = record.describe()
    assert "links:       2" in summary
    assert "samples:     3" in summary
    assert "non-uniform" in summary
    assert "t, psi1, psi2" in summary
    assert "forcing: none" in summary


def test_real_files():
    # Data rows counted with wc: total lines - 4 metadata lines - 1 header.
    expected = {"single": (1, 36668), "double": (2, 69342), "triple": (3, 33858)}
    for name, (n_links, n_samples) in expected.items():
        record = read_record(REAL_DATA / f"{name}_free_swing.csv", n_links=n_links)
        assert (record.n_links, record.n_samples) == (n_links, n_samples)
        assert record.rates.shape == (n_samples, n_links)
        assert record.torques is None
        assert record.metadata["forcing"] == "none"
        assert record.is_uniform
        assert record.sample_interval == pytest.approx(1e-3)
        assert "1000 Hz (uniform)" in record.describe()


# --- read_record rejects bad files -----------------------------------------


@pytest.mark.parametrize(
    "lines, match",
    [
        ([], "file is empty"),
        (["# forcing: none", "# nothing else"], "only comment lines"),
        (["# a: b", HEADER], r"line 2\), found 0"),
        ([HEADER, "0,0.1,0.2"], "at least 2 data rows.*found 1"),
        (["psi1,psi2", "0,1", "1,2"], r"line 1: no time column 't'"),
        (["t,omega1", "0,1", "1,2"], "line 1: no angle column"),
        (["t,psi1,psi3", "0,1,1", "1,2,2"], "psi2 is missing"),
        (["t,psi1,theta1", "0,1,1", "1,2,2"],
         r"unknown column 'theta1'; accepted columns are t, psi1\.\.psiN"),
        (["t,psi1,", "0,1,1", "1,2,2"], r"unknown column \(empty, field 3\)"),
        (["t,psi1,omega1_deg", "0,1,1", "1,2,2"], "unknown column 'omega1_deg'"),
        (["t,psi1,psi1", "0,1,1", "1,2,2"], "column 'psi1' appears more than once"),
        (["t,psi1,psi1_deg", "0,1,1", "1,2,2"], "both psi1 and psi1_deg"),
        (["t,psi1,psi2,omega1", "0,1,1,1", "1,2,2,2"],
         "rate columns omega1 do not match the 2 angle column"),
        (["t,psi1,tau2", "0,1,1", "1,2,2"], "'tau2' names joint 2.*only 1 link"),
        (["# m: 1", "# m: 2", HEADER] + GOOD_ROWS, "line 2: metadata key 'm' given twice"),
        ([HEADER, "0,0.1,0.2", "0.01,0.11", "0.02,0.12,0.22"],
         r"line 3: expected 3 fields \(t,psi1,psi2\), found 2"),
        ([HEADER, "0,0.1,0.2", "0.01,0.11,0.2,7", "0.02,0.12,0.22"], "line 3: expected 3 fields"),
        # Every row too long: numpy parses it fine, the header check must not.
        ([HEADER, "0,0.1,0.2,1", "0.01,0.11,0.2,1"], "line 2: expected 3 fields.*found 4"),
        ([HEADER, "0,0.1,0.2", "0.01,abc,0.21"], "line 3, column 'psi1': 'abc' is not a number"),
        ([HEADER, "0,0.1,0.2", "0.01,0.11,1_0"], "line 3, column 'psi2': '1_0' is not a number"),
        ([HEADER, "0,0.1,0.2", "0.01,,0.21"], "line 3, column 'psi1': '' is not a number"),
        ([HEADER, "0,0.1,0.2", "# late comment", "0.01,0.11,0.21"],
         "line 3: comment line after the header"),
        ([HEADER, "0,0.1,0.2", "0.01,0.11,nan"], "line 3, column 'psi2': nan is not finite"),
        ([HEADER, "0,0.1,0.2", "", "0.01,-inf,0.21"], "line 4, column 'psi1': -inf is not finite"),
        ([HEADER, "0,0.1,0.2", "0.01,0.11,0.21", "0.01,0.12,0.22"],
         r"line 4: time 0\.01 repeats the previous time 0\.01 \(line 3\)"),
        ([HEADER, "0,0.1,0.2", "0.01,0.11,0.21", "0.005,0.12,0.22"],
         r"line 4: time 0\.005 is less than the previous time 0\.01 \(line 3\)"),
    ],
)
def test_bad_file_raises(tmp_path, lines, match):
    path = write_text(tmp_path, lines)
    with pytest.raises(RecordError, match=match) as info:
        read_record(path)
    # Every message names the file it is about.
    assert str(path) in str(info.value)


def test_missing_file(tmp_path):
    with pytest.raises(RecordError, match="no such file"):
        read_record(tmp_path / "absent.csv")


def test_n_links_mismatch(tmp_path):
    path = write_text(tmp_path, [HEADER] + GOOD_ROWS)
    with pytest.raises(RecordError, match=r"expected 3 link.*has 2 angle column"):
        read_record(path, n_links=3)


def test_degrees_warning(tmp_path):
    # 100 degrees in 0.01 s read as radians: 10,000 rad/s, no pendulum's rate.
    path = write_text(tmp_path, [HEADER, "0,10,0.2", "0.01,-90,0.3"])
    with pytest.warns(DegreesWarning, match=r"column 'psi1'.*look like degrees.*psi1_deg"):
        record = read_record(path)
    # The warning does not stop the read; values stay as given.
    np.testing.assert_array_equal(record.angles[:, 0], [10, -90])


def test_a_time_column_in_milliseconds_is_said_across_rates_and_drives(tmp_path):
    # Once accepted as it was: a 100 Hz record in ms read as 0.1 Hz over 5000 s.
    # A family: rates 50-1000 Hz, square or sine drives at 0.2-1.2 Hz, or a
    # free swing from 5-60 deg, written in ms: each is said.  The same
    # records in seconds, and true slow rates of 0.5-2 Hz (a swing is
    # then a few samples: not smooth), are read quietly.
    from bayespend.data.record_reader import TimeUnitWarning

    rng = np.random.default_rng(17)
    said = quiet = 0
    for case in range(12):
        rate = float(rng.choice([50.0, 100.0, 250.0, 1000.0]))
        kind = case % 3
        if kind == 2:
            forcing, y0 = None, np.r_[np.deg2rad(rng.uniform(5, 60, 3)), np.zeros(3)]
        else:
            wave = bp.SquareWave if kind == 0 else bp.SineWave
            forcing, y0 = wave(2.0, float(rng.uniform(0.2, 1.2)), 0.163), None
        times = np.arange(int(4 * rate) + 1) / rate
        record = bp.synthetic_record(bp.PAPER_PARAMS, forcing, times, y0=y0,
                                     noise_sd=np.deg2rad(0.1), seed=case)
        bp.write_record(tmp_path / "s.csv", record)
        with warnings.catch_warnings():
            warnings.simplefilter("error", TimeUnitWarning)
            read_record(tmp_path / "s.csv")
        bp.write_record(tmp_path / "ms.csv", dataclasses.replace(record, times=record.times * 1000))
        with pytest.warns(TimeUnitWarning, match=r"s apart, yet psi\d moves smoothly.*milliseconds"):
            read_record(tmp_path / "ms.csv")
        said += 1
        slow = float(rng.uniform(0.5, 2.0))  # a true slow rate, Hz
        coarse = np.arange(int(20 * slow) + 1) / slow
        record = bp.synthetic_record(bp.PAPER_PARAMS, reference_drive(0.4), coarse,
                                     noise_sd=np.deg2rad(0.1), seed=case)
        bp.write_record(tmp_path / "slow.csv", record)
        with warnings.catch_warnings():
            warnings.simplefilter("error", TimeUnitWarning)
            read_record(tmp_path / "slow.csv")
        quiet += 1
    assert said == quiet == 12


def test_a_link_that_turns_over_is_read_quietly(tmp_path):
    # Five turns at 3 rad/s (a video-tracked link turning over): beyond 2 pi,
    # at a rate a pendulum has.  No warning; the record says which links turn.
    times = np.arange(0, 10.5, 0.01)
    angle = 3.0 * times
    rows = [f"{t:.2f},{a:.6f},{0.1 * np.sin(t):.6f}" for t, a in zip(times, angle)]
    path = write_text(tmp_path, [HEADER] + rows)
    with warnings.catch_warnings():
        warnings.simplefilter("error", DegreesWarning)
        record = read_record(path)
    assert record.turning_links == (1,)
    assert record.turning_joints == (1, 2)


def swing_rows(n=200, dt=0.01):
    """Rows of a two-link swing at 100 Hz: t, psi1, psi2, omega1, omega2."""
    t = np.arange(n) * dt
    return [f"{a:.2f},{0.5 * np.sin(a):.6f},{0.2 * np.cos(a):.6f},{0.5 * np.cos(a):.6f},"
            f"{-0.2 * np.sin(a):.6f}" for a in t]


@pytest.mark.parametrize("line, column, value, match", [
    # A value no tracker or encoder gives (the 1e300 of a damaged export): line 51 of the file.
    (51, 1, "1e300", r"line 51, column 'psi1': 1e\+300 is 1e\+300 rad from the angle of line 50"),
    # In the first row the spike is the first sample, not its neighbour.
    (2, 2, "-5e4", r"line 2, column 'psi2': -50000.0 is 5e\+04 rad from the angle of line 3"),
    (120, 4, "1e300", r"line 120, column 'omega2': 1e\+300 rad/s is beyond 10000 rad/s"),
])
def test_values_no_pendulum_gives_are_refused_naming_line_and_column(tmp_path, line, column, value,
                                                                     match):
    rows = swing_rows()
    fields = rows[line - 2].split(",")
    fields[column] = value
    rows[line - 2] = ",".join(fields)
    path = write_text(tmp_path, ["t,psi1,psi2,omega1,omega2"] + rows)
    with pytest.raises(RecordError, match=match) as info:
        read_record(path)
    assert str(info.value).startswith(f"{path}, line {line}") and "\n" not in str(info.value)


def test_a_degrees_spike_is_refused_and_fast_true_motion_is_not(tmp_path):
    rows = [f"{0.01 * k:.2f},{10.0 * k:.1f}" for k in range(50)]  # 1000 deg/s: 17 rad/s
    assert read_record(write_text(tmp_path, ["t,psi1_deg"] + rows)).n_samples == 50
    rows[20] = "0.20,1e300"
    with pytest.raises(RecordError, match=r"line 22, column 'psi1_deg': 1e\+300 is"):
        read_record(write_text(tmp_path, ["t,psi1_deg"] + rows))
    # A jump of a whole turn plus what 1e4 rad/s gives in 1 ms passes; a little more does not.
    limit = bp.data.record.MAX_RECORD_RATE * 1e-3 + 2 * np.pi
    for jump, refused in ((0.999 * limit, False), (1.001 * limit, True)):
        path = write_text(tmp_path, ["t,psi1", "0,0", f"0.001,{jump!r}", "0.002,0"])
        if refused:
            with pytest.raises(RecordError, match="faster than 10000 rad/s"):
                read_record(path)
        else:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DegreesWarning)
                read_record(path)


def test_the_rate_a_record_may_reach_is_the_simulator_s():
    from bayespend.simulation import _grid

    assert bp.data.record.MAX_RECORD_RATE == _grid.RATE_LIMIT


def test_a_file_over_max_bytes_is_refused_before_it_is_read(tmp_path, monkeypatch):
    path = write_text(tmp_path, [HEADER] + GOOD_ROWS)
    size = path.stat().st_size
    assert read_record(path, max_bytes=size).n_samples == 3
    assert read_record(path, max_bytes=None).n_samples == 3

    def no_open(*args, **kwargs):
        raise AssertionError("the file was opened")

    monkeypatch.setattr(bp.data.record_reader, "open", no_open, raising=False)
    with pytest.raises(RecordError, match=rf"{re.escape(str(path))}: the file \({size / 1e6:.4g} MB\) "
                                          rf"is larger than the {(size - 1) / 1e6:.4g} MB .*max_bytes"
                                          r".*--max-record-mb"):
        read_record(path, max_bytes=size - 1)
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="max_bytes must be a positive integer or None"):
            read_record(path, max_bytes=bad)


def test_the_default_limit_refuses_a_huge_file_at_once(tmp_path):
    path = write_text(tmp_path, [HEADER] + GOOD_ROWS)
    with open(path, "r+b") as handle:
        handle.truncate(bp.data.record.MAX_RECORD_BYTES + 1)  # sparse: nothing is written
    with pytest.raises(RecordError, match=r"\(200 MB\) is larger than the 200 MB"):
        read_record(path)


def test_a_long_line_is_quoted_cut_short(tmp_path):
    long = "7" * 10_000 + "x"
    for rows, fragment in (([GOOD_ROWS[0], f"0.01,{long},0.2"], "is not a number"),
                           ([GOOD_ROWS[0], "0.01," + "\x00" * 10_000], "found 2")):
        with pytest.raises(RecordError, match=fragment) as info:
            read_record(write_text(tmp_path, [HEADER] + rows))
        message = str(info.value)
        assert len(message) < len(str(tmp_path)) + 500, message
        assert "\u2026 (10001 characters)" in message or "\u2026 (10005 characters)" in message
    with pytest.raises(RecordError, match=r"no time column 't' in header '.{80}'\u2026"):
        read_record(write_text(tmp_path, [",".join(f"psi{k}" for k in range(1, 3000)), "0,1", "1,2"]))


def test_a_path_of_another_type_is_a_short_type_error(tmp_path):
    contents = write_text(tmp_path, [HEADER] + GOOD_ROWS * 3000).read_bytes()
    for path in (contents, 3, None):
        with pytest.raises(TypeError, match=r"path must be a str or os.PathLike") as info:
            read_record(path)
        assert len(str(info.value)) < 100


# --- Record validates what is built in code --------------------------------


@pytest.mark.parametrize(
    "fields, match",
    [
        ({"times": [0.0]}, "Record.times: need at least 2 samples"),
        ({"times": [[0.0, 1.0, 2.0]]}, "Record.times: expected a 1-D array"),
        ({"times": [0.0, 2.0, 1.0]}, r"Record.times must be strictly increasing: times\[2\]"),
        ({"times": [0.0, 1.0, 1.0]}, "Record.times must be strictly increasing"),
        ({"times": [0.0, np.nan, 2.0]}, r"Record.times\[1\] = nan is not finite"),
        ({"angles": np.zeros((2, 2))}, r"Record.angles: shape \(2, 2\) does not fit 3 samples"),
        ({"angles": np.zeros(3)}, "Record.angles: expected a 2-D array"),
        ({"angles": [[0.0], [np.inf], [1.0]]}, r"Record.angles\[1, 0\] = inf"),
        ({"rates": np.zeros((3, 2))}, r"Record.rates: shape \(3, 2\) does not match"),
        ({"torques": np.zeros((2, 1))}, "Record.torques: shape"),
        ({"metadata": {"two words": "x"}}, "Record.metadata: 'two words'"),
        ({"metadata": {"key": "line\nbreak"}}, "Record.metadata: 'key'"),
        ({"comments": ("note: looks like metadata",)}, "Record.comments: .* reads as"),
        ({"comments": ("two\rlines",)}, "Record.comments: .* not a single-line str"),
    ],
)
def test_record_validation(fields, match):
    arguments = {"times": [0.0, 1.0, 2.0], "angles": [[0.0], [0.5], [1.0]]} | fields
    with pytest.raises(RecordError, match=match):
        Record(**arguments)


def test_record_arrays_are_read_only():
    source = np.array([[0.0], [0.5]])
    record = Record(times=[0.0, 1.0], angles=source)
    source[0, 0] = 9.0  # the record holds its own copy
    assert record.angles[0, 0] == 0.0
    with pytest.raises(ValueError, match=re.escape("read-only")):
        record.angles[0, 0] = 1.0


def test_select_keeps_a_stretch_of_every_column():
    times = np.arange(101) * 0.01
    angles = np.column_stack([times, 2 * times])
    record = bp.Record(times=times, angles=angles, rates=angles + 1, torques=angles - 1,
                       metadata={"note": "x"})
    part = record.select(0.2, 0.5, every=3)
    np.testing.assert_allclose(part.times, [0.2, 0.23, 0.26, 0.29, 0.32, 0.35, 0.38, 0.41,
                                            0.44, 0.47, 0.5])
    np.testing.assert_array_equal(part.angles[:, 1], 2 * part.times)
    np.testing.assert_array_equal(part.rates, part.angles + 1)
    np.testing.assert_array_equal(part.torques, part.angles - 1)
    assert part.metadata == {"note": "x"}
    assert record.select(end=0.05).n_samples == 6 and record.select().n_samples == 101
    for bad in ({"every": 0}, {"every": 1.5}, {"start": 2.0}):
        with pytest.raises(ValueError):
            record.select(**bad)


def test_forcing_from_record_reads_columns_then_metadata():
    times = np.arange(11) * 0.1
    angles = np.zeros((11, 3))
    drive = reference_drive(0.6)
    said = bp.Record(times=times, angles=angles, metadata={"forcing": json.dumps(drive.to_dict())})
    assert bp.forcing_from_record(said).to_dict() == drive.to_dict()
    assert isinstance(bp.forcing_from_record(
        bp.Record(times=times, angles=angles, metadata={"forcing": "none"})), bp.NoForcing)
    table = bp.Record(times=times, angles=angles, torques=np.ones((11, 3)),
                      metadata={"forcing": json.dumps(drive.to_dict())})
    assert isinstance(bp.forcing_from_record(table), bp.TabulatedTorque)
    text = bp.Record(times=times, angles=angles,
                     metadata={"forcing": "sine q=1.5 freq=0.8 phase=-0.2 joint=2"})
    assert bp.forcing_from_record(text).to_dict() == bp.SineWave(1.5, 0.8, -0.2, joint=2).to_dict()
    # Prose, a drive without all its numbers, a number no drive takes: the record does not say.
    for metadata in ({}, {"forcing": "a motor, roughly square"}, {"forcing": "square q=2 freq=0.4"},
                     {"forcing": "triangle q=2 freq=0.4 phase=0"}):
        assert bp.forcing_from_record(bp.Record(times=times, angles=angles, metadata=metadata)) is None
    # A drive named in full with a number or key no drive takes is the record's error, said so.
    for said, message in [("square q=2 freq=inf phase=0", "freq = "),
                          ("square q=2 freq=0.4 phase=0 duty=0.3", "duty"),
                          ("square q=2 freq=0.4 phase=0 joint=0", "joint must be a positive")]:
        with pytest.raises(ValueError, match=message):
            bp.forcing_from_record(bp.Record(times=times, angles=angles,
                                             metadata={"forcing": said}))


def test_a_damaged_torque_is_refused_in_a_file_and_in_code(tmp_path):
    # Once read as it was: a tau column with 1e300 in one row, then a fit
    # that failed with a hint about chaos.
    times = np.arange(301) * 0.01
    record = bp.synthetic_record(bp.PAPER_PARAMS, reference_drive(0.4), times,
                                 noise_sd=1e-3, seed=0)
    torques = np.zeros((times.size, 3))
    torques[:, 0] = 2.0 * np.sign(np.sin(2 * np.pi * 0.4 * times + 0.163))
    good = dataclasses.replace(record, torques=torques, metadata={})
    bp.write_record(tmp_path / "tau.csv", good)
    np.testing.assert_array_equal(read_record(tmp_path / "tau.csv").torques, torques)
    lines = (tmp_path / "tau.csv").read_text().splitlines()
    first = next(i for i, line in enumerate(lines) if line[:1].isdigit())
    row = lines[first + 100].split(",")
    row[4] = "1e300"
    lines[first + 100] = ",".join(row)
    (tmp_path / "bad.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(RecordError, match=rf"line {first + 101}, column 'tau1': 1e\+300 N m is "
                                          r"beyond 1e\+06 N m"):
        read_record(tmp_path / "bad.csv")
    damaged = torques.copy()
    damaged[100, 0] = 1e300
    with pytest.raises(RecordError, match=r"Record.torques\[100, 0\] = 1e\+300 N m is beyond"):
        dataclasses.replace(good, torques=damaged)


def test_a_spike_in_a_record_made_in_code_is_refused_as_in_a_file():
    # Once checked in files only: Record(...) in code took a 1e6-rad spike.
    times = np.arange(200) * 0.01
    angles = np.zeros((200, 2))
    angles[50, 1] = 1e6
    with pytest.raises(RecordError, match=r"Record.angles\[50, 1\] is 1e\+06 rad from "
                                          r"angles\[49, 1\].*faster than 10000 rad/s"):
        Record(times=times, angles=angles)
    rates = np.zeros((200, 2))
    rates[7, 0] = -2e4
    with pytest.raises(RecordError, match=r"Record.rates\[7, 0\] = -20000.0 rad/s is beyond"):
        Record(times=times, angles=np.zeros((200, 2)), rates=rates)
    # A link that turns over fast, as a tracked record's does, is a record.
    turning = np.cumsum(np.full((200, 2), 0.3), axis=0)
    assert Record(times=times, angles=turning).n_samples == 200
