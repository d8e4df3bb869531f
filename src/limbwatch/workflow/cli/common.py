"""The conventions every ``limbwatch`` subcommand shares (``tests/test_cli_conventions.py`` checks them all).

* **Global options** (``--profile``, ``--topic``) are accepted before or after the subcommand; where one does
  not apply (a command that reads no log, a text log given ``--profile``) it is an error, not ignored.
* **``--json [FILE]``**: the command's result as JSON, on standard output when no FILE is given (the human
  text then goes to standard error), else written atomically to FILE (the human text stays on standard
  output). A FILE ends in ``.json``, or is given as ``--json=FILE``.
* **Errors go to standard error**, one line each, ``limbwatch: error: FILE: problem``.
* **Several inputs, one exit rule**: every input is tried; any that failed makes the exit code 2 (bad
  input), and the others are still reported.
* **Progress** (tqdm) on standard error over many files or long fits, only on a terminal.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

#: Options of the ``limbwatch`` command itself, accepted before or after the subcommand.
GLOBAL_OPTIONS = ("--profile", "--topic")
JSON_METAVAR = "FILE"
STDOUT = "-"


def add_global_options(p: argparse.ArgumentParser, profiles: Sequence[str]) -> None:
    """``--profile`` and ``--topic`` on ``p`` (default SUPPRESS: a value given before the subcommand stays)."""
    have = {s for a in p._actions for s in a.option_strings}
    if "--profile" not in have:
        p.add_argument("--profile", metavar="NAME|FILE.toml", default=argparse.SUPPRESS,
                       help=f"robot profile of joint logs (bags, MCAP, joint CSV): {', '.join(profiles)} or your own "
                       "TOML file (default: a profile.toml beside the log or its folder, else the shipped profile "
                       "the joint names fit); an error on a gait log (text) or a command that reads no log")
    if "--topic" not in have:
        p.add_argument("--topic", metavar="TOPIC", default=argparse.SUPPRESS,
                       help="JointState topic of a bag (default: its only sensor_msgs/msg/JointState topic); an "
                       "error on a log that is not a bag")


def add_json(p: argparse.ArgumentParser, what: str) -> None:
    """``--json [FILE]``: ``what`` as JSON on standard output, or in FILE."""
    p.add_argument("--json", metavar=JSON_METAVAR, nargs="?", const=STDOUT, default=None,
                   help=f"{what} as JSON: on standard output when no FILE is given (the text then goes to standard "
                   "error), else written to FILE (ending in .json, or --json=FILE)")


def normalise_argv(argv: Sequence[str]) -> list[str]:
    """``--json`` takes FILE only when the next word ends in ``.json`` (else that word is the command's own
    argument, as in ``inspect --json data/``): rewritten to ``--json=FILE`` / ``--json=-``."""
    out: list[str] = []
    args = list(argv)
    k = 0
    while k < len(args):
        a = args[k]
        if a == "--":
            out.extend(args[k:])
            break
        if a == "--json":
            nxt = args[k + 1] if k + 1 < len(args) else None
            if nxt is not None and not nxt.startswith("-") and nxt.lower().endswith(".json"):
                out.append(f"--json={nxt}")
                k += 2
                continue
            out.append(f"--json={STDOUT}")
            k += 1
            continue
        out.append(a)
        k += 1
    return out


_REAL_STDOUT: list = []


def real_stdout():
    """Standard output as it was before ``--json`` sent the command's text to standard error."""
    return _REAL_STDOUT[-1] if _REAL_STDOUT else sys.stdout


def set_result(args: argparse.Namespace, doc) -> None:
    """The command's ``--json`` document (written by :func:`emit_json` when the command returns)."""
    args._json_doc = doc


def wants_json_stdout(args: argparse.Namespace) -> bool:
    return getattr(args, "json", None) == STDOUT


def emit_json(args: argparse.Namespace, stdout) -> None:
    """Write the document :func:`set_result` stored, to ``stdout`` (the real one) or the ``--json`` FILE."""
    target = getattr(args, "json", None)
    if target is None or not hasattr(args, "_json_doc"):
        return
    from limbwatch.detect.bundle import _jsonable  # NaN -> null: JSON has no NaN
    from limbwatch.fsutil import atomic_write_text

    text = json.dumps(_jsonable(args._json_doc), indent=2, allow_nan=False, default=_default)
    if target == STDOUT:
        stdout.write(text + "\n")
        stdout.flush()
    else:
        atomic_write_text(Path(target), text + "\n")


def _default(obj):
    if isinstance(obj, Path):
        return str(obj)
    try:
        return float(obj)
    except (TypeError, ValueError):
        return str(obj)


def input_error(what: str | Path, message: str) -> None:
    """One input that failed, on standard error (the others are still reported)."""
    text = str(message)
    prefix = f"{what}: "
    print(f"limbwatch: error: {text if text.startswith(prefix) or str(what) in text else prefix + text}",
          file=sys.stderr, flush=True)


def exit_code(failed: int) -> int:
    """The one rule for every command over several inputs: any input that failed gives 2."""
    return 2 if failed else 0


__all__ = ["GLOBAL_OPTIONS", "STDOUT", "add_global_options", "add_json", "emit_json", "exit_code", "input_error",
           "normalise_argv", "set_result", "wants_json_stdout"]
