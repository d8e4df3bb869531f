"""The stream machinery: tick assembly, stream faults, sources. A manual clock; no sleeping.

The scorer here is a test double (the stream, not the diagnosis, is under test): it
thresholds one channel, the mean alpha current of each limb over its last records.
"""

from __future__ import annotations

import os
import pty
import tty
from pathlib import Path

import numpy as np
import pytest

from limbwatch.limbs import ARRAY_ORDER, Limb
from limbwatch.logs import Record, format_log_lines, parse_line
from limbwatch.stream import (
    IDLE,
    AssemblerConfig,
    FollowSource,
    IterSource,
    Link,
    ManualClock,
    Monitor,
    MonitorConfig,
    SerialSource,
    TickAssembler,
)
from limbwatch.trial import Trial
from limbwatch.verdict import Assessment, Gait, Tick, Verdict

from helpers import synthetic_trial

ALPHA = 2  # current_alpha_A


class AlphaScorer:
    """Lost = the one limb whose mean alpha current over its last ``n`` records is below ``thr``.

    Absent limbs add nothing (it never fills in data). ``naive=True`` is a badly behaved
    scorer that reads a missing record as zero current: the monitor must not pass on its
    verdict about a silent limb.
    """

    def __init__(self, thr: float = 1.0, n: int = 10, naive: bool = False):
        self.thr, self.n, self.naive = thr, n, naive
        self.reset()

    def reset(self) -> None:
        self.hist = {lb: [] for lb in ARRAY_ORDER}
        self.seen: list[Tick] = []

    def update_one(self, tick: Tick) -> Assessment:
        self.seen.append(tick)
        for j, lb in enumerate(tick.limbs):
            if tick.present[j]:
                self.hist[lb].append(float(tick.values[j, ALPHA]))
            elif self.naive:
                self.hist[lb].append(0.0)
            self.hist[lb] = self.hist[lb][-self.n:]
        low = [lb for lb, h in self.hist.items() if len(h) == self.n and np.mean(h) < self.thr]
        v = Verdict.N if not low else Verdict.of(low[0]) if len(low) == 1 else Verdict.UNKNOWN
        return Assessment(v, 0.9, time_ms=tick.time_ms)


def fault_trial(lost: Limb | None = Limb.RB, fault_tick: int = 300, seed: int = 0) -> Trial:
    """The helpers' stand-pronk-stand trial; from ``fault_tick`` on, the lost limb carries no current."""
    tr, _ = synthetic_trial(seed=seed)
    g = tr.grid()
    v = g.values.copy()
    if lost is not None:
        v[fault_tick:, lost.code, ALPHA] = 0.2
    return Trial.from_arrays(g.t0_ms + 1000.0 * g.time_s, v)


def lines_of(trial: Trial) -> list[str]:
    return format_log_lines(trial, precision=4, header=True)


def rec(limb: Limb, t: float, alpha: float = 3.0) -> Record:
    return Record(limb, t, (0.2, 0.0, alpha, 2.0))


def run_monitor(items, scorer=None, config=MonitorConfig()):
    scorer = scorer or AlphaScorer()
    m = Monitor(scorer, clock=ManualClock(), config=config)
    return m, list(m.run(IterSource(items)))


def verdicts(events):
    return [(e.time_ms, e.verdict) for e in events if e.verdict is not None]


def faults(events, kind=None):
    return [e for e in events if e.sensor_fault and (kind is None or e.sensor_fault == kind)]


# ---------------------------------------------------------------------------- assembler

def test_ticks_assemble_in_any_order_and_with_jitter():
    asm = TickAssembler()
    out = []
    for t, order in ((1000.0, (2, 0, 3, 1)), (1016.7, (1, 3, 0, 2))):
        for k, code in enumerate(order):
            o = asm.add(rec(Limb.from_code(code), t + (k - 1.5), alpha=code))  # +-1.5 ms jitter
            out += o.ticks
            assert not o.anomalies
    assert len(out) == 2 and asm.pending_ticks == 0
    for tk in out:
        assert tk.present.all()
        assert list(tk.values[:, ALPHA]) == [0.0, 1.0, 2.0, 3.0]  # ARRAY_ORDER: the limb's own row


def test_missing_record_waits_in_controller_time_then_leaves_without_the_limb():
    cfg = AssemblerConfig()
    asm = TickAssembler(cfg)
    got = []
    for lb in (Limb.LF, Limb.LB, Limb.RF):  # RB's record of this tick never comes
        got += asm.add(rec(lb, 1000.0)).ticks
    assert got == []  # RB is expected: the tick waits
    t = 1000.0
    while not got:
        t += cfg.period_ms
        for lb in ARRAY_ORDER:
            got += asm.add(rec(lb, t)).ticks
    first = got[0]
    assert first.time_ms == 1000.0
    assert t - 1000.0 <= cfg.wait_ms + cfg.period_ms  # a bounded wait, in controller time
    assert list(first.present) == [True, True, True, False]
    assert np.isnan(first.values[ARRAY_ORDER.index(Limb.RB)]).all()  # nothing filled in


def test_a_silent_limb_is_not_waited_for():
    cfg = AssemblerConfig()
    asm = TickAssembler(cfg)
    ticks = []
    n = int(cfg.silent_after_ms / cfg.period_ms) + 10
    for k in range(n):
        for lb in (Limb.LF, Limb.LB, Limb.RF):
            ticks += asm.add(rec(lb, 1000.0 + k * cfg.period_ms)).ticks
    # once RB has been silent for silent_after_ms, each tick leaves as soon as the other three are in
    assert asm.pending_ticks == 0
    assert len(ticks) == n and not any(tk.present[3] for tk in ticks)


def test_duplicates_and_small_backward_steps_are_dropped_and_named():
    asm = TickAssembler()
    ticks, anomalies = [], []
    for t in (1000.0, 1016.7, 1016.7, 1033.3):  # the 1016.7 tick sent twice
        for lb in ARRAY_ORDER:
            o = asm.add(rec(lb, t))
            ticks += o.ticks
            anomalies += o.anomalies
    o = asm.add(rec(Limb.LB, 1020.0))  # LB steps back
    anomalies += o.anomalies
    assert [tk.time_ms for tk in ticks] == [1000.0, 1016.7, 1033.3]
    assert [(a.kind, a.limb) for a in anomalies] == [("duplicate", lb) for lb in ARRAY_ORDER] + [
        ("time_backwards", Limb.LB)]


def test_controller_reset_starts_a_new_epoch_and_a_lone_bad_timestamp_does_not():
    asm = TickAssembler()
    ticks, anomalies = [], []

    def feed(t, limbs=ARRAY_ORDER):
        for lb in limbs:
            o = asm.add(rec(lb, t))
            ticks.extend(o.ticks)
            anomalies.extend(o.anomalies)

    for k in range(5):
        feed(90_000.0 + k * 16.7)
    feed(99_000_000.0, (Limb.LF,))  # one garbled time stamp, far ahead
    feed(90_083.5)
    assert [a.kind for a in anomalies] == ["time_outlier"] and anomalies[0].limb is Limb.LF
    for k in range(3):  # the controller restarts its clock
        feed(20.0 + k * 16.7)
    assert [a.kind for a in anomalies] == ["time_outlier", "new_epoch"]
    assert asm.epoch_ == 1
    assert [tk.time_ms for tk in ticks[-4:]] == [90_083.5, 20.0, 36.7, 53.4]


# ---------------------------------------------------------------------------- monitor

def test_monitor_names_the_lost_limb_after_the_fault_and_not_before():
    tr = fault_trial(Limb.RB, fault_tick=300)
    m, events = run_monitor(lines_of(tr))
    v = verdicts(events)
    fault_ms = tr.t0_ms + 300 * 1000 / 60
    assert v[0][1] is Verdict.N and v[0][0] < fault_ms
    assert v[1][1] is Verdict.RB and fault_ms <= v[1][0] < fault_ms + 300
    assert events[1].recovery_gait is Gait.TRIPOD_NO_RB
    assert not faults(events)
    assert m.stats.ticks == tr.grid().n_ticks


def test_garbled_lines_are_sensor_faults_with_the_limb_and_change_nothing_else():
    tr = fault_trial(Limb.LF, fault_tick=300)
    clean = lines_of(tr)
    dirty = list(clean)
    for k in (50, 51, 600, 1400):  # cut a record of limb LB / RF mid-number, a burst of noise
        dirty[k] = dirty[k][: len(dirty[k]) // 2] + "\x07#x" + dirty[k][len(dirty[k]) // 2:]
    dirty.insert(900, "\x00\xff\xfe garbage on the wire")
    _, ev_clean = run_monitor(clean)
    m, ev_dirty = run_monitor(dirty)
    g = faults(ev_dirty, "garbled_input")
    assert len(faults(ev_dirty)) == len(g) >= 3
    limbs = {parse_line(clean[k]).limb for k in (50, 51, 600, 1400)}
    assert {e.limb for e in g if e.limb is not None} <= limbs and any(e.limb is None for e in g)
    assert sum(e.count for e in g) == 5 and all(0 < e.rate < 0.05 for e in g)
    # the four cut records are lost, the verdicts are the same
    assert [v for _, v in verdicts(ev_dirty)] == [v for _, v in verdicts(ev_clean)] == [Verdict.N, Verdict.LF]
    assert m.stats.records == len(clean) - 1 - 4


@pytest.mark.parametrize("silent_limb", [Limb.LB, Limb.RB])  # in the middle / last of a tick's records
def test_a_silent_limb_is_a_sensor_fault_and_the_scorer_gets_no_made_up_data(silent_limb):
    tr = fault_trial(None)
    lines = lines_of(tr)
    code = silent_limb.code
    silent = [ln for i, ln in enumerate(lines)
              if not (200 * 4 <= i < 400 * 4 and ln.startswith(f"{code},"))]  # LB says nothing for 200 ticks
    scorer = AlphaScorer()
    m, events = run_monitor(silent, scorer)
    s = faults(events)
    assert [(e.sensor_fault, e.limb) for e in s] == [("silent_limb", silent_limb), ("limb_resumed", silent_limb)]
    last_lb = max(parse_line(ln).time_ms for ln in silent[1:] if ln.startswith(f"{code},")
                  and parse_line(ln).time_ms < s[0].time_ms)
    assert 250 <= s[0].time_ms - last_lb < 250 + 1000 / 60  # the first tick past silent_limb_ms
    assert [v for _, v in verdicts(events)] == [Verdict.N]
    j = ARRAY_ORDER.index(silent_limb)
    absent = [tk for tk in scorer.seen if not tk.present[j]]
    assert 200 <= len(absent) <= 201  # the silence, and at most the tick it came back in
    assert all(np.isnan(tk.values[j]).all() for tk in absent)  # no made-up (held or interpolated) values
    assert all(tk.present[[i for i in range(4) if i != j]].all() for tk in absent)


def test_a_silent_limb_is_never_called_lost_even_by_a_scorer_that_would():
    lines = lines_of(fault_trial(None))
    silent = [ln for i, ln in enumerate(lines) if not (i >= 200 * 4 and ln.startswith(f"{Limb.RF.code},"))]
    _, events = run_monitor(silent, AlphaScorer(naive=True))
    v = verdicts(events)
    assert Verdict.RF not in [x for _, x in v]
    assert v[-1][1] is Verdict.UNKNOWN  # the data is too poor to judge: stand, do not switch gait
    assert [(e.sensor_fault, e.limb) for e in faults(events)] == [("silent_limb", Limb.RF)]
    # ... while a limb that does send records and loses its current is named
    _, events = run_monitor(lines_of(fault_trial(Limb.RF)), AlphaScorer(naive=True))
    assert [x for _, x in verdicts(events)] == [Verdict.N, Verdict.RF]


def test_controller_reset_is_reported_and_the_monitor_carries_on():
    tr = fault_trial(Limb.LB, fault_tick=300)
    lines = lines_of(tr)[1:]
    first, second = lines[: 250 * 4], lines[250 * 4:]
    shift = float(second[0].split(",")[1]) - 10.0
    rebased = []
    for ln in second:  # the controller restarts at 10 ms, mid-run
        f = ln.split(",")
        f[1] = f"{float(f[1]) - shift:.1f}"
        rebased.append(",".join(f))
    m, events = run_monitor(first + rebased)
    s = faults(events)
    assert [(e.sensor_fault, e.limb) for e in s] == [("time_backwards", None)]
    assert s[0].epoch == 1
    v = verdicts(events)
    assert [x for _, x in v] == [Verdict.N, Verdict.LB] and v[1][0] < 1000.0  # found in the new epoch
    assert m.stats.ticks == tr.grid().n_ticks


def test_a_late_burst_and_duplicate_ticks_give_the_same_verdicts():
    tr = fault_trial(Limb.RF, fault_tick=300)
    lines = lines_of(tr)
    # wall time: 0.4 s with nothing (IDLE), then 24 ticks at once; then a tick repeated by the link
    clock = ManualClock(on_sleep=None)
    items = []
    for i, ln in enumerate(lines):
        if i == 280 * 4:
            items += [IDLE] * 4
        items.append(ln)
    dup = lines[400 * 4 + 1: 401 * 4 + 1]
    items[400 * 4 + 1 + 4 + 4:400 * 4 + 1 + 4 + 4] = dup  # after them, the same four records again

    class Stepper(IterSource):  # 0.1 s of wall time per IDLE, none per line: a burst
        def __iter__(self):
            for it in super().__iter__():
                if it is IDLE:
                    clock.advance(0.1)
                yield it

    scorer = AlphaScorer()
    m = Monitor(scorer, clock=clock, config=MonitorConfig(stall_timeout_s=1.0))
    events = list(m.run(Stepper(items)))
    _, ref = run_monitor(lines)
    assert verdicts(events) == verdicts(ref)
    d = faults(events)
    assert {e.sensor_fault for e in d} == {"duplicate"} and {e.limb for e in d} == set(ARRAY_ORDER)
    assert len(scorer.seen) == tr.grid().n_ticks  # each tick scored once


def test_a_stall_flushes_the_waiting_tick_and_is_reported():
    clock = ManualClock()
    m = Monitor(AlphaScorer(), clock=clock)
    lines = lines_of(fault_trial(None))[1:41]
    events = []
    for ln in lines + ["0,5166.7,0.2,0.0,3.0,2.0"]:  # the last tick is cut short: only LF
        events += m.feed(ln)
    assert m.assembler.pending_ticks == 1
    clock.advance(1.5)
    events += m.feed(IDLE)
    assert m.assembler.pending_ticks == 0
    assert [e.sensor_fault for e in faults(events)] == ["stalled"]


def test_event_json_has_the_documented_keys():
    _, events = run_monitor(lines_of(fault_trial(Limb.LF)) + ["1,9999,bad"])
    v = events[1].to_json()
    assert {"time_ms", "verdict", "confidence", "recovery_gait"} <= set(v)
    assert v["verdict"] == "LF" and v["recovery_gait"] == "tripod_no_LF"
    s = faults(events)[0].to_json()
    assert s["sensor_fault"] == "garbled_input" and s["limb"] == "LB" and "verdict" not in s


# ---------------------------------------------------------------------------- sources

def test_follow_source_survives_truncation_rotation_and_removal(tmp_path: Path):
    path = tmp_path / "capture.txt"
    lines = [f"0,{1000 + 17 * k},0.2,0.0,3.0,2.0" for k in range(12)]
    steps = [
        lambda: path.write_text("\n".join(lines[0:2]) + "\n" + lines[2][:9]),  # a line half written
        lambda: path.open("a").write(lines[2][9:] + "\n"),
        lambda: path.write_text("\n".join(lines[3:5]) + "\n"),  # truncated and rewritten
        lambda: (path.rename(tmp_path / "old.txt"), path.write_text(lines[5] + "\n")),  # rotated
        lambda: path.unlink(),
        lambda: None,
        lambda: path.write_text("\n".join(lines[6:8]) + "\n"),  # back
    ]

    def on_sleep(clock, s):
        if steps:
            steps.pop(0)()

    clock = ManualClock(on_sleep=on_sleep)
    src = FollowSource(path, clock=clock, poll_s=0.1, stop_after_idle_s=1.0)
    items = [it for it in src if it is not IDLE]
    got = [it.decode() if isinstance(it, bytes) else (it.state, it.detail.split(": ")[-1]) for it in items]
    assert got == [
        ("waiting", "no such file yet"), ("connected", str(path)), lines[0], lines[1], lines[2],
        ("reconnected", "truncated"), lines[3], lines[4],
        ("reconnected", "rotated"), lines[5],
        ("disconnected", "removed"),
        ("reconnected", "reappeared"), lines[6], lines[7],
    ]
    assert clock.slept_s < 3.0


def _pty_pair():
    master, slave = pty.openpty()
    tty.setraw(slave)
    return master, slave, os.ttyname(slave)


def test_serial_source_reconnects_with_backoff_when_the_port_comes_back(tmp_path: Path):
    """A real pseudo-terminal behind a symlink (as /dev/serial/by-id/... is): unplug, plug back."""
    link = tmp_path / "ttyROBOT"
    master, slave, name = _pty_pair()
    link.symlink_to(name)
    state = {"sleeps": [], "pair": None}

    def on_sleep(clock, s):
        state["sleeps"].append(s)
        if len(state["sleeps"]) == 3:  # plugged back in after three failed opens
            m2, s2, n2 = _pty_pair()
            state["pair"] = (m2, s2)
            tmp = tmp_path / "ttyROBOT.new"
            tmp.symlink_to(n2)
            tmp.replace(link)

    src = SerialSource(str(link), 115200, clock=ManualClock(on_sleep=on_sleep), read_timeout_s=0.01,
                       backoff_initial_s=0.1, backoff_max_s=0.3)
    items = []
    idle = 0
    try:
        for item in src:
            if item is IDLE:
                idle += 1
                assert idle < 500, f"no progress after {items}"
                continue
            items.append(item)
            if isinstance(item, Link) and item.state == "connected":
                os.write(master, b"0,1000,0.2,0.0,3.0,2.0\n0,10")  # the link dies mid-line
            if isinstance(item, Link) and item.state == "reconnected":  # (opening a port flushes its input)
                os.write(state["pair"][0], b"1,2000,0.2,0.0,3.0,2.0\n2,2000,0.2,0.0,3.0,2.0\n")
            if item == b"0,1000,0.2,0.0,3.0,2.0":
                os.close(master)
                os.close(slave)
                tmp_link = tmp_path / "gone"
                tmp_link.symlink_to(tmp_path / "nothing-here")
                tmp_link.replace(link)  # unplugged: the device node is gone
            if item == b"2,2000,0.2,0.0,3.0,2.0":
                break
    finally:
        src.close()
        if state["pair"]:
            for fd in state["pair"]:
                os.close(fd)
    kinds = [i.state if isinstance(i, Link) else i.decode() for i in items]
    assert kinds == ["connected", "0,1000,0.2,0.0,3.0,2.0", "disconnected", "reconnected",
                     "1,2000,0.2,0.0,3.0,2.0", "2,2000,0.2,0.0,3.0,2.0"]
    assert state["sleeps"][:3] == pytest.approx([0.1, 0.2, 0.3])  # doubling, capped
    assert src.stats["partial_lines_dropped"] == 1 and src.stats["reconnects"] == 1


def test_monitor_reports_disconnect_and_reconnect_and_keeps_going():
    lines = lines_of(fault_trial(Limb.LB, fault_tick=300))
    items = [Link("connected", "x")] + lines[:1000] + [Link("disconnected", "unplugged"),
                                                       Link("reconnected", "x"), lines[1000][:7]] + lines[1001:]
    m, events = run_monitor(items)
    s = faults(events)
    assert [e.sensor_fault for e in s] == ["disconnected", "reconnected"]  # the cut line after it: no fault
    assert [v for _, v in verdicts(events)] == [Verdict.N, Verdict.LB]
    assert events[0].status == "connected"


def test_a_gap_of_the_whole_stream_is_not_a_silent_limb():
    lines = lines_of(fault_trial(None))
    gapped = lines[:1 + 200 * 4] + lines[1 + 240 * 4:]  # 40 ticks (0.67 s) of nothing, all limbs
    scorer = AlphaScorer()
    m, events = run_monitor(gapped, scorer)
    assert faults(events) == []
    # one tick every period, as the batch grid has: the 40 of the gap with no limb present, the rest whole
    assert len(scorer.seen) == 480
    empty = [k for k, tk in enumerate(scorer.seen) if not tk.present.any()]
    assert empty == list(range(200, 240)) and all(scorer.seen[k].present.all() for k in range(480) if k not in empty)
    dt = np.diff([tk.time_ms for tk in scorer.seen])
    assert np.all(np.abs(dt - 1000.0 / 60.0) < 0.5 * 1000.0 / 60.0), dt  # in time order, a period apart


def test_gait_switcher_switches_to_the_tripod_of_a_verdict_that_holds():
    from limbwatch.workflow.closed_loop import GaitSwitcher

    class Control:
        def __init__(self):
            self.calls = []

        def set_tripedal(self, limb):
            self.calls.append(limb)

    seq = [Verdict.N] * 3 + [Verdict.LB] * 2 + [Verdict.UNKNOWN] + [Verdict.LF] * 6 + [Verdict.N, Verdict.RB]
    for hold_ms, want in ((0.0, [Limb.LB, Limb.LF, Limb.RB]), (50.0, [Limb.LF])):
        c = Control()
        sw = GaitSwitcher(c, hold_ms=hold_ms)
        for k, v in enumerate(seq):
            sw.observe(v, 1000.0 + k * 1000 / 60)
        assert c.calls == want  # pronk (N) and stand (unknown) never undo a switch
        assert sw.gait is Gait.tripod_without(want[-1])
