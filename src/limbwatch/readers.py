"""One place that turns any log limbwatch reads into a :class:`~limbwatch.trial.Trial`.

:func:`read_any` dispatches by file type:

* a rosbag2 folder (``metadata.yaml``), an MCAP, sqlite3 (``.db3``) or ROS 1 bag file (told by their
  magic bytes, whatever the file's name):
  :func:`limbwatch.bags.read_bag` (the JointState topic, mapped by the robot profile);
* a CSV whose header names a time column (``time_ms`` or ``time_s``) and the joints'
  channels as ``<limb>_<channel>`` (``FR_hip_q``, ... as in the profile): :func:`read_joint_csv`;
* any other text: the Minitaur's serial text log (:func:`limbwatch.logs.read_log`);
* a format limbwatch does not read (an archive, a lone ``metadata.yaml``, a CSV of another header):
  an :class:`~limbwatch.errors.InputError` saying what it looks like (:func:`sniff`).

The profile and topic come from the call, else from :func:`set_defaults` (the CLI's
``limbwatch --profile P --topic T``), else a ``profile.toml`` beside the file or in
its parent folder (a dataset's), else the shipped profile the log's joint names fit.
"""

from __future__ import annotations

import re
from pathlib import Path

from limbwatch.bags import is_bag, read_bag
from limbwatch.errors import InputError, ParseError
from limbwatch.jointcsv import TIME_COLUMNS, read_joint_csv, write_joint_csv
from limbwatch.profiles import Profile
from limbwatch.trial import Trial

PROFILE_FILE = "profile.toml"
_defaults: dict[str, object] = {"profile": None, "topic": None}


def set_defaults(*, profile: str | Path | Profile | None = None, topic: str | None = None) -> None:
    """The profile and topic :func:`read_any` uses when its caller gives none (``None``: detect)."""
    _defaults["profile"] = profile
    _defaults["topic"] = topic


def _profile_near(path: Path) -> Path | None:
    for d in (path.parent, path.parent.parent):
        if (d / PROFILE_FILE).is_file():
            return d / PROFILE_FILE
    return None


#: What :func:`sniff` tells apart, by content.
KINDS = ("rosbag2", "mcap", "sqlite3", "ros1", "joint-csv", "text")
_MAGIC = ((b"\x89MCAP", "mcap"), (b"SQLite format 3\x00", "sqlite3"), (b"#ROSBAG V", "ros1"))
#: Binary formats limbwatch does not read, by magic: their name in the error.
_FOREIGN_MAGIC = ((b"PK\x03\x04", "a ZIP archive"), (b"\x1f\x8b", "a gzip file"), (b"\x28\xb5\x2f\xfd", "a zstd file"),
                  (b"BZh", "a bzip2 file"), (b"PAR1", "a Parquet file"), (b"\x89PNG", "a PNG image"),
                  (b"%PDF", "a PDF"), (b"\x7fELF", "a program"))
_READS = ("limbwatch reads a Minitaur gait log (text), a joint CSV (first column time_ms or time_s), a ROS 2 bag "
          "(its folder, or a .mcap / .db3 file), a ROS 1 .bag or an MCAP file")


def _first_line(head: bytes) -> str | None:
    for raw in head.splitlines():
        line = raw.decode("utf-8", "replace").strip().lstrip("\ufeff")
        if line and not line.startswith("#"):
            return line
    return None


#: A column name of a CSV header (``__time``, ``/joint_states/position.0``): no spaces, not a number. A boot
#: banner before a gait log's records ("Minitaur SDK, build 2.1, ...") has spaces, so it stays a skipped line.
_HEADER_FIELD = re.compile(r"^[A-Za-z_/.][\w./\[\]:()-]*$")


def sniff(path: str | Path) -> str:
    """The kind of log ``path`` holds, told by its content, not its name (one of :data:`KINDS`).

    A rosbag2 folder has ``metadata.yaml``; MCAP, SQLite (rosbag2's sqlite3 storage) and ROS 1 bags by their
    magic bytes; a joint CSV by its header's first column (``time_ms`` / ``time_s``); any other text is a gait
    log (whose lines that are not records are counted). A format limbwatch does not read (a rosbag2
    ``metadata.yaml`` on its own, a CSV of another header such as a PlotJuggler export, an archive) is an
    :class:`~limbwatch.errors.InputError` naming the file and what it looks like."""
    p = Path(path)
    if p.is_dir():
        if (p / "metadata.yaml").is_file():
            return "rosbag2"
        raise InputError(f"a folder, not a log (no metadata.yaml, so not a rosbag2 bag); {_READS}", path=p)
    try:
        with open(p, "rb") as fh:
            head = fh.read(4096)
    except FileNotFoundError:
        raise ParseError("no such file", path=p, reason="io") from None
    except OSError as exc:
        raise ParseError(f"cannot read: {exc.strerror or exc}", path=p, reason="io") from None
    for magic, kind in _MAGIC:
        if head.startswith(magic):
            return kind
    for magic, what in _FOREIGN_MAGIC:
        if head.startswith(magic):
            raise InputError(f"{what}, not a log; {_READS}", path=p)
    line = _first_line(head)
    if line is None:
        return "text"  # empty: the text reader says so
    if line.startswith("rosbag2_bagfile_information"):
        raise InputError(f"the metadata.yaml of a rosbag2 bag: give the bag's folder ({p.parent}), not this file",
                         path=p)
    fields = [f.strip().strip('"') for f in line.split(",")]
    if fields[0].lower() in TIME_COLUMNS:
        return "joint-csv"
    if len(fields) >= 3 and fields[0].lower() != "limb" and all(_HEADER_FIELD.match(f) for f in fields):
        shown = ",".join(fields[:3]) + (",..." if len(fields) > 3 else "")
        hint = " (a PlotJuggler export? save it with the time column named time_s)" \
            if fields[0] in ("__time", "time") else ""
        raise InputError(f"a CSV whose header ({shown}) is neither a gait log's (limb,time_ms,...) nor a joint "
                         f"CSV's (time_ms or time_s first){hint}", path=p)
    return "text"


def is_joint_csv(path: str | Path) -> bool:
    """A file whose first line that is not blank or a comment starts with a time column name (any suffix)."""
    p = Path(path)
    if not p.is_file():
        return False
    try:
        return sniff(p) == "joint-csv"
    except InputError:
        return False


def is_joint_log(path: str | Path) -> bool:
    """A log that needs a robot profile (a bag or a joint CSV), as opposed to a v1 text log."""
    return is_bag(path) or is_joint_csv(path)


def joint_profile(path: Path, profile: str | Path | Profile | None = None) -> str | Path | Profile | None:
    """The profile a joint log is read with: the one given, else the default, else a ``profile.toml`` near it."""
    prof = profile if profile is not None else _defaults["profile"]
    if prof is None:
        near = _profile_near(Path(path))
        prof = str(near) if near is not None else None
    return prof


def check_options(path: str | Path, kind: str) -> None:
    """The command line's ``--profile`` and ``--topic`` (:func:`set_defaults`) must apply to ``path``: a
    profile to a joint log, a topic to a bag. An option that does not apply is an error, not ignored."""
    if _defaults["profile"] is not None and kind == "text":
        raise InputError(f"--profile applies to joint logs (bags, MCAP, joint CSV); this is a gait log (text) "
                         f"read without one: drop --profile", path=path)
    if _defaults["topic"] is not None and kind in ("text", "joint-csv"):
        raise InputError(f"--topic applies to bags and MCAP files; this is a {kind.replace('-', ' ')}: drop --topic",
                         path=path)


def read_any(path: str | Path, *, profile: str | Path | Profile | None = None, topic: str | None = None,
             strict: bool = False, cache=None) -> Trial:
    """The :class:`Trial` of any log limbwatch reads (see the module's doc for the dispatch); ``cache``: a
    :class:`~limbwatch.cache.TrialCache` that text logs and bags are read through."""
    p = Path(path)
    if not p.exists():
        raise ParseError("no such file", path=p, reason="io")
    kind = sniff(p)
    check_options(p, kind)
    if kind != "text":
        prof = joint_profile(p, profile)
        if kind != "joint-csv":
            tp = topic if topic is not None else _defaults["topic"]
            if cache is not None:
                return cache.read_bag(p, profile=prof, topic=tp)
            return read_bag(p, profile=prof, topic=tp)
        return read_joint_csv(p, profile=prof)
    if cache is not None and not strict:
        return cache.read(p)
    from limbwatch.logs import read_log

    return read_log(p, strict=strict)


__all__ = ["KINDS", "PROFILE_FILE", "TIME_COLUMNS", "check_options", "is_joint_csv", "is_joint_log", "read_any", "read_joint_csv",
           "set_defaults", "sniff", "write_joint_csv"]
