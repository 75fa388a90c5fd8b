"""Property-based test of read_record: any CSV text gives a valid Record or a RecordError."""

import warnings

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bayespend.data.record import Record, RecordError
from bayespend.data.record_reader import DegreesWarning, read_record

COLUMNS = ["t", "psi1", "psi2", "psi3", "psi1_deg", "psi2_deg", "omega1", "omega2", "tau1", "tau3",
           "theta", ""]
NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-10**6, 10**6).map(str),
    st.sampled_from(["", " ", "nan", "inf", "-inf", "1e400", "1_0", "0x10", "1,2", "abc", "--1",
                     "\x1b[31m", "1e-400", " 3 ", "+.5"]))


@st.composite
def csv_text(draw):
    """Comment and metadata lines, a header of record-like columns, and rows of number-like fields."""
    lines = draw(st.lists(st.one_of(
        st.text(max_size=20).map(lambda s: "#" + s),
        st.sampled_from(["# forcing: none", "# forcing: none", "# key: value", "#", ""])), max_size=3))
    header = draw(st.lists(st.sampled_from(COLUMNS), min_size=1, max_size=5))
    if draw(st.booleans()):  # mostly well-formed headers, so that rows get parsed
        header = ["t", "psi1"] + header[:2]
    lines.append(",".join(header))
    n_fields = draw(st.sampled_from([len(header), len(header), len(header) + 1, 1]))
    rows = draw(st.lists(st.lists(NUMBERS, min_size=n_fields, max_size=n_fields), max_size=8))
    increasing = draw(st.booleans())
    for k, row in enumerate(rows):
        if increasing and row:
            row[0] = repr(0.1 * k)  # strictly increasing times, to reach the later checks
        lines.append(",".join(row))
    lines += draw(st.lists(st.text(max_size=15), max_size=2))
    return "\n".join(lines) + draw(st.sampled_from(["", "\n", "\r\n"]))


def check_invariants(record):
    assert isinstance(record, Record)
    t, angles = record.times, record.angles
    assert t.ndim == 1 and t.size >= 2 and np.all(np.isfinite(t)) and np.all(np.diff(t) > 0)
    assert angles.shape == (t.size, record.n_links) and record.n_links >= 1
    assert np.all(np.isfinite(angles))
    for extra in (record.rates, record.torques):
        assert extra is None or (extra.shape == angles.shape and np.all(np.isfinite(extra)))
    assert all(isinstance(k, str) and isinstance(v, str) for k, v in record.metadata.items())


# Bounded: 300 examples in well under 30 s; the file system is the slow part.
@settings(max_examples=300, deadline=2000, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                  HealthCheck.too_slow])
@given(text=csv_text())
def test_read_record_gives_a_valid_record_or_a_record_error(tmp_path, text):
    path = tmp_path / "record.csv"
    path.write_bytes(text.encode("utf-8", errors="surrogatepass"))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DegreesWarning)
            record = read_record(path)
    except RecordError:
        return
    check_invariants(record)
