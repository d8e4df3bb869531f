"""The ``limbwatch`` command line. Errors of the hierarchy become messages and exit codes.

One module per group of commands: :mod:`.simulate`, :mod:`.detect` (train, evaluate, report,
export), :mod:`.diagnose`, :mod:`.compare`, :mod:`.monitor`; ``inspect`` is here. The conventions
they share (global options before or after the subcommand, ``--json [FILE]``, errors on standard
error, one exit rule over several inputs, progress) are in :mod:`.common`.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Sequence
from pathlib import Path

from limbwatch import __version__
from limbwatch.errors import InputError, LimbwatchError
from limbwatch.workflow.cli.common import (GLOBAL_OPTIONS, add_global_options, add_json, emit_json, exit_code,
                                           input_error, normalise_argv, set_result, wants_json_stdout)

#: Exit codes: 0 ok, 1 other limbwatch error, 2 bad input or usage, 3 model, 4 simulation, 130 interrupted.


def _add_inspect(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "inspect",
        help="summarise gait logs: duration, rate, records, gaps, skipped lines, time in motion",
        description="Per trial: duration, tick rate, records, gaps, skipped lines by reason, "
        "seconds in motion and condition. PATH is a log file (a gait log, a joint CSV, a bag or MCAP file, "
        "told by its content) or a dataset folder. A PATH that cannot be read is reported on standard error "
        "and gives exit code 2; the others are still summarised.",
    )
    p.add_argument("paths", nargs="+", metavar="PATH", help="log files or dataset folders")
    add_json(p, "one object per trial (a file that cannot be read: an object with its error)")
    from limbwatch.workflow.cli.diagnose import add_fleet_options

    add_fleet_options(p)  # --executor, --jsonl, --ray-cpus, --no-cache, --progress
    p.set_defaults(func=_run_inspect)


def _run_inspect(args: argparse.Namespace) -> int:
    from limbwatch.inspect import inspect_paths, render_table

    if args.executor != "local" or args.jsonl is not None:  # a fleet's logs, one line each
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
    failed = [r for r in rows if "error" in r]
    for r in failed:
        input_error(r["file"], r["error"])
    set_result(args, rows)
    good = [r for r in rows if "error" not in r]
    if good:
        print(render_table(good))
    return exit_code(len(failed))


def _profiles() -> list[str]:
    from limbwatch.profiles import shipped_profiles

    return list(shipped_profiles())


def build_parser() -> argparse.ArgumentParser:
    profiles = _profiles()
    parser = argparse.ArgumentParser(
        prog="limbwatch",
        description="Detect a lost limb of a legged robot from its joint sensors, "
        "name the limb, and pick the recovery gait.",
        epilog="--profile and --topic may also follow the subcommand. Exit codes: 0 ok, 1 error, 2 bad input or "
        "usage (and any input of several that failed), 3 model, 4 simulation, 130 interrupted.",
    )
    parser.add_argument("--version", action="version", version=f"limbwatch {__version__}")
    add_global_options(parser, profiles)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    _add_inspect(sub)
    from limbwatch.workflow.cli import compare, detect, diagnose, monitor, simulate

    for mod in (simulate, detect, diagnose, compare, monitor):
        mod.register(sub)
    for p in sub.choices.values():  # every subcommand, those registered above and any added later
        add_global_options(p, profiles)
        if not any("--json" in a.option_strings for a in p._actions):
            add_json(p, "the command's result")
    return parser


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The parsed command line (``--json`` words normalised first, :func:`.common.normalise_argv`)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    return build_parser().parse_args(normalise_argv(argv))


def _check_global_options(args: argparse.Namespace) -> None:
    if getattr(args, "log_options", True):
        return
    given = [o for o in GLOBAL_OPTIONS if getattr(args, o[2:].replace("-", "_"), None) is not None]
    if given:
        raise InputError(f"{' and '.join(given)} {'do' if len(given) > 1 else 'does'} not apply to "
                         f"`limbwatch {args.command}` (it reads no log)")


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    real_stdout = sys.stdout
    from limbwatch.workflow.cli import common

    common._REAL_STDOUT.append(real_stdout)
    from limbwatch import progress
    from limbwatch.readers import set_defaults

    try:
        _check_global_options(args)
        set_defaults(profile=getattr(args, "profile", None), topic=getattr(args, "topic", None))
        progress.enable(True)
        # --json on standard output: the command's text goes to standard error, so stdout is one JSON document
        redirect = contextlib.redirect_stdout(sys.stderr) if wants_json_stdout(args) else contextlib.nullcontext()
        with redirect:
            code = int(args.func(args) or 0)
        emit_json(args, real_stdout)
        return code
    except LimbwatchError as exc:
        print(f"limbwatch: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except ModuleNotFoundError as exc:  # an optional feature's dependency: name the extra that installs it
        from limbwatch.errors import MissingExtraError

        if not exc.name:
            raise
        print(f"limbwatch: error: {MissingExtraError(f'limbwatch {args.command}', exc.name)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("limbwatch: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    finally:
        set_defaults()  # the options hold for this command only
        progress.enable(False)
        common._REAL_STDOUT.pop()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
