"""Health for the robot's tools: ``diagnostic_msgs/msg/DiagnosticArray`` on ``/diagnostics`` in an MCAP file.

One message per snapshot, stamped with the log's (controller) time: one
``DiagnosticStatus`` for the robot and one per limb, each with the values
``score``, ``threshold``, ``confidence``, ``verdict``, ``fault`` (the named limb's fault kind,
``lost|lower`` when the logs cannot tell them apart, empty when no limb is named) and
``recovery_gait`` (which follows the kind: a weak motor's spare gait, else the tripod), all
strings, as DiagnosticStatus holds them. Levels:

* robot: ``OK`` intact, ``ERROR`` a limb is lost or faulty (the message says which kind), ``WARN`` unknown (several limbs
  look lost), ``STALE`` when the data is too poor to judge (sensor trouble);
* limb: ``ERROR`` the lost limb, ``STALE`` the limb's sensors are silent (too few
  records in the recent window), ``WARN`` its mean score is over its threshold,
  ``OK`` otherwise. The robot's ``score`` is the detection statistic over its alarm
  level (alarm above ``threshold`` = 1); a limb's is its detector's mean score over
  the evidence so far, beside the detector's threshold.

Written with ``mcap_ros2`` (schema encoding ``ros2msg``, message encoding ``cdr``), so
Foxglove opens it; the file is built beside ``OUT`` and renamed onto it when closed
(:class:`DiagnosticsMcap`), so a reader never sees a half-written file at ``OUT``.

Layer: diagnose (it writes the Diagnoser's verdicts and reads its trace codes); the
``diagnose`` command and :mod:`limbwatch.stream.joints` (``monitor --diagnostics-mcap``) use
it, and it imports nothing above ``diagnose`` (``tests/test_layering.py``).
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from limbwatch.limbs import ARRAY_ORDER, FaultKind, Limb
from limbwatch.verdict import Verdict, fault_label, recovery_gait

SCHEMA_NAME = "diagnostic_msgs/msg/DiagnosticArray"
TOPIC = "/diagnostics"
OK, WARN, ERROR, STALE = 0, 1, 2, 3
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}
#: The ROS 2 message definition (as ``ros2 interface show`` concatenates it).
SCHEMA_TEXT = """std_msgs/Header header
diagnostic_msgs/DiagnosticStatus[] status
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: diagnostic_msgs/DiagnosticStatus
byte OK=0
byte WARN=1
byte ERROR=2
byte STALE=3
byte level
string name
string message
string hardware_id
diagnostic_msgs/KeyValue[] values
================================================================================
MSG: diagnostic_msgs/KeyValue
string key
string value
"""


@dataclass(frozen=True)
class Snapshot:
    """What the statuses of one message say."""

    time_ms: float
    verdict: Verdict
    confidence: float
    statistic: float = float("nan")  # detection statistic / alarm level
    scores: Mapping[Limb, float] = field(default_factory=dict)  # mean score so far per limb
    thresholds: Mapping[Limb, float] = field(default_factory=dict)
    stale: frozenset[Limb] = frozenset()  # limbs whose sensors are silent
    data_poor: bool = False  # the verdict is unknown because the data is too poor
    #: The named limb's fault kind(s) (None: the scorer judges no kind, i.e. ``lost``).
    fault: tuple[FaultKind, ...] | None = None


def _fmt(x: float) -> str:
    return "nan" if x is None or not math.isfinite(float(x)) else f"{float(x):.6g}"


def statuses(snap: Snapshot, *, hardware_id: str = "", limb_names: Mapping[Limb, str] | None = None) -> list[dict]:
    """The DiagnosticStatus dicts of one snapshot: the robot's, then one per limb (array order)."""
    v = snap.verdict
    gait = str(recovery_gait(v, snap.fault))
    kind = fault_label(v, snap.fault) or ""
    if v is Verdict.N:
        level, text = OK, "intact"
    elif v is Verdict.UNKNOWN:
        level, text = (STALE, "data too poor to judge (sensor trouble)") if snap.data_poor or snap.stale \
            else (WARN, "unknown: several limbs look lost")
    else:
        level, text = ERROR, f"{v.value} {kind}"
    common = [("confidence", _fmt(snap.confidence)), ("verdict", v.value), ("fault", kind), ("recovery_gait", gait)]
    out = [{"level": level, "name": "limbwatch: robot", "message": f"{text}; gait {gait}",
            "hardware_id": hardware_id,
            "values": [{"key": k, "value": val} for k, val in
                       [("score", _fmt(snap.statistic)), ("threshold", "1"), *common]]}]
    for lb in ARRAY_ORDER:
        if lb not in snap.thresholds and lb not in snap.scores:
            continue
        s, thr = snap.scores.get(lb, float("nan")), snap.thresholds.get(lb, float("nan"))
        if v.limb is lb:
            lv, msg = ERROR, kind
        elif lb in snap.stale:
            lv, msg = STALE, "no records: sensor trouble"
        elif math.isfinite(s) and math.isfinite(thr) and s > thr:
            lv, msg = WARN, "mean score over the threshold"
        else:
            lv, msg = OK, "ok"
        name = (limb_names or {}).get(lb, lb.name)
        out.append({"level": lv, "name": f"limbwatch: {name} leg ({lb.long_name})", "message": msg,
                    "hardware_id": hardware_id,
                    "values": [{"key": k, "value": val} for k, val in
                               [("score", _fmt(s)), ("threshold", _fmt(thr)), *common]]})
    return out


class DiagnosticsMcap:
    """An MCAP file of DiagnosticArray messages on ``/diagnostics``, written atomically on :meth:`close`."""

    def __init__(self, path: str | Path, *, hardware_id: str = "", limb_names: Mapping[Limb, str] | None = None):
        from mcap_ros2.writer import Writer

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=self.path.parent)
        self._tmp = Path(tmp)
        self._fh = os.fdopen(fd, "wb")
        self._writer = Writer(self._fh)
        self._schema = self._writer.register_msgdef(SCHEMA_NAME, SCHEMA_TEXT)
        self.hardware_id = hardware_id
        self.limb_names = dict(limb_names or {})
        self.count = 0
        self._closed = False

    def write(self, snap: Snapshot, *, hardware_id: str | None = None,
              limb_names: Mapping[Limb, str] | None = None) -> None:
        ns = max(0, int(round(snap.time_ms * 1e6)))
        msg = {"header": {"stamp": {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}, "frame_id": ""},
               "status": statuses(snap, hardware_id=self.hardware_id if hardware_id is None else hardware_id,
                                  limb_names=self.limb_names if limb_names is None else limb_names)}
        self._writer.write_message(TOPIC, self._schema, msg, log_time=ns, publish_time=ns, sequence=self.count)
        self.count += 1

    def close(self) -> Path:
        """Finish the file and move it onto ``path``."""
        if self._closed:
            return self.path
        self._closed = True
        try:
            self._writer.finish()
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()
            os.chmod(self._tmp, 0o644)
            os.replace(self._tmp, self.path)
        except BaseException:
            self.abort()
            raise
        return self.path

    def abort(self) -> None:
        self._closed = True
        try:
            self._fh.close()
        except Exception:
            pass
        self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> DiagnosticsMcap:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def trial_snapshots(diagnoser, features, assessment, *, every_ms: float = 1000.0) -> list[Snapshot]:
    """Snapshots of a diagnosed trial: every ``every_ms`` of log time, at each verdict change, and at the end.

    Per limb the mean score over the evidence so far (the Diagnoser's per-limb score at that tick),
    and a limb is stale where it had records at fewer than ``min_present_share`` of the last
    ``presence_window_s`` (the Diagnoser's own rule for data too poor to judge).
    """
    from limbwatch.diagnose.diagnoser import TRACE_VERDICTS

    tr = assessment.trace
    if tr is None or len(tr.verdict) == 0:
        return []
    scores, _gate = diagnoser.trial_scores(features)
    T = scores.shape[0]
    ok = np.isfinite(scores)
    csum = np.cumsum(np.where(ok, scores, 0.0), axis=0)
    cnt = np.cumsum(ok, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(cnt > 0, csum / np.maximum(cnt, 1), np.nan)
    g = features.grid
    pres = np.zeros((T, 4), dtype=bool)
    for j, lb in enumerate(g.limbs):
        pres[:, lb.code] = g.present[:, j]
    W = diagnoser.config.ticks(g.rate_hz).presence_window
    c = np.concatenate([np.zeros((1, 4)), np.cumsum(pres, axis=0)])
    t = np.arange(T)
    lo = np.maximum(t + 1 - W, 0)
    share = (c[t + 1] - c[lo]) / (t + 1 - lo)[:, None]
    active = np.asarray(diagnoser.active_, dtype=bool)
    thr = {lb: float(diagnoser._thr[lb.code]) for lb in ARRAY_ORDER if active[lb.code]}
    picks = []
    last_ms = -math.inf
    for k in range(T):
        change = k > 0 and tr.verdict[k] != tr.verdict[k - 1]
        if k == 0 or change or tr.time_ms[k] - last_ms >= every_ms or k == T - 1:
            picks.append(k)
            last_ms = float(tr.time_ms[k])
    out = []
    for k in picks:
        v = TRACE_VERDICTS[int(tr.verdict[k])]
        conf = float(tr.confidence[k])
        if k == T - 1:  # the trial's verdict (UNKNOWN when nothing could be scored)
            v, conf = assessment.verdict, float(assessment.confidence)
        # the kind is judged over the trial, for the limb the trial's verdict names
        fault = assessment.fault if v.limb is not None and v.limb is assessment.verdict.limb else None
        stale = frozenset(lb for lb in ARRAY_ORDER
                          if active[lb.code] and share[k, lb.code] < diagnoser.config.min_present_share)
        out.append(Snapshot(time_ms=float(tr.time_ms[k]), verdict=v, confidence=conf,
                            statistic=float(tr.statistic[k]),
                            scores={lb: float(mean[k, lb.code]) for lb in thr}, thresholds=thr,
                            stale=stale, data_poor=bool(v is Verdict.UNKNOWN and stale), fault=fault))
    return out


def write_trial_diagnostics(out: DiagnosticsMcap, diagnoser, features, assessment, *, hardware_id: str = "",
                            limb_names: Mapping[Limb, str] | None = None) -> int:
    """Append a diagnosed trial's snapshots to ``out``; the number of messages written."""
    snaps = trial_snapshots(diagnoser, features, assessment)
    for s in snaps:
        out.write(s, hardware_id=hardware_id, limb_names=limb_names)
    return len(snaps)


def read_diagnostics(path: str | Path) -> list[tuple[str, str, int, object]]:
    """``(topic, schema name, log_time ns, decoded message)`` of every message of an MCAP file (ROS 2 decoder)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out = []
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            out.append((channel.topic, schema.name if schema else "", message.log_time, decoded))
    return out


def limb_names_of(profile) -> dict[Limb, str]:
    """The robot's own limb names (``FR`` for the Unitree's right-front) from a profile, for status names."""
    return {m.limb: m.name for m in getattr(profile, "limbs", ())}


__all__: Sequence[str] = ["DiagnosticsMcap", "Snapshot", "SCHEMA_NAME", "TOPIC", "read_diagnostics", "statuses",
                          "trial_snapshots", "write_trial_diagnostics"]
