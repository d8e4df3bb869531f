"""What a serial capture does to the robot's printout: a pure function of the trial and a generator.

:func:`render_log` writes the records in the spec's format
(:func:`limbwatch.logs.format_log_lines`) and, unless ``clean``, adds a boot
banner, a partial first line (the terminal connected mid-line), a partial last
line (the capture stopped mid-line) and a few garbled lines (bytes corrupted on
the wire, or two records run together when a newline is lost). Timing jitter
and dropped ticks are already in the :class:`~limbwatch.trial.Trial`
(:mod:`limbwatch.sim.engine`).
"""

from __future__ import annotations

import numpy as np

from limbwatch.logs import format_log_lines, parse_line
from limbwatch.trial import Trial

BANNER = (
    "Ghost Robotics Minitaur mainboard (limbwatch sim) fw 1.4.2",
    "IMU ok, 8 motors ok, battery {battery:.1f} V",
    "Streaming leg state at 60 Hz",
)
_JUNK = "?x~\xff\xfe\x1b%@"


def _garble(line: str, rng: np.random.Generator, next_line: str) -> str:
    """A record line as it may arrive when bytes are lost or corrupted."""
    for _ in range(20):
        kind = rng.integers(3)
        if kind == 0:  # corrupted bytes
            chars = list(line)
            for _k in range(int(rng.integers(1, 4))):
                chars[int(rng.integers(2, len(chars)))] = _JUNK[int(rng.integers(len(_JUNK)))]
            out = "".join(chars)
        elif kind == 1:  # a lost newline: this record's head runs into the next record
            cut = int(rng.integers(3, len(line) - 2))
            out = line[:cut] + next_line
        else:  # a dropped stretch of bytes inside the line
            a = int(rng.integers(2, len(line) - 3))
            b = int(rng.integers(a + 1, len(line)))
            out = line[:a] + line[b:]
        if isinstance(parse_line(out), str):  # it must not still read as a record
            return out
    return "~" + line[1:].replace(",", "\xff", 1)


def render_log(trial: Trial, *, clean: bool, rng: np.random.Generator, battery_v: float = 16.0,
               garbled_per_min: float = 4.0) -> bytes:
    """The bytes of the capture of ``trial`` (latin-1; artefacts unless ``clean``)."""
    lines = format_log_lines(trial, precision=4, header=True)
    if clean:
        return ("\n".join(lines) + "\n").encode("latin-1")
    header, records = lines[0], lines[1:]
    n = len(records)
    n_garbled = int(rng.poisson(max(garbled_per_min * trial.duration_s / 60.0, 1.0)))
    if n > 10 and n_garbled:
        picks = np.sort(rng.choice(np.arange(3, n - 3), size=min(n_garbled, n - 6), replace=False))
        for k in picks:
            records[k] = _garble(records[k], rng, records[k + 1])
    # The capture starts in the middle of a line and ends in the middle of one.
    first = records[0]
    head = first[int(rng.integers(2, len(first) - 1)):]
    last = records[-1]
    seps = [i for i, c in enumerate(last) if c == ","]
    tail = last[: int(rng.integers(1, seps[4]))]
    if not (parse_line(head, at_edge=True) == "truncated"):
        head = first[len(first) // 2:].split(",", 1)[-1]
    banner = [b.format(battery=battery_v) for b in BANNER]
    out = "\r\n".join([head, *banner, header, *records]) + "\r\n" + tail
    return out.encode("latin-1")
