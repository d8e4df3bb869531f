"""The fuzz harness's two halves: hostile capture bytes (Hypothesis strategies) and the oracle.

The oracle (``check_*``) states what every entry point that reads a log owes a user, for
*any* bytes: a clear error of the hierarchy naming the file (exit 2), or a result whose
skips are counted, never another exception. For the reader it is also a differential
check: the batch reader (the vectorised fast path, Arrow's CSV conversion, and the
per-line slow path that names the reasons) against :func:`limbwatch.logs.parse_line` (the
stream's pure-Python line parser): every line the stream calls a record is kept by the
batch reader with the same values, or counted as out of time order, and the kept ones
are a longest in-order run of each limb's records.

Shared by ``tests/test_fuzz.py`` (Hypothesis, bounded) and ``tests/fuzz/fuzz_logs.py``
(atheris, coverage-guided). Sizes are kept small (hundreds of records) so that an
example takes milliseconds; a 10 MB line is one of the strategies.
"""

from __future__ import annotations

import json
import math
from bisect import bisect_right
from pathlib import Path

import numpy as np
from hypothesis import strategies as st

from limbwatch.errors import InputError, ParseError
from limbwatch.limbs import Limb
from limbwatch.logs import _UTF8_BOM, MAX_LINE_CHARS, Record, parse_line, parse_log_bytes
from limbwatch.trial import MAX_GRID_TICKS, Trial

# ------------------------------------------------------------------------------ strategies
TICK_MS = 1000.0 / 60.0

_finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
_value_text = st.one_of(
    st.floats(-50, 50).map(lambda v: f"{v:.4f}"),
    _finite.map(repr),
    st.sampled_from(["", "-inf", "inf", "nan", "NaN", "1e999", "-1e400", "+.5", "5.", "-0", "0x10",
                     "1,5", "\x00", "--1", "1e", ".", "e5"]),
)
_sep = st.sampled_from([",", ",", ",", "\t", " ", " , ", ", ", "  \t"])
_eol = st.sampled_from([b"\n", b"\n", b"\n", b"\r\n", b"\r\r\n", b"\n\n"])


@st.composite
def _times(draw, n: int) -> list[float]:
    """``n`` time stamps from one of the ways a capture's clock goes wrong (or right)."""
    kind = draw(st.sampled_from(["ticks", "ticks", "random", "huge", "negative", "duplicates",
                                 "reset", "lone_jumps", "integer_ms"]))
    t0 = draw(st.sampled_from([0.0, 1000.0, 5e6, -3e4]))
    if kind == "ticks":
        jitter = draw(st.sampled_from([0.0, 1.0, 4.0]))
        rng = np.random.default_rng(draw(st.integers(0, 2**16)))
        return list(t0 + np.arange(n) * TICK_MS + rng.uniform(-jitter, jitter, n))
    if kind == "random":
        return draw(st.lists(st.floats(-1e7, 1e7), min_size=n, max_size=n))
    if kind == "huge":
        return draw(st.lists(st.sampled_from([1e15, 9.9e14, 1e300, 1.7e308, 2.0**63, 2.0**53 + 1]) | _finite,
                             min_size=n, max_size=n))
    if kind == "negative":
        return draw(st.lists(st.floats(-1e15, 0.0), min_size=n, max_size=n))
    if kind == "duplicates":
        pool = draw(st.lists(st.floats(0, 1e5), min_size=1, max_size=3))
        return draw(st.lists(st.sampled_from(pool), min_size=n, max_size=n))
    if kind == "reset":
        cut = draw(st.integers(0, max(0, n - 1)))
        return [t0 + k * TICK_MS for k in range(cut)] + [k * TICK_MS for k in range(n - cut)]
    if kind == "lone_jumps":
        out = [t0 + k * TICK_MS for k in range(n)]
        for k in draw(st.lists(st.integers(0, max(0, n - 1)), max_size=3)):
            if n:
                out[k] = draw(st.sampled_from([1e15, -1e15, 1e12, 0.0]))
        return out
    return [float(int(t0 + k * TICK_MS)) for k in range(n)]  # integer_ms: rounded like a firmware clock


def _fmt_time(t: float, style: int) -> str:
    if style == 0 and math.isfinite(t) and abs(t) < 1e15:
        return f"{t:.1f}"
    if style == 1 and math.isfinite(t) and abs(t) < 1e18:
        return str(int(t))
    return repr(t)


@st.composite
def record_lines(draw, max_records: int = 200) -> list[bytes]:
    """Record-shaped lines: some valid, some with empty, non-finite or odd fields."""
    n = draw(st.integers(0, max_records) | st.just(1))
    limbs_kind = draw(st.sampled_from(["all", "all", "one", "random"]))
    one = draw(st.integers(0, 3))
    times = draw(_times(4 * n if limbs_kind == "all" else n))
    style = draw(st.integers(0, 2))
    bad_share = draw(st.sampled_from([0.0, 0.0, 0.05, 0.5]))
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    lines = []
    for i, t in enumerate(times):
        limb = i % 4 if limbs_kind == "all" else one if limbs_kind == "one" else draw(st.integers(-1, 5))
        sep = draw(_sep) if rng.random() < 0.1 else ","
        fields = [str(limb), _fmt_time(t, style)] + [f"{v:.4f}" for v in rng.normal(0, 2, 4)]
        if rng.random() < bad_share:
            fields[int(rng.integers(1, 6))] = draw(_value_text)
        lines.append(sep.join(fields).encode())
    return lines


_junk_line = st.one_of(
    st.binary(max_size=120),
    st.sampled_from([b"Ghost Robotics Minitaur mainboard fw 1.4.2", b"limb,time_ms,position_m,velocity_mps,"
                     b"current_alpha_A,current_beta_A", b"# comment", b"", b"   ", b"\x00\x00\x00",
                     b"0,1,2", b"1,2,3,4,5,6,7", b"3,1007,0.15,nan,1.0,2.0", b"\xff\xfe0\x00,\x001\x00",
                     b"0,16.7,0.1\x1a5,0.0,1.0,2.0", b"\xef\xbb\xbf0,5,1,1,1,1", b"0;5;1;1;1;1"]),
    st.text(max_size=60).map(lambda s: s.encode("utf-8")),
    st.text(max_size=30).map(lambda s: s.encode("utf-16")),
    st.text(alphabet=st.characters(max_codepoint=255), max_size=60).map(lambda s: s.encode("latin-1")),
)

#: A 10 MB line (a serial terminal that lost every newline), and a 10 MB line of one number.
LONG_LINES = (b"0,16.7,0.17,0.01,2.0,2.5" * 420_000, b"0," + b"1" * 10_000_000)


@st.composite
def hostile_logs(draw, max_records: int = 200, long_lines: bool = False) -> bytes:
    """The bytes of a capture: records (valid or not) and junk lines, interleaved, then maybe
    re-encoded, cut, or given a byte-order mark."""
    recs = draw(record_lines(max_records))
    junk = draw(st.lists(_junk_line, max_size=12))
    lines = list(recs)
    for j in junk:
        lines.insert(draw(st.integers(0, len(lines))), j)
    if long_lines and draw(st.integers(0, 9)) == 0:
        lines.insert(draw(st.integers(0, len(lines))), draw(st.sampled_from(LONG_LINES)))
    eol = draw(_eol)
    data = eol.join(lines) + draw(st.sampled_from([eol, b""]))
    whole = draw(st.sampled_from(["as_is"] * 6 + ["utf16", "bom", "cut", "nul"]))
    if whole == "utf16":
        data = data.decode("latin-1").encode("utf-16")
    elif whole == "bom":
        data = _UTF8_BOM + data
    elif whole == "cut" and data:
        data = data[: draw(st.integers(0, len(data)))]
    elif whole == "nul" and data:
        k = draw(st.integers(0, len(data)))
        data = data[:k] + b"\x00" * draw(st.integers(1, 8)) + data[k:]
    return data


# ------------------------------------------------------------------------------ oracle
def streamed_records(data: bytes) -> list[Record]:
    """The records the stream's line parser sees in ``data`` (lines cut at newlines, as the batch reader)."""
    if data.startswith(_UTF8_BOM):
        data = data[len(_UTF8_BOM):]
    return [r for r in (parse_line(ln) for ln in data.split(b"\n")) if isinstance(r, Record)]


def longest_in_order(times: list[float]) -> int:
    """The length of a longest non-decreasing subsequence (patience sorting; independent of the reader)."""
    tails: list[float] = []
    for t in times:
        k = bisect_right(tails, t)
        if k == len(tails):
            tails.append(t)
        else:
            tails[k] = t
    return len(tails)


def _is_subsequence(small: list, big: list) -> bool:
    it = iter(big)
    return all(any(x == y for y in it) for x in small)


def check_reader(data: bytes, source: str = "fuzz.txt") -> Trial | None:
    """The batch reader on ``data``: a ParseError naming ``source``, or every record kept or counted."""
    streamed = streamed_records(data)
    try:
        trial = parse_log_bytes(data, source=source)
    except ParseError as exc:
        assert exc.exit_code == 2 and str(exc).startswith(f"{source}: "), str(exc)
        assert not streamed, f"the reader found no records, the line parser {len(streamed)}: {exc}"
        return None
    r = trial.report
    assert r.records_kept == trial.n_records > 0
    assert r.records_kept + r.skipped_by_reason["time_backwards"] + r.skipped_by_reason["time_outlier"] \
        == len(streamed), (r.to_dict(), len(streamed))
    assert r.records_kept + r.skipped + r.header_lines + r.comment_lines + r.blank_lines == r.lines_read
    for limb in Limb:
        mine = [(x.time_ms, x.values) for x in streamed if x.limb is limb]
        rec = trial.records.get(limb)
        kept = [] if rec is None else [(float(t), tuple(float(v) for v in vals))
                                       for t, vals in zip(rec.time_ms, rec.values, strict=True)]
        assert _is_subsequence(kept, mine), f"{limb.name}: a kept record the line parser does not see"
        assert len(kept) == longest_in_order([t for t, _ in mine]), f"{limb.name}: not a longest in-order run"
        if rec is not None:
            assert np.isfinite(rec.values).all() and np.isfinite(rec.time_ms).all()
            assert (np.diff(rec.time_ms) >= 0).all()
    return trial


def check_grid(trial: Trial) -> object | None:
    """``Trial.grid()``: an InputError naming the file, or a bounded grid that accounts for every record."""
    try:
        g = trial.grid()
    except InputError as exc:
        assert exc.exit_code == 2 and str(exc).startswith(f"{trial.source}: "), str(exc)
        return None
    assert g.n_ticks <= MAX_GRID_TICKS
    assert int(g.present.sum()) + g.duplicates + g.off_grid == trial.n_records
    assert np.isfinite(g.values[g.present]).all() and not np.isfinite(g.values[~g.present]).any()
    assert math.isfinite(g.rate_hz) and g.rate_hz >= 0
    return g


def check_inspect_row(trial: Trial) -> dict | None:
    """The ``inspect --json`` row: valid JSON (no NaN), its counts those of the reader and the grid."""
    from limbwatch.inspect import summarize

    try:
        row = summarize(trial)
    except InputError as exc:
        assert str(exc).startswith(f"{trial.source}: ")
        return None
    json.dumps(row, allow_nan=False)
    assert row["records"] == trial.report.records_kept and row["skipped"] == trial.report.skipped
    return row


def check_diagnose(diagnoser, path: Path) -> dict | None:
    """``diagnose``'s object for one file: a verdict with finite numbers, or an InputError naming the file."""
    from limbwatch.workflow.cli.diagnose import diagnose_file
    from limbwatch.verdict import Verdict

    try:
        out = diagnose_file(diagnoser, path)
    except InputError as exc:
        assert exc.exit_code == 2 and str(path) in str(exc), str(exc)
        return None
    json.dumps(out, allow_nan=False)
    assert out["verdict"] in {v.value for v in Verdict}
    return out


def check_monitor(scorer, data: bytes) -> list[dict]:
    """The monitor on ``data`` as stdin would deliver it: events that are valid JSON; every record counted."""
    from limbwatch.stream.monitor import Monitor
    from limbwatch.stream.sources import EdgeLine, Link, _LineSplitter

    split = _LineSplitter()
    items: list = [Link("connected", "fuzz")]
    for k in range(0, len(data), 1 << 16):  # stdin's chunks
        items.extend(split.feed(data[k:k + (1 << 16)]))
    tail = split.drop_partial()
    if tail:
        items.append(EdgeLine(tail))
    m = Monitor(scorer)
    events = []
    for ev in m.run(items):
        ev.describe()
        events.append(ev.to_json())
        json.dumps(events[-1], allow_nan=False)
    if max((len(x) for x in data.split(b"\n")), default=0) <= MAX_LINE_CHARS:
        assert m.stats.records == len(streamed_records(data))
    return events


def check_all(data: bytes, *, tmp: Path, diagnoser=None) -> bool:
    """Every in-process entry point on one input (the atheris target and the broad Hypothesis test); with a
    Diagnoser also the monitor-vs-batch oracle (on a clean capture the monitor ends on ``diagnose``'s
    verdict). Returns whether that oracle applied."""
    from fuzzing_inputs import check_monitor_matches_batch

    trial = check_reader(data, source=str(tmp / "fuzz.txt"))
    if trial is not None:
        check_grid(trial)
        check_inspect_row(trial)
    if diagnoser is None:
        return False
    path = tmp / "fuzz.txt"
    path.write_bytes(data)
    batch = check_diagnose(diagnoser, path)
    diagnoser.reset()
    events = check_monitor(diagnoser, data)
    diagnoser.reset()
    return check_monitor_matches_batch(diagnoser, path, events, batch)
