"""JointState CSV: a 12-joint quadruped's joint log as one CSV, read into a :class:`~limbwatch.trial.Trial`.

The format (what ``limbwatch simulate --robot a1`` writes; a ROS 2 ``sensor_msgs/JointState``
topic exported one message per row looks the same):

* UTF-8 text, comma-separated, ``\\n`` line ends; lines starting with ``#`` are comments.
* The first non-comment line is the header: ``time_ms`` (the robot's clock, ms; the
  message stamp), then one column per joint and signal named
  ``<LEG>_<joint>_<signal>``: ``LEG`` in ``FR, FL, RR, RL`` (Unitree's names; limbwatch's
  limbs ``RF, LF, RB, LB``), ``joint`` any name without ``_`` (``hip``, ``thigh``, ``calf``),
  ``signal`` one of ``q_rad`` (position), ``dq_radps`` (velocity), ``tau_Nm`` (effort),
  ``current_A`` (motor current). Every leg must have the same joints and signals.
* One row per tick (one message): all joints at once; a lost message is a missing row.
  Time must not go backwards.

The Trial has, per limb, the channels ``<joint>_<signal>`` in header order (for the A1:
``hip_q_rad, hip_dq_radps, hip_tau_Nm, hip_current_A, thigh_..., calf_...``: 12 per limb).
A bad file raises :class:`~limbwatch.errors.ParseError` naming file, line and problem.
"""

from __future__ import annotations

import io
import warnings
from collections.abc import Sequence

import numpy as np

from limbwatch.errors import ParseError
from limbwatch.limbs import Limb
from limbwatch.trial import Channel, LimbRecords, MotionSpec, ParseReport, Trial

TIME_COLUMN = "time_ms"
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


def _split_column(name: str, path: str | None, line: int) -> tuple[str, str, str]:
    leg, _, rest = name.partition("_")
    joint, _, signal = rest.partition("_")
    if leg not in LEG_LIMB or not joint or signal not in SIGNALS:
        raise ParseError(f"header column {name!r} is not <LEG>_<joint>_<signal> with LEG in "
                         f"{', '.join(LEG_ORDER)} and signal in {', '.join(SIGNALS)}", path=path, line=line,
                         reason="header")
    return leg, joint, signal


def parse_joint_csv(data: bytes, *, source: str | None = None) -> Trial:
    """The Trial of a JointState CSV (see the module docstring)."""
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ParseError(f"not UTF-8 text (byte {exc.start})", path=source, reason="encoding") from None
    fast = _parse_fast(text, source)
    if fast is not None:
        return fast
    return _parse_checked(text, source)


def _parse_fast(text: str, source: str | None) -> Trial | None:
    """numpy's C reader for a well-formed file; ``None`` sends it to the line-by-line reader (for the error)."""
    head = []
    pos = 0
    while True:  # comments and blank lines before the header
        end = text.find("\n", pos)
        line = text[pos:] if end < 0 else text[pos:end]
        if line.strip() and not line.strip().startswith("#"):
            break
        if end < 0:
            return None
        head.append(line)
        pos = end + 1
    header_line = len(head) + 1
    columns = [c.strip() for c in line.split(",")]
    body = "" if end < 0 else text[end + 1:]
    if columns[0] != TIME_COLUMN or "#" in body:
        return None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            arr = np.loadtxt(io.StringIO(body), delimiter=",", dtype=np.float64, ndmin=2)
    except (ValueError, UserWarning):
        return None
    if arr.shape[0] == 0 or arr.shape[1] != len(columns) or not np.isfinite(arr).all():
        return None
    if np.any(np.diff(arr[:, 0]) < 0):
        return None
    n_blank_inside = body.count("\n\n")
    if n_blank_inside:
        return None  # line numbers would shift: the checked reader counts them
    report = ParseReport(source=source, header_lines=1,
                         comment_lines=sum(1 for h in head if h.strip().startswith("#")),
                         blank_lines=sum(1 for h in head if not h.strip()))
    report.lines_read = header_line + arr.shape[0]
    lines_arr = header_line + 1 + np.arange(arr.shape[0], dtype=np.int64)
    return _to_trial(arr, columns, header_line, lines_arr, report, source)


def _parse_checked(text: str, source: str | None) -> Trial:
    lines = text.split("\n")
    report = ParseReport(source=source)
    header_line = None
    rows: list[list[float]] = []
    line_nos: list[int] = []
    columns: list[str] = []
    for n, raw in enumerate(lines, start=1):
        line = raw.strip()
        if not line:
            report.blank_lines += 1 if n < len(lines) else 0
            continue
        if line.startswith("#"):
            report.comment_lines += 1
            continue
        if header_line is None:
            header_line = n
            columns = [c.strip() for c in line.split(",")]
            if columns[0] != TIME_COLUMN:
                raise ParseError(f"the first column must be {TIME_COLUMN!r}, got {columns[0]!r}", path=source,
                                 line=n, reason="header")
            report.header_lines += 1
            continue
        fields = line.split(",")
        if len(fields) != len(columns):
            raise ParseError(f"{len(fields)} fields, the header has {len(columns)}", path=source, line=n,
                             reason="field_count")
        try:
            vals = [float(f) for f in fields]
        except ValueError:
            bad = next(f for f in fields if not _is_float(f))
            raise ParseError(f"{bad.strip()!r} is not a number", path=source, line=n,
                             reason="malformed_number") from None
        if not np.all(np.isfinite(vals)):
            raise ParseError("a value is not finite", path=source, line=n, reason="non_finite")
        if rows and vals[0] < rows[-1][0]:
            raise ParseError(f"time goes backwards ({vals[0]} ms after {rows[-1][0]} ms)", path=source, line=n,
                             reason="time_backwards")
        rows.append(vals)
        line_nos.append(n)
    report.lines_read = len(lines) - (1 if lines and lines[-1] == "" else 0)
    if header_line is None:
        raise ParseError("no header line (time_ms,FR_hip_q_rad,...)", path=source, reason="header")
    if not rows:
        raise ParseError("no records", path=source, reason="empty")
    arr = np.asarray(rows, dtype=np.float64)
    return _to_trial(arr, columns, header_line, np.asarray(line_nos, dtype=np.int64), report, source)


def _to_trial(arr: np.ndarray, columns: list[str], header_line: int, lines_arr: np.ndarray, report: ParseReport,
              source: str | None) -> Trial:
    # Columns -> (leg, joint, signal); every leg the same joints and signals.
    parts = [_split_column(c, source, header_line) for c in columns[1:]]
    per_leg: dict[str, list[str]] = {}
    for leg, joint, signal in parts:
        per_leg.setdefault(leg, []).append(f"{joint}_{signal}")
    names = next(iter(per_leg.values()))
    for leg, chans in per_leg.items():
        if chans != names:
            raise ParseError(f"leg {leg} has the channels {chans}, the first leg {names}", path=source,
                             line=header_line, reason="header")
    channels = tuple(Channel(nm, SIGNALS[nm.split("_", 1)[1]][0], SIGNALS[nm.split("_", 1)[1]][1]) for nm in names)
    records = {}
    for leg in per_leg:
        idx = [1 + i for i, (lg, _, _) in enumerate(parts) if lg == leg]
        records[LEG_LIMB[leg]] = LimbRecords(arr[:, 0].copy(), arr[:, idx].copy(), lines_arr.copy())
    report.records_kept = arr.shape[0] * len(records)
    return Trial(records=records, channels=channels, source=source, report=report, motion=joint_motion(names))


def joint_motion(names: Sequence[str]) -> MotionSpec:
    """What tells that a joint-logged robot is in motion: the knee's (``calf``) joint velocity, else the
    last joint's, above 0.5 rad/s RMS. A standing robot's joints are still up to sensor noise (a few
    0.01 rad/s); a trotting or walking one's knee swings at several rad/s."""
    dq = [n for n in names if n.endswith("_dq_radps")]
    if not dq:
        raise ParseError(f"no joint velocity channel (*_dq_radps) among {list(names)}", reason="header")
    return MotionSpec("calf_dq_radps" if "calf_dq_radps" in dq else dq[-1], 0.5)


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
