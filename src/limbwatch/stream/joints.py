"""The monitor on joint logs: a bag replayed (``monitor --bag``) or an MCAP file still being written
(``monitor --follow FILE.mcap``).

Both sources yield :class:`~limbwatch.logs.Record` items (one per limb per JointState
message, mapped by the robot profile with the batch reader's rules,
:class:`limbwatch.bags.JointMapper`), :class:`Skipped` counts and the usual
:class:`~limbwatch.stream.sources.Link` / ``IDLE`` items. :class:`JointMonitor` is the
:class:`~limbwatch.stream.monitor.Monitor` that also takes records: they go through
the same tick assembler, so gaps, silent limbs and time going backwards are reported
as for a serial capture.

:class:`McapFollowSource` reads the file's records as they are completed: MCAP
framing is ``opcode (1 byte), length (8 bytes LE), body``, so a record is used once
its last byte is on disk, and a cut record at the end waits for the next poll. A
chunked writer (rosbag2's MCAP storage by default) makes messages visible one chunk
at a time: the latency is the writer's chunk, not the reader's.
"""

from __future__ import annotations

import io
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from limbwatch.bags import JOINT_STATE, JointMapper, bag_profile, stamp_ms
from limbwatch.errors import InputError
from limbwatch.logs import Record
from limbwatch.profiles import Profile
from limbwatch.stream.clock import Clock, MonotonicClock
from limbwatch.stream.monitor import Monitor
from limbwatch.stream.sources import IDLE, Link

MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass(frozen=True)
class Skipped:
    """A message (or part of one) that is not a record, by reason (counted, as a text line would be)."""

    reason: str
    count: int = 1


class JointMonitor(Monitor):
    """A :class:`Monitor` that also takes :class:`Record` and :class:`Skipped` items (joint sources)."""

    def feed(self, item):
        if isinstance(item, Record):
            self.stats.lines += 1
            self.stats.records += 1
            self._last_line_wall = self.clock.now()
            self._stalled = False
            self._records_since_link = True
            self._count_line(False)
            out = self.assembler.add(item)
            events = [e for e in (self._anomaly_event(a) for a in out.anomalies) if e is not None]
            for tk in out.ticks:
                events.extend(self._tick_events(tk))
            return events
        if isinstance(item, Skipped):
            self.stats.skipped[item.reason] = self.stats.skipped.get(item.reason, 0) + item.count
            return []
        return super().feed(item)


class BagReplaySource:
    """A whole bag (or joint CSV) replayed as records in time order (limbs in array order within a time)."""

    def __init__(self, path: str | Path, *, profile: Profile | str | None = None, topic: str | None = None):
        from limbwatch.readers import read_any

        self.path = Path(path)
        self.trial = read_any(self.path, profile=profile, topic=topic)
        self.channels = self.trial.channels
        self.motion = self.trial.motion

    def close(self) -> None:
        pass

    def __iter__(self) -> Iterator:
        yield Link("connected", str(self.path))
        rep = self.trial.report
        for reason, n in rep.skipped_by_reason.items():
            if n:
                yield Skipped(reason, n)
        rows = []
        for limb in self.trial.limbs:
            rec = self.trial.records[limb]
            rows.extend((float(t), limb.code, limb, k) for k, t in enumerate(rec.time_ms.tolist()))
        rows.sort(key=lambda r: (r[0], r[1]))
        for t, _, limb, k in rows:
            yield Record(limb, t, tuple(self.trial.records[limb].values[k].tolist()))


#: Records of a limb the stream source reads before it starts, to estimate the rate (60 Hz: 2 s).
RATE_RECORDS = 120


class BagStreamSource:
    """A bag replayed block by block (issue 29): the monitor scores the first block's records while the rest of
    the bag is still unread, in memory bounded by a block (:mod:`limbwatch.bagcols`).

    Within a block the records come in time order (limbs in array order within a time), as
    :class:`BagReplaySource` gives the whole bag's; the channels and motion are the profile's (known after the
    first blocks), the rate estimated from them. The joint checks of the batch reader (a joint of the profile no
    message names, no valid record) are made at the end, as an :class:`InputError` naming the bag."""

    def __init__(self, path: str | Path, *, profile: Profile | str | None = None, topic: str | None = None):
        from limbwatch.bagcols import ColumnReader

        self.path = Path(path)
        self.reader = ColumnReader(self.path, profile=profile, topic=topic)  # Fallback: a bag it does not take
        self._blocks = self.reader.blocks()
        self._first = None
        self.profile = None
        self.trial = None
        self.rate_hz = None
        self._closed = False
        self._start()

    def _start(self) -> None:
        """Read the first blocks, up to :data:`RATE_RECORDS` records of a limb: the layout (channels, motion, rate)
        comes from them (the rate estimated as a whole trial's; the profile's when they cannot tell)."""
        self._pending = []
        for blk in self._blocks:
            self._pending.append(blk)
            if any(len(lb.time_ms) for lb in blk.limbs):
                self.profile = self.reader.profile
                counts: dict[int, int] = {}
                for b in self._pending:
                    for lb in b.limbs:
                        counts[lb.j] = counts.get(lb.j, 0) + len(lb.time_ms)
                if max(counts.values()) >= RATE_RECORDS:
                    break
        if self.profile is None:
            self._finish()
            return
        from limbwatch.trial import LimbRecords, Trial

        prof = self.profile
        parts: dict[int, list] = {}
        for b in self._pending:
            for lb in b.limbs:
                parts.setdefault(lb.j, []).append(lb)
        recs = {prof.limbs[j].limb: LimbRecords(np.concatenate([p.time_ms for p in ps]),
                                                 np.concatenate([p.values for p in ps]))
                for j, ps in parts.items()}
        rate = float(np.round(Trial(records=recs, channels=prof.channels).rate_hz(), 3))
        self.rate_hz = rate if np.isfinite(rate) and rate > 0 else float(prof.rate_hz)

    @property
    def channels(self):
        return self.profile.channels if self.profile is not None else None

    @property
    def motion(self):
        return self.profile.motion if self.profile is not None else None

    def close(self) -> None:
        self._closed = True

    def _finish(self) -> None:
        from limbwatch.bagcols import check_joints

        r = self.reader
        if r.mapper is None:
            n = r.n_read
            raise InputError("no JointState message could be read" if n else "the JointState topic has no messages",
                             path=self.path)
        check_joints(r.mapper.inner, r.profile, self.path)

    def _items(self, blk) -> Iterator:
        for reason, nums in blk.skips.items():
            if len(nums):
                yield Skipped(reason, int(len(nums)))
        if not blk.limbs:
            return
        limbs = self.profile.limbs
        t = np.concatenate([lb.time_ms for lb in blk.limbs])
        code = np.concatenate([np.full(len(lb.time_ms), limbs[lb.j].limb.code) for lb in blk.limbs])
        vals = np.concatenate([lb.values for lb in blk.limbs])
        which = np.concatenate([np.full(len(lb.time_ms), lb.j) for lb in blk.limbs])
        order = np.lexsort((code, t))
        limb_of = [m.limb for m in limbs]
        tl, vl, wl = t[order].tolist(), vals[order].tolist(), which[order].tolist()
        for k in range(len(tl)):
            if self._closed:
                return
            yield Record(limb_of[wl[k]], tl[k], tuple(vl[k]))

    def __iter__(self) -> Iterator:
        yield Link("connected", str(self.path))
        kept = 0
        for blk in self._pending:
            kept += sum(len(lb.time_ms) for lb in blk.limbs)
            yield from self._items(blk)
        self._pending = []
        from limbwatch.bagcols import Fallback

        try:
            for blk in self._blocks:
                if self._closed:
                    return
                kept += sum(len(lb.time_ms) for lb in blk.limbs)
                yield from self._items(blk)
        except Fallback as exc:  # found past the first blocks (chunks overlapping in time): not streamable
            raise InputError(f"cannot stream the rest of the bag ({exc}); read it with `limbwatch diagnose`",
                             path=self.path) from None
        self._finish()
        if not kept:
            raise InputError(f"no valid records in {self.reader.n_read} JointState message(s)", path=self.path)


def _until_footer(records, finished: list) -> Iterator:
    """The records up to the footer (then ``finished`` gets an entry: the file is complete)."""
    from mcap.exceptions import EndOfFile
    from mcap.records import Footer

    try:
        for rec in records:
            if isinstance(rec, Footer):
                finished.append(rec)
                return
            yield rec
    except EndOfFile:  # the end of the complete records read so far
        return


def _complete_records(buf: bytes, start: int) -> int:
    """The offset just past the last complete MCAP record in ``buf[start:]``."""
    pos = start
    n = len(buf)
    while pos + 9 <= n:
        (length,) = struct.unpack_from("<Q", buf, pos + 1)
        end = pos + 9 + length
        if end > n:
            break
        pos = end
    return pos


class McapFollowSource:
    """A ROS 2 MCAP file still being written: JointState messages as records, as their bytes arrive."""

    def __init__(self, path: str | Path, *, profile: Profile | str | None = None, topic: str | None = None,
                 clock: Clock | None = None, poll_s: float = 0.05, stop_after_idle_s: float | None = None):
        self.path = Path(path)
        self.profile = bag_profile(profile)
        self.topic = topic
        self.clock = clock if clock is not None else MonotonicClock()
        self.poll_s = poll_s
        self.stop_after_idle_s = stop_after_idle_s
        self._closed = False
        self.mapper: JointMapper | None = None if self.profile is None else JointMapper(self.profile)

    @property
    def channels(self):
        return self.profile.channels if self.profile is not None else None

    @property
    def motion(self):
        return self.profile.motion if self.profile is not None else None

    def close(self) -> None:
        self._closed = True

    def _decode(self, records, schemas, channels, decoders) -> Iterator:
        from mcap.records import Channel as McapChannel
        from mcap.records import Message, Schema
        from mcap_ros2.decoder import DecoderFactory

        factory = decoders.setdefault("factory", DecoderFactory())
        for rec in records:
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, McapChannel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is None:
                    continue
                sc = schemas.get(ch.schema_id)
                name = sc.name if sc is not None else ""
                if self.topic is not None and ch.topic != self.topic:
                    continue
                if name.replace("/msg/", "/") != JOINT_STATE.replace("/msg/", "/"):
                    if self.topic is not None:
                        raise InputError(f"topic {self.topic!r} carries {name}, not {JOINT_STATE}", path=self.path)
                    continue
                if self.topic is None:
                    self.topic = ch.topic  # the first JointState topic seen is followed
                try:
                    dec = factory.decoder_for(ch.message_encoding, sc)
                    msg = dec(rec.data) if dec is not None else None
                except Exception:
                    msg = None
                if msg is None:
                    yield Skipped("malformed_message")
                    continue
                if self.mapper is None:
                    self.profile = bag_profile(self.profile, tuple(msg.name), where=self.path)
                    self.mapper = JointMapper(self.profile)
                t = stamp_ms(msg, rec.log_time)
                for j, got in self.mapper.map(tuple(msg.name), t, msg.position, msg.velocity, msg.effort):
                    if isinstance(got, str):
                        yield Skipped(got)
                    else:
                        yield Record(self.profile.limbs[j].limb, t, tuple(got.tolist()))

    def __iter__(self) -> Iterator:
        from mcap.stream_reader import StreamReader

        schemas: dict = {}
        channels: dict = {}
        decoders: dict = {}
        buf = b""
        offset = 0  # bytes of the file consumed into buf
        pos = 0  # in buf: past the last record used
        connected = False
        ino = None
        last_data = self.clock.now()
        while not self._closed:
            try:
                st = os.stat(self.path)
            except FileNotFoundError:
                if connected:
                    yield Link("disconnected", f"{self.path}: removed")
                    connected = False
                else:
                    yield Link("waiting", f"{self.path}: no such file yet")
                if self._idle_over(last_data):
                    return
                self.clock.sleep(self.poll_s)
                yield IDLE
                continue
            if ino is not None and (st.st_ino != ino or st.st_size < offset):
                yield Link("reconnected", f"{self.path}: rotated or truncated")
                buf, offset, pos = b"", 0, 0
                schemas.clear()
                channels.clear()
            ino = st.st_ino
            grew = False
            if st.st_size > offset:
                with open(self.path, "rb") as fh:
                    fh.seek(offset)
                    more = fh.read(st.st_size - offset)
                buf += more
                offset += len(more)
                grew = bool(more)
            if not connected and len(buf) >= len(MCAP_MAGIC):
                if not buf.startswith(MCAP_MAGIC):
                    raise InputError("not an MCAP file (no MCAP magic at its start)", path=self.path)
                connected = True
                pos = len(MCAP_MAGIC)
                yield Link("connected", str(self.path))
            if connected:
                end = _complete_records(buf, pos)
                if end > pos:
                    reader = StreamReader(io.BytesIO(buf[pos:end]), skip_magic=True, validate_crcs=False)
                    finished = []
                    yield from self._decode(_until_footer(reader.records, finished), schemas, channels, decoders)
                    buf, pos = buf[end:], 0
                    last_data = self.clock.now()
                    if finished:  # the footer: the writer finished the file
                        return
                elif grew:
                    last_data = self.clock.now()
            if self._idle_over(last_data):
                return
            self.clock.sleep(self.poll_s)
            yield IDLE

    def _idle_over(self, since: float) -> bool:
        return self.stop_after_idle_s is not None and self.clock.now() - since >= self.stop_after_idle_s


def layout_of(source) -> tuple:
    """``(channels, motion, rate_hz)`` of a joint source (after its first records for a followed file)."""
    if getattr(source, "rate_hz", None) is not None:
        return source.channels, source.motion, source.rate_hz
    prof = getattr(source, "profile", None)
    rate = prof.rate_hz if isinstance(prof, Profile) else float(np.round(source.trial.rate_hz(), 3)) \
        if hasattr(source, "trial") else 60.0
    return source.channels, source.motion, rate


__all__ = ["BagReplaySource", "BagStreamSource", "JointMonitor", "McapFollowSource", "Skipped", "layout_of"]


# ---------------------------------------------------------------------------------------------- CLI glue
def joint_source(args, clock):
    """The source of ``monitor --bag FILE`` or ``monitor --follow FILE.mcap``."""
    from limbwatch.readers import _defaults, _profile_near

    target = args.bag if getattr(args, "bag", None) is not None else args.follow
    profile = _defaults["profile"]
    if profile is None:
        near = _profile_near(Path(target))
        profile = str(near) if near is not None else None
    topic = _defaults["topic"]
    if getattr(args, "bag", None) is not None:
        from limbwatch.bags import is_bag
        from limbwatch.bagcols import Fallback

        if is_bag(args.bag):
            try:
                return BagStreamSource(args.bag, profile=profile, topic=topic)
            except Fallback:  # a layout the columnar reader does not take: read whole through rosbags
                pass
        return BagReplaySource(args.bag, profile=profile, topic=topic)
    return McapFollowSource(args.follow, profile=profile, topic=topic, clock=clock,
                            stop_after_idle_s=args.exit_idle)


class _Configuring(JointMonitor):
    """A JointMonitor that takes its channel layout from its source at the first record."""

    def __init__(self, scorer, *, clock, config, source, rate_hz: float | None = None):
        self._source = source
        self.rate_override_hz = rate_hz  # monitor --rate-hz; None: the profile's or the data's
        self._configured = False
        super().__init__(scorer, clock=clock, config=config)
        if getattr(source, "channels", None) is not None:
            self._configure()

    def _configure(self) -> None:
        import dataclasses

        from limbwatch.stream.assembler import TickAssembler

        channels, motion, rate = layout_of(self._source)
        if self.rate_override_hz is not None:  # monitor --rate-hz
            rate = float(self.rate_override_hz)
        if hasattr(self.scorer, "set_stream_layout"):
            self.scorer.set_stream_layout(channels, motion, rate)  # a fresh stream: tell it the gait again
            if self.gait_ is not None:
                self.set_gait(self.gait_)
        asm = dataclasses.replace(self.config.assembler, n_channels=len(channels), rate_hz=float(rate))
        self.config = dataclasses.replace(self.config, assembler=asm)
        self.assembler = TickAssembler(asm)
        self._configured = True

    def feed(self, item):
        if isinstance(item, Record) and not self._configured:
            self._configure()
        return super().feed(item)


class _SnapshotScorer:
    """Wraps the monitor's scorer: a DiagnosticArray snapshot every ``every_ms`` of log time."""

    def __init__(self, inner, diag: MonitorDiagnostics, every_ms: float = 1000.0):
        self.inner = inner
        self.diag = diag
        self.every_ms = every_ms
        self._last = -np.inf

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def reset(self) -> None:
        self.inner.reset()

    def update_one(self, tick):
        a = self.inner.update_one(tick)
        self.diag.last = a
        if tick.time_ms - self._last >= self.every_ms:
            self._last = float(tick.time_ms)
            self.diag.snapshot(float(tick.time_ms), None)
        return a


def monitor_snapshot(monitor, scorer, last, time_ms: float, verdict):
    """The :class:`~limbwatch.diagnostics.Snapshot` of a running monitor at ``time_ms``: ``verdict`` (None: the
    monitor's current one), the scorer's thresholds and detection statistic, ``last`` (the scorer's latest
    :class:`~limbwatch.verdict.Assessment`, or None) for the per-limb mean scores and the confidence; the
    monitor's silent limbs are stale. (``monitor --diagnostics-mcap`` and the live ``/diagnostics``.)"""
    from limbwatch.diagnostics import Snapshot
    from limbwatch.verdict import Verdict

    a = last
    v = verdict if verdict is not None else (monitor.verdict_ or (a.verdict if a else Verdict.N))
    thr = {}
    t_arr = getattr(scorer, "_thr", None)
    active = getattr(scorer, "active_", None)
    if t_arr is not None and active is not None:
        from limbwatch.limbs import ARRAY_ORDER

        thr = {lb: float(t_arr[lb.code]) for lb in ARRAY_ORDER if active[lb.code]}
    scores = {lb: float(ev.score) for lb, ev in (a.per_limb.items() if a else ())}
    silent = getattr(monitor, "_silent", np.zeros(0, bool))
    stale = frozenset(lb for j, lb in enumerate(monitor._limbs) if j < len(silent) and silent[j])
    stat = float(scorer.statistic()) if hasattr(scorer, "statistic") else float("nan")
    return Snapshot(time_ms=time_ms, verdict=v, confidence=float(a.confidence) if a else 0.5,
                    statistic=stat, scores=scores, thresholds=thr, stale=stale,
                    data_poor=bool(v is Verdict.UNKNOWN and stale),
                    fault=a.fault if a is not None and a.verdict is v else None)


class MonitorDiagnostics:
    """``monitor --diagnostics-mcap OUT``: snapshots at each event and every second of log time."""

    def __init__(self, path, monitor, scorer, hardware_id: str = "", limb_names=None):
        from limbwatch.diagnostics import DiagnosticsMcap

        self.out = DiagnosticsMcap(path, hardware_id=hardware_id, limb_names=limb_names)
        self.monitor = monitor
        self.scorer = scorer
        self.last = None

    def snapshot(self, time_ms: float, verdict) -> None:
        self.out.write(monitor_snapshot(self.monitor, self.scorer, self.last, time_ms, verdict))

    def event(self, ev) -> None:
        if ev.time_ms is None or ev.status is not None:
            return
        self.snapshot(float(ev.time_ms), ev.verdict)

    def close(self) -> None:
        self.out.close()

    def abort(self) -> None:
        self.out.abort()


def adapt_monitor(monitor: Monitor, source, scorer, args):
    """The monitor for ``source`` (a :class:`JointMonitor` for joint sources) and the diagnostics writer, if asked."""
    if isinstance(source, (BagReplaySource, BagStreamSource, McapFollowSource)):
        monitor = _Configuring(scorer, clock=monitor.clock, config=monitor.config, source=source,
                               rate_hz=getattr(args, "rate_hz", None))
    diag = None
    if getattr(args, "diagnostics_mcap", None):
        name = getattr(args, "bag", None) or args.follow or args.port or "stdin"
        names = None
        if isinstance(source, BagReplaySource):
            names = source.trial.limb_names
        elif isinstance(source, BagStreamSource) and source.profile is not None:
            names = {m.limb: m.name for m in source.profile.limbs}
        elif isinstance(getattr(source, "profile", None), Profile):
            names = {m.limb: m.name for m in source.profile.limbs}
        diag = MonitorDiagnostics(args.diagnostics_mcap, monitor, scorer, hardware_id=str(name), limb_names=names)
        monitor.scorer = _SnapshotScorer(scorer, diag)
    return monitor, diag
