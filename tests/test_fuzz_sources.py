"""Fuzzing the monitor's live sources: ``--follow`` (a real file still being written) and the serial port (a real
pseudo-terminal, as ``tests/test_stream_pty.py``), with hostile bytes and lines cut across writes.

A drawn capture is a clean synthetic trial's lines with hostile chunks spliced in (any bytes, NULs, a line of
several kilobytes, a record cut short, a BOM, bare carriage returns) and written in drawn pieces, so that lines
straddle the writes. The oracle, for any such bytes:

* the source yields exactly the lines the bytes hold (split at ``\\n``, a line longer than
  :data:`~limbwatch.stream.sources.MAX_LINE_BYTES` cut in pieces; a followed file's last line without its newline
  as an :class:`~limbwatch.stream.sources.EdgeLine` when the capture ends), computed here from the bytes, not by
  the source's splitter;
* the monitor (the tiny model's calibrated Diagnoser) takes every one without raising: each line is a record or
  a skip counted by its reason (``records + sum(skipped) == lines``), every clean record line spliced intact is
  kept as a record, and the monitor keeps going: the clean trial's last second (no hostile chunk in it) is scored
  tick by tick, and the stream ends on a verdict.
"""

from __future__ import annotations

import os
import pty
import threading
import tty
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from limbwatch.stream import FollowSource, ManualClock, Monitor, SerialSource
from limbwatch.stream.sources import IDLE, MAX_LINE_BYTES, EdgeLine, Link

SCALE = int(os.environ.get("LIMBWATCH_FUZZ_SCALE", "1"))
TAIL_TICKS = 60  # the clean last second: no hostile chunk lands in it


def _fuzz(n: int):
    return settings(max_examples=n * SCALE, deadline=None, derandomize=SCALE == 1,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def clean_lines() -> list[bytes]:
    """Four seconds of an intact synthetic pronk as record lines (no header), four per tick."""
    from limbwatch.detect._synthetic import synthetic_trial
    from limbwatch.limbs import Condition
    from limbwatch.logs import format_log_lines

    trial = synthetic_trial(Condition.N, seed=5, duration_s=4.0, rest_s=0.5)
    return [ln.encode() for ln in format_log_lines(trial, precision=5, header=False)]


@pytest.fixture(scope="module")
def diagnoser(tiny_model):
    from limbwatch.workflow.model import read_diagnoser

    return read_diagnoser(tiny_model)


_hostile = st.one_of(
    st.binary(min_size=1, max_size=48),
    st.sampled_from([b"\x00\x00\x00", b"\xef\xbb\xbf", b"\r", b"\r\n", b"\n\n", b"\xff\xfe", b"nan,nan",
                     b"0,1e308,inf,-inf,1,2", b"3,,,,,", b"9,1000,0.1,0.1,1,1\n", b"limb,time_ms\n"]),
    st.integers(MAX_LINE_BYTES - 2, 2 * MAX_LINE_BYTES + 3).map(lambda n: b"Z" * n),  # a line past the cut
)


@st.composite
def captures(draw, n_lines: int):
    """(hostile chunks by the index of the clean line they go before, the clean lines cut short, whether the
    capture ends with its newline, write sizes). Nothing hostile reaches the last TAIL_TICKS ticks' lines."""
    last = n_lines - 4 * TAIL_TICKS - 5  # a cut line or an open chunk merges at most the line after it
    spots = draw(st.dictionaries(st.integers(0, last), st.lists(_hostile, min_size=1, max_size=3), max_size=6))
    cut = draw(st.sets(st.integers(1, last), max_size=3))  # these lines lose their end and newline
    keep_tail_newline = draw(st.booleans())
    return spots, cut, keep_tail_newline, draw(st.lists(st.integers(1, 4000), min_size=1, max_size=24))


def _assemble(lines: list[bytes], spots, cut, keep_tail_newline) -> tuple[bytes, set[int]]:
    """The capture's bytes and the indices of the clean lines in it whole, on a line of their own."""
    out = bytearray()
    intact = set()
    for i, ln in enumerate(lines):
        for chunk in spots.get(i, []):
            out += chunk
        if i in cut:
            out += ln[: max(1, len(ln) // 2)]  # the rest of the record never comes
            continue
        if not out or out.endswith(b"\n"):
            intact.add(i)
        out += ln + b"\n"
    if not keep_tail_newline:  # the last record without its newline: whole, at the end of the input
        out = out[:-1]
    return bytes(out), intact


def expected_lines(data: bytes) -> tuple[list[bytes], bytes]:
    """The lines a source must yield for ``data`` (complete ones, cut at MAX_LINE_BYTES), and the tail left
    without a newline (also cut: its first pieces are complete lines of their own)."""
    parts = data.split(b"\n")
    tail = parts.pop()
    out = []
    for p in parts:
        pieces = [p[k:k + MAX_LINE_BYTES] for k in range(0, len(p), MAX_LINE_BYTES)] or [b""]
        out += pieces
    while len(tail) > MAX_LINE_BYTES:
        out.append(tail[:MAX_LINE_BYTES])
        tail = tail[MAX_LINE_BYTES:]
    return out, tail


def _writes(data: bytes, sizes: list[int]) -> list[bytes]:
    """The drawn pieces (a byte at a time, if drawn so), then the rest in 2 kB writes."""
    out, k = [], 0
    for n in [*sizes, *[2048] * len(data)]:
        if k >= len(data):
            break
        out.append(data[k:k + n])
        k += n
    return out


def _judge(diagnoser, items: list, lines: list[bytes], intact: set[int], clean_lines: list[bytes]) -> None:
    """The monitor's side of the oracle (module doc)."""
    from limbwatch.logs import Record, parse_line

    diagnoser.reset()
    mon = Monitor(diagnoser, clock=ManualClock())
    try:
        events = list(mon.run(items))
    finally:
        diagnoser.reset()
    st_ = mon.stats
    got = [it for it in items if isinstance(it, bytes)]
    assert st_.lines == len(got)
    assert st_.records + sum(st_.skipped.values()) == st_.lines, (st_.records, st_.skipped, st_.lines)
    whole = sum(1 for i in intact if isinstance(parse_line(clean_lines[i], at_edge=False), Record))
    assert st_.records >= whole, (st_.records, whole, st_.skipped)
    assert st_.ticks >= TAIL_TICKS, st_  # it kept going to the clean end
    assert [e for e in events if e.verdict is not None], "no verdict at all"


@_fuzz(10)
@given(cap=captures(n_lines=960))
def test_fuzz_follow_source_and_monitor_on_hostile_bytes(diagnoser, clean_lines, tmp_path_factory, cap):
    spots, cut, keep_nl, sizes = cap
    data, intact = _assemble(clean_lines, spots, cut, keep_nl)
    path = tmp_path_factory.mktemp("follow") / "capture.txt"
    writes = _writes(data, sizes)

    def on_sleep(clock, s):  # the terminal writes its next piece while the source waits
        if writes:
            with path.open("ab") as fh:
                fh.write(writes.pop(0))

    src = FollowSource(path, clock=ManualClock(on_sleep=on_sleep), poll_s=0.05, stop_after_idle_s=0.5)
    items = [it for it in src if it is not IDLE]
    want, tail = expected_lines(data)
    lines = [it for it in items if isinstance(it, bytes)]
    assert lines == want + ([tail] if tail else [])
    assert isinstance(lines[-1], EdgeLine) == bool(tail)
    assert [it.state for it in items if isinstance(it, Link)] == ["waiting", "connected"]
    _judge(diagnoser, items, lines, intact, clean_lines)


def _pty(link: Path) -> tuple[int, int]:
    master, slave = pty.openpty()
    tty.setraw(slave)
    link.unlink(missing_ok=True)
    link.symlink_to(os.ttyname(slave))
    return master, slave


SENTINEL = b"# end of the fuzzed capture"


@_fuzz(8)
@given(cap=captures(n_lines=960))
def test_fuzz_serial_source_on_a_real_pty_and_monitor_on_hostile_bytes(diagnoser, clean_lines, tmp_path_factory,
                                                                       cap):
    """The same bytes into the master side of a pty in drawn pieces; ``SerialSource`` reads the slave through
    pyserial, as ``monitor --port`` does. The port never ends a stream: the test writes a newline and a comment
    line after the capture and stops at it (a tail without its newline is a whole line then)."""
    spots, cut, keep_nl, sizes = cap
    data, intact = _assemble(clean_lines, spots, cut, keep_nl)
    link = tmp_path_factory.mktemp("serial") / "ttyROBOT"
    master, slave = _pty(link)
    writer = threading.Thread(target=lambda: [os.write(master, w) for w in
                                              _writes(data + b"\n" + SENTINEL + b"\n", sizes)], daemon=True)
    src = SerialSource(str(link), 115200, read_timeout_s=0.01, max_attempts=3)
    items: list = []
    idle = 0
    try:
        for it in src:
            if it is IDLE:
                idle += 1
                assert idle < 3000, f"the port went quiet before the end: {len(items)} items"
                continue
            if isinstance(it, Link) and it.state == "connected":
                writer.start()  # (opening the port flushes its input: write once it is open)
            if it == SENTINEL:
                break
            items.append(it)
    finally:
        src.close()
        writer.join(timeout=30)
        os.close(master)
        os.close(slave)
    assert not writer.is_alive()
    want, tail = expected_lines(data + b"\n")
    assert not tail
    lines = [it for it in items if isinstance(it, bytes)]
    assert lines == want
    assert [it.state for it in items if isinstance(it, Link)] == ["connected"]
    _judge(diagnoser, items, lines, intact, clean_lines)
