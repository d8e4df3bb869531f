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
from limbwatch.workflow.defaults import UNCALIBRATED_NOTE


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "monitor",
        help="watch a live capture (serial, a growing file, stdin, a bag): print verdict changes and stream faults",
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
    p.add_argument("--json", metavar="FILE", nargs="?", const="-", default=None,
                   help="the events as JSON Lines (one object per event, as --jsonl): on standard output when no "
                   "FILE is given (the text lines then go to standard error), else appended to FILE (ending in "
                   ".json, or --json=FILE)")
    p.add_argument("--rate-hz", type=float, default=None, metavar="HZ",
                   help="nominal tick rate of the capture (default: the robot profile's, e.g. 500 for the a1, or "
                   "for a bag the data's; 60 for a Minitaur gait log)")
    p.add_argument("--bag", metavar="FILE",
                   help="replay a recorded joint log: a rosbag2 folder, .mcap, .db3 or ROS 1 .bag (JointState), "
                   "or a joint CSV; --follow FILE.mcap follows an MCAP file still being written")
    p.add_argument("--diagnostics-mcap", metavar="OUT", default=None,
                   help="also write diagnostic_msgs/msg/DiagnosticArray messages on /diagnostics into the MCAP file "
                   "OUT (at each event and every second of log time; renamed into place when the monitor ends)")
    p.add_argument("--uncalibrated", action="store_true",
                   help="judge with the uncalibrated default Diagnoser instead of the model's diagnoser.json (for a bundle without one; said in the output)")
    p.add_argument("--gait", default=None, metavar="GAIT",
                   help="the gait the robot's controller runs (pronk, or tripod_no_LF ...): the monitor then "
                        "judges by it too (the loss signature, within the first stance after a loss; a "
                        "tripod's own levels). Default: not told (a capture of any gait)")
    p.set_defaults(func=_run)


def build_scorer(model: str | Path, *, uncalibrated: bool = False) -> StreamScorer:
    """The streaming scorer of a model folder: its :class:`~limbwatch.diagnose.Diagnoser`
    (``uncalibrated=True``: the uncalibrated defaults instead of its diagnoser.json)."""
    from limbwatch.workflow.model import Model

    return Model.load(Path(model), uncalibrated=uncalibrated).diagnoser


def _source(args: argparse.Namespace, clock):
    from limbwatch.stream.sources import FollowSource, SerialSource, StdinSource

    chosen = [x for x in (args.port, args.follow, args.input, getattr(args, "bag", None)) if x is not None]
    if len(chosen) != 1:
        raise InputError("give exactly one input: --port DEV, --follow FILE, --bag FILE, or - (stdin)")
    if getattr(args, "bag", None) is not None or (args.follow is not None and _is_mcap(args.follow)):
        from limbwatch.stream.joints import joint_source  # joint logs (bags, MCAP)

        return joint_source(args, clock)
    if args.input is not None:
        if args.input != "-":
            raise InputError(f"unexpected argument {args.input!r}: use --follow FILE for a file, - for stdin")
        _text_stream_options()
        return StdinSource()
    _text_stream_options()
    if args.port is not None:
        from limbwatch.errors import require

        require("serial", "reading a serial port (monitor --port)", path=args.port)  # before the model loads
        return SerialSource(args.port, args.baud, clock=clock)
    return FollowSource(args.follow, clock=clock, from_start=not args.from_end,
                        stop_after_idle_s=args.exit_idle)


def _is_mcap(path: str) -> bool:
    """An MCAP file to follow: by its magic bytes once it has them, else (not written yet) by its name."""
    from limbwatch.bags import bag_kind

    p = Path(path)
    if p.is_file() and p.stat().st_size >= 8:
        return bag_kind(p) == "mcap"
    return p.suffix.lower() == ".mcap"


def _text_stream_options() -> None:
    """--profile / --topic do not apply to a gait log stream (serial, stdin, a followed text file)."""
    from limbwatch.readers import check_options

    check_options("the monitored stream", "text")


def _gait(text: str):
    from limbwatch.verdict import Gait

    try:
        return Gait(text.strip())
    except ValueError:
        raise InputError(f"--gait {text!r}: not a gait (choose from {', '.join(g.value for g in Gait)})") from None


def _sigterm(signum, frame):  # pragma: no cover - exercised by the subprocess tests
    raise KeyboardInterrupt


def _run(args: argparse.Namespace) -> int:
    from limbwatch.stream.clock import MonotonicClock
    from limbwatch.workflow.model import Model

    if not Path(args.model).exists():
        raise ModelError(f"{args.model}: no such model folder")
    if args.rate_hz is not None and not args.rate_hz > 0:
        raise InputError(f"--rate-hz must be > 0, got {args.rate_hz}")
    if args.json is not None and args.jsonl is not None:
        raise InputError("give --json or --jsonl, not both (they write the same events)")
    if args.json is not None and args.json != "-":
        args.jsonl = args.json
    clock = MonotonicClock()
    source = _source(args, clock)
    model = Model.load(Path(args.model), uncalibrated=args.uncalibrated)
    if args.uncalibrated:
        print(UNCALIBRATED_NOTE, flush=True)
        print(f"limbwatch monitor: {UNCALIBRATED_NOTE}", file=sys.stderr, flush=True)
    # a joint source's monitor reads its layout (and rate) from the source; --diagnostics-mcap
    monitor, diag = model._monitor(source, clock=clock, rate_hz=args.rate_hz, options=args)
    if args.gait is not None:
        monitor.set_gait(_gait(args.gait))
    # One whole line per event, on disk before the next; a full disk is an OutputError (exit 1)
    # that leaves the events before it intact. A path that cannot be opened is bad usage (2).
    out = LineAppender(args.jsonl, what="event") if args.jsonl else None
    events_to_stdout = args.json == "-"  # main sent the text to standard error: stdout is the events
    from limbwatch.workflow.cli import common

    stdout = common.real_stdout()
    signal.signal(signal.SIGTERM, _sigterm)
    try:
        for ev in monitor.run(source):
            if ev.status is not None:
                print(f"limbwatch monitor: {ev.status}: {ev.detail}", file=sys.stderr, flush=True)
                continue
            print(ev.describe(), flush=True)
            if events_to_stdout:
                stdout.write(json.dumps(ev.to_json(), allow_nan=False) + "\n")
                stdout.flush()
            if diag is not None:
                diag.event(ev)
            if out is not None:
                out.append(json.dumps(ev.to_json(), allow_nan=False))
    finally:
        if diag is not None:  # what was seen until the end (or Ctrl-C) is a valid file
            diag.close()
        if out is not None:
            out.close()
        s = monitor.stats
        skipped = ", ".join(f"{k} {v}" for k, v in sorted(s.skipped.items())) or "none"
        print(f"limbwatch monitor: {s.lines} lines, {s.records} records, {s.ticks} ticks; "
              f"not records: {skipped}", file=sys.stderr, flush=True)
    return 0
