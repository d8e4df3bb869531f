"""Watch it live: the monitor as a Foxglove WebSocket source, a live MCAP recording, ``/diagnostics`` on ROS 2.

:class:`LivePublisher` hangs on a :class:`~limbwatch.stream.monitor.Monitor` (its ``on_tick`` hook) and
publishes, through one ``foxglove-sdk`` :class:`foxglove.Context`, to the sinks asked for:

* a WebSocket server (``monitor --foxglove [HOST:]PORT``; the protocol Foxglove's app speaks, named
  ``foxglove.sdk.v1`` by the SDK: the same messages as ``foxglove.websocket.v1``);
* an MCAP file written as the monitor runs (``monitor --record-mcap OUT``): chunked (LZ4), every
  chunk finished and flushed to the file at least once a second of wall time, so the file can be read
  while it grows (:func:`read_live_mcap`) and a killed monitor leaves every chunk but the last second's;
  the summary and footer are written when the monitor ends;
* ``/diagnostics`` on the ROS 2 bus (``monitor --ros2``) where ``rclpy`` is importable.

Channels (JSON with a JSON schema unless said):

========================  ===================================================================
``/limbwatch/evidence``   per tick (decimated to at most ``publish_hz``): ``time_ms``, ``epoch``,
                          ``statistic`` (the detection statistic over its alarm level: alarm above 1),
                          ``verdict``, ``confidence``, ``fault``, ``recovery_gait`` (the monitor's,
                          after its guard), and per limb (``limbs.LF`` ...) ``evidence`` (the
                          isolation posterior), ``score`` (the mean score so far), ``tick_score``
                          (the latest scored tick's score; null where the scorer keeps none), ``threshold``, ``present``
``/limbwatch/events``     every event of ``--jsonl``, the same JSON object (verdict changes, stream faults)
``/limbwatch/joints``     per tick (decimated alike): the input's channels per limb, by the channel names
                          of the capture or the robot profile (``limbs.LF.velocity_mps`` ...), null where
                          the limb sent no record this tick
``/diagnostics``          ``diagnostic_msgs/msg/DiagnosticArray`` (``ros2msg`` schema, CDR), the messages
                          ``--diagnostics-mcap`` writes: at every event and every second of log time
========================  ===================================================================

Cost on the tick: on a publishing tick ``on_tick`` only notes the tick and the monitor's verdict (no copy,
about a microsecond); reading the scorer's evidence and the tick's values, formatting them (one %-format
per message from a fixed template: no dict, no ``json.dumps``), logging them to the sinks, the ``/diagnostics`` snapshot (a DiagnosticArray in CDR, ~100 us) and the MCAP chunk
flush are deferred to :meth:`after`, which the monitor's loop calls once the item's events are out: the
verdict is never late for them (``benchmarks/bench_stream.py`` measures ``update_one`` and the deferred
work apart, and the whole tick). A caller of ``update_one`` alone that never calls :meth:`after` gets the
evidence read just before the scorer's next change (the monitor's ``before_scorer`` hook) and the messages
published every ``max_pending`` (64) ticks. The server queues each client's
messages in its own thread and drops the oldest data messages of a client that does not read: a slow,
stalled or hostile client never blocks the monitor.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from limbwatch.errors import InputError
from limbwatch.limbs import Limb

EVIDENCE_TOPIC = "/limbwatch/evidence"
EVENTS_TOPIC = "/limbwatch/events"
JOINTS_TOPIC = "/limbwatch/joints"
DIAGNOSTICS_TOPIC = "/diagnostics"
DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 8765
#: What a client offers: the SDK's name for the protocol, then the original one (the same messages).
SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")

_NUM = {"type": ["number", "null"]}
_STR = {"type": ["string", "null"]}


def parse_address(text: str | None) -> tuple[str, int]:
    """``[HOST:]PORT`` (``PORT`` 0: any free port) -> ``(host, port)``; None or empty: the default."""
    if text is None or text == "":
        return DEFAULT_HOST, DEFAULT_PORT
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = DEFAULT_HOST, text
    host = host.strip("[]") or DEFAULT_HOST
    try:
        p = int(port)
    except ValueError:
        p = -1
    if not 0 <= p <= 65535:
        raise InputError(f"--foxglove {text!r}: not [HOST:]PORT (a port from 0 to 65535)")
    return host, p


def _evidence_schema(limbs: Sequence[Limb]) -> dict:
    limb = {"type": "object", "properties": {"evidence": _NUM, "score": _NUM, "tick_score": _NUM,
                                             "threshold": _NUM, "present": {"type": "boolean"}}}
    return {"title": "limbwatch.Evidence", "type": "object", "properties": {
        "time_ms": {"type": "number"}, "epoch": {"type": "integer"}, "statistic": _NUM, "verdict": _STR,
        "confidence": _NUM, "fault": _STR, "recovery_gait": _STR,
        "limbs": {"type": "object", "properties": {lb.name: limb for lb in limbs}}}}


def _joints_schema(limbs: Sequence[Limb], channels: Sequence[str]) -> dict:
    limb = {"type": "object", "properties": {c: _NUM for c in channels}}
    return {"title": "limbwatch.Joints", "type": "object", "properties": {
        "time_ms": {"type": "number"}, "limbs": {"type": "object", "properties": {lb.name: limb for lb in limbs}}}}


EVENTS_SCHEMA = {"title": "limbwatch.Event", "type": "object", "properties": {
    "event": {"type": "string"}, "time_ms": _NUM, "epoch": {"type": "integer"}, "verdict": _STR,
    "confidence": _NUM, "fault": _STR, "recovery_gait": _STR, "sensor_fault": _STR, "limb": _STR,
    "count": {"type": "integer"}, "rate": _NUM, "detail": {"type": "string"}}}


def _numbers(values: list[float]) -> tuple[str, ...]:
    """JSON texts of floats (NaN and infinities as null): one C call for the lot."""
    s = json.dumps(values)
    if "N" in s or "I" in s:
        s = s.replace("-Infinity", "null").replace("Infinity", "null").replace("NaN", "null")
    return tuple(s[1:-1].split(", ")) if len(values) else ()


def _number_text(x: float) -> str:
    return "%.10g" % x if math.isfinite(x) else "null"


class _Listener:
    """Counts the clients subscribed to the events channel (``--wait-clients``)."""

    def __init__(self) -> None:
        self.topic = EVENTS_TOPIC
        self.subscribed: set[int] = set()

    def on_subscribe(self, client, channel) -> None:
        if channel.topic == self.topic:
            self.subscribed.add(client.id)

    def on_unsubscribe(self, client, channel) -> None:
        if channel.topic == self.topic:
            self.subscribed.discard(client.id)


class Ros2Diagnostics:
    """``/diagnostics`` on the ROS 2 bus (``rclpy``, imported here only: it is not on PyPI)."""

    def __init__(self, node_name: str = "limbwatch"):
        try:
            import rclpy
            from diagnostic_msgs.msg import DiagnosticArray  # noqa: F401
        except ImportError as exc:
            raise InputError(f"--ros2 needs ROS 2's Python client library (rclpy and diagnostic_msgs), which "
                             f"is not importable here ({exc.name or exc}): source your ROS 2 setup "
                             "(e.g. `source /opt/ros/humble/setup.bash`) in this shell first") from None
        if not rclpy.ok():
            rclpy.init()
        self._rclpy = rclpy
        self.node = rclpy.create_node(node_name)
        self.pub = self.node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)

    def publish(self, msg: dict) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        out = DiagnosticArray()
        out.header.stamp = self.node.get_clock().now().to_msg()
        for st in msg["status"]:
            s = DiagnosticStatus(level=bytes([st["level"]]), name=st["name"], message=st["message"],
                                 hardware_id=st["hardware_id"])
            s.values = [KeyValue(key=kv["key"], value=kv["value"]) for kv in st["values"]]
            out.status.append(s)
        self.pub.publish(out)

    def close(self) -> None:
        self.node.destroy_node()


def check_ros2() -> None:
    """Raise the ``--ros2`` error (exit 2) unless rclpy is importable; imports nothing else."""
    import importlib.util

    for mod in ("rclpy", "diagnostic_msgs"):
        try:
            found = importlib.util.find_spec(mod) is not None
        except (ImportError, ValueError):
            found = False
        if not found:
            raise InputError(f"--ros2 needs ROS 2's Python client library (rclpy and diagnostic_msgs); "
                             f"{mod} is not importable here: source your ROS 2 setup (e.g. "
                             "`source /opt/ros/humble/setup.bash`) in this shell first, or leave out --ros2")


def keep_sdk_threads_off_my_cores() -> int:
    """When the calling thread (the monitor's loop) is pinned to fewer cores than the process's threads may use,
    move foxglove-sdk's runtime threads (``tokio-rt-worker``: they send to the clients and write the recording)
    to the others, so that they neither take the loop's core nor cool its caches between ticks. A process pinned
    as a whole (``taskset``) is left as it is. Returns the number of threads moved (0: nothing to do, or not
    Linux)."""
    import os

    try:
        mine = os.sched_getaffinity(0)
        sdk, allowed = [], set()
        for tid in os.listdir("/proc/self/task"):
            try:
                allowed |= os.sched_getaffinity(int(tid))
                with open(f"/proc/self/task/{tid}/comm", encoding="ascii", errors="replace") as f:
                    if f.read().startswith("tokio-rt-worker"):
                        sdk.append(int(tid))
            except (OSError, ValueError):
                continue
        others = allowed - mine
        moved = 0
        if others:
            for tid in sdk:
                try:
                    os.sched_setaffinity(tid, others)
                    moved += 1
                except OSError:
                    continue
        return moved
    except (AttributeError, OSError):
        return 0


class LivePublisher:
    """Publishes a monitor's ticks and events to Foxglove sinks (a WebSocket server, a live MCAP file) and ROS 2.

    ``attach(monitor)`` sets the monitor's ``on_tick``; the loop calls :meth:`event` for each event and
    :meth:`after` after each source item; :meth:`close` at the end. ``clock``: the wall clock (for the
    MCAP flush interval), passed in.
    """

    def __init__(self, *, clock, address: tuple[str, int] | None = None, record_mcap: str | Path | None = None,
                 ros2: bool = False, publish_hz: float = 50.0, diagnostics_every_ms: float = 1000.0,
                 flush_every_s: float = 1.0, hardware_id: str = "", limb_names: Mapping[Limb, str] | None = None,
                 name: str = "limbwatch", drain_s: float = 0.5, keep_off_my_cores: bool = True):
        try:
            import foxglove
            import mcap_ros2  # noqa: F401
        except ImportError as exc:
            raise InputError(f"the live view needs {exc.name or 'foxglove-sdk'}: pip install 'limbwatch[live]'") from None

        if not publish_hz > 0:
            raise InputError(f"--publish-hz must be positive, got {publish_hz}")
        self.clock = clock
        self.publish_hz = float(publish_hz)
        self.diagnostics_every_ms = float(diagnostics_every_ms)
        self.flush_every_s = float(flush_every_s)
        self.drain_s = float(drain_s)
        self.max_pending = 64
        self._pending: list = []
        self._due = None  # (tick, assessment, epoch, verdict, fault) of a publishing tick whose state is read later
        self.hardware_id = hardware_id
        self.limb_names = dict(limb_names or {})
        self.ctx = foxglove.Context()
        self.events = foxglove.Channel(EVENTS_TOPIC, schema=EVENTS_SCHEMA, context=self.ctx)
        from limbwatch.diagnostics import SCHEMA_NAME, SCHEMA_TEXT

        self.diagnostics = foxglove.Channel(
            DIAGNOSTICS_TOPIC, message_encoding="cdr", context=self.ctx,
            schema=foxglove.Schema(name=SCHEMA_NAME, encoding="ros2msg", data=SCHEMA_TEXT.encode()))
        from mcap_ros2._dynamic import serialize_dynamic

        self._encode_diag = serialize_dynamic(SCHEMA_NAME, SCHEMA_TEXT)[SCHEMA_NAME]
        self.evidence = self.joints = None  # made by attach() (the monitor knows the layout then)
        self._layout = None
        self.mcap = None
        self.mcap_path = Path(record_mcap) if record_mcap is not None else None
        if self.mcap_path is not None:
            from foxglove.mcap import MCAPCompression, MCAPWriteOptions

            self.mcap_path.parent.mkdir(parents=True, exist_ok=True)
            try:
                self.mcap = foxglove.open_mcap(
                    self.mcap_path, allow_overwrite=True, context=self.ctx,
                    writer_options=MCAPWriteOptions(compression=MCAPCompression.Lz4, chunk_size=256 * 1024,
                                                    compression_threads=0))
            except Exception as exc:  # the SDK raises its own errors for a path it cannot open
                raise InputError(f"cannot write the recording: {exc}", path=self.mcap_path) from None
        self.server = None
        self.listener = _Listener()
        if address is not None:
            host, port = address
            try:
                self.server = foxglove.start_server(name=name, host=host, port=port, context=self.ctx,
                                                    server_listener=self.listener)
            except Exception as exc:
                self.close()
                raise InputError(f"--foxglove {host}:{port}: cannot start the WebSocket server: {exc}") from None
        #: the SDK's threads moved off the cores this thread is pinned to (:func:`keep_sdk_threads_off_my_cores`)
        self.moved_threads = keep_sdk_threads_off_my_cores() if keep_off_my_cores else 0
        self.ros2 = None
        if ros2:
            try:
                self.ros2 = Ros2Diagnostics()
            except BaseException:
                self.close()
                raise
        self.monitor = None
        self.scorer = None
        self._n = 0
        self._stride = 1
        self._stride_of = None
        self._last_diag_ms = -math.inf
        self._diag_due: float | None = None
        self._last_a = None
        self._last_flush = clock.now()
        self.published = {"evidence": 0, "joints": 0, "events": 0, "diagnostics": 0}

    # ----------------------------------------------------------------------------------------- setup
    @property
    def port(self) -> int | None:
        return None if self.server is None else int(self.server.port)

    @property
    def clients(self) -> int:
        """Clients subscribed to the events channel now."""
        return len(self.listener.subscribed)

    def attach(self, monitor) -> LivePublisher:
        if self._due is not None:  # the last monitor's tick, read while its scorer is still that tick's
            self._take_due()
        self.monitor = monitor
        self.scorer = monitor.scorer
        monitor.on_tick = self.on_tick
        asm = monitor.config.assembler  # the channels are advertised now, before the first tick
        self._make_layout(tuple(asm.limbs), int(asm.n_channels))
        return self

    def _make_layout(self, limbs: tuple[Limb, ...], n_ch: int) -> None:
        import foxglove

        names = self._channel_names(n_ch)
        for c in names:
            if not c.replace("_", "").isalnum():
                raise InputError(f"channel name {c!r} cannot be a JSON key of the live view")
        if self._layout is not None and self._layout[2] == names and self._layout[0] == limbs:
            return
        if self.evidence is not None:  # another layout (a followed file's first record): advertised anew
            self.evidence.close()
            self.joints.close()
        self.evidence = foxglove.Channel(EVIDENCE_TOPIC, schema=_evidence_schema(limbs), context=self.ctx)
        self.joints = foxglove.Channel(JOINTS_TOPIC, schema=_joints_schema(limbs, names), context=self.ctx)
        self._ev_log = self.evidence.base.log  # the SDK's own call (bytes, log time): no wrapper on the tick
        self._jt_log = self.joints.base.log
        # One %-format per message, numbers as %.6g (time as %.10g): NaN and infinities come out as nan / inf,
        # replaced by null afterwards, which is safe while no key or string of the message holds those letters
        ev_parts = ",".join(
            f'"{lb.name}":{{"evidence":%.6g,"score":%.6g,"tick_score":%.6g,"threshold":%.6g,"present":%s}}'
            for lb in limbs)
        self._ev_tmpl = ('{"time_ms":%.10g,"epoch":%d,"statistic":%.6g,"verdict":%s,"confidence":%.6g,"fault":%s,'
                         '"recovery_gait":%s,"limbs":{' + ev_parts + "}}")
        jt = ",".join(f'"{lb.name}":{{' + ",".join(f'"{c}":%.6g' for c in names) + "}" for lb in limbs)
        self._jt_tmpl = '{"time_ms":%.10g,"limbs":{' + jt + "}}"
        self._jt_safe = not any(w in self._jt_tmpl for w in ("nan", "inf"))
        self._codes = [lb.code for lb in limbs]
        self._layout = (limbs, n_ch, names)
        self._strings: dict = {}

    def _channel_names(self, n: int) -> list[str]:
        src = getattr(self.monitor, "_source", None)
        chans = getattr(src, "channels", None)
        if chans is not None and len(chans) == n:
            return [c.name if hasattr(c, "name") else str(c) for c in chans]
        from limbwatch.logs import FIELDS

        if len(FIELDS) - 2 == n:  # a text capture: the gait log's channels
            return list(FIELDS[2:])
        return [f"ch{k}" for k in range(n)]

    # ------------------------------------------------------------------------------------------ tick
    def on_tick(self, tick, a, events) -> None:
        """The monitor's hook: notes the tick (every ``stride``-th) and the monitor's verdict; the scorer's evidence
        and the tick's values are read by :meth:`after` (or by the monitor's ``before_scorer`` hook, set here,
        when the scorer would change first: a caller that never calls :meth:`after`), formatted and published
        there (or every ``max_pending`` ticks)."""
        self._last_a = a
        t = tick.time_ms
        if t - self._last_diag_ms >= self.diagnostics_every_ms:
            self._last_diag_ms = t
            self._diag_due = t
        self._n += 1
        cfg = self.monitor.config
        if cfg is not self._stride_of:  # the stream's rate is known (or changed)
            self._stride_of = cfg
            self._stride = max(1, math.ceil(cfg.assembler.rate_hz / self.publish_hz - 1e-9))
        if self._n % self._stride:
            return
        m = self.monitor
        if self._due is not None:  # (a monitor without the before_scorer hook: read the last one now)
            self._take_due()
        # the scorer's state is read later (after(), or the monitor's before_scorer hook if the scorer would
        # change first): the monitor's own numbers now
        self._due = (tick, a, m.assembler.epoch_, m.verdict_, m.fault_)
        m.before_scorer = self._take_due

    def _capture(self, tick, a, epoch, v, fault) -> None:
        """Copy the tick's numbers into ``_pending``: the scorer's state, still this tick's (the tick's arrays are
        never changed after it is scored: every source makes fresh ones)."""
        t = tick.time_ms
        lay = self._layout
        if lay is None or lay[0] != tick.limbs or lay[1] != tick.values.shape[1]:
            self._make_layout(tuple(tick.limbs), int(np.shape(tick.values)[1]))
        ns = int(t * 1e6) if t > 0 else 0
        sc = self.scorer
        st = getattr(sc, "_state", None)
        pres = tick.present
        pres = pres.tolist() if isinstance(pres, np.ndarray) else list(pres)
        args = [t, epoch, 0.0]
        if st is not None and st.post is not None:
            ev = st.evidence
            post, ssum, n, thr = st.post.tolist(), ev.sum_score.tolist(), ev.n_scored.tolist(), sc._thr.tolist()
            last = st.s.tolist() if st.s is not None else None
            nan = math.nan
            limb_args = []
            for j, c in enumerate(self._codes):
                k = n[c]
                limb_args += (post[c], ssum[c] / k if k else nan, last[c] if last is not None else nan, thr[c],
                              "true" if pres[j] else "false")
            args[2] = sc.statistic()  # the Diagnoser's own (the rules' test or the evidence arbiter's)
        else:  # another scorer: what its assessment says
            per = a.per_limb
            limb_args = []
            for j, lb in enumerate(tick.limbs):
                e = per.get(lb)
                limb_args += (math.nan, e.score if e is not None else math.nan, math.nan, math.nan,
                              "true" if pres[j] else "false")
            args[2] = sc.statistic() if hasattr(sc, "statistic") else math.nan
        key = (v, fault)
        strs = self._strings.get(key)
        if strs is None:
            from limbwatch.verdict import fault_label, recovery_gait

            strs = (json.dumps(None if v is None else str(v)), json.dumps(fault_label(v, fault) if v else None),
                    json.dumps(None if v is None else str(recovery_gait(v, fault))))
            self._strings[key] = strs
        vals = tick.values
        vals = vals.ravel().tolist() if isinstance(vals, np.ndarray) else np.ravel(vals).tolist()
        self._pending.append((ns, args, strs, a.confidence, limb_args, vals))

    def _take_due(self) -> None:
        """Capture the tick :meth:`on_tick` left (before the scorer changes: the monitor's ``before_scorer``)."""
        due = self._due
        if due is not None:
            self._due = None
            self.monitor.before_scorer = None
            self._capture(*due)
            if len(self._pending) >= self.max_pending:  # a caller that never calls after(): publish here
                self._publish_pending()

    def _publish_pending(self) -> None:
        """Format and log the ticks captured since the last call (in their order, each with its own log time)."""
        pending, self._pending = self._pending, []
        ev_log, jt_log, ev_tmpl, jt_tmpl = self._ev_log, self._jt_log, self._ev_tmpl, self._jt_tmpl
        for ns, args, strs, conf, limb_args, vals in pending:
            msg = ev_tmpl % (*args, strs[0], conf, strs[1], strs[2], *limb_args)
            if "nan" in msg or "inf" in msg:
                msg = msg.replace("-inf", "null").replace("inf", "null").replace("nan", "null")
            ev_log(msg.encode(), ns)
            msg = jt_tmpl % (args[0], *vals)
            if "nan" in msg or "inf" in msg:
                if self._jt_safe:
                    msg = msg.replace("-inf", "null").replace("inf", "null").replace("nan", "null")
                else:
                    msg = jt_tmpl.replace("%.6g", "%s").replace("%.10g", "%s") % (_number_text(args[0]),
                                                                                   *_numbers(vals))
            jt_log(msg.encode(), ns)
        self.published["evidence"] += len(pending)
        self.published["joints"] += len(pending)

    # ---------------------------------------------------------------------------------------- events
    def event(self, ev) -> None:
        """One event of the monitor (the ``--jsonl`` object on ``/limbwatch/events``) and its diagnostics."""
        if ev.status is not None:
            return
        self._take_due()
        if self._pending:  # the ticks before it first
            self._publish_pending()
        d = ev.to_json()
        ns = int(ev.time_ms * 1e6) if ev.time_ms is not None and ev.time_ms > 0 else 0
        self.events.log(json.dumps(d, allow_nan=False), log_time=ns)
        self.published["events"] += 1
        if ev.time_ms is not None:
            self._diagnostics(float(ev.time_ms), ev.verdict)

    def after(self) -> None:
        """Deferred work, off the tick's path: the captured ticks' messages, the ``/diagnostics`` snapshot due,
        and the MCAP flush once a second."""
        self._take_due()
        if self._pending:
            self._publish_pending()
        if self._diag_due is not None:
            t, self._diag_due = self._diag_due, None
            self._diagnostics(t, None)
        if self.mcap is not None:
            now = self.clock.now()
            if now - self._last_flush >= self.flush_every_s:
                self._last_flush = now
                self.mcap.flush()

    def _diagnostics(self, time_ms: float, verdict) -> None:
        if self.monitor is None:
            return
        from limbwatch.diagnostics import statuses
        from limbwatch.stream.joints import monitor_snapshot

        snap = monitor_snapshot(self.monitor, self.scorer, self._last_a, time_ms, verdict)
        ns = max(0, int(round(time_ms * 1e6)))
        msg = {"header": {"stamp": {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}, "frame_id": ""},
               "status": statuses(snap, hardware_id=self.hardware_id, limb_names=self.limb_names)}
        self.diagnostics.log(self._encode_diag(msg), log_time=ns)
        self.published["diagnostics"] += 1
        if self.ros2 is not None:
            self.ros2.publish(msg)

    def close(self) -> None:
        """Finish the MCAP file (summary, footer), stop the server, leave the bus."""
        if getattr(self, "_due", None) is not None and self.monitor is not None:
            self._take_due()
        if getattr(self, "_pending", None) and self.evidence is not None:
            self._publish_pending()
        if self.mcap is not None:
            self.mcap.close()
            self.mcap = None
        if getattr(self, "server", None) is not None:
            if self.clients:  # the server's threads send what is queued: the last tick reaches the viewers
                self.clock.sleep(self.drain_s)
            self.server.stop()
            self.server = None
        if getattr(self, "ros2", None) is not None:
            self.ros2.close()
            self.ros2 = None


# --------------------------------------------------------------------------------------------- replay
class RealtimeSource:
    """A replay at the recording's own speed: each record is held until its controller time, relative to the
    first record's, has passed on ``clock`` (``speed`` times as fast). Time going backwards (a controller
    reset) re-anchors; other items pass at once. The inner source's attributes (layout) are its own."""

    def __init__(self, inner, clock, *, speed: float = 1.0):
        if not speed > 0:
            raise InputError(f"replay speed must be positive, got {speed}")
        self.inner = inner
        self.clock = clock
        self.speed = float(speed)

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def __iter__(self):
        from limbwatch.logs import Record

        t0 = w0 = last = None
        for item in self.inner:
            if isinstance(item, Record):
                t = float(item.time_ms)
                if t0 is None or t < last - 1000.0:
                    t0, w0 = t, self.clock.now()
                last = t
                wait = w0 + (t - t0) / 1000.0 / self.speed - self.clock.now()
                if wait > 0:
                    self.clock.sleep(wait)
            yield item


# --------------------------------------------------------------------------------------------- reading
def read_live_mcap(path: str | Path) -> tuple[list[tuple[str, int, bytes]], bool]:
    """``([(topic, log_time ns, data)], finished)`` of an MCAP file that may still be growing or was cut
    (a killed writer): every message of its complete records, read in order; ``finished``: it has its footer."""
    import io

    from mcap.exceptions import EndOfFile
    from mcap.records import Channel, Footer, Message
    from mcap.stream_reader import StreamReader

    from limbwatch.stream.joints import _complete_records

    data = Path(path).read_bytes()
    end = _complete_records(data, 8) if len(data) >= 8 else 0
    chans: dict[int, str] = {}
    out = []
    finished = False
    reader = StreamReader(io.BytesIO(data[:end]), skip_magic=False, validate_crcs=True)
    try:
        for rec in reader.records:
            if isinstance(rec, Channel):
                chans[rec.id] = rec.topic
            elif isinstance(rec, Message):
                out.append((chans.get(rec.channel_id, "?"), rec.log_time, rec.data))
            elif isinstance(rec, Footer):
                finished = True
                break
    except EndOfFile:
        pass
    return out, finished


__all__ = ["DIAGNOSTICS_TOPIC", "EVENTS_TOPIC", "EVIDENCE_TOPIC", "JOINTS_TOPIC", "LivePublisher", "RealtimeSource",
           "Ros2Diagnostics", "SUBPROTOCOLS", "check_ros2", "parse_address", "read_live_mcap"]
