"""The gait-log reader and writer against the input contract."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from limbwatch.errors import ParseError
from limbwatch.limbs import Limb
from limbwatch.logs import format_log_lines, parse_log_bytes, read_log, write_log
from limbwatch.trial import SKIP_REASONS, Trial

from helpers import synthetic_trial

GOOD = [
    "0,1000,0.1500,0.0100,1.000,2.000",
    "1,1000,0.1510,0.0110,1.100,2.100",
    "2,1000,0.1520,0.0120,1.200,2.200",
    "3,1000,0.1530,0.0130,1.300,2.300",
    "0,1016.7,0.1600,0.0200,1.500,2.500",
    "1,1016.7,0.1610,0.0210,1.600,2.600",
    "2,1016.7,0.1620,0.0220,1.700,2.700",
    "3,1016.7,0.1630,0.0230,1.800,2.800",
]


def _mixed_capture() -> tuple[bytes, dict[str, int], int]:
    """A capture with every kind of bad line the spec lists, between valid records."""
    lines = [
        "Minitaur boot v2.1 -- serial ready",  # banner (text)
        ".1500,0.0100,1.000,2.000",  # truncated first line
        "limb,time_ms,position_m,velocity_mps,current_alpha_A,current_beta_A",  # header
        "# a comment",
        *GOOD[:4],
        "",  # blank
        "2,1005,0.15,0.01,1.0",  # wrong field count
        "1,1006,0.15,0.0\x1a1,1.0,2.0",  # garbled byte
        "3,1007,0.15,nan,1.0,2.0",  # non-finite
        "0,1008,0.15,0.01,inf,2.0",  # non-finite
        "5,1009,0.15,0.01,1.0,2.0",  # limb out of range
        "0,990,0.15,0.01,1.0,2.0",  # time going backwards for limb 0
        *GOOD[4:],
        "0,1033.3,0.17,0.0",  # truncated last line, no newline
    ]
    expected = {"text": 1, "truncated": 2, "field_count": 1, "malformed_number": 1, "non_finite": 2,
                "limb_out_of_range": 1, "time_backwards": 1}
    return "\n".join(lines).encode("latin-1"), expected, len(GOOD)


def test_mixed_capture_keeps_every_valid_record_and_names_each_reason(tmp_path):
    data, expected, n_good = _mixed_capture()
    p = tmp_path / "trial.txt"
    p.write_bytes(data)
    trial = read_log(p)
    r = trial.report
    assert r.records_kept == n_good == trial.n_records
    assert {k: v for k, v in r.skipped_by_reason.items() if v} == expected
    assert r.header_lines == 1 and r.comment_lines == 1 and r.blank_lines == 1
    assert r.lines_read == data.count(b"\n") + 1
    assert r.examples["time_backwards"] == [15]
    assert r.examples["limb_out_of_range"] == [14]
    assert r.examples["truncated"] == [2, 20]
    assert set(r.skipped_by_reason) == set(SKIP_REASONS)
    # The kept values are the good lines' values.
    np.testing.assert_allclose(trial.records[Limb.RF].values[:, 0], [0.152, 0.162])
    np.testing.assert_allclose(trial.records[Limb.LF].time_ms, [1000, 1016.7])


def test_strict_mode_names_file_line_and_reason(tmp_path):
    data, _, _ = _mixed_capture()
    p = tmp_path / "bad.txt"
    p.write_bytes(data)
    with pytest.raises(ParseError) as ei:
        read_log(p, strict=True)
    err = ei.value
    assert err.line == 1 and err.reason == "text"
    assert str(p) in str(err) and ":1:" in str(err)
    # A file whose only problem comes late: the line named is that one.
    q = tmp_path / "late.txt"
    q.write_text("\n".join([*GOOD, "3,1,0.1,0.1,0.1,0.1"]) + "\n")
    with pytest.raises(ParseError, match=r"late\.txt:9: .*time_backwards"):
        read_log(q, strict=True)
    # Strict mode on a clean file reads it.
    ok = tmp_path / "ok.txt"
    ok.write_text("\n".join(GOOD) + "\n")
    assert read_log(ok, strict=True).n_records == len(GOOD)


@pytest.mark.parametrize(
    "content",
    [b"", b"limb,time_ms,position_m,velocity_mps,current_alpha_A,current_beta_A\n", b"# only\n\n\n",
     b"\x00\x00\x00", b"\xff\xfe garbage \x80\x81\n" * 3],
    ids=["empty", "header-only", "comments", "nul", "latin1"],
)
def test_files_with_no_records_raise_naming_the_file(tmp_path, content):
    p = tmp_path / "empty.txt"
    p.write_bytes(content)
    with pytest.raises(ParseError, match=r"empty\.txt.*no (valid )?records"):
        read_log(p)


def test_delimiters_crlf_spaces_tabs_and_latin1(tmp_path):
    lines = [
        "0,1000,0.15,0.01,1.0,2.0\r",
        "1\t1000\t0.15\t0.01\t1.0\t2.0\r",
        "2 1000 0.15 0.01 1.0 2.0\r",
        " 3 , 1000 ,0.15, 0.01 , 1.0,2.0 \r",
        "caf\xe9 latin-1 text\r",
        "0,\t1016,0.15 0.01,1.0,2.0\r",  # mixed delimiters in one line
    ]
    p = tmp_path / "mixed.txt"
    p.write_bytes("\n".join(lines).encode("latin-1"))
    trial = read_log(p)
    assert trial.n_records == 5
    assert trial.report.skipped_by_reason["text"] == 1
    assert trial.limbs == (Limb.LF, Limb.LB, Limb.RF, Limb.RB)
    np.testing.assert_allclose(trial.records[Limb.RB].values[0], [0.15, 0.01, 1.0, 2.0])


def test_huge_line_and_nul_bytes_do_not_crash(tmp_path):
    big = b"9" * (10 * 1024 * 1024)
    data = b"\n".join([GOOD[0].encode(), big, b"1,1000,0.1,\x00,1.0,2.0", GOOD[1].encode(),
                       b"x" * 5_000_000 + b"," * 5])
    p = tmp_path / "huge.txt"
    p.write_bytes(data)
    trial = read_log(p)
    assert trial.n_records == 2
    assert trial.report.skipped == 3


def test_grid_aligns_limbs_reports_gaps_and_fills_explicitly():
    trial, _ = synthetic_trial(stand_s=1.0, pronk_s=1.0)
    lines = format_log_lines(trial, precision=5)
    # Drop limb 2's records at ticks 10..12 and jitter the times of limb 1 by +-3 ms.
    kept = []
    for line in lines[1:]:
        code, t = line.split(",")[:2]
        tick = round((float(t) - 5000.0) / (1000 / 60))
        if code == "2" and 10 <= tick <= 12:
            continue
        if code == "1":
            parts = line.split(",")
            parts[1] = f"{float(t) + (3 if tick % 2 else -3):.1f}"
            line = ",".join(parts)
        kept.append(line)
    t2 = parse_log_bytes(("\n".join(kept) + "\n").encode())
    g = t2.grid()
    assert abs(g.rate_hz - 60.0) < 0.5
    assert g.n_ticks == trial.grid().n_ticks
    assert g.missing == 3 and g.gap_ticks == 3
    assert g.gap_runs() == [(Limb.RF, 10, 3)]
    assert np.isnan(g.values[11, g.limb_index(Limb.RF)]).all()
    f = g.filled("hold")
    assert f.filled_count == 3 and f.missing == 3  # `present` still says what was a record
    np.testing.assert_array_equal(f.values[11, 2], g.values[9, 2])
    lin = g.filled("linear")
    assert np.isfinite(lin.values).all()


def test_write_then_read_is_exact_with_full_precision(tmp_path):
    trial, _ = synthetic_trial(stand_s=0.5, pronk_s=0.5, seed=3)
    p = tmp_path / "out" / "t.txt"
    write_log(trial, p, precision=None)
    back = read_log(p, strict=True)
    for limb in trial.limbs:
        np.testing.assert_array_equal(back.records[limb].values, trial.records[limb].values)
        np.testing.assert_array_equal(back.records[limb].time_ms, trial.records[limb].time_ms)
    assert p.read_text().splitlines()[0] == "limb,time_ms,position_m,velocity_mps,current_alpha_A,current_beta_A"
    assert not list(p.parent.glob(".*tmp"))  # the atomic write left no temporary file


finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False, width=64)


@st.composite
def trials(draw):
    n = draw(st.integers(min_value=1, max_value=40))
    dts = draw(st.lists(st.floats(min_value=0.0, max_value=100.0, allow_nan=False), min_size=n, max_size=n))
    t = np.cumsum(np.asarray(dts))
    vals = np.asarray(draw(st.lists(finite, min_size=n * 16, max_size=n * 16))).reshape(n, 4, 4)
    present = np.asarray(draw(st.lists(st.booleans(), min_size=n * 4, max_size=n * 4))).reshape(n, 4)
    present[0] = True
    return Trial.from_arrays(t, vals, present=present)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(trial=trials(), header=st.booleans())
def test_property_write_read_round_trip(trial, header):
    text = "\n".join(format_log_lines(trial, precision=None, header=header)) + "\n"
    back = parse_log_bytes(text.encode(), strict=True)
    assert back.limbs == trial.limbs
    for limb in trial.limbs:
        np.testing.assert_array_equal(back.records[limb].values, trial.records[limb].values)
        np.testing.assert_array_equal(back.records[limb].time_ms, trial.records[limb].time_ms)
    assert back.report.skipped == 0


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=2000))
def test_property_arbitrary_bytes_never_crash(data):
    try:
        trial = parse_log_bytes(data, source="fuzz.txt")
    except ParseError as exc:
        assert "fuzz.txt" in str(exc)
        return
    r = trial.report
    assert r.records_kept == trial.n_records > 0
    assert r.records_kept + r.skipped + r.header_lines + r.comment_lines + r.blank_lines == r.lines_read


line_soup = st.lists(
    st.one_of(
        st.sampled_from(GOOD),
        st.text(alphabet="0123456789.,-+e \tnaif#x\r", max_size=40),
        st.sampled_from(["", "# c", "limb,time_ms", "BOOT OK"]),
    ),
    max_size=60,
)


@settings(max_examples=200, deadline=None)
@given(lines=line_soup)
def test_property_garbage_between_records_keeps_the_accounting(lines):
    data = "\n".join(lines).encode()
    try:
        trial = parse_log_bytes(data)
    except ParseError:
        return
    r = trial.report
    assert r.records_kept + r.skipped + r.header_lines + r.comment_lines + r.blank_lines == r.lines_read
    for limb in trial.limbs:
        assert np.all(np.diff(trial.records[limb].time_ms) >= 0)
        assert np.isfinite(trial.records[limb].values).all()


@settings(max_examples=200, deadline=None)
@given(lines=line_soup)
def test_property_stream_line_parser_agrees_with_the_batch_reader(lines):
    """parse_line (the stream's) keeps exactly the records the batch reader keeps, bar time order."""
    from limbwatch.logs import Record, parse_line

    data = "\n".join(lines).encode()
    streamed = [r for r in (parse_line(line) for line in data.split(b"\n")) if isinstance(r, Record)]
    try:
        trial = parse_log_bytes(data)
    except ParseError:
        assert streamed == []  # no record at all: the batch reader raised for the same reason
        return
    kept = (trial.report.records_kept + trial.report.skipped_by_reason["time_backwards"]
            + trial.report.skipped_by_reason["time_outlier"])
    assert len(streamed) == kept


def test_the_line_parser_and_the_batch_reader_agree_on_the_limb_codes_range():
    """Limb codes 0-3 are records, 4 and -1 are ``limb_out_of_range`` for both readers (a mutant accepting 4 in
    the stream's line parser survived the suite, issue 32)."""
    from limbwatch.logs import Record, parse_line

    for code, ok in ((0, True), (3, True), (4, False), (-1, False)):
        line = f"{code},1000.0,0.15,0.01,2.0,2.5".encode()
        got = parse_line(line)
        assert isinstance(got, Record) if ok else got == "limb_out_of_range", (code, got)
        rep = parse_log_bytes(b"0,983.3,0.15,0.01,2.0,2.5\n" + line + b"\n", source="x.txt").report
        assert rep.skipped_by_reason["limb_out_of_range"] == (0 if ok else 1), code
