"""The online monitor (issues 6, 14): per-tick latency of ``Monitor.update_one``, replay throughput, and the
default model's batch scoring against PyOD's, one core.

Latency: each call of ``Monitor.update_one`` on the ticks of a mid-run fault trial
(stand, pronk, lose a limb, pronk on), timed alone with ``perf_counter_ns``; p50, p99
and the maximum over all ticks, for the default model and ``paper`` (each with its
Diagnoser, calibrated on the validation trials) and, for the monitor's own cost, a
scorer that does nothing. Goal: p99 < 1 ms (beside a 1 kHz control loop); issue 14: p99 <= 100 us
for the default model + Diagnoser (a robot's computer is several times slower than this one).
Before / after in one run: the default model's Diagnoser also runs as it was before the tail fix
(the forests' node walk and the per-tick step of commit 310aabc) and with its previous NumPy
per-tick step (:class:`limbwatch.diagnose._reference.NumpyReferenceDiagnoser`, the forest's
NumPy walk included), on the same ticks; the scorers take turns, one pass each per round.
Batch scoring: one limb's forest (PyOD ``IForest``, 100 trees, 256 samples a tree) scores the
same samples with limbwatch's compiled level-order walk (``_Forest.score``), the node walk it
replaced, the previous NumPy walk (``_Forest.score_numpy``) and PyOD's own
``decision_function``; samples per second.
Throughput: the whole path from text lines (parse, tick assembly, scoring, events),
ticks per second on one core. The models are trained here on the synthetic stand-in
gait (:mod:`limbwatch.detect._synthetic`): latency does not depend on what was learned.
Live view (issue 31): ``update_one`` of the default model + Diagnoser without the Foxglove server, with it
(a real client subscribed to every channel, in another process) and with the live MCAP recording too, the
three taking turns; and a 500 Hz stream paced on the wall clock with both on. ``BENCH_STREAM_ONLY=live``
runs that section alone (``BENCH_STREAM_ONLY=live python benchmarks/run.py --splice --only bench_stream``).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

try:
    from benchmarks.common import Section, pin_one_core, timeit
except ImportError:  # run as a script
    from common import Section, pin_one_core, timeit

from limbwatch.limbs import ARRAY_ORDER, Condition
from limbwatch.verdict import Assessment, Tick, Verdict


class _NullScorer:
    def reset(self) -> None:
        pass

    def update_one(self, tick: Tick) -> Assessment:
        return Assessment(Verdict.N, 1.0, time_ms=tick.time_ms)


def _before_tail_fix():
    """The default model's Diagnoser as it was before issue 14's tail fix (commit 310aabc): the forests' node
    walk (16-byte records, 2.3 MB for 4 x 100 trees) and the per-tick step of then (a NumPy mask, ``z_of``
    through reshape and copy, the scores and z of an ungated tick made afresh). Its results are the
    same (tests/test_fast_path.py); only the time differs. The monitor's own per-tick code is today's."""
    from limbwatch.detect.models.baselines import _ForestStream
    from limbwatch.diagnose import Diagnoser
    from limbwatch.diagnose._kernels import tick_inputs

    class BeforeTailFix(Diagnoser):
        def _stream_scorer(self):
            if self._scorer is None:
                super()._stream_scorer()
                self._scorer = _ForestStream(self.detector.forests_, walk="node")
            return self._scorer

        def update_one(self, tick: Tick) -> Assessment:  # verbatim as of 310aabc
            scorer = self._scorer if self._scorer is not None else self._stream_scorer()
            st = self._state if self._state is not None else self.stream_state
            if st.vals is None:
                st.vals = np.full((4, len(self._ch_idx)), np.nan)
                st.pres = np.zeros(4, dtype=np.bool_)
                st.vel = np.zeros(4)
            if tick.limbs is not st.limbs:
                st.limbs = tick.limbs
                st.codes = np.asarray([lb.code for lb in tick.limbs], dtype=np.int64)
            vals, pres, active = st.vals, st.pres, self.normaliser_.active_
            st.pres_pos, st.pres_n, ok_share = tick_inputs(
                np.asarray(tick.values, dtype=np.float64), np.asarray(tick.present, dtype=np.bool_), st.codes,
                self._ch_idx, self._vel_idx, vals, pres, st.vel, st.pres_ring, st.pres_count, st.pres_pos,
                st.pres_n, active, float(self.config.min_present_share))
            gate = st.gate.step(st.vel, pres)
            s = np.asarray(scorer.score(vals, pres, gate), dtype=np.float64)
            if gate:
                s[~active] = np.nan
            else:
                s = np.full(4, np.nan)
            z = self.z_of(s)
            t = float(tick.time_ms)
            v, conf = self._advance(s, z, gate, ok_share, t)
            return Assessment(verdict=v, confidence=conf, per_limb=st.evidence.summary(active), time_ms=t)

    return BeforeTailFix


def _features(small: bool):
    from limbwatch.dataset import TrialInfo
    from limbwatch.detect._synthetic import synthetic_trial
    from limbwatch.detect.features import trial_features

    n_train, n_val, dur = (4, 3, 20.0) if small else (12, 6, 40.0)
    faults = [Condition.LF, Condition.RF, Condition.LB, Condition.RB]

    def feats(cond, k, fault_s=None):
        info = TrialInfo(path=Path(f"{cond.value}_{k}.txt"), condition=cond,
                         fault_time_ms=None if fault_s is None else 1000.0 + 1000.0 * fault_s)
        return trial_features(synthetic_trial(cond, seed=k, duration_s=dur, fault_time_s=fault_s), info)

    train = [feats(Condition.N, i) for i in range(n_train)] + [feats(c, 500 + i) for i, c in enumerate(faults)]
    val = ([feats(Condition.N, 1000 + i) for i in range(n_val)] + [feats(c, 1500 + i) for i, c in enumerate(faults)]
           + [feats(c, 1600 + i, dur / 2) for i, c in enumerate(faults)])
    return train, val


def _scorer(name: str, train, val, small: bool):
    from limbwatch.detect.registry import get_detector_class
    from limbwatch.diagnose import Diagnoser

    cls = get_detector_class(name)
    cfg = cls.config_class(epochs=3) if small and "epochs" in cls.config_class.__dataclass_fields__ else None
    det = cls(cfg).fit(train, val)
    return Diagnoser(det).fit(train, val=val)


def _ticks(seconds: float) -> tuple[list[Tick], list[str]]:
    from limbwatch.detect._synthetic import synthetic_trial
    from limbwatch.logs import format_log_lines

    tr = synthetic_trial(Condition.RB, seed=777, duration_s=seconds, fault_time_s=seconds / 2)
    g = tr.grid()
    assert g.limbs == tuple(ARRAY_ORDER)
    ticks = list(g.ticks())
    return ticks, format_log_lines(tr)


def _latency(scorer, ticks: list[Tick], repeats: int, gait=None) -> tuple[np.ndarray, np.ndarray]:
    """Per call, ms: wall time (``perf_counter``) and this thread's CPU time (``thread_time``).

    On a shared machine the wall time's tail is the scheduler's (another process runs
    for a time slice); the CPU time is what the call itself costs.
    """
    from limbwatch.stream import ManualClock, Monitor

    wall, cpu = [], []
    pc, tc = time.perf_counter_ns, time.thread_time_ns
    for _ in range(repeats):
        m = Monitor(scorer, clock=ManualClock())
        if gait is not None:
            m.set_gait(gait)
        for tk in ticks:
            c0 = tc()
            t0 = pc()
            m.update_one(tk)
            t1 = pc()
            c1 = tc()
            wall.append(t1 - t0)
            cpu.append(c1 - c0)
    return np.asarray(wall, dtype=np.float64) / 1e6, np.asarray(cpu, dtype=np.float64) / 1e6


def run(small: bool = False) -> list[Section]:
    pin_one_core()
    try:
        from threadpoolctl import threadpool_limits

        with threadpool_limits(1):
            return _run(small)
    except ImportError:
        return _run(small)


def _run(small: bool) -> list[Section]:
    if os.environ.get("BENCH_STREAM_ONLY") == "live":  # the live view's section alone (spliced on its own)
        return [_live_section(small)]
    from limbwatch.workflow.defaults import DEFAULT_MODEL
    from limbwatch.stream import IterSource, ManualClock, Monitor

    sec = Section("Online monitor: per-tick latency and replay throughput (one core)")
    train, val = _features(small)
    seconds = 30.0 if small else 120.0
    ticks, lines = _ticks(seconds)
    repeats = 1 if small else 3
    from limbwatch.diagnose._reference import NumpyReferenceDiagnoser

    from limbwatch.verdict import Gait

    scorers = {"no-op scorer (the monitor alone)": _NullScorer()}
    gaits: dict = {}
    for name in dict.fromkeys([DEFAULT_MODEL, "paper"]):
        t0 = time.perf_counter()
        scorers[f"{name} + Diagnoser"] = _scorer(name, train, val, small)
        sec.notes.append(f"`{name}` trained and calibrated on the synthetic stand-in in "
                         f"{time.perf_counter() - t0:.1f} s ({'3 epochs, ' if small else ''}"
                         f"{len(train)} training, {len(val)} validation trials).")
        if name == DEFAULT_MODEL:
            d = scorers[f"{name} + Diagnoser"]
            scorers[f"{name} + Diagnoser, before the tail fix (node walk, step of 310aabc)"] = \
                _before_tail_fix().from_dict(d.detector, d.to_dict())
            scorers[f"{name} + Diagnoser, previous NumPy step (before issue 14)"] = NumpyReferenceDiagnoser.of(d)
            if d.ceiling_ is not None:  # issue 13's current ceiling (rule 10): its cost, side by side
                off = type(d).from_dict(d.detector, d.to_dict())
                off.ceiling_ = None
                off.reset()
                scorers[f"{name} + Diagnoser, without the current ceiling (rule 10)"] = off
            sec.notes.append(f"The current ceiling (rule 10) is {'on' if d.ceiling_ is not None else 'off: no levels'} "
                             f"in `{name} + Diagnoser`.")
            told = f"{name} + Diagnoser, told the pronk (loss signature on, as in the closed loop)"
            scorers[told] = d
            gaits[told] = Gait.PRONK
    for label, sc in scorers.items():  # compile / warm up outside the timing
        m = Monitor(sc, clock=ManualClock())
        if label in gaits:
            m.set_gait(gaits[label])
        for tk in ticks[:5]:
            m.update_one(tk)
    rows = []
    # the scorers take turns, one pass over the trial each per round, so that a change in the machine's load
    # falls on all of them alike (before / after in one run)
    timed = {label: ([], []) for label in scorers}
    for _ in range(repeats):
        for label, sc in scorers.items():
            w, c = _latency(sc, ticks, 1, gaits.get(label))
            timed[label][0].append(w)
            timed[label][1].append(c)
    for label, sc in scorers.items():
        wall, cpu = (np.concatenate(x) for x in timed[label])
        p50, p99, mx = np.percentile(wall, 50), np.percentile(wall, 99), wall.max()
        c50, c99 = np.percentile(cpu, 50), np.percentile(cpu, 99)
        sec.add(f"update_one p50, {label}", p50 * 1000, "us", note="wall")
        sec.add(f"update_one p99, {label}", p99 * 1000, "us", note="wall (includes other processes' time slices); "
                "goal (issue 14): p99 <= 100 us for the default model + Diagnoser")
        sec.add(f"update_one p99 CPU, {label}", c99 * 1000, "us", note="this thread's CPU time per call")
        holder = {}

        def replay(sc=sc, gait=gaits.get(label)):
            m = Monitor(sc, clock=ManualClock())
            if gait is not None:
                m.set_gait(gait)
            c0 = time.process_time()
            holder["events"] = sum(1 for _ in m.run(IterSource(lines)))
            holder["cpu_s"] = time.process_time() - c0
            holder["ticks"] = m.stats.ticks

        t = timeit(replay, repeats=repeats, warmup=0)
        tps = holder["ticks"] / t.median_s
        tps_cpu = holder["ticks"] / holder["cpu_s"]
        sec.add(f"replay throughput, {label}", tps, "ticks/s", t.spread,
                f"wall, {tps / 60:.0f}x real time; {tps_cpu:,.0f} ticks per CPU-second; "
                "lines -> parse -> ticks -> scorer -> events")
        rows.append([label, p50 * 1000, p99 * 1000, mx * 1000, c50 * 1000, c99 * 1000, tps, tps_cpu,
                     f"{tps / 60:.0f}x"])
    sec.table(f"Per tick, {len(ticks)} ticks of a mid-run RB fault trial ({seconds:.0f} s at 60 Hz) x {repeats}; "
              "wall and CPU time per call",
              ["scorer", "p50 us", "p99 us", "max us", "CPU p50 us", "CPU p99 us", "replay ticks/s",
               "ticks/CPU-s", "vs real time"], rows)
    try:
        sec.notes.append(f"Load average while measuring (2 cores): {', '.join(f'{x:.1f}' for x in os.getloadavg())}: "
                         "a p99 above the p50 by far is other processes' time slices and the caches they leave cold.")
    except OSError:
        pass
    return [sec, _batch_section(small), _live_section(small)]


def _batch_section(small: bool) -> Section:
    """The default model's batch scoring: compiled walk, previous NumPy walk, PyOD's scorer; one forest."""
    from pyod.models.iforest import IForest

    from limbwatch.detect.models.baselines import IForestConfig, _Forest

    sec = Section("Default model (iforest): batch scoring, limbwatch vs PyOD on the same forest (one core)")
    cfg = IForestConfig()
    rng = np.random.default_rng(0)
    x = rng.normal(size=(20_000, 4))
    clf = IForest(n_estimators=cfg.n_estimators, max_samples=cfg.max_samples, random_state=0, n_jobs=1).fit(x)
    forest = _Forest.from_sklearn(clf.detector_)
    n = 20_000 if small else 100_000
    probe = rng.normal(scale=1.5, size=(n, 4))
    forest.score(probe[:10])  # compile (cached on disk after the first run)
    from limbwatch.detect.models._forest_kernels import forest_scores

    def node_walk():  # the walk before the level-order layout (commit 310aabc)
        out = np.empty(len(probe))
        forest_scores(np.ascontiguousarray(probe, dtype=np.float32), *forest.walk_, forest.denom, out)
        return out

    node_walk()
    a, b = forest.score(probe), forest.score_numpy(probe)
    assert np.array_equal(a, node_walk())
    c = -clf.detector_.score_samples(probe)
    sec.notes.append(f"Same scores: compiled vs NumPy walk max |diff| {np.max(np.abs(a - b)):.1e}, vs scikit-learn's "
                     f"-score_samples {np.max(np.abs(a - c)):.1e} ({n:,} samples, {cfg.n_estimators} trees).")
    rows = []
    reps = 3 if small else 5
    for label, fn in (("limbwatch `_Forest.score` (compiled level-order walk)", lambda: forest.score(probe)),
                      ("limbwatch node walk (compiled, before the level-order layout)", node_walk),
                      ("limbwatch `_Forest.score_numpy` (previous NumPy walk)", lambda: forest.score_numpy(probe)),
                      ("PyOD `IForest.decision_function`", lambda: clf.decision_function(probe))):
        t = timeit(fn, repeats=reps, warmup=1)
        sps = n / t.median_s
        sec.add(f"batch scoring, {label}", sps, "samples/s", t.spread)
        rows.append([label, sps, t.median_s * 1000])
    base = rows[3][1]
    for r in rows:
        r.append(f"{r[1] / base:.2f}x")
    sec.table(f"{n:,} samples of 4 channels, one forest; median of {reps}", ["scorer", "samples/s", "ms", "vs PyOD"],
              rows)
    return sec


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--small", action="store_true")
    run(ap.parse_args().small)


# --------------------------------------------------------------------------------------------- issue 31
#: The live view's client: a real WebSocket client (``websockets``) in its own process, subscribed to every
#: channel, reading everything; prints what it received per topic when the server goes away.
_CLIENT = r"""
import json, struct, sys
from websockets.sync.client import connect
from websockets.exceptions import ConnectionClosed
with connect(f"ws://127.0.0.1:{sys.argv[1]}", subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"],
             max_size=None) as ws:
    ws.recv(timeout=30)
    chans = {}
    while len(chans) < 4:
        m = json.loads(ws.recv(timeout=30))
        chans.update({c["id"]: c["topic"] for c in m.get("channels", [])})
    ids = sorted(chans, key=lambda c: chans[c] == "/limbwatch/events")  # the events channel last
    ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": c, "channelId": c} for c in ids]}))
    n = {}
    try:
        while True:
            m = ws.recv(timeout=120)
            if isinstance(m, bytes):
                t = chans[struct.unpack_from("<I", m, 1)[0]]
                n[t] = n.get(t, 0) + 1
    except (ConnectionClosed, TimeoutError):
        pass
print(json.dumps(n))
"""


def _client(port: int):
    import subprocess
    import sys

    def other_core():  # the client is not the monitor's machine: keep it off the monitor's core where there is one
        try:
            cores = os.sched_getaffinity(0)
            all_cores = set(range(os.cpu_count() or 1))
            if len(all_cores) > 1:
                os.sched_setaffinity(0, all_cores - cores or all_cores)
        except (AttributeError, OSError):
            pass

    return subprocess.Popen([sys.executable, "-c", _CLIENT, str(port)], stdout=subprocess.PIPE, text=True,
                            preexec_fn=other_core)


def _EagerPublisher(**kw):
    """The live view as it was before its hook left the scorer's evidence to ``after()``: read in ``on_tick``."""
    from limbwatch.stream.live import LivePublisher

    class Eager(LivePublisher):
        def on_tick(self, tick, a, events) -> None:
            super().on_tick(tick, a, events)
            self._take_due()

    return Eager(**kw)


def _place_sdk_threads(off: bool) -> None:
    """foxglove-sdk's threads off the loop's core (``keep_sdk_threads_off_my_cores``), or back on every core."""
    from limbwatch.stream.live import keep_sdk_threads_off_my_cores

    if off:
        keep_sdk_threads_off_my_cores()
        return
    every = set(range(os.cpu_count() or 1))
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/comm") as f:
                if f.read().startswith("tokio-rt-worker"):
                    os.sched_setaffinity(int(tid), every)
        except OSError:
            pass


def _hook_cost(scorer, ticks, pub) -> np.ndarray:
    """The live view's hook alone (``on_tick``, inside ``update_one``) on the publishing ticks of one monitor pass,
    its wall time per call in us (the loop calls the events and ``after()`` as the monitor does)."""
    from limbwatch.stream import ManualClock, Monitor, MonitorConfig
    from limbwatch.stream.assembler import AssemblerConfig

    m = Monitor(scorer, clock=ManualClock(), config=MonitorConfig(assembler=AssemblerConfig(rate_hz=60.0)))
    pub.attach(m)
    hook, pc, out = m.on_tick, time.perf_counter_ns, []

    def timed(tick, a, events):
        t0 = pc()
        hook(tick, a, events)
        t1 = pc()
        if pub._n % pub._stride == 0:
            out.append(t1 - t0)
    m.on_tick = timed
    for tk in ticks:
        m.update_one(tk)
        for e in m.last_events:
            pub.event(e)
        pub.after()
    return np.asarray(out) / 1000.0


def _live_pass(scorer, ticks, pub=None, rate_hz: float = 60.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One pass of the monitor over ``ticks``, per tick in ms: update_one's wall time, the deferred work's
    (events and ``after``), and update_one's CPU time (this thread's)."""
    from limbwatch.stream import ManualClock, Monitor, MonitorConfig
    from limbwatch.stream.assembler import AssemblerConfig

    m = Monitor(scorer, clock=ManualClock(), config=MonitorConfig(assembler=AssemblerConfig(rate_hz=rate_hz)))
    if pub is not None:
        pub.attach(m)
    pc, tc = time.perf_counter_ns, time.thread_time_ns
    upd, rest, cpu = np.empty(len(ticks)), np.empty(len(ticks)), np.empty(len(ticks))
    for k, tk in enumerate(ticks):
        c0 = tc()
        t0 = pc()
        m.update_one(tk)
        t1 = pc()
        cpu[k] = tc() - c0
        if pub is not None:
            for e in m.last_events:
                pub.event(e)
            pub.after()
        rest[k] = pc() - t1
        upd[k] = t1 - t0
    return upd / 1e6, rest / 1e6, cpu / 1e6


def _live_section(small: bool) -> Section:
    import tempfile

    from limbwatch.detect._synthetic import synthetic_trial
    from limbwatch.stream import MonotonicClock
    from limbwatch.stream.live import LivePublisher
    from limbwatch.workflow.defaults import DEFAULT_MODEL

    sec = Section("Live view (issue 31): update_one with and without the Foxglove server (one core)")
    train, val = _features(True)  # the small training set: the cost of a tick does not depend on what was learned
    d = _scorer(DEFAULT_MODEL, train, val, True)
    seconds = 30.0 if small else 120.0
    ticks, _ = _ticks(seconds)
    tr500 = synthetic_trial(Condition.RB, seed=778, rate_hz=500.0, duration_s=10.0 if small else 20.0,
                            fault_time_s=5.0 if small else 10.0)
    ticks500 = list(tr500.grid().ticks())
    repeats = 2 if small else 5
    tmp = Path(tempfile.mkdtemp(prefix="bench-live-"))
    clock = MonotonicClock()
    # The server's threads (foxglove-sdk's runtime, made with the first server) are started with every core
    # allowed, as in a monitor process that nobody pinned; the monitor's loop (this thread) stays on its core.
    try:
        pinned = os.sched_getaffinity(0)
        os.sched_setaffinity(0, set(range(os.cpu_count() or 1)))
    except (AttributeError, OSError):
        pinned = None
    try:
        eager = _EagerPublisher(clock=clock, address=("127.0.0.1", 0))
        server = LivePublisher(clock=clock, address=("127.0.0.1", 0))
        recording = LivePublisher(clock=clock, address=("127.0.0.1", 0), record_mcap=tmp / "live.mcap")
    finally:
        if pinned is not None:
            os.sched_setaffinity(0, pinned)
    clients = [_client(server.port), _client(recording.port), _client(eager.port)]
    deadline = time.monotonic() + 120
    for pub in (server, recording, eager):
        _live_pass(d, ticks[:60], pub)  # the channels advertised (and the kernels compiled)
    while (server.clients < 1 or recording.clients < 1 or eager.clients < 1) and time.monotonic() < deadline:
        time.sleep(0.05)
    # (label, publisher, the SDK's threads kept off the loop's core)
    variants = {"without the server": (None, False),
                "with the server, the tick's numbers read in on_tick (before)": (eager, False),
                "with the server (a client subscribed to every channel)": (server, False),
                "with the server, its threads off the loop's core": (server, True),
                "with the server and the live MCAP recording": (recording, False),
                "with the server and the recording, their threads off the loop's core": (recording, True)}
    timed: dict = {k: ([], [], []) for k in variants}
    for _ in range(repeats):  # the variants take turns, one pass each per round
        for label, (pub, off) in variants.items():
            _place_sdk_threads(off)
            for x, y in zip(timed[label], _live_pass(d, ticks, pub)):
                x.append(y)
    _place_sdk_threads(False)
    hook = {"before": [], "now": []}
    for _ in range(repeats):
        hook["before"].append(_hook_cost(d, ticks, eager))
        hook["now"].append(_hook_cost(d, ticks, server))
    hb, hn = (np.concatenate(hook[k]) for k in ("before", "now"))
    sec.add("the live view's hook on a publishing tick (inside update_one), now", np.median(hn), "us",
            note=f"median of {len(hn)} calls (p99 {np.percentile(hn, 99):.1f}); before (the evidence read in the "
            f"hook): median {np.median(hb):.1f}, p99 {np.percentile(hb, 99):.1f} us, in the same run")
    rows = []
    base = None
    for label in variants:
        u, r, c = (np.concatenate(x) for x in timed[label])
        p50, p99, c99 = (np.percentile(x, q) * 1000 for x, q in ((u, 50), (u, 99), (c, 99)))
        if base is None:
            base = (p50, p99, c99)
        tot = u + r
        rows.append([label, p50, p99, p99 - base[1], c99, c99 - base[2], np.percentile(r, 99) * 1000,
                     np.percentile(tot, 99) * 1000, r.mean() * 1000])
        if variants[label][0] is not None:
            sec.add(f"update_one p99 added by the live view, {label}", p99 - base[1], "us",
                    note=f"wall p99 {p99:.1f} against {base[1]:.1f} us without (p50 {p50:.1f} against "
                    f"{base[0]:.1f}); CPU p99 {c99:.1f} against {base[2]:.1f} (added {c99 - base[2]:.1f}); "
                    "goal (issue 31): <= 20 us at 60 Hz")
    sec.table(f"Per tick, the default model + Diagnoser, {len(ticks)} ticks at 60 Hz x {repeats}, the variants "
              "taking turns; the per-tick channels at 30 Hz (every 2nd tick), /diagnostics every second of log "
              "time; deferred: the events and `after()` (the /diagnostics snapshot, the MCAP flush), off the "
              "verdict's path", ["variant", "update_one p50 us", "update_one p99 us", "p99 added us", "CPU p99 us",
                                 "CPU p99 added us", "deferred p99 us", "tick total p99 us", "deferred mean us"],
              rows)
    # 500 Hz: paced on the wall clock (a tick every 2 ms), the server and the recording on, for the whole trial
    pub = recording
    from limbwatch.stream import ManualClock, Monitor, MonitorConfig
    from limbwatch.stream.assembler import AssemblerConfig

    before = dict(pub.published)
    m = Monitor(d, clock=ManualClock(), config=MonitorConfig(assembler=AssemblerConfig(rate_hz=500.0)))
    pub.attach(m)
    period = 0.002
    late = []
    busy = 0.0
    cpu0 = time.thread_time()
    start = time.perf_counter()
    for k, tk in enumerate(ticks500):
        due = start + k * period
        now = time.perf_counter()
        if due > now:
            time.sleep(due - now)
        t0 = time.perf_counter()
        late.append(max(0.0, t0 - due))
        m.update_one(tk)
        for e in m.last_events:
            pub.event(e)
        pub.after()
        busy += time.perf_counter() - t0
    span = time.perf_counter() - start
    cpu_s = time.thread_time() - cpu0
    sent = {k: pub.published[k] - before[k] for k in before}
    for p in (server, recording, eager):
        p.close()
    got = [json.loads(c.communicate(timeout=120)[0] or "{}") for c in clients]
    lag = np.asarray(late) * 1000
    sec.add("500 Hz paced: ticks behind schedule at the end", lag[-1], "ms",
            note=f"{len(ticks500)} ticks in {span:.2f} s (due {len(ticks500) * period:.2f} s); lateness p99 "
            f"{np.percentile(lag, 99):.2f} ms, max {lag.max():.2f} ms; the loop busy {100 * busy / span:.0f}% "
            "of the time (update_one, events, after), server and recording on")
    sec.add("500 Hz: ticks per CPU-second of the monitor's loop, server and recording on", len(ticks500) / cpu_s,
            "ticks/s", note=f"update_one + events + after() on the paced run's {len(ticks500)} ticks, this thread's "
            f"CPU time ({cpu_s:.2f} s; the server's own threads not counted): {len(ticks500) / cpu_s / 500:.1f}x "
            "what 500 Hz needs")
    sec.add("500 Hz paced: per-tick channels published", sent["evidence"], "messages",
            note=f"every 10th tick (50 Hz) of {len(ticks500)}; the client received {got[1].get('/limbwatch/evidence', 0)} "
            f"of the recording run's {pub.published['evidence']} evidence messages in all, the other client "
            f"{got[0].get('/limbwatch/evidence', 0)} of {server.published['evidence']}")
    sec.notes.append("The model: the default (`iforest`) + Diagnoser trained on the small synthetic set (4 training, "
                     "3 validation trials) whatever `--small` says: a tick's cost does not depend on what was learned.")
    sec.notes.append("Reproduce this section alone: `BENCH_STREAM_ONLY=live python benchmarks/run.py --splice "
                     "--only bench_stream` (without the variable the module's other sections run too).")
    sec.notes.append("The server is foxglove-sdk's (Rust, its own threads, started with both cores allowed: the "
                     "monitor's loop alone is pinned to its core); each "
                     "client is a `websockets` client in its own process, off that core where there is another. "
                     "On a publishing tick `update_one` (the monitor's hook) only notes the tick; reading the "
                     "scorer's evidence and the tick's values, formatting the messages from fixed templates, "
                     "handing them to the sinks, the /diagnostics snapshot (a DiagnosticArray in CDR) and the "
                     "recording's chunk flush (once a second) run in `after()`, once the tick's events are out. "
                     "'before' reads the evidence in the hook, as the live view did until this change. 'Threads "
                     "off the loop's core': the SDK's threads (tokio-rt-worker) moved to the other core "
                     "(`limbwatch.stream.live.keep_sdk_threads_off_my_cores`, which LivePublisher calls when the "
                     "thread that makes it is pinned); the variants set the placement before each pass.")
    try:
        sec.notes.append(f"Load average while measuring (2 cores): {', '.join(f'{x:.1f}' for x in os.getloadavg())}.")
    except OSError:
        pass
    return sec
