"""``limbwatch monitor MODEL (--port DEV --baud B | --follow FILE | -) [--jsonl OUT]``."""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path

from limbwatch.errors import InputError, ModelError
from limbwatch.fsutil import LineAppender
from limbwatch.verdict import StreamScorer


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "monitor",
        help="watch a live 60 Hz capture: print verdict changes and stream faults",
        description="Read a live gait log (serial port, a file still being written, or stdin), score it "
        "tick by tick with MODEL and print a line whenever the verdict changes, with the recovery gait, "
        "and whenever the stream itself is in trouble (garbled lines, a silent limb, time going "
        "backwards, the port going away). Runs until the input ends or Ctrl-C.",
    )
    p.add_argument("model", metavar="MODEL", help="model folder (from `limbwatch train`)")
    p.add_argument("input", nargs="?", metavar="-", help="'-' to read standard input")
    p.add_argument("--port", metavar="DEV", help="serial port (e.g. /dev/ttyUSB0) or a pyserial URL")
    p.add_argument("--baud", type=int, default=115200, metavar="B", help="baud rate (default 115200)")
    p.add_argument("--follow", metavar="FILE", help="a capture file still being written (like tail -F)")
    p.add_argument("--from-end", action="store_true", help="with --follow: skip what the file holds already")
    p.add_argument("--exit-idle", type=float, default=None, metavar="S",
                   help="with --follow: stop after S seconds without new bytes (default: never)")
    p.add_argument("--jsonl", metavar="OUT", help="append one JSON object per event to OUT (each on disk before "
                   "the next; a full disk stops the monitor with exit 1, the events before it intact)")
    p.add_argument("--rate-hz", type=float, default=60.0, help="nominal tick rate of the capture (default 60)")
    p.set_defaults(func=_run)


def build_scorer(model: str | Path) -> StreamScorer:
    """The streaming scorer of a model folder: its :class:`~limbwatch.diagnose.Diagnoser`."""
    from limbwatch.diagnose import load_diagnoser

    return load_diagnoser(Path(model))


def _source(args: argparse.Namespace, clock):
    from limbwatch.stream.sources import FollowSource, SerialSource, StdinSource

    chosen = [x for x in (args.port, args.follow, args.input) if x is not None]
    if len(chosen) != 1:
        raise InputError("give exactly one input: --port DEV, --follow FILE, or - (stdin)")
    if args.input is not None:
        if args.input != "-":
            raise InputError(f"unexpected argument {args.input!r}: use --follow FILE for a file, - for stdin")
        return StdinSource()
    if args.port is not None:
        return SerialSource(args.port, args.baud, clock=clock)
    return FollowSource(args.follow, clock=clock, from_start=not args.from_end,
                        stop_after_idle_s=args.exit_idle)


def _sigterm(signum, frame):  # pragma: no cover - exercised by the subprocess tests
    raise KeyboardInterrupt


def _run(args: argparse.Namespace) -> int:
    from limbwatch.stream.assembler import AssemblerConfig
    from limbwatch.stream.clock import MonotonicClock
    from limbwatch.stream.monitor import Monitor, MonitorConfig

    if not Path(args.model).exists():
        raise ModelError(f"{args.model}: no such model folder")
    clock = MonotonicClock()
    source = _source(args, clock)
    scorer = build_scorer(args.model)
    monitor = Monitor(scorer, clock=clock, config=MonitorConfig(assembler=AssemblerConfig(rate_hz=args.rate_hz)))
    # One whole line per event, on disk before the next; a full disk is an OutputError (exit 1)
    # that leaves the events before it intact. A path that cannot be opened is bad usage (2).
    out = LineAppender(args.jsonl, what="event") if args.jsonl else None
    signal.signal(signal.SIGTERM, _sigterm)
    try:
        for ev in monitor.run(source):
            if ev.status is not None:
                print(f"limbwatch monitor: {ev.status}: {ev.detail}", file=sys.stderr, flush=True)
                continue
            print(ev.describe(), flush=True)
            if out is not None:
                out.append(json.dumps(ev.to_json(), allow_nan=False))
    finally:
        if out is not None:
            out.close()
        s = monitor.stats
        skipped = ", ".join(f"{k} {v}" for k, v in sorted(s.skipped.items())) or "none"
        print(f"limbwatch monitor: {s.lines} lines, {s.records} records, {s.ticks} ticks; "
              f"not records: {skipped}", file=sys.stderr, flush=True)
    return 0
