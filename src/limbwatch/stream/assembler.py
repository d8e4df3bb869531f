"""Records in, ticks out: one record per limb per tick becomes a :class:`~limbwatch.verdict.Tick`.

The rules, all in controller time (the records' ``time_ms``), never wall time:

* A record joins the pending tick whose time is within ``join_tolerance_ms`` of its
  own (jitter), if that limb's slot is free; otherwise it opens a new tick.
* Ticks leave in time order. A tick leaves when every *expected* limb has a record,
  or when the stream's newest time is more than ``max_wait_ms`` past it (the tick
  then leaves with the missing limbs absent: ``present`` False, values NaN). A limb
  missing from the ticks of the last ``silent_after_ms`` (counted in ticks, so a gap
  of the whole stream is not a silence) is no longer expected: waiting for it would
  only delay every tick. It is expected again as soon as it sends.
* A record older than its limb's newest record is ``time_backwards`` and dropped; one
  with the same time is a ``duplicate``; one for a tick already gone is ``late``.
* A jump of more than ``epoch_jump_ms`` (either way) from the stream's time is held
  until ``epoch_confirm_records`` records in a row agree with it: a jump back is a
  controller reset (a new epoch: the pending ticks are flushed, limb histories
  cleared), a jump forward is a ``gap``. A lone record that jumps is a
  ``time_outlier`` (a garbled timestamp) and is dropped.
"""

from __future__ import annotations

import math
from bisect import bisect_left
from dataclasses import dataclass, field

import numpy as np

from limbwatch.limbs import ARRAY_ORDER, Limb
from limbwatch.logs import Record
from limbwatch.trial import MAX_GAP_MS
from limbwatch.verdict import Tick


@dataclass(frozen=True)
class AssemblerConfig:
    rate_hz: float = 60.0
    join_tolerance_ms: float | None = None  # default: 0.4 of a tick period
    max_wait_ms: float | None = None  # default: 2 tick periods
    silent_after_ms: float = 250.0
    epoch_jump_ms: float = 1000.0
    epoch_confirm_records: int = 3
    limbs: tuple[Limb, ...] = ARRAY_ORDER
    n_channels: int = 4

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError("rate_hz must be positive")
        if self.epoch_confirm_records < 1:
            raise ValueError("epoch_confirm_records must be >= 1")
        if not self.limbs:
            raise ValueError("no limbs")

    @property
    def period_ms(self) -> float:
        return 1000.0 / self.rate_hz

    @property
    def tolerance_ms(self) -> float:
        return 0.4 * self.period_ms if self.join_tolerance_ms is None else float(self.join_tolerance_ms)

    @property
    def wait_ms(self) -> float:
        return 2.0 * self.period_ms if self.max_wait_ms is None else float(self.max_wait_ms)


@dataclass(frozen=True)
class Anomaly:
    """Something wrong with the stream's timing (not with the robot)."""

    kind: str  # time_backwards | duplicate | late | time_outlier | new_epoch | gap
    limb: Limb | None
    time_ms: float  # the record's time (for new_epoch / gap: the new stream time)
    detail: str = ""


@dataclass
class _Pending:
    time_ms: float
    values: np.ndarray  # (L, C)
    present: np.ndarray  # (L,)


@dataclass
class AssemblerOutput:
    ticks: list[Tick] = field(default_factory=list)
    anomalies: list[Anomaly] = field(default_factory=list)

    def extend(self, other: AssemblerOutput) -> None:
        self.ticks.extend(other.ticks)
        self.anomalies.extend(other.anomalies)


class TickAssembler:
    """Groups records into ticks (see the module docstring for the rules)."""

    def __init__(self, config: AssemblerConfig = AssemblerConfig()):
        self.config = config
        self._index = {lb: j for j, lb in enumerate(config.limbs)}
        self.reset()

    def reset(self) -> None:
        """Forget everything (pending ticks are dropped, not emitted)."""
        self.epoch_ = 0
        self._new_epoch_state(None)
        self._held: list[Record] = []
        self.ticks_out_ = 0
        self.counts_: dict[str, int] = {}

    def _new_epoch_state(self, start_ms: float | None) -> None:
        self.stream_time_ms_: float | None = start_ms  # newest accepted time, any limb
        self._epoch_start_ms = start_ms
        self._newest: dict[Limb, float] = {}
        self._pending: list[_Pending] = []
        self._last_emitted_ms: float | None = None
        self._absent_run = np.zeros(len(self.config.limbs), dtype=np.int64)  # consecutive ticks without it

    # ------------------------------------------------------------------ input
    def add(self, rec: Record) -> AssemblerOutput:
        """Take one record; return the ticks that are complete or expired, and any anomalies."""
        out = AssemblerOutput()
        if rec.limb not in self._index:
            return out
        cfg = self.config
        st = self.stream_time_ms_
        if self._held:
            self._held_step(rec, out)
            return out
        if st is not None and abs(rec.time_ms - st) > cfg.epoch_jump_ms:
            self._held = [rec]
            if cfg.epoch_confirm_records <= 1:
                self._confirm_jump(out)
            return out
        self._accept(rec, out)
        return out

    def _held_step(self, rec: Record, out: AssemblerOutput) -> None:
        cfg = self.config
        cand = self._held[-1].time_ms
        if abs(rec.time_ms - cand) <= cfg.epoch_jump_ms:
            self._held.append(rec)
            if len(self._held) >= cfg.epoch_confirm_records:
                self._confirm_jump(out)
            return
        # The stream went on as before: the held record(s) had a garbled time.
        for h in self._held:
            self._note(out, Anomaly("time_outlier", h.limb, h.time_ms,
                                    f"{h.time_ms:g} ms while the stream is at {self.stream_time_ms_:g} ms"))
        self._held = []
        out.extend(self.add(rec))

    def _confirm_jump(self, out: AssemblerOutput) -> None:
        held, self._held = self._held, []
        old = self.stream_time_ms_
        new = held[0].time_ms
        if new < old:
            out.extend(self.flush())
            self.epoch_ += 1
            self._new_epoch_state(None)
            self._note(out, Anomaly("new_epoch", None, new,
                                    f"controller time went back from {old:g} to {new:g} ms (reset?): "
                                    f"epoch {self.epoch_}"))
        else:
            out.extend(self.flush())
            self._note(out, Anomaly("gap", None, new, f"no records from {old:g} to {new:g} ms"))
            self.stream_time_ms_ = new
            self._epoch_start_ms = new
            self._newest = {}
        for h in held:
            self._accept(h, out)

    def _accept(self, rec: Record, out: AssemblerOutput) -> None:
        cfg = self.config
        t = rec.time_ms
        newest = self._newest.get(rec.limb)
        if newest is not None and t < newest:
            self._note(out, Anomaly("time_backwards", rec.limb, t,
                                    f"{rec.limb.name}: {t:g} ms after {newest:g} ms"))
            return
        if newest is not None and t == newest:
            self._note(out, Anomaly("duplicate", rec.limb, t, f"{rec.limb.name}: {t:g} ms again"))
            return
        j = self._index[rec.limb]
        tick = self._find(t)
        if tick is not None and tick.present[j]:
            self._note(out, Anomaly("duplicate", rec.limb, t,
                                    f"{rec.limb.name}: a second record for the tick at {tick.time_ms:g} ms"))
            return
        if tick is None:
            if self._last_emitted_ms is not None and t < self._last_emitted_ms + cfg.tolerance_ms:
                was_silent = not self.expected()[j]
                self._newest[rec.limb] = t
                if was_silent:  # a limb coming back mid-tick: its tick left without it; wait for it again
                    self.counts_["late_after_silence"] = self.counts_.get("late_after_silence", 0) + 1
                    self._absent_run[j] = 0
                else:
                    self._note(out, Anomaly("late", rec.limb, t,
                                            f"{rec.limb.name}: {t:g} ms arrived after its tick was emitted"))
                return
            tick = _Pending(t, np.full((len(cfg.limbs), cfg.n_channels), np.nan),
                            np.zeros(len(cfg.limbs), dtype=bool))
            k = bisect_left([p.time_ms for p in self._pending], t)
            self._pending.insert(k, tick)
        tick.values[j, :len(rec.values)] = rec.values
        tick.present[j] = True
        self._newest[rec.limb] = t
        if self.stream_time_ms_ is None:
            self.stream_time_ms_ = t
            self._epoch_start_ms = t
        elif t > self.stream_time_ms_:
            self.stream_time_ms_ = t
        self._emit_ready(out)

    def _find(self, t: float) -> _Pending | None:
        tol = self.config.tolerance_ms
        best = None
        for p in self._pending:
            d = abs(p.time_ms - t)
            if d <= tol and (best is None or d < abs(best.time_ms - t)):
                best = p
        return best

    def expected(self) -> np.ndarray:
        """(L,) bool: the limbs a tick waits for: not missing from the last ``silent_after_ms`` of
        ticks, or heard from since the last tick left."""
        cfg = self.config
        exp = self._absent_run * cfg.period_ms < cfg.silent_after_ms
        if self._last_emitted_ms is not None:
            for j, lb in enumerate(cfg.limbs):
                if not exp[j] and self._newest.get(lb, -math.inf) > self._last_emitted_ms:
                    exp[j] = True
        return exp

    def _emit_ready(self, out: AssemblerOutput) -> None:
        if not self._pending:
            return
        exp = None
        now = self.stream_time_ms_
        while self._pending:
            head = self._pending[0]
            complete = bool(head.present.all())
            if not complete:
                if exp is None:
                    exp = self.expected()
                complete = bool(np.all(head.present | ~exp))
            if complete or (now is not None and now - head.time_ms > self.config.wait_ms):
                self._pending.pop(0)
                self._fill_to(head.time_ms, out.ticks)
                out.ticks.append(self._tick(head))
            else:
                break

    def _fill_to(self, t: float, ticks: list) -> None:
        """The ticks no record came for between the last tick out and the one at ``t``, each with every limb
        absent: the batch grid keeps a tick every period, empty where the link dropped one, and the Diagnoser's
        recursion counts them, so the stream must have the same ticks (a whole dropped tick made the monitor and
        ``diagnose`` differ). Gaps longer than the grid bridges (``MAX_GAP_MS``) are not filled."""
        last = self._last_emitted_ms
        if last is None:
            return
        period = self.config.period_ms
        n = int(round((t - last) / period)) - 1
        if n <= 0 or t - last > MAX_GAP_MS:
            return
        L, C = len(self.config.limbs), self.config.n_channels
        for k in range(1, n + 1):
            ticks.append(self._tick(_Pending(last + k * period, np.full((L, C), np.nan), np.zeros(L, dtype=bool))))

    def _tick(self, p: _Pending) -> Tick:
        self._last_emitted_ms = p.time_ms
        self._absent_run = np.where(p.present, 0, self._absent_run + 1)
        self.ticks_out_ += 1
        return Tick(time_ms=p.time_ms, values=p.values, present=p.present, limbs=self.config.limbs)

    def flush(self) -> AssemblerOutput:
        """Emit every pending tick now (end of stream, broken link, stall), missing limbs absent."""
        out = AssemblerOutput()
        while self._pending:
            head = self._pending.pop(0)
            self._fill_to(head.time_ms, out.ticks)
            out.ticks.append(self._tick(head))
        return out

    def _note(self, out: AssemblerOutput, a: Anomaly) -> None:
        self.counts_[a.kind] = self.counts_.get(a.kind, 0) + 1
        out.anomalies.append(a)

    @property
    def pending_ticks(self) -> int:
        return len(self._pending)
