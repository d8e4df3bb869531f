"""``limbwatch monitor MODEL (--port DEV --baud B | --follow FILE | --bag B | -) [--jsonl OUT] [--foxglove
[HOST:]PORT] [--record-mcap OUT] [--realtime] [--ros2]``, and ``limbwatch layout [--viewer]``."""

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
    live = p.add_argument_group("live view (docs/monitor.md, \"Watch it live\")")
    live.add_argument("--foxglove", nargs="?", const="", default=None, metavar="[HOST:]PORT",
                      help="serve the monitor live to Foxglove (a WebSocket server, foxglove-sdk) on HOST:PORT "
                      "(default 127.0.0.1:8765; PORT 0: any free port, said on standard error): each limb's "
                      "evidence and score against its threshold, the verdict, the recovery gait, the events, "
                      "the input channels and /diagnostics. `limbwatch layout > limbwatch.json` is the layout")
    live.add_argument("--record-mcap", metavar="OUT", default=None,
                      help="record the same channels into the MCAP file OUT as the monitor runs (chunked, "
                      "flushed every second: readable while it grows; a killed monitor leaves every chunk "
                      "but the last second's)")
    live.add_argument("--publish-hz", type=float, default=50.0, metavar="HZ",
                      help="the per-tick channels (evidence, joints) at most HZ a second: every k-th tick "
                      "(default 50: a 60 Hz stream is published at 30 Hz, a 500 Hz one at 50 Hz); events "
                      "and /diagnostics are never decimated")
    live.add_argument("--realtime", action="store_true",
                      help="with --bag: replay at the recording's own speed (default: as fast as it can)")
    live.add_argument("--wait-clients", type=int, default=0, metavar="N",
                      help="with --foxglove: start reading the input once N clients have subscribed to "
                      "/limbwatch/events (a replay watched from its first tick; default 0: at once)")
    live.add_argument("--ros2", action="store_true",
                      help="publish /diagnostics (DiagnosticArray) on the ROS 2 bus; needs ROS 2's rclpy "
                      "(source your ROS 2 setup first): without it, exit 2")
    p.set_defaults(func=_run)
    lay = sub.add_parser(
        "layout",
        help="print the Foxglove layout of the live view (or, --viewer, the project's own HTML page)",
        description="Print the Foxglove layout file of `limbwatch monitor --foxglove` (import it in Foxglove: "
        "a plot of each limb's evidence, one of the scores against their thresholds, the verdict and the "
        "diagnostics panels), or with --viewer the shipped HTML page that plots the same WebSocket in a "
        "browser (open it as FILE.html?ws=ws://127.0.0.1:8765).",
    )
    lay.add_argument("--viewer", action="store_true", help="print the HTML viewer page instead of the layout")
    lay.set_defaults(func=_run_layout, log_options=False)  # it reads no log


def _run_layout(args: argparse.Namespace) -> int:
    from importlib import resources

    name = "viewer.html" if args.viewer else "foxglove_layout.json"
    sys.stdout.write(resources.files("limbwatch").joinpath("data", name).read_text(encoding="utf-8"))
    sys.stdout.flush()
    return 0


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

    if args.ros2:  # before anything slow: a clear message, exit 2
        from limbwatch.stream.live import check_ros2

        check_ros2()
    if args.foxglove is not None:
        from limbwatch.stream.live import parse_address

        parse_address(args.foxglove)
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
    live = _live(args, monitor, source, clock)
    if args.realtime:
        from limbwatch.stream.live import RealtimeSource

        source = RealtimeSource(source, clock)
    # One whole line per event, on disk before the next; a full disk is an OutputError (exit 1)
    # that leaves the events before it intact. A path that cannot be opened is bad usage (2).
    try:
        out = LineAppender(args.jsonl, what="event") if args.jsonl else None
    except BaseException:
        if live is not None:
            live.close()
        raise
    events_to_stdout = args.json == "-"  # main sent the text to standard error: stdout is the events
    from limbwatch.workflow.cli import common

    stdout = common.real_stdout() if events_to_stdout else None
    signal.signal(signal.SIGTERM, _sigterm)
    try:
        if live is not None and args.wait_clients > 0:
            print(f"limbwatch monitor: foxglove: waiting for {args.wait_clients} client(s)", file=sys.stderr,
                  flush=True)
            while live.clients < args.wait_clients:
                clock.sleep(0.02)
        for item in source:
            for ev in monitor.feed(item):
                _emit(ev, diag, live, out, stdout)
            if live is not None:
                live.after()
        for ev in monitor.finish():
            _emit(ev, diag, live, out, stdout)
    finally:
        if diag is not None:  # what was seen until the end (or Ctrl-C) is a valid file
            diag.close()
        if live is not None:
            live.close()
        if out is not None:
            out.close()
        s = monitor.stats
        skipped = ", ".join(f"{k} {v}" for k, v in sorted(s.skipped.items())) or "none"
        print(f"limbwatch monitor: {s.lines} lines, {s.records} records, {s.ticks} ticks; "
              f"not records: {skipped}", file=sys.stderr, flush=True)
    return 0


def _emit(ev, diag, live, out, stdout=None) -> None:
    if ev.status is not None:
        print(f"limbwatch monitor: {ev.status}: {ev.detail}", file=sys.stderr, flush=True)
        return
    print(ev.describe(), flush=True)
    if stdout is not None:  # --json with no FILE: the events on standard output
        stdout.write(json.dumps(ev.to_json(), allow_nan=False) + "\n")
        stdout.flush()
    if diag is not None:
        diag.event(ev)
    if out is not None:
        out.append(json.dumps(ev.to_json(), allow_nan=False))
    if live is not None:
        live.event(ev)


def _live(args: argparse.Namespace, monitor, source, clock):
    """The :class:`~limbwatch.stream.live.LivePublisher` of --foxglove / --record-mcap / --ros2 (None: none)."""
    if args.realtime and getattr(args, "bag", None) is None:
        raise InputError("--realtime replays a --bag at its own speed: give --bag FILE")
    if args.wait_clients and args.foxglove is None:
        raise InputError("--wait-clients needs --foxglove")
    if args.foxglove is None and args.record_mcap is None and not args.ros2:
        return None
    from limbwatch.stream.live import LivePublisher, parse_address

    address = parse_address(args.foxglove) if args.foxglove is not None else None
    names = None
    trial = getattr(source, "trial", None)
    if trial is not None:
        names = trial.limb_names
    elif getattr(source, "profile", None) is not None and hasattr(source.profile, "limbs"):
        names = {m.limb: m.name for m in source.profile.limbs}
    name = getattr(args, "bag", None) or args.follow or args.port or "stdin"
    live = LivePublisher(clock=clock, address=address, record_mcap=args.record_mcap, ros2=args.ros2,
                         publish_hz=args.publish_hz, hardware_id=str(name), limb_names=names).attach(monitor)
    if live.port is not None:
        host = address[0]
        print(f"limbwatch monitor: foxglove: ws://{host}:{live.port} (open it in Foxglove; "
              "`limbwatch layout` is the layout)", file=sys.stderr, flush=True)
    return live
