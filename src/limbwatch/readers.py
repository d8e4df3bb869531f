"""One place that turns any log limbwatch reads into a :class:`~limbwatch.trial.Trial`.

:func:`read_any` dispatches by file type:

* a rosbag2 folder (``metadata.yaml``), an ``.mcap``, ``.db3`` or ROS 1 ``.bag`` file:
  :func:`limbwatch.bags.read_bag` (the JointState topic, mapped by the robot profile);
* a CSV whose header names a time column (``time_ms`` or ``time_s``) and the joints'
  channels as ``<limb>_<channel>`` (``FR_hip_q``, ... as in the profile): :func:`read_joint_csv`;
* anything else: the Minitaur's serial text log (:func:`limbwatch.logs.read_log`).

The profile and topic come from the call, else from :func:`set_defaults` (the CLI's
``limbwatch --profile P --topic T``), else a ``profile.toml`` beside the file or in
its parent folder (a dataset's), else the shipped profile the log's joint names fit.
"""

from __future__ import annotations

from pathlib import Path

from limbwatch.bags import is_bag, read_bag
from limbwatch.errors import ParseError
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


def is_joint_csv(path: str | Path) -> bool:
    """A ``.csv`` whose first line that is not blank or a comment starts with a time column name."""
    p = Path(path)
    if p.suffix.lower() != ".csv" or not p.is_file():
        return False
    try:
        with open(p, "rb") as fh:
            for raw in fh:
                line = raw.decode("utf-8", "replace").strip().lstrip("\ufeff")
                if not line or line.startswith("#"):
                    continue
                return line.split(",")[0].strip().lower() in TIME_COLUMNS
    except OSError:
        return False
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


def read_any(path: str | Path, *, profile: str | Path | Profile | None = None, topic: str | None = None,
             strict: bool = False, cache=None) -> Trial:
    """The :class:`Trial` of any log limbwatch reads (see the module's doc for the dispatch); ``cache``: a
    :class:`~limbwatch.cache.TrialCache` that text logs and bags are read through."""
    p = Path(path)
    if not p.exists():
        raise ParseError("no such file", path=p, reason="io")
    if is_joint_log(p):
        prof = joint_profile(p, profile)
        if is_bag(p):
            tp = topic if topic is not None else _defaults["topic"]
            if cache is not None:
                return cache.read_bag(p, profile=prof, topic=tp)
            return read_bag(p, profile=prof, topic=tp)
        return read_joint_csv(p, profile=prof)
    if cache is not None and not strict:
        return cache.read(p)
    from limbwatch.logs import read_log

    return read_log(p, strict=strict)


__all__ = ["PROFILE_FILE", "TIME_COLUMNS", "is_joint_csv", "is_joint_log", "read_any", "read_joint_csv",
           "set_defaults", "write_joint_csv"]
