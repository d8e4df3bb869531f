"""Joint CSVs: a robot's joint log as one CSV, read into a :class:`~limbwatch.trial.Trial` (the one reader of
them: :func:`read_joint_csv` for a file, :func:`parse_joint_csv` for its bytes), and written.

* UTF-8 text, comma-separated; lines starting with ``#`` before the header are comments.
* The header: a time column (``time_ms``, the robot's clock in ms, or ``time_s``), then the
  robot profile's columns ``<limb>_<channel>`` (:meth:`limbwatch.profiles.Profile.csv_columns`;
  ``FR_hip_q``...). The profile is given, else the one shipped profile whose columns the header has.
* One row per tick; a limb whose cells are all empty has no record there (a gap); a bad cell
  skips that limb's record, counted by reason, or (``strict``) raises naming the line.

The JointState CSV the A1 simulator writes (:func:`format_joint_csv`) is one of them, read with
the ``a1`` profile: ``time_ms`` then ``<LEG>_<joint>_<signal>``, ``LEG`` in ``FR, FL, RR, RL``
(Unitree's names; limbwatch's limbs ``RF, LF, RB, LB``), ``joint`` in ``hip, thigh, calf``,
``signal`` one of ``q_rad`` (position), ``dq_radps`` (velocity), ``tau_Nm`` (effort),
``current_A`` (motor current): 12 channels per limb, ``hip_q_rad, hip_dq_radps, ...``.
A bad file raises :class:`~limbwatch.errors.ParseError` (or ``InputError``) naming file, line and problem.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from limbwatch.errors import InputError, ParseError
from limbwatch.limbs import Limb
from limbwatch.profiles import Profile, detectable_profiles, load_profile, shipped_profiles
from limbwatch.trial import Channel, LimbRecords, ParseReport, Trial

TIME_COLUMN = "time_ms"
#: The time columns a joint CSV may start with, and their scale to ms.
TIME_COLUMNS = {"time_ms": 1.0, "time_s": 1000.0}
LEG_LIMB: dict[str, Limb] = {"FR": Limb.RF, "FL": Limb.LF, "RR": Limb.RB, "RL": Limb.LB}
LIMB_LEG: dict[Limb, str] = {v: k for k, v in LEG_LIMB.items()}
LEG_ORDER: tuple[str, ...] = ("FR", "FL", "RR", "RL")
SIGNALS: dict[str, tuple[str, str]] = {
    "q_rad": ("rad", "joint position"),
    "dq_radps": ("rad/s", "joint velocity"),
    "tau_Nm": ("N·m", "joint effort (torque estimated from the motor current)"),
    "current_A": ("A", "motor winding current"),
}
#: Decimals written per signal.
PRECISION = {"q_rad": 5, "dq_radps": 4, "tau_Nm": 4, "current_A": 3}


def is_joint_csv(data: bytes) -> bool:
    """Does ``data`` look like a JointState CSV (its header line starts ``time_ms,<LEG>_``)?"""
    for raw in data[:4096].splitlines():
        line = raw.strip()
        if not line or line.startswith(b"#"):
            continue
        fields = line.split(b",")
        return (len(fields) > 1 and fields[0].strip() == TIME_COLUMN.encode()
                and fields[1].strip()[:3].decode("latin-1") in {f"{leg}_" for leg in LEG_ORDER})
    return False


def joint_channels(joints: Sequence[str]) -> tuple[Channel, ...]:
    """The per-limb channels for ``joints``: ``<joint>_<signal>`` for each signal."""
    return tuple(Channel(f"{j}_{s}", unit, f"{j} {desc}") for j in joints for s, (unit, desc) in SIGNALS.items())


def parse_joint_csv(data: bytes, *, source: str | None = None, profile: str | Path | Profile | None = None,
                    strict: bool = True) -> Trial:
    """The Trial of a joint CSV's bytes (see :func:`read_joint_csv`); ``strict`` (the default here: the bytes
    of a JointState CSV the simulator wrote, read through :func:`limbwatch.logs.parse_log_bytes`) raises at the
    first bad row, naming its line."""
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ParseError(f"not UTF-8 text (byte {exc.start})", path=source, reason="encoding") from None
    return _read_text(text, source, profile, strict)


def read_joint_csv(path: str | Path, *, profile: str | Path | Profile | None = None, strict: bool = False) -> Trial:
    """A CSV joint log: a time column (``time_ms`` or ``time_s``) and ``<limb>_<channel>`` columns (the profile's,
    given or else the one shipped profile the header fits); a limb with every cell of a row empty has no record
    there (a gap); a bad cell skips that limb's record, counted by reason (``strict``: raises)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise InputError("not UTF-8 text", path=p) from None
    except OSError as exc:
        raise ParseError(f"cannot read: {exc.strerror or exc}", path=p, reason="io") from None
    return _read_text(text, str(p), profile, strict)


def _read_text(text: str, source: str | None, profile: str | Path | Profile | None, strict: bool) -> Trial:
    lines = text.splitlines()
    start = next((i for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("#")), None)
    if start is None:
        raise ParseError("no records: the file is empty", path=source, reason="empty")
    rows = csv.reader(io.StringIO("\n".join(lines[start:])))
    header = [h.strip() for h in next(rows)]
    tcol = header[0].lower()
    if tcol not in TIME_COLUMNS:
        raise InputError(f"the first column must be time_ms or time_s, not {header[0]!r}", path=source,
                         line=start + 1)
    prof = load_profile(profile) if profile is not None else detect_csv_profile(header, source, line=start + 1)
    n_comments = sum(1 for ln in lines[:start] if ln.strip())
    report = ParseReport(source=source, header_lines=1, comment_lines=n_comments,
                         blank_lines=start - n_comments)
    table = _LimbRows(_limb_columns(prof, header, source, start + 1), len(header), TIME_COLUMNS[tcol], report,
                      source, strict)
    n_lines = start + 1
    for row in rows:
        n_lines += 1
        table.add(row, start + rows.line_num)
    report.lines_read = n_lines
    records = table.records(prof)
    report.records_kept = sum(len(r) for r in records.values())
    if not records:
        raise ParseError(f"no valid records in {n_lines} line(s)", path=source, reason="empty")
    return Trial(records=records, channels=prof.channels, source=source, report=report, motion=prof.motion,
                 limb_names={m.limb: m.name for m in prof.limbs})


def detect_csv_profile(header: list[str], path: str | Path | None, *, line: int = 1) -> Profile:
    """The one shipped profile whose CSV columns the ``header`` has (else an error: give a profile)."""
    cols = set(header)
    fits = [n for n in detectable_profiles()
            if all(set(load_profile(n).csv_columns(m.limb)) <= cols for m in load_profile(n).limbs)]
    if len(fits) != 1:
        raise InputError(f"the CSV header fits {'several' if fits else 'no'} shipped profile(s) "
                         f"({', '.join(fits or shipped_profiles())}): give --profile", path=path, line=line)
    return load_profile(fits[0])


def _limb_columns(prof: Profile, header: list[str], path: str | None, line: int) -> list[list[int]]:
    """Per limb of ``prof``, the header's indices of its channels' columns."""
    col_idx = []
    for m in prof.limbs:
        idx = []
        for c in prof.csv_columns(m.limb):
            if c not in header:
                raise InputError(f"no column {c!r} (profile {prof.name!r}, limb {m.name})", path=path, line=line)
            idx.append(header.index(c))
        col_idx.append(idx)
    return col_idx


class _LimbRows:
    """The rows of a joint CSV gathered per limb: a row with a bad time is skipped whole, a limb's bad cells skip
    only that limb's record (counted in ``report`` by reason; ``strict``: the first raises)."""

    def __init__(self, col_idx: list[list[int]], n_cols: int, time_scale: float, report: ParseReport,
                 source: str | None, strict: bool):
        self.col_idx, self.n_cols, self.scale = col_idx, n_cols, time_scale
        self.report, self.source, self.strict = report, source, strict
        n = len(col_idx)
        self.times: list[list[float]] = [[] for _ in range(n)]
        self.vals: list[list[list[float]]] = [[] for _ in range(n)]
        self.nums: list[list[int]] = [[] for _ in range(n)]
        self.last = [-math.inf] * n

    def _bad(self, reason: str, line_no: int, message: str) -> None:
        if self.strict:
            raise ParseError(message, path=self.source, line=line_no, reason=reason)
        self.report.skip(reason, line_no)

    def add(self, row: list[str], line_no: int) -> None:
        if not any(c.strip() for c in row):
            self.report.blank_lines += 1
            return
        if len(row) != self.n_cols:
            return self._bad("field_count", line_no, f"{len(row)} fields, the header has {self.n_cols}")
        try:
            t = float(row[0]) * self.scale
        except ValueError:
            return self._bad("malformed_number", line_no, f"{row[0].strip()!r} is not a number")
        if not math.isfinite(t):
            return self._bad("non_finite", line_no, "a value is not finite")
        for j, idx in enumerate(self.col_idx):
            self._add_limb(j, [row[i].strip() for i in idx], t, line_no)

    def _add_limb(self, j: int, cells: list[str], t: float, line_no: int) -> None:
        if not any(cells):
            return  # a gap: no record of this limb here
        try:
            v = [float(c) for c in cells]
        except ValueError:
            bad = next(c for c in cells if not _is_float(c))
            return self._bad("malformed_number", line_no, f"{bad!r} is not a number")
        if not all(math.isfinite(x) for x in v):
            return self._bad("non_finite", line_no, "a value is not finite")
        if t < self.last[j]:
            return self._bad("time_backwards", line_no, f"time goes backwards ({t} ms after {self.last[j]} ms)")
        self.last[j] = t
        self.times[j].append(t)
        self.vals[j].append(v)
        self.nums[j].append(line_no)

    def records(self, prof: Profile) -> dict[Limb, LimbRecords]:
        return {m.limb: LimbRecords(np.asarray(self.times[j]), np.asarray(self.vals[j], dtype=np.float64),
                                    np.asarray(self.nums[j], np.int64))
                for j, m in enumerate(prof.limbs) if self.times[j]}


def _is_float(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def format_joint_csv(time_ms: np.ndarray, values: np.ndarray, joints: Sequence[str],
                     comments: Sequence[str] = ()) -> bytes:
    """The CSV of ``values`` (T, 4 legs in :data:`LEG_ORDER`, len(joints) x 4 signals) at ``time_ms`` (T,)."""
    sig = list(SIGNALS)
    header = [TIME_COLUMN] + [f"{leg}_{j}_{s}" for leg in LEG_ORDER for j in joints for s in sig]
    fmts = ["%.3f"] + [f"%.{PRECISION[s]}f" for _leg in LEG_ORDER for _j in joints for s in sig]
    flat = np.column_stack([np.asarray(time_ms, float), np.asarray(values, float).reshape(len(time_ms), -1)])
    decimals = np.array([3] + [PRECISION[s] for _leg in LEG_ORDER for _j in joints for s in sig])
    flat = np.round(flat * 10.0**decimals) / 10.0**decimals + 0.0  # no "-0.000"
    buf = io.StringIO()
    for c in comments:
        buf.write(f"# {c}\n")
    buf.write(",".join(header) + "\n")
    np.savetxt(buf, flat, fmt=fmts, delimiter=",")
    return buf.getvalue().encode("utf-8")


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
