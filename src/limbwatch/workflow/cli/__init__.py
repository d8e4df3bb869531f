"""The ``limbwatch`` command line. Errors of the hierarchy become messages and exit codes.

One module per group of commands: :mod:`.simulate`, :mod:`.detect` (train, evaluate, report,
export), :mod:`.diagnose`, :mod:`.compare`, :mod:`.monitor`; ``inspect`` is here.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from limbwatch import __version__
from limbwatch.errors import LimbwatchError

#: Exit codes: 0 ok, 1 other limbwatch error, 2 bad input or usage, 3 model, 4 simulation, 130 interrupted.


def _add_inspect(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "inspect",
        help="summarise gait logs: duration, rate, records, gaps, skipped lines, time in motion",
        description="Per trial: duration, tick rate, records, gaps, skipped lines by reason, "
        "seconds in motion and condition. PATH is a log file or a dataset folder.",
    )
    p.add_argument("paths", nargs="+", metavar="PATH", help="log files or dataset folders")
    p.add_argument("--json", action="store_true", help="print a JSON array, one object per trial")
    from limbwatch.workflow.cli.diagnose import add_fleet_options

    add_fleet_options(p)  # --executor, --jsonl, --ray-cpus, --no-cache, --progress
    p.set_defaults(func=_run_inspect)


def _run_inspect(args: argparse.Namespace) -> int:
    from limbwatch.inspect import inspect_paths, render_table

    if args.executor != "local" or args.jsonl is not None:  # issue 29: a fleet's logs, one line each
        from limbwatch.readers import _defaults
        from limbwatch.workflow.fleet import expand_inputs, run_fleet

        rows, skipped = run_fleet(expand_inputs(args.paths), None, task="inspect", executor=args.executor,
                                  jsonl=args.jsonl, cache=not args.no_cache, num_cpus=args.ray_cpus,
                                  progress=args.progress, profile=_defaults["profile"], topic=_defaults["topic"],
                                  desc="inspect")
        if skipped:
            print(f"limbwatch inspect: {skipped} log(s) already in {args.jsonl}: skipped", file=sys.stderr)
    else:
        rows = inspect_paths([Path(p) for p in args.paths], cache=not args.no_cache)
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        print(render_table(rows))
    # Nothing could be read: bad input (every error of reading a log is an InputError).
    if args.executor != "local" or args.jsonl is not None:
        return 2 if any("error" in r for r in rows) else 0
    return 2 if rows and all("error" in r for r in rows) else 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="limbwatch",
        description="Detect a lost limb of a legged robot from its joint sensors, "
        "name the limb, and pick the recovery gait.",
    )
    parser.add_argument("--version", action="version", version=f"limbwatch {__version__}")
    parser.add_argument("--profile", metavar="NAME|FILE.toml", default=None,
                        help="robot profile for joint logs (bags, MCAP, joint CSV): minitaur, unitree-go1, "
                        "ghost-vision60 or your own TOML file (default: a profile.toml beside the log or its "
                        "folder, else the shipped profile the joint names fit)")
    parser.add_argument("--topic", metavar="TOPIC", default=None,
                        help="JointState topic of a bag (default: its only sensor_msgs/msg/JointState topic)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    _add_inspect(sub)
    from limbwatch.workflow.cli import compare, detect, diagnose, monitor, simulate

    for mod in (simulate, detect, diagnose, compare, monitor):
        mod.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        from limbwatch.readers import set_defaults

        set_defaults(profile=args.profile, topic=args.topic)
        return int(args.func(args) or 0)
    except LimbwatchError as exc:
        print(f"limbwatch: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("limbwatch: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    finally:
        from limbwatch.readers import set_defaults

        set_defaults()  # the options hold for this command only


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
