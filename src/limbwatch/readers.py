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

import csv
import io
import math
from pathlib import Path

import numpy as np

from limbwatch.bags import is_bag, read_bag
from limbwatch.errors import InputError, ParseError
from limbwatch.profiles import Profile, load_profile, shipped_profiles
from limbwatch.trial import LimbRecords, ParseReport, Trial

PROFILE_FILE = "profile.toml"
TIME_COLUMNS = {"time_ms": 1.0, "time_s": 1000.0}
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


def read_any(path: str | Path, *, profile: str | Path | Profile | None = None, topic: str | None = None,
             strict: bool = False) -> Trial:
    """The :class:`Trial` of any log limbwatch reads (see the module's doc for the dispatch)."""
    p = Path(path)
    if not p.exists():
        raise ParseError("no such file", path=p, reason="io")
    if is_joint_log(p):
        prof = profile if profile is not None else _defaults["profile"]
        if prof is None:
            near = _profile_near(p)
            prof = str(near) if near is not None else None
        if is_bag(p):
            return read_bag(p, profile=prof, topic=topic if topic is not None else _defaults["topic"])
        return read_joint_csv(p, profile=prof)
    from limbwatch.logs import read_log

    return read_log(p, strict=strict)


def _detect_csv_profile(header: list[str], path: Path) -> Profile:
    cols = set(header)
    fits = [n for n in shipped_profiles()
            if all(set(load_profile(n).csv_columns(m.limb)) <= cols for m in load_profile(n).limbs)]
    if len(fits) != 1:
        raise InputError(f"the CSV header fits {'several' if fits else 'no'} shipped profile(s) "
                         f"({', '.join(fits or shipped_profiles())}): give --profile", path=path, line=1)
    return load_profile(fits[0])


def read_joint_csv(path: str | Path, *, profile: str | Path | Profile | None = None) -> Trial:
    """A CSV joint log: a time column and ``<limb>_<channel>`` columns; a limb with every cell of a row
    empty has no record there (a gap); a bad cell skips that limb's record, counted by reason."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise InputError("not UTF-8 text", path=p) from None
    except OSError as exc:
        raise ParseError(f"cannot read: {exc.strerror or exc}", path=p, reason="io") from None
    lines = text.splitlines()
    start = next((i for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("#")), None)
    if start is None:
        raise ParseError("no records: the file is empty", path=p, reason="empty")
    rows = csv.reader(io.StringIO("\n".join(lines[start:])))
    header = [h.strip() for h in next(rows)]
    tcol = header[0].lower()
    if tcol not in TIME_COLUMNS:
        raise InputError(f"the first column must be time_ms or time_s, not {header[0]!r}", path=p, line=start + 1)
    prof = load_profile(profile) if profile is not None else _detect_csv_profile(header, p)
    scale = TIME_COLUMNS[tcol]
    col_idx = []
    for m in prof.limbs:
        idx = []
        for c in prof.csv_columns(m.limb):
            if c not in header:
                raise InputError(f"no column {c!r} (profile {prof.name!r}, limb {m.name})", path=p, line=start + 1)
            idx.append(header.index(c))
        col_idx.append(idx)
    report = ParseReport(source=str(p), header_lines=1)
    L = len(prof.limbs)
    times: list[list[float]] = [[] for _ in range(L)]
    vals: list[list[list[float]]] = [[] for _ in range(L)]
    nums: list[list[int]] = [[] for _ in range(L)]
    last = [-math.inf] * L
    n_lines = start + 1
    for row in rows:
        n_lines += 1
        line_no = start + rows.line_num
        if not any(c.strip() for c in row):
            report.blank_lines += 1
            continue
        if len(row) != len(header):
            report.skip("field_count", line_no)
            continue
        try:
            t = float(row[0]) * scale
        except ValueError:
            report.skip("malformed_number", line_no)
            continue
        if not math.isfinite(t):
            report.skip("non_finite", line_no)
            continue
        for j, idx in enumerate(col_idx):
            cells = [row[i].strip() for i in idx]
            if not any(cells):
                continue
            try:
                v = [float(c) for c in cells]
            except ValueError:
                report.skip("malformed_number", line_no)
                continue
            if not all(math.isfinite(x) for x in v):
                report.skip("non_finite", line_no)
                continue
            if t < last[j]:
                report.skip("time_backwards", line_no)
                continue
            last[j] = t
            times[j].append(t)
            vals[j].append(v)
            nums[j].append(line_no)
    report.lines_read = n_lines
    records = {m.limb: LimbRecords(np.asarray(times[j]), np.asarray(vals[j], dtype=np.float64),
                                   np.asarray(nums[j], np.int64))
               for j, m in enumerate(prof.limbs) if times[j]}
    report.records_kept = sum(len(r) for r in records.values())
    if not records:
        raise ParseError(f"no valid records in {n_lines} line(s)", path=p, reason="empty")
    return Trial(records=records, channels=prof.channels, source=str(p), report=report, motion=prof.motion,
                 limb_names={m.limb: m.name for m in prof.limbs})


def write_joint_csv(trial: Trial, path: str | Path, *, profile: str | Path | Profile | None = None) -> None:
    """Write ``trial`` as a joint CSV (``time_ms`` and ``<limb>_<channel>`` columns), atomically."""
    from limbwatch.fsutil import atomic_write_text

    prof = load_profile(profile)
    header = ["time_ms"] + [c for m in prof.limbs for c in prof.csv_columns(m.limb)]
    by_time: dict[float, dict[int, np.ndarray]] = {}
    for j, m in enumerate(prof.limbs):
        rec = trial.records.get(m.limb)
        if rec is None:
            continue
        for k, t in enumerate(rec.time_ms.tolist()):
            by_time.setdefault(t, {})[j] = rec.values[k]
    C = len(prof.channels)
    out = [",".join(header)]
    for t in sorted(by_time):
        cells = [repr(float(t))]
        for j in range(len(prof.limbs)):
            v = by_time[t].get(j)
            cells.extend([""] * C if v is None else [repr(float(x)) for x in v])
        out.append(",".join(cells))
    atomic_write_text(path, "\n".join(out) + "\n")
