"""Captures whose time stamps jump at random: the rate, the grid and ``inspect`` on them.

The two files in ``tests/data/hostile/`` are the inputs that crashed ``limbwatch inspect``
before (issue 15): each record's ``time_ms`` far from the last, some fields empty or
``-inf``. ``jumping_times_nan_rate.txt`` ended in ``ValueError: cannot convert float NaN
to integer`` in ``Trial.rate_hz``; ``jumping_times_huge_span.txt`` asked NumPy for a
92 GiB grid.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from limbwatch.cli import main
from limbwatch.errors import InputError, ParseError
from limbwatch.limbs import Limb
from limbwatch.logs import parse_log_bytes, read_log
from limbwatch.trial import MAX_GAP_MS, LimbRecords, Trial

HOSTILE = Path(__file__).resolve().parent / "data" / "hostile"


def _lines(rows) -> bytes:
    return ("\n".join(",".join(str(x) for x in r) for r in rows) + "\n").encode()


def _ticks(n: int, t0: float = 1000.0, dt: float = 1000 / 60, limbs=range(4)) -> list[tuple]:
    return [(code, round(t0 + k * dt, 1), 0.17, 0.01 * k, 2.0, 2.5) for k in range(n) for code in limbs]


@pytest.mark.parametrize("name", ["jumping_times_nan_rate.txt", "jumping_times_huge_span.txt"])
def test_inspect_json_on_the_captures_that_crashed_it(name, capsys):
    path = HOSTILE / name
    assert main(["inspect", "--json", "--no-cache", str(path)]) == 0
    (row,) = json.loads(capsys.readouterr().out)
    assert "error" not in row
    trial = read_log(path)
    assert row["records"] == trial.report.records_kept > 0
    assert np.isfinite(row["rate_hz"]) and row["rate_hz"] >= 0
    # Every kept record is either on the grid or counted off it; the grid is small.
    grid = trial.grid()
    placed = int(grid.present.sum()) + grid.duplicates
    assert placed + row["off_grid"] == row["records"]
    assert grid.n_ticks < 10_000 and row["duration_s"] < 10_000


def test_rate_of_a_limb_without_ticks_near_its_median_interval():
    # Intervals 1 ms and 100 ms alternate: the median (50.5) has no interval within 50 %.
    t = np.cumsum([0.0] + [1.0, 100.0] * 10)
    tr = Trial({Limb.LF: LimbRecords(t, np.zeros((t.size, 4)))})
    rate = tr.rate_hz()
    assert np.isfinite(rate) and rate > 0
    assert tr.grid().n_ticks <= int(round((t[-1] - t[0]) * rate / 1000)) + 1


@pytest.mark.parametrize("times", [
    [5.0],  # one record
    [5.0, 5.0, 5.0],  # duplicates only
])
def test_no_rate_from_one_time_and_the_grid_holds_one_tick(times):
    t = np.array(times)
    tr = Trial({Limb.LF: LimbRecords(t, np.arange(t.size * 4.0).reshape(-1, 4)),
                Limb.RB: LimbRecords(np.array([7.0]), np.ones((1, 4)))})
    assert np.isnan(tr.rate_hz())
    g = tr.grid()
    assert g.n_ticks == 1 and g.present.all() and g.duplicates == len(times) - 1


def test_one_record_per_limb_reads_and_inspects(tmp_path, capsys):
    p = tmp_path / "one.txt"
    p.write_bytes(_lines([(0, 10, 0.1, 0, 1, 1), (1, 11, 0.1, 0, 1, 1), (2, 500, 0.1, 0, 1, 1)]))
    assert main(["inspect", "--json", "--no-cache", str(p)]) == 0
    (row,) = json.loads(capsys.readouterr().out)
    assert row["records"] == 3 and "error" not in row


def test_huge_and_negative_times_keep_the_body_of_the_capture():
    rows = _ticks(600)
    rows.insert(700, (2, 1e15, 0.2, 0.0, 1.0, 1.0))  # a garbled time stamp far ahead (mid-limb)
    rows.append((3, 9e14, 0.2, 0.0, 1.0, 1.0))  # ... and as a limb's last record
    rows.insert(0, (1, -4e12, 0.2, 0.0, 1.0, 1.0))  # ... and far behind, as a limb's first record
    trial = parse_log_bytes(_lines(rows), source="jumps.txt")
    # The reader keeps RF's records after its lone jump ahead (it used to drop them all as time_backwards).
    assert trial.report.skipped_by_reason["time_outlier"] == 1
    assert trial.report.skipped_by_reason["time_backwards"] == 0
    assert len(trial.records[Limb.RF]) == 600
    grid = trial.grid()
    assert grid.off_grid == 2  # the first LB and the last RB record: outside the capture's body
    assert grid.n_ticks == 600 and grid.present.all()
    assert abs(grid.rate_hz - 60.0) < 0.1


def test_a_second_capture_after_a_long_silence_is_counted_off_the_grid():
    rows = _ticks(300) + _ticks(100, t0=1000.0 + MAX_GAP_MS + 5000.0)
    grid = parse_log_bytes(_lines(rows)).grid()
    assert grid.n_ticks == 300 and grid.off_grid == 400


def test_times_that_follow_no_tick_are_a_clear_error_not_a_giant_array():
    # Records every 1 ms for a minute, then one every 59 s for ten days: no silence longer than
    # the gap limit, but a grid at 1 kHz over ten days would need 8.6e8 ticks.
    rows = [(0, float(k), 0.1, 0, 1, 1) for k in range(60_000)]
    rows += [(0, 60_000.0 + 59_000.0 * k, 0.1, 0, 1, 1) for k in range(1, 14_700)]
    trial = parse_log_bytes(_lines(rows), source="sparse.txt")
    with pytest.raises(InputError, match=r"^sparse\.txt: the records span .* ticks, more than"):
        trial.grid()


def test_a_lone_time_stamp_ahead_does_not_cost_the_records_after_it():
    t = [0, 17, 33, 1e12, 50, 67, 83, 100]
    trial = parse_log_bytes(_lines([(0, x, 0.1, 0, 1, 1) for x in t]))
    assert list(trial.records[Limb.LF].time_ms) == [0, 17, 33, 50, 67, 83, 100]
    r = trial.report
    assert r.skipped_by_reason["time_outlier"] == 1 and r.examples["time_outlier"] == [4]
    # A record older than the one before it is still time_backwards, and the earlier one stays.
    trial = parse_log_bytes(_lines([(0, x, 0.1, 0, 1, 1) for x in [0, 17, 33, 20, 50]]))
    assert list(trial.records[Limb.LF].time_ms) == [0, 17, 33, 50]
    assert trial.report.skipped_by_reason["time_backwards"] == 1


def test_a_byte_order_mark_does_not_cost_the_first_record():
    data = b"\xef\xbb\xbf" + _lines(_ticks(3))
    trial = parse_log_bytes(data)
    assert trial.report.records_kept == 12 and trial.report.skipped == 0


def test_a_utf16_capture_is_named_as_such():
    data = "\n".join(",".join(str(x) for x in r) for r in _ticks(3)).encode("utf-16")
    with pytest.raises(ParseError, match="UTF-16"):
        parse_log_bytes(data, source="wide.txt")


def test_long_garbled_lines_do_not_make_the_line_parser_backtrack(tmp_path):
    """A 4 KB run of digits or blanks (the longest line the stream passes on) once took the
    stream's record pattern 2.6 s *per line* (ambiguous number and separator patterns:
    catastrophic backtracking), so a garbled serial line could stall a live monitor. 200 such
    lines now parse in milliseconds; the subprocess's timeout only catches a relapse (it was
    minutes), it does not time the parser."""
    import subprocess
    import sys

    code = ("from limbwatch.logs import parse_line\n"
            "lines = [b'0,' + b'1' * 4090, b'0,1,1,1,1,' + b'1' * 4080 + b'x', b'0' + b'\\t \\t' * 1000] * 67\n"
            "print(sum(isinstance(parse_line(x), str) for x in lines))\n")
    src = Path(__file__).resolve().parent.parent / "src"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                         env={"PYTHONPATH": str(src), "PATH": "/usr/bin:/bin"})
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "201"  # none of them is a record


def test_the_monitor_reads_a_first_record_behind_a_byte_order_mark():
    from limbwatch.stream.monitor import Monitor
    from limbwatch.stream.sources import EdgeLine, Link
    from limbwatch.verdict import Assessment, Verdict

    class Always:
        def reset(self):
            pass

        def update_one(self, tick):
            return Assessment(Verdict.N, 1.0)

    m = Monitor(Always())
    lines = [ln.encode() for ln in _lines(_ticks(3)).decode().splitlines()]
    lines[0] = b"\xef\xbb\xbf" + lines[0]
    lines[5] = b"\xef\xbb\xbf" + lines[5]
    events = list(m.run([Link("connected"), *lines[:-1], EdgeLine(lines[-1])]))
    assert m.stats.records == 11  # the first line's mark is dropped; one inside the stream is garbage
    assert m.stats.skipped == {"malformed_number": 1}
    assert [e.verdict for e in events if e.verdict is not None] == [Verdict.N]


def test_one_absurd_velocity_does_not_blind_the_motion_rule_for_the_rest_of_the_trial():
    """A garbled 1e300 m/s used to overflow the running sum of squares: NaN from there on, so
    no tick after it was in motion (and NumPy warned). It counts as 1000 m/s now."""
    import warnings

    from helpers import synthetic_trial
    from limbwatch.motion import in_motion

    trial, truth = synthetic_trial(stand_s=2.0, pronk_s=6.0)
    clean = in_motion(trial)
    rec = trial.records[Limb.LF]
    values = rec.values.copy()
    values[30, 1] = 1e300  # while standing, 0.5 s into the trial
    bad = Trial({**trial.records, Limb.LF: LimbRecords(rec.time_ms, values)})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        moving = in_motion(bad)
    assert moving[200:].tolist() == clean[200:].tolist() and clean[200:].any()


def test_a_number_beyond_float32_is_non_finite_for_the_reader_and_the_stream():
    from limbwatch.logs import parse_line

    line = b"1,7816.0,-2.5767,-1.4131,-0.4048,3.4028235677973366e+38"
    assert parse_line(line) == "non_finite"
    trial = parse_log_bytes(_lines(_ticks(2)) + line + b"\n")
    assert trial.report.skipped_by_reason["non_finite"] == 1 and trial.report.records_kept == 8
    assert parse_line(b"1,7816.0,-2.5767,-1.4131,-0.4048,3.4e38") != "non_finite"
