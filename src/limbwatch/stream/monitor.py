"""The online monitor: lines or ticks in, events out, one tick at a time.

:class:`Monitor` drives a :class:`~limbwatch.verdict.StreamScorer` (the diagnosis)
and reports two kinds of :class:`Event`:

* a **verdict** event when the verdict changes (the first verdict too): ``time_ms``,
  ``verdict``, ``confidence``, ``recovery_gait``;
* a **sensor_fault** event when the *stream* is in trouble, which is not a fault of
  the robot: ``silent_limb`` / ``limb_resumed`` (a limb is missing from
  the ticks of ``silent_limb_ms`` of controller time / sends again), ``garbled_input`` (a line that
  is not a record; ``rate`` over the last lines; text before the first record
  of a connection is a boot banner, not a fault), ``time_backwards``, ``duplicate``,
  ``late``, ``time_outlier``, ``new_epoch`` (controller reset), ``gap``,
  ``disconnected`` / ``reconnected`` (the port or file), ``stalled`` (no line for
  ``stall_timeout_s`` of wall time). Repeats of one kind for one limb are merged: at
  most one event per ``report_interval_ms`` of controller time, with ``count``.

A silent limb is missing data, never evidence: its ``values`` reach the scorer as
NaN with ``present`` False (nothing is filled in), and a verdict that names a limb
missing from the current tick or from more than ``1 - guard_min_presence`` of the
last ``guard_window_ticks`` ticks is replaced by ``unknown`` (the data is too poor to
judge), with the reason in ``detail``. (A verdict already made on the limb's own
records stands if the limb falls silent later; the silence is reported.)
"""

from __future__ import annotations

import math
import re
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np

from limbwatch.limbs import FaultKind, Limb
from limbwatch.logs import _UTF8_BOM, Record, parse_line
from limbwatch.stream.assembler import AssemblerConfig, Anomaly, TickAssembler
from limbwatch.stream.clock import Clock, MonotonicClock
from limbwatch.stream.sources import IDLE, EdgeLine, Link
from limbwatch.verdict import Assessment, Gait, StreamScorer, Tick, Verdict, fault_label, recovery_gait

#: Lines that are legitimately not records: never a fault.
_NOT_RECORDS = frozenset({"blank", "comment", "header"})
_LIMB_PREFIX = re.compile(rb"^[ \t]*([0-3])[ \t]*[,\t ]")


@dataclass(frozen=True)
class MonitorConfig:
    assembler: AssemblerConfig = AssemblerConfig()
    silent_limb_ms: float = 250.0
    guard_window_ticks: int = 30
    guard_min_presence: float = 0.8
    report_interval_ms: float = 1000.0
    garbled_window_lines: int = 240
    stall_timeout_s: float = 1.0

    def __post_init__(self) -> None:
        if self.guard_window_ticks < 1 or self.garbled_window_lines < 1:
            raise ValueError("guard_window_ticks and garbled_window_lines must be >= 1")


@dataclass(frozen=True)
class Event:
    """A verdict change, a sensor fault of the stream, or (``status``) the link coming up."""

    time_ms: float | None  # controller time (None before any record)
    wall_s: float  # the monitor's clock when the event was made
    epoch: int = 0  # controller epochs: +1 at each controller reset
    verdict: Verdict | None = None
    confidence: float | None = None
    sensor_fault: str | None = None
    limb: Limb | None = None
    detail: str = ""
    count: int = 1
    rate: float | None = None  # garbled_input: share of the recent lines that were not records
    status: str | None = None  # "connected": informational, not written to the JSONL log
    #: The kind of the named limb's fault (several when the logs cannot tell them apart); None: ``lost``
    fault: tuple[FaultKind, ...] | None = None

    @property
    def kind(self) -> str:
        return "verdict" if self.verdict is not None else "sensor_fault" if self.sensor_fault else "status"

    @property
    def recovery_gait(self) -> Gait | None:
        return recovery_gait(self.verdict, self.fault) if self.verdict is not None else None

    @property
    def fault_text(self) -> str | None:
        """``"lost"``, ``"lost|lower"``; None unless the verdict names a limb."""
        return fault_label(self.verdict, self.fault) if self.verdict is not None else None

    def to_json(self) -> dict:
        d: dict = {"event": self.kind, "time_ms": self.time_ms, "epoch": self.epoch}
        if self.verdict is not None:
            conf = self.confidence
            d.update(verdict=str(self.verdict),
                     confidence=None if conf is None or not math.isfinite(conf) else round(float(conf), 6),
                     fault=self.fault_text, recovery_gait=str(self.recovery_gait))
        if self.sensor_fault is not None:
            d.update(sensor_fault=self.sensor_fault, limb=self.limb.name if self.limb else None, count=self.count)
            if self.rate is not None:
                d["rate"] = round(self.rate, 4)
        if self.status is not None:
            d["status"] = self.status
        if self.detail:
            d["detail"] = self.detail
        return d

    def describe(self) -> str:
        """One line for a person."""
        t = "      --   " if self.time_ms is None else f"{self.time_ms / 1000:10.3f} s"
        if self.verdict is not None:
            c = "" if self.confidence is None or not math.isfinite(self.confidence) else f" ({self.confidence:.2f})"
            why = f"  [{self.detail}]" if self.detail else ""
            kind = f" {self.fault_text}" if self.fault_text else ""
            return f"{t}  verdict {self.verdict}{kind}{c} -> gait {self.recovery_gait}{why}"
        if self.sensor_fault is not None:
            who = f" {self.limb.name}" if self.limb else ""
            n = f" x{self.count}" if self.count > 1 else ""
            return f"{t}  sensor fault: {self.sensor_fault}{who}{n}" + (f": {self.detail}" if self.detail else "")
        return f"{t}  {self.status}" + (f": {self.detail}" if self.detail else "")


@dataclass
class _Limiter:
    last_ms: float
    suppressed: int = 0


@dataclass
class MonitorStats:
    lines: int = 0
    records: int = 0
    ticks: int = 0
    skipped: dict[str, int] = field(default_factory=dict)
    events: int = 0


class Monitor:
    """Scores a stream tick by tick and reports verdict changes and stream faults.

    ``update_one(tick)`` is the per-tick step (for a caller that has ticks, such as the
    simulator's closed loop); ``feed(item)`` takes a source's items (lines, link
    changes, idle) and ``run(source)`` iterates a whole source, yielding every event.
    """

    def __init__(self, scorer: StreamScorer, *, clock: Clock | None = None,
                 config: MonitorConfig = MonitorConfig()):
        self.scorer = scorer
        self.clock = clock if clock is not None else MonotonicClock()
        self.config = config
        self.assembler = TickAssembler(config.assembler)
        self._limbs = config.assembler.limbs
        warm_up = getattr(scorer, "warm_up", None)  # compiled scorers: compile now, not at the first moving tick
        if callable(warm_up):
            warm_up()
        self.gait_: Gait | None = None
        #: Called at the end of every scored tick as ``on_tick(tick, assessment, events)`` (the scorer's
        #: assessment, the tick's events; ``verdict_`` is already this tick's): the live publisher's hook
        #: (:mod:`limbwatch.stream.live`). None: nothing is called.
        self.on_tick = None
        #: Called with no argument just before the scorer's state changes (its ``update_one``, ``reset``,
        #: ``set_gait``): the live publisher reads a tick's evidence late, off the tick's path, and sets this
        #: only while it has one to read. None: nothing is called.
        self.before_scorer = None
        self.reset()

    def set_gait(self, gait: Gait | None) -> None:
        """The gait the robot's controller runs from now on (None: not told). The controller knows it; a
        scorer that judges by gait (:meth:`limbwatch.diagnose.Diagnoser.set_gait`: the loss signature, and
        a tripod's own levels after a switch) is told. Kept across :meth:`reset`."""
        self.gait_ = gait
        if self.before_scorer is not None:
            self.before_scorer()
        set_gait = getattr(self.scorer, "set_gait", None)
        if callable(set_gait):
            set_gait(gait)

    def reset(self) -> None:
        """Forget the stream and the diagnosis (the scorer is reset too; the gait it was told stays)."""
        if getattr(self, "before_scorer", None) is not None:
            self.before_scorer()
        self.scorer.reset()
        if self.gait_ is not None:
            self.set_gait(self.gait_)
        self.assembler.reset()
        self.verdict_: Verdict | None = None
        self.fault_: tuple[FaultKind, ...] | None = None
        self.assessment_: Assessment | None = None
        self.last_events: list[Event] = []
        self.stats = MonitorStats()
        L = len(self._limbs)
        # per limb, plain Python lists (a tick's few values cost less so than as small arrays)
        self._absent_since_ms: list[float | None] = [None] * L  # the first tick of the current run of absences
        self._silent = [False] * L
        self._quiet = [False] * L  # silent_now of a tick with every limb present and none absent before (shared)
        self._none_absent = True  # no limb in a run of absences
        self._presence: deque[tuple[bool, ...]] = deque(maxlen=self.config.guard_window_ticks)
        self._present_sum = [0] * L
        self._period_ms = self.config.assembler.period_ms
        self._garbled: deque[bool] = deque(maxlen=self.config.garbled_window_lines)
        self._garbled_n = 0
        self._limiters: dict[tuple[str, Limb | None], _Limiter] = {}
        self._at_edge = True
        self._records_since_link = False
        self._last_line_wall: float | None = None
        self._stalled = False
        self._epoch_of_silence = 0

    # ------------------------------------------------------------------ ticks
    def update_one(self, tick: Tick) -> Event | None:
        """Score one tick. Returns the verdict event if the verdict changed, else a sensor
        event of this tick if any, else None; ``last_events`` holds all of this tick's events."""
        events = self._tick_events(tick)
        self.last_events = events
        for e in events:
            if e.verdict is not None:
                return e
        return events[0] if events else None

    def _tick_events(self, tick: Tick) -> list[Event]:
        cfg = self.config
        self.stats.ticks += 1
        tp = tick.present
        present = tuple(tp.tolist()) if isinstance(tp, np.ndarray) and tp.dtype == np.bool_ else \
            tuple(bool(p) for p in tp)
        t = float(tick.time_ms)
        events: list[Event] = []
        epoch = self.assembler.epoch_
        absent = self._absent_since_ms
        if epoch != self._epoch_of_silence:  # a controller reset: silence is measured afresh
            self._epoch_of_silence = epoch
            absent[:] = [None] * len(absent)
            self._none_absent = True
        # silence: a run of ticks without the limb spanning silent_limb_ms (a gap of the whole
        # stream, the assembler's empty ticks where no limb sent, is no silence of one limb)
        if self._none_absent and all(present):  # the common tick: nothing to update
            silent_now = self._quiet
        elif not any(present):
            silent_now = self._silent
        else:
            period = self._period_ms
            silent_now = []
            for j, p in enumerate(present):
                if p:
                    absent[j] = None
                elif absent[j] is None:
                    absent[j] = t
                a = absent[j]
                silent_now.append(a is not None and (t - a) + period >= cfg.silent_limb_ms)
            self._none_absent = all(a is None for a in absent)
        wall = self.clock.now()
        was = self._silent
        if silent_now != was:
            for j, (now, before) in enumerate(zip(silent_now, was)):
                if now and not before:
                    events.append(Event(t, wall, epoch, sensor_fault="silent_limb", limb=self._limbs[j],
                                        detail=f"no record for {cfg.silent_limb_ms:g} ms"))
            for j, (now, before) in enumerate(zip(silent_now, was)):
                if before and not now:
                    events.append(Event(t, wall, epoch, sensor_fault="limb_resumed", limb=self._limbs[j],
                                        detail="records again"))
        self._silent = silent_now
        # presence over the guard window
        psum = self._present_sum
        window = self._presence
        leaving = window[0] if len(window) == window.maxlen else None
        window.append(present)
        if leaving != present:  # (the common tick: the same presence leaves and enters)
            if leaving is not None:
                for j, p in enumerate(leaving):
                    psum[j] -= p
            for j, p in enumerate(present):
                psum[j] += p

        if self.before_scorer is not None:
            self.before_scorer()
        a = self.scorer.update_one(tick)
        verdict, detail = a.verdict, ""
        if verdict is not self.verdict_:
            lb = verdict.limb
            if lb is not None and lb in self._limbs:
                # A new claim of a lost limb needs that limb's own records: present now and in
                # at least guard_min_presence of the last guard_window_ticks ticks.
                j = self._limbs.index(lb)
                share = psum[j] / len(self._presence)
                if share < cfg.guard_min_presence or not present[j]:
                    verdict = Verdict.UNKNOWN
                    detail = (f"the scorer named {lb.name}, but {lb.name} sent records in only "
                              f"{share:.0%} of the last {len(self._presence)} ticks: not evidence of a loss")
        self.assessment_ = a
        fault = a.fault if verdict.limb is not None else None
        if verdict is not self.verdict_ or fault != self.fault_:
            # a verdict change, or the same limb with a new judgement of what is wrong with it (the kind is
            # judged from the ticks after the naming, so the recovery gait can change with it)
            self.verdict_, self.fault_ = verdict, fault
            events.append(Event(t, wall, epoch, verdict=verdict, confidence=float(a.confidence), detail=detail,
                                fault=fault))
        self.stats.events += len(events)
        if self.on_tick is not None:
            self.on_tick(tick, a, events)
        return events

    # ------------------------------------------------------------------ lines
    def feed(self, item: bytes | str | Link | object) -> list[Event]:
        """One item of a source: a line, a :class:`Link` change, or ``IDLE``."""
        if isinstance(item, (bytes, str)):
            return self.feed_line(item)
        if isinstance(item, Link):
            return self._link(item)
        if item is IDLE:
            return self._idle()
        raise TypeError(f"not a source item: {item!r}")

    def feed_line(self, raw: bytes | str) -> list[Event]:
        b = raw.encode("latin-1", "replace") if isinstance(raw, str) else raw
        self.stats.lines += 1
        self._last_line_wall = self.clock.now()
        self._stalled = False
        first = self._at_edge
        at_edge, self._at_edge = self._at_edge or isinstance(b, EdgeLine), False
        if first and b.startswith(_UTF8_BOM):  # a byte-order mark at the start of the input
            b = b[len(_UTF8_BOM):]
        rec = parse_line(b, at_edge=at_edge)
        if isinstance(rec, Record):
            self.stats.records += 1
            self._records_since_link = True
            self._count_line(False)
            out = self.assembler.add(rec)
            events = [self._anomaly_event(a) for a in out.anomalies]
            events = [e for e in events if e is not None]
            for tk in out.ticks:
                events.extend(self._tick_events(tk))
            return events
        reason = rec
        self.stats.skipped[reason] = self.stats.skipped.get(reason, 0) + 1
        if reason in _NOT_RECORDS:
            return []
        if reason == "truncated" and at_edge:  # the first line after connecting, or the last: cut
            return []
        if reason == "text" and not self._records_since_link:  # a boot banner before the records
            return []
        self._count_line(True)
        m = _LIMB_PREFIX.match(b)
        limb = Limb.from_code(int(m.group(1))) if m else None
        rate = self._garbled_n / len(self._garbled)
        text = b[:60].decode("latin-1")
        ev = self._limited("garbled_input", limb, self.assembler.stream_time_ms_,
                           f"{reason}: {text!r}", rate=rate)
        return [ev] if ev is not None else []

    def _count_line(self, garbled: bool) -> None:
        if len(self._garbled) == self._garbled.maxlen:
            self._garbled_n -= self._garbled[0]
        self._garbled.append(garbled)
        self._garbled_n += garbled

    def _anomaly_event(self, a: Anomaly) -> Event | None:
        if a.kind in ("new_epoch", "gap"):
            if a.kind == "new_epoch":
                self._limiters.clear()
            kind = "time_backwards" if a.kind == "new_epoch" else "gap"
            return self._event(a.time_ms, sensor_fault=kind, limb=None, detail=a.detail)
        return self._limited(a.kind, a.limb, a.time_ms, a.detail)

    def _limited(self, kind: str, limb: Limb | None, t_ms: float | None, detail: str,
                 rate: float | None = None) -> Event | None:
        key = (kind, limb)
        t = 0.0 if t_ms is None else float(t_ms)
        lim = self._limiters.get(key)
        if lim is not None and abs(t - lim.last_ms) < self.config.report_interval_ms:
            lim.suppressed += 1
            return None
        count = 1 + (lim.suppressed if lim is not None else 0)
        self._limiters[key] = _Limiter(t)
        return self._event(t_ms, sensor_fault=kind, limb=limb, detail=detail, count=count, rate=rate)

    def _event(self, t_ms: float | None, **kw) -> Event:
        self.stats.events += 1
        return Event(t_ms, self.clock.now(), self.assembler.epoch_, **kw)

    def _flush_ticks(self) -> list[Event]:
        events: list[Event] = []
        for tk in self.assembler.flush().ticks:
            events.extend(self._tick_events(tk))
        return events

    def _link(self, link: Link) -> list[Event]:
        t = self.assembler.stream_time_ms_
        self._at_edge = True
        self._records_since_link = False
        if link.state in ("connected", "waiting"):
            return [self._event(t, status=link.state, detail=link.detail)]
        events = self._flush_ticks() if link.state == "disconnected" else []
        events.append(self._event(t, sensor_fault=link.state, limb=None, detail=link.detail))
        return events

    def _idle(self) -> list[Event]:
        if self._stalled or self._last_line_wall is None:
            return []
        quiet = self.clock.now() - self._last_line_wall
        if quiet < self.config.stall_timeout_s:
            return []
        self._stalled = True
        events = self._flush_ticks()
        events.append(self._event(self.assembler.stream_time_ms_, sensor_fault="stalled", limb=None,
                                  detail=f"no line for {quiet:.1f} s"))
        return events

    def finish(self) -> list[Event]:
        """The end of the stream: score the ticks still waiting for records."""
        return self._flush_ticks()

    def run(self, source: Iterable) -> Iterator[Event]:
        """Every event of a whole source, in order (then of :meth:`finish`)."""
        for item in source:
            yield from self.feed(item)
        yield from self.finish()
