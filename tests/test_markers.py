"""Marker tracks: link angles from tracked image coordinates."""

import numpy as np
import pytest

import bayespend as bp
from bayespend.data.record import RecordError
from bayespend.data.markers import marker_angles, read_marker_track

from cli_runner import run_bayespend


def _track(angles, lengths, *, y_axis="down", pivot=(320.0, 100.0)):
    """Image coordinates of the pivot, joints and tip of links at ``angles`` (n_frames, n)."""
    sign = 1.0 if y_axis == "down" else -1.0
    x = [np.full(angles.shape[0], pivot[0])]
    y = [np.full(angles.shape[0], pivot[1])]
    for i, length in enumerate(lengths):
        x.append(x[-1] + length * np.sin(angles[:, i]))
        y.append(y[-1] + sign * length * np.cos(angles[:, i]))
    return np.stack(x, axis=1), np.stack(y, axis=1)


def _write(path, times, x, y, *, frames=False):
    n = x.shape[1]
    header = ["frame" if frames else "t"] + [f"{a}{i}" for i in range(n) for a in "xy"]
    lines = ["# tracked with a test", ",".join(header)]
    for k, t in enumerate(times):
        cells = [str(k) if frames else f"{t:.6f}"]
        cells += [f"{v:.9f}" for i in range(n) for v in (x[k, i], y[k, i])]
        lines.append(",".join(cells))
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("y_axis", ["down", "up"])
def test_angles_of_a_double_pendulum_that_turns_over_are_recovered(tmp_path, y_axis):
    times = np.arange(0, 4, 0.0025)  # 400 Hz
    # Link 1 swings; link 2 turns over three times (unwrapped, beyond 2 pi).
    truth = np.stack([0.8 * np.sin(2 * np.pi * 0.7 * times), 5.0 * times], axis=1)
    x, y = _track(truth, [120.0, 80.0], y_axis=y_axis)
    record = read_marker_track(_write(tmp_path / "track.csv", times, x, y), y_axis=y_axis)
    # Written to 1e-9 px: the angles come back to rounding.
    np.testing.assert_allclose(record.angles, truth, atol=1e-9)
    assert record.turning_links == (2,)
    # The wrong image axis mirrors the angles about the horizontal: not the truth.
    wrong = "up" if y_axis == "down" else "down"
    assert np.abs(marker_angles(x, y, y_axis=wrong) - truth).max() > 1.0


def test_frames_need_a_frame_rate_and_give_times(tmp_path):
    times = np.arange(200) / 200.0
    truth = np.stack([0.3 * np.cos(3 * times)], axis=1)
    x, y = _track(truth, [100.0])
    path = _write(tmp_path / "frames.csv", times, x, y, frames=True)
    with pytest.raises(RecordError, match="frame rate"):
        read_marker_track(path)
    record = read_marker_track(path, frame_rate=200.0)
    np.testing.assert_allclose(record.times, times, atol=1e-12)
    np.testing.assert_allclose(record.angles, truth, atol=1e-9)


def test_bad_tracks_are_refused_with_the_reason(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x0,y0,x2,y2\n0,0,0,1,1\n0.1,0,0,1,1\n")
    with pytest.raises(RecordError, match="x0, y0 .* xN, yN"):
        read_marker_track(bad)
    bad.write_text("t,x0,y0,x1,y1\n0,0,0,0,0\n0.1,0,0,1,1\n")
    with pytest.raises(RecordError, match="coincide"):
        read_marker_track(bad)
    bad.write_text("t,x0,y0,x1,y1\n0,0,0,nan,1\n0.1,0,0,1,1\n")
    with pytest.raises(RecordError, match="finite"):
        read_marker_track(bad)


def test_cli_convert_writes_a_record_the_package_reads(tmp_path):
    times = np.arange(0, 2, 0.01)
    truth = np.stack([0.5 * np.sin(times), -0.2 * np.sin(2 * times)], axis=1)
    x, y = _track(truth, [90.0, 60.0])
    track = _write(tmp_path / "track.csv", times, x, y)
    out = tmp_path / "rec.csv"
    done = run_bayespend("convert", "--markers", track, "--out", out, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    np.testing.assert_allclose(bp.read_record(out).angles, truth, atol=1e-8)
    done = run_bayespend("convert", "--markers", tmp_path / "nope.csv", "--out", out,
                         cwd=tmp_path)
    assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1
