"""Soak: ``limbwatch monitor`` on a long 60 Hz capture, replayed as fast as it goes, in a real process.

The capture is made cheaply, not simulated: four 15 s synthetic trials (intact, LF lost,
intact, RB lost; ``limbwatch.detect._synthetic``), each with one garbled line and a third
of a second of RB silence, repeated with the controller time running on, so an hour is
216,000 ticks (864,000 records) written in about 4 s.

**Memory, as measured.** The test samples the monitor's resident set, the ``VmRSS:`` line
of ``/proc/PID/status``, every 5 ms (``SAMPLE_S``) from the moment it is ready (its ``--jsonl`` file
exists: imports and model loaded) to its end; the largest RSS in the last 75 % of that run
may exceed the RSS at 25 % by at most ``RSS_GROWTH_KB`` (8 MB). A leak of
``b`` bytes a tick fails it once ``0.75 x ticks x b`` > 8 MB: in the suite's 4 minutes
(14,400 ticks) a leak of about 800 B a tick or more, in ``make soak``'s hour (216,000
ticks) about 50 B a tick.

**Events.** Every event the monitor prints (verdict changes, sensor faults) is also in the
``--jsonl`` file, one JSON object each, in the same order; the capture's 4 garbled lines a
minute and its silences make sure there are many (722 in the hour).

Durations: ``LIMBWATCH_SOAK_MINUTES`` (stdin; default 4) and ``LIMBWATCH_SOAK_FOLLOW_MINUTES``
(``--follow``; default 2); ``make soak`` runs both at 60. Measured on this machine (2 cores
shared with other jobs, load average about 15): the monitor costs about 0.5 ms of CPU a
tick; the suite's 4 + 2 minutes take about 35 + 20 s of wall time; the full hour from
stdin (216,000 ticks, 722 events) took about 2 minutes of CPU and 20 minutes of wall time
(1,215 s), with the RSS at 106,676 kB from 25 % of the run to its end (no growth at all);
the hour followed with ``--follow`` (723 events: the same and the final stall) took 1,037 s,
its RSS 106,660 kB at 25 % and at most 107,548 kB after (+0.9 MB, against the 8 MB bound).
So the hour is in ``make soak``, not in the suite.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from limbwatch.detect._synthetic import synthetic_trial
from limbwatch.limbs import Condition
from limbwatch.logs import format_log_lines

ROOT = Path(__file__).resolve().parent.parent
STDIN_MINUTES = float(os.environ.get("LIMBWATCH_SOAK_MINUTES", "4"))
FOLLOW_MINUTES = float(os.environ.get("LIMBWATCH_SOAK_FOLLOW_MINUTES", "2"))
RSS_GROWTH_KB = 8 * 1024
#: How often the RSS is read: often enough for > 40 samples even when the compiled monitor replays the
#: suite's 4 minutes of capture in about 2 s on an idle machine (a leak is judged per tick, not per second).
SAMPLE_S = 0.005
BLOCK_S = 15.0


def write_capture(path: Path, minutes: float) -> int:
    """An hour (or ``minutes``) of 60 Hz capture; returns the number of records written."""
    blocks = []
    for i, cond in enumerate((Condition.N, Condition.LF, Condition.N, Condition.RB)):
        lines = format_log_lines(synthetic_trial(cond, seed=i, duration_s=BLOCK_S, t0_ms=0.0), header=False)
        lines = [ln for k, ln in enumerate(lines) if not (2400 <= k < 2480 and ln.startswith("3,"))]
        split = [ln.split(",", 2) for ln in lines]
        blocks.append(([int(a) for a, _, _ in split], [float(b) for _, b, _ in split], [c for _, _, c in split]))
    n_blocks = int(round(minutes * 60 / BLOCK_S))
    records = 0
    with path.open("w") as fh:
        for r in range(n_blocks):
            limbs, times, rest = blocks[r % 4]
            off = 1000.0 + r * BLOCK_S * 1000.0
            out = [f"{a},{t + off:.1f},{c}\n" for a, t, c in zip(limbs, times, rest, strict=True)]
            out.insert(2000, "0,1\x1a5,garbled\n")
            fh.writelines(out)
            records += len(limbs)
    return records


def _rss_kb(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None


def _watch(proc: subprocess.Popen, ready: Path, during=None) -> list[tuple[float, int]]:
    """(seconds since the monitor was ready, VmRSS kB) every ``SAMPLE_S`` until the process ends.

    Ready is when the ``--jsonl`` file exists: the monitor opens it after its imports and the
    model are loaded, just before it reads the input. ``during`` runs once, at the start."""
    samples = []
    t_ready = None
    while proc.poll() is None:
        kb = _rss_kb(proc.pid)
        if t_ready is None and ready.exists():
            t_ready = time.monotonic()
        if kb is not None and t_ready is not None:
            samples.append((time.monotonic() - t_ready, kb))
        if during is not None:
            during()
            during = None
        time.sleep(SAMPLE_S)
    return samples


def _assert_flat(samples: list[tuple[float, int]]) -> dict:
    assert len(samples) > 40, "too few RSS samples: the run was too short to judge"
    end = samples[-1][0]
    at25 = next(kb for t, kb in samples if t >= 0.25 * end)
    later = max(kb for t, kb in samples if t >= 0.25 * end)
    assert later - at25 <= RSS_GROWTH_KB, f"RSS grew from {at25} kB (25 % of the run) to {later} kB"
    return {"rss_at_25pct_kb": at25, "rss_max_after_kb": later, "seconds": round(end, 1)}


def _events(stdout: str, jsonl: Path) -> list[dict]:
    printed = [ln for ln in stdout.splitlines() if ln.strip()]
    written = [json.loads(ln) for ln in jsonl.read_text().splitlines()]
    assert len(written) == len(printed) > 0
    for p, w in zip(printed, written, strict=True):  # the same events, in the same order
        assert ("verdict" in p) == (w["event"] == "verdict")
        if w["event"] == "sensor_fault":
            assert w["sensor_fault"] in p
    return written


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "src"), env.get("PYTHONPATH", "")])
    return env


def test_soak_monitor_from_stdin(tiny_model, tmp_path):
    capture = tmp_path / "hour.txt"
    n = write_capture(capture, STDIN_MINUTES)
    jsonl = tmp_path / "events.jsonl"
    with capture.open("rb") as fh:
        proc = subprocess.Popen([sys.executable, "-m", "limbwatch.cli", "monitor", str(tiny_model), "-",
                                 "--jsonl", str(jsonl)], stdin=fh, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, env=_env(), text=True)
        # Pipes are drained after the end: a few hundred event lines fit in the pipe's buffer.
        samples = _watch(proc, jsonl)
        out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err[-3000:]
    ticks = int(round(STDIN_MINUTES * 60 * 60))
    assert f"{n} records, {ticks} ticks" in err.splitlines()[-1]
    rss = _assert_flat(samples)
    events = _events(out, jsonl)
    faults = [e for e in events if e["event"] == "sensor_fault"]
    assert sum(e["sensor_fault"] == "garbled_input" for e in faults) == STDIN_MINUTES * 4
    print(f"soak stdin: {STDIN_MINUTES} min, {ticks} ticks, {len(events)} events, {rss}")


def test_soak_monitor_follows_a_growing_capture(tiny_model, tmp_path):
    full = tmp_path / "full.txt"
    n = write_capture(full, FOLLOW_MINUTES)
    data = full.read_bytes()
    capture = tmp_path / "capture.txt"
    capture.write_bytes(data[: len(data) // 2])
    jsonl = tmp_path / "events.jsonl"
    proc = subprocess.Popen([sys.executable, "-m", "limbwatch.cli", "monitor", str(tiny_model), "--follow",
                             str(capture), "--exit-idle", "3", "--jsonl", str(jsonl)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=_env(), text=True)

    def append_the_rest():  # the serial terminal writes on while the monitor follows
        with capture.open("ab") as fh:
            for k in range(len(data) // 2, len(data), 1 << 20):
                fh.write(data[k:k + (1 << 20)])
                fh.flush()

    samples = _watch(proc, jsonl, during=append_the_rest)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err[-3000:]
    assert f"{n} records" in err.splitlines()[-1]
    rss = _assert_flat(samples)
    events = _events(out, jsonl)
    # The writer paused only at the end: the one stall is the end of the capture (and the idle exit).
    assert [e["sensor_fault"] for e in events if e.get("sensor_fault") == "stalled"] == ["stalled"]
    print(f"soak follow: {FOLLOW_MINUTES} min, {len(events)} events, {rss}")


@pytest.mark.parametrize("minutes", [0.5])
def test_the_soak_capture_is_what_it_says(tmp_path, minutes):
    from limbwatch.logs import read_log

    p = tmp_path / "c.txt"
    n = write_capture(p, minutes)
    trial = read_log(p)
    assert trial.report.records_kept == n and trial.report.skipped == minutes * 4
    grid = trial.grid()
    assert grid.n_ticks == minutes * 60 * 60 and abs(grid.rate_hz - 60.0) < 0.01
