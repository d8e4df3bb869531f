"""Read and write gait logs (the input contract, ``shared/spec/gait-log-format.md``).

The reader never crashes on bad bytes: every line is either a record, a header,
a comment, a blank, or a skipped line with a reason (see
:data:`limbwatch.trial.SKIP_REASONS`). Valid lines take a vectorised path
(RE2 via pyarrow to validate, Arrow's CSV reader to convert); only the lines that
fail validation are looked at one by one in Python, to name their reason.
"""

from __future__ import annotations

import io
import math
import re
from bisect import bisect_right
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv

from limbwatch.errors import ParseError
from limbwatch.fsutil import atomic_write_text
from limbwatch.limbs import ARRAY_ORDER, Limb
from limbwatch.trial import LOG_V1_CHANNELS, LimbRecords, ParseReport, Trial

FIELDS = ("limb", "time_ms", "position_m", "velocity_mps", "current_alpha_A", "current_beta_A")
N_FIELDS = len(FIELDS)

_INT = r"[+-]?\d+"
_NUM = r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?"  # unambiguous: no backtracking in a digit run
_SEP = r"(?:[ \t]*,[ \t]*|[ \t]+)"  # a comma, or a run of tabs and spaces (the same as "[,\t]")
# A record line, as the fast path sees it: lines keep their trailing "\n" there.
_RECORD = rf"^[ \t]*{_INT}(?:{_SEP}{_NUM}){{{N_FIELDS - 1}}}[ \t]*\r?\n?$"
_SPLIT = re.compile(r"[ \t]*[,\t][ \t]*|[ \t]+")
_NUM_RE = re.compile(rf"^{_NUM}$")
_INT_RE = re.compile(rf"^{_INT}$")
_NONFINITE_RE = re.compile(r"^[+-]?(?:nan|inf|infinity)$", re.IGNORECASE)
_NUMERICISH = re.compile(r"^[0-9eE+\-.]*$")
#: The largest magnitude of a field: beyond it a number is infinite in the 32-bit floats the
#: models compute in (3.4e38), so the record counts as ``non_finite``.
MAX_ABS_VALUE = float(np.finfo(np.float32).max)
#: A line longer than this is never a record; only its start is looked at to name the reason.
MAX_LINE_CHARS = 4096


def _line_offsets(data: bytes) -> np.ndarray:
    """Start offsets of each line plus the end: line i is data[off[i]:off[i+1]] (with its newline)."""
    buf = np.frombuffer(data, dtype=np.uint8)
    nl = np.flatnonzero(buf == 10)
    starts = np.concatenate([[0], nl + 1])
    if starts[-1] == len(data):  # the file ends with a newline: no empty last line
        offsets = starts
    else:
        offsets = np.concatenate([starts, [len(data)]])
    return offsets.astype(np.int64)


def _classify(raw: bytes, line_no: int, first_rec: int, last_rec: int) -> str:
    return classify_line(raw, at_edge=line_no < first_rec or line_no > last_rec)


def classify_line(raw: bytes | str, *, at_edge: bool = False) -> str:
    """The reason a line that failed the fast record check is not a record.

    ``blank``, ``header`` (``limb...``) and ``comment`` (``#...``) are lines that
    are legitimately not records; the caller counts them apart from the skips.
    A numeric line with too few fields at the edge of the capture (before the
    first record or after the last one, or the first line after a stream
    connects) is a partial line: ``truncated``.
    """
    text = (raw.decode("latin-1") if isinstance(raw, bytes) else raw).rstrip("\r\n")
    if len(text) > MAX_LINE_CHARS:  # never a record: judge it by its start (the stream cuts lines there too)
        text = text[:MAX_LINE_CHARS]
        at_edge = False
    s = text.strip()
    if not s:
        return "blank"
    if s.startswith("#"):
        return "comment"
    if s.lower().startswith("limb"):
        return "header"
    parts = [p for p in _SPLIT.split(s) if p != ""]
    if not all(_NUMERICISH.match(p) or _NONFINITE_RE.match(p) for p in parts):
        # Letters or other bytes. A record with a non-finite value is still a record's shape.
        if len(parts) == N_FIELDS and sum(bool(_NUM_RE.match(p)) for p in parts) >= N_FIELDS - 2:
            if any(_NONFINITE_RE.match(p) for p in parts) and all(
                _NUM_RE.match(p) or _NONFINITE_RE.match(p) for p in parts
            ):
                return "non_finite"
            return "malformed_number"
        return "text"
    if len(parts) != N_FIELDS:
        if at_edge and len(parts) < N_FIELDS:
            return "truncated"
        return "field_count"
    if any(_NONFINITE_RE.match(p) for p in parts):
        return "non_finite"
    if not _INT_RE.match(parts[0]) or not all(_NUM_RE.match(p) for p in parts[1:]):
        if at_edge:
            return "truncated"
        return "malformed_number"
    # Matches every field pattern but not the whole-line pattern: odd separators (",,").
    return "field_count"


_RECORD_RE = re.compile(_RECORD.replace("\\n?$", r"\Z").encode())


@dataclass(frozen=True)
class Record:
    """One record line: a limb's signals at a controller time."""

    limb: Limb
    time_ms: float
    values: tuple[float, ...]


def parse_line(raw: bytes | str, *, at_edge: bool = False) -> Record | str:
    """One line, as a stream reads it: a :class:`Record`, or the reason it is not one.

    The reasons are those of :func:`classify_line`, plus ``non_finite`` and
    ``limb_out_of_range``; the batch reader and the stream share these rules.
    (``time_backwards`` and ``time_outlier`` need the limb's history: the stream's tick
    assembler judges them.)
    """
    b = raw.encode("latin-1", "replace") if isinstance(raw, str) else raw
    if b.endswith(b"\n"):  # one line ending (the pattern allows the "\r" of a CRLF), as the batch reader
        b = b[:-1]
    if len(b) > MAX_LINE_CHARS:  # never a record (and no regular expression backtracks over it)
        return classify_line(b, at_edge=at_edge)
    if _RECORD_RE.match(b):
        parts = [p for p in _SPLIT.split(b.decode("ascii").strip()) if p]
        nums = [float(x) for x in parts[1:]]
        if not all(abs(x) <= MAX_ABS_VALUE for x in nums):  # NaN fails the comparison too
            return "non_finite"
        code = int(parts[0])
        if not 0 <= code <= 3:
            return "limb_out_of_range"
        return Record(Limb.from_code(code), nums[0], tuple(nums[1:]))
    return classify_line(b, at_edge=at_edge)


def _longest_in_order(t: np.ndarray) -> np.ndarray:
    """A mask of a longest non-decreasing subsequence of ``t``: of all such, the earliest indices.

    ``n_from[i]``, the length of the longest non-decreasing run starting at ``i``, comes
    from patience sorting of the reversed, negated times; then the records are taken
    greedily in order whenever a run of the length still needed starts there.
    """
    n = t.size
    n_from = np.empty(n, dtype=np.int64)
    tails: list[float] = []
    for i in range(n - 1, -1, -1):
        v = -float(t[i])
        pos = bisect_right(tails, v)
        if pos == len(tails):
            tails.append(v)
        else:
            tails[pos] = v
        n_from[i] = pos + 1
    need = len(tails)
    keep = np.zeros(n, dtype=bool)
    cur = -math.inf
    for i in range(n):
        if need and n_from[i] == need and t[i] >= cur:
            keep[i] = True
            cur = float(t[i])
            need -= 1
    return keep


_UTF8_BOM = b"\xef\xbb\xbf"


def _encoding_hint(data: bytes) -> str:
    """Why a file with no records may not be text in the log format at all."""
    head = data[:4096]
    if head.startswith((b"\xff\xfe", b"\xfe\xff")) or (head and head.count(b"\x00") > len(head) // 4):
        return " (it looks UTF-16 encoded: the log format is ASCII text, save the capture as UTF-8 or ASCII)"
    return ""


def _parse_bytes(data: bytes, source: str | None, strict: bool) -> Trial:
    if data.startswith(_UTF8_BOM):  # a byte-order mark before the first line is not part of it
        data = data[len(_UTF8_BOM):]
    report = ParseReport(source=source)
    offsets = _line_offsets(data)
    n_lines = len(offsets) - 1
    report.lines_read = n_lines
    if n_lines == 0:
        raise ParseError("no records: the file is empty", path=source, reason="empty")
    lines = pa.LargeBinaryArray.from_buffers(
        pa.large_binary(), n_lines, [None, pa.py_buffer(offsets), pa.py_buffer(data)]
    )
    ok = pc.match_substring_regex(lines, _RECORD).to_numpy(zero_copy_only=False)
    good_idx = np.flatnonzero(ok)
    _count_other_lines(data, offsets, ok, report, source, strict)
    if good_idx.size == 0:
        raise ParseError(f"no records in {n_lines} line(s){_encoding_hint(data)}", path=source,
                         reason="empty")
    table = _convert(data, offsets, ok, lines)
    limb, time_ms, line_nos = table[:, 0], table[:, 1], good_idx + 1
    keep, bad_reason = _valid_records(table)
    _report_dropped(keep, bad_reason, line_nos, report, source, strict)
    records = _limb_records(keep, limb, time_ms, table[:, 2:], line_nos)
    report.records_kept = int(keep.sum())
    if report.records_kept == 0:
        raise ParseError(f"no valid records in {n_lines} line(s)", path=source, reason="empty")
    return Trial(records=records, channels=LOG_V1_CHANNELS, source=source, report=report)


def _count_other_lines(data: bytes, offsets: np.ndarray, ok: np.ndarray, report: ParseReport, source: str | None,
                       strict: bool) -> None:
    """Count the lines that are not records (``~ok``) in ``report``: blanks, comments and headers apart, the
    others skipped by reason (``strict``: the first raises)."""
    good_idx = np.flatnonzero(ok)
    n_lines = len(offsets) - 1
    first_rec = int(good_idx[0]) + 1 if good_idx.size else n_lines + 1
    last_rec = int(good_idx[-1]) + 1 if good_idx.size else 0
    for i in np.flatnonzero(~ok):
        line_no = int(i) + 1
        raw = data[offsets[i]:offsets[i + 1]]
        reason = _classify(raw, line_no, first_rec, last_rec)
        if reason == "blank":
            report.blank_lines += 1
        elif reason == "comment":
            report.comment_lines += 1
        elif reason == "header":
            report.header_lines += 1
        else:
            if strict:
                raise ParseError(f"line is not a record ({reason})", path=source, line=line_no,
                                 reason=reason)
            report.skip(reason, line_no)


def _valid_records(table: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(keep, bad_reason)`` of the record lines' fields ``table`` (n, 6): a record is dropped for a value that is
    not finite (or beyond float32), a limb out of range, or its time out of order."""
    limb = table[:, 0]
    keep = np.ones(table.shape[0], dtype=bool)
    bad_reason = np.full(table.shape[0], "", dtype=object)
    finite = (np.abs(table) <= MAX_ABS_VALUE).all(axis=1)  # NaN, infinity, or beyond float32
    bad_reason[~finite] = "non_finite"
    keep &= finite
    in_range = (limb >= 0) & (limb <= 3)
    bad_reason[keep & ~in_range] = "limb_out_of_range"
    keep &= in_range
    _drop_out_of_order(keep, bad_reason, limb, table[:, 1])
    return keep, bad_reason


def _drop_out_of_order(keep: np.ndarray, bad_reason: np.ndarray, limb: np.ndarray, time_ms: np.ndarray) -> None:
    """Time order, per limb, in place: the fewest records are dropped so that the limb's remaining times
    never decrease (a longest non-decreasing run, the earliest records among equals). A record
    below the limb's previous kept record is ``time_backwards``; one above its next kept record
    (a garbled time stamp far ahead) is ``time_outlier``, and does not cost the records after it."""
    for code in range(4):
        sel = np.flatnonzero(keep & (limb == code))
        if sel.size < 2:
            continue
        t = time_ms[sel]
        if not (t[1:] < t[:-1]).any():
            continue
        in_order = _longest_in_order(t)
        kept_t = np.where(in_order, t, -np.inf)
        prev_kept = np.concatenate([[-np.inf], np.maximum.accumulate(kept_t)[:-1]])
        out = np.flatnonzero(~in_order)
        back = t[out] < prev_kept[out]
        bad_reason[sel[out[back]]] = "time_backwards"
        bad_reason[sel[out[~back]]] = "time_outlier"
        keep[sel[out]] = False


def _report_dropped(keep: np.ndarray, bad_reason: np.ndarray, line_nos: np.ndarray, report: ParseReport,
                    source: str | None, strict: bool) -> None:
    """Count the dropped records by reason (the first five lines of each named; ``strict``: the first raises)."""
    dropped = np.flatnonzero(~keep)
    if not dropped.size:
        return
    if strict:
        i = int(dropped[0])
        raise ParseError(f"line is not a valid record ({bad_reason[i]})", path=source,
                         line=int(line_nos[i]), reason=str(bad_reason[i]))
    for reason in ("non_finite", "limb_out_of_range", "time_backwards", "time_outlier"):
        sel = dropped[bad_reason[dropped] == reason]
        for j in sel[:5]:
            report.skip(reason, int(line_nos[j]))
        if sel.size > 5:
            report.skipped_by_reason[reason] += int(sel.size) - min(5, int(sel.size))


def _limb_records(keep: np.ndarray, limb: np.ndarray, time_ms: np.ndarray, values: np.ndarray,
                  line_nos: np.ndarray) -> dict[Limb, LimbRecords]:
    records: dict[Limb, LimbRecords] = {}
    for limb_enum in ARRAY_ORDER:
        sel = keep & (limb == limb_enum.code)
        if sel.any():
            records[limb_enum] = LimbRecords(
                time_ms=np.ascontiguousarray(time_ms[sel]),
                values=np.ascontiguousarray(values[sel]),
                lines=line_nos[sel],
            )
    return records


def _convert(data: bytes, offsets: np.ndarray, ok: np.ndarray, lines: pa.Array) -> np.ndarray:
    """The fields of the valid lines as an (n, 6) float array."""
    if ok.all():
        clean = data
    else:
        buf = np.frombuffer(data, dtype=np.uint8)
        lengths = np.diff(offsets)
        clean = buf[np.repeat(ok, lengths)].tobytes()
    if not clean.endswith(b"\n"):
        clean += b"\n"
    if b" " in clean or b"\t" in clean:
        # Tabs, spaces, or spaces around commas: normalise each valid line to plain commas.
        good = lines.filter(pa.array(ok))
        good = pc.replace_substring_regex(good, r"^[ \t]+|[ \t]*\r?\n?$", "")
        good = pc.replace_substring_regex(good, _SEP, ",")
        clean = b"\n".join(good.to_pylist()) + b"\n"
    tbl = pacsv.read_csv(
        io.BytesIO(clean),
        read_options=pacsv.ReadOptions(column_names=list(FIELDS), use_threads=False,
                                       block_size=1 << 26),
        parse_options=pacsv.ParseOptions(delimiter=",", newlines_in_values=False),
        convert_options=pacsv.ConvertOptions(
            column_types={f: pa.float64() for f in FIELDS}, strings_can_be_null=False),
    )
    return np.column_stack([tbl.column(f).to_numpy() for f in FIELDS])


def read_log(path: str | Path, *, strict: bool = False) -> Trial:
    """Read one gait log.

    Every record of the capture is kept, per limb; every other line is counted in
    ``trial.report`` by reason. With ``strict=True`` the first bad line raises
    :class:`~limbwatch.errors.ParseError` naming the file, the line and the reason.
    A file with no records raises in either mode.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except IsADirectoryError:
        raise ParseError("is a folder, not a log file", path=p, reason="io") from None
    except OSError as exc:
        raise ParseError(f"cannot read: {exc.strerror or exc}", path=p, reason="io") from None
    return parse_log_bytes(data, source=str(p), strict=strict)


def parse_log_bytes(data: bytes, *, source: str | None = None, strict: bool = False) -> Trial:
    """Like :func:`read_log`, on the bytes of a capture.

    A JointState CSV (a 12-joint robot's log, :mod:`limbwatch.jointcsv`) is recognised by
    its header and read by that module's one joint-CSV reader, strictly (the first bad row raises).
    """
    from limbwatch.jointcsv import is_joint_csv, parse_joint_csv

    if is_joint_csv(data):
        return parse_joint_csv(bytes(data), source=source)
    return _parse_bytes(bytes(data), source, strict)


def _fmt(x: float, precision: int | None) -> str:
    if precision is None:
        return repr(float(x))
    s = f"{x:.{precision}f}"
    if s.startswith("-") and float(s) == 0.0:
        s = s[1:]
    return s


def _fmt_time(t: float, precision: int | None) -> str:
    if float(t).is_integer() and abs(t) < 2**53:
        return str(int(t))
    return _fmt(t, None if precision is None else max(precision, 3))


def format_log_lines(trial: Trial, *, precision: int | None = 4, header: bool = True) -> list[str]:
    """The lines of ``trial`` in the spec's format (without newlines).

    Records are in time order; within a tick, limbs in code order. ``precision``
    is the number of decimals of the signals (``None``: exact round-trip repr).
    """
    if len(trial.channels) != N_FIELDS - 2:
        raise ValueError(f"the v1 log format has 4 signals per limb, this trial has {len(trial.channels)}")
    out = [",".join(FIELDS)] if header else []
    rows = []
    for limb in trial.limbs:
        rec = trial.records[limb]
        for k in range(len(rec)):
            rows.append((float(rec.time_ms[k]), limb.code, k))
    rows.sort()
    for t, code, k in rows:
        rec = trial.records[Limb.from_code(code)]
        vals = ",".join(_fmt(v, precision) for v in rec.values[k])
        if not all(math.isfinite(v) for v in rec.values[k]):
            raise ValueError(f"non-finite value for limb {Limb.from_code(code)} at {t} ms")
        out.append(f"{code},{_fmt_time(t, precision)},{vals}")
    return out


def write_log(trial: Trial, path: str | Path, *, precision: int | None = 4, header: bool = True) -> None:
    """Write ``trial`` to ``path`` in the spec's format, atomically (see :func:`format_log_lines`)."""
    lines = format_log_lines(trial, precision=precision, header=header)
    atomic_write_text(path, "\n".join(lines) + "\n")
