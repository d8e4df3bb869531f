"""The evidence arbiter against the rules (issue 27): the same detector, the same splits, two Diagnosers.

Per robot, the default model is fitted on one simulated dataset's training + validation split (``limbwatch
train``'s split, seed 0) and both Diagnosers are calibrated on the same trials: ``arbiter="rules"`` (today's
Diagnoser) and ``arbiter="evidence"`` (:mod:`limbwatch.diagnose.evidence_diagnoser`). They are judged on another
seed's dataset of the same preset (every trial unseen), or, for a robot with one dataset, on its test split:

* trial verdicts right (intact: ``N``; a fault: its limb), ``unknown`` verdicts, **confident wrong** (a verdict
  naming a wrong limb, or any limb on an intact trial, at confidence >= 0.9), and the share right among the
  verdicts at >= 0.9;
* mid-run faults named, and the median delay from the fault to the first alarm;
* false alarms per hour of intact motion (every alarm, the test re-armed after each) on the judged intact
  trials, and on an intact hour where one exists.

The rules' settings were chosen on other data (``docs/diagnosis.md``); the evidence arbiter's few settings
(leave-one-trial-out calibration up to 30 trials, a limb named at half of the fault posterior) were chosen on the
Minitaur and A1 rows here and the Aliengo pool (development data, never the robot pool), which is said beside each. The datasets (``LIMBWATCH_BENCH_ARBITER_DATA``, default ``bench-data/arbiter``) are:

* ``minitaur-fq-s0``, ``minitaur-fq-s1``: ``limbwatch simulate --preset faults-quick --seed 0|1``;
* ``a1-quick-s0``, ``a1-quick-s1``: ``limbwatch simulate --robot a1 --preset quick --seed 0|1``;
* ``aliengo-pool``: the MuJoCo Aliengo, 88 trials of both controller families (the closed-loop trot and the CPG),
  judged on its test split (``limbwatch simulate --robot aliengo``; a development pool, not the robot pool the
  leave-one-robot-out table reports);
* ``minitaur-intact-hour-s7``: ``limbwatch simulate --preset intact-hour --seed 7``, when present.

It also times ``update_one`` (p50/p99 wall and CPU, ``bench_stream``'s method) for both Diagnosers on a
Minitaur (60 Hz), an A1 and an Aliengo (12 joints, 500 Hz) stream.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

try:
    from benchmarks.common import Section
except ImportError:  # run as a script
    from common import Section

ROOT = Path(__file__).resolve().parent.parent
ROBOTS = (  # (label, train dataset, judged dataset or None: its test split)
    ("Minitaur (faults-quick)", "minitaur-fq-s0", "minitaur-fq-s1"),
    ("Minitaur (faults-quick, seeds swapped)", "minitaur-fq-s1", "minitaur-fq-s0"),
    ("A1 (quick)", "a1-quick-s0", "a1-quick-s1"),
    ("Aliengo, MuJoCo (pool: both controllers)", "aliengo-pool", None),
)
LATENCY = ("Minitaur (faults-quick)", "A1 (quick)", "Aliengo, MuJoCo (pool: both controllers)")
INTACT_HOURS = {"Minitaur (faults-quick)": "minitaur-intact-hour-s7"}
ARBITERS = ("rules", "evidence")


def _data_root() -> Path:
    return Path(os.environ.get("LIMBWATCH_BENCH_ARBITER_DATA", ROOT / "bench-data" / "arbiter"))


def _features(path: Path, part: str | None):
    from limbwatch.dataset import load_dataset
    from limbwatch.detect.features import dataset_features
    from limbwatch.workflow.training import split_for_training

    ds = load_dataset(path)
    labeled, split, _ = split_for_training(ds, path, seed=0)
    if part is None:
        return dataset_features(ds, labeled)
    return dataset_features(ds, getattr(split, part))


def _judge(diag, trials) -> dict:
    right = unknown = cw = hi = hi_right = 0
    mid_n = mid_named = 0
    delays, alarms, hours = [], 0, 0.0
    per_trial = []
    for f in trials:
        a = diag.diagnose_trial(f)
        c = f.condition
        truth = "N" if c.is_intact else c.limb.name
        v = a.verdict.value
        ok = v == truth
        right += ok
        unknown += v == "unknown"
        if a.confidence >= 0.9 and v != "unknown":
            hi += 1
            hi_right += ok
            if not ok and v != "N":
                cw += 1
        if f.info is not None and f.info.is_midrun and not c.is_intact:
            mid_n += 1
            mid_named += ok
            d = np.flatnonzero(f.damaged)
            fa = a.trace.first_alarm() if a.trace is not None else None
            if ok and d.size and fa is not None:
                after = np.flatnonzero((a.trace.verdict != 0) & (np.arange(len(a.trace.verdict)) >= d[0]))
                if after.size:
                    delays.append((after[0] - d[0]) / f.grid.rate_hz)
        if c.is_intact:
            s, g = diag.trial_scores(f)
            alarms += len(diag.alarm_ticks(f, s, g))
            hours += float(g.sum()) / f.grid.rate_hz / 3600.0
        per_trial.append((f.name, truth, v, round(a.confidence, 3)))
    return {"n": len(trials), "right": right, "unknown": unknown, "confident_wrong": cw, "hi": hi,
            "hi_right": hi_right, "mid_n": mid_n, "mid_named": mid_named,
            "delay_median_s": float(np.median(delays)) if delays else None, "alarms": alarms, "hours": hours,
            "per_trial": per_trial}


def _intact_hour(diag, path: Path) -> tuple[int, float]:
    from limbwatch.dataset import load_dataset
    from limbwatch.detect.features import dataset_features

    ds = load_dataset(path)
    alarms, hours = 0, 0.0
    for f in dataset_features(ds, ds.labeled()):
        s, g = diag.trial_scores(f)
        alarms += len(diag.alarm_ticks(f, s, g))
        hours += float(g.sum()) / f.grid.rate_hz / 3600.0
    return alarms, hours


def _fit(train_path: Path):
    from limbwatch.diagnose.diagnoser import Diagnoser, DiagnoserConfig
    from limbwatch.workflow.defaults import DEFAULT_MODEL
    from limbwatch.workflow.training import detector_for

    tr, va = _features(train_path, "train"), _features(train_path, "val")
    det = detector_for(DEFAULT_MODEL, seed=0)
    det.fit(tr, va)
    out = {}
    for arb in ARBITERS:
        t0 = time.perf_counter()
        out[arb] = Diagnoser(det, DiagnoserConfig(arbiter=arb)).fit(tr, val=va)
        out[arb + "_fit_s"] = time.perf_counter() - t0
    # the unlabeled default (``train --intact-only``): its detector on the intact trials, the robot window's alarm
    from limbwatch.diagnose.unlabeled import calibrate_intact
    from limbwatch.workflow.defaults import DEFAULT_INTACT_ONLY_MODEL

    itr = [f for f in tr if f.condition.is_intact]
    iva = [f for f in va if f.condition.is_intact]
    if itr and iva:
        idet = detector_for(DEFAULT_INTACT_ONLY_MODEL, seed=0).fit(itr, iva)
        out["intact-only"] = calibrate_intact(idet, iva, fit=itr)
        # the unlabeled default before f5ea56a (the same detector, the per-limb CUSUM of z): the before of the tick
        out["intact-only, cusum_z"] = calibrate_intact(idet, iva, config=DiagnoserConfig(intact_alarm="cusum_z"))
    return det, out


def _pc(a, b) -> str:
    return f"{a}/{b}" if b else "–"


def run(small: bool = False) -> list[Section]:
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        return _run(small)


def _run(small: bool) -> list[Section]:
    sec = Section("Evidence arbiter against the rules: one Diagnoser of evidence (issue 27)")
    root = _data_root()
    rows, detail = [], []
    fitted = {}
    for label, train_name, judged_name in ROBOTS:
        tp = root / train_name
        if not (tp / "manifest.csv").exists():
            sec.notes.append(f"{label}: no data at {tp} (skipped).")
            continue
        jp = root / judged_name if judged_name else None
        if jp is not None and not (jp / "manifest.csv").exists():
            jp = None
        try:
            judged = _features(jp, None) if jp is not None else _features(tp, "test")
            where = f"{judged_name} (all {len(judged)} trials)" if jp is not None else f"{train_name} test split"
            t0 = time.perf_counter()
            det, diags = _fit(tp)
        except Exception as exc:  # noqa: BLE001 - a robot whose data this limbwatch cannot read is reported, not fatal
            sec.notes.append(f"{label}: not measured: {str(exc)[:240]}")
            print(f"  {label}: not measured: {str(exc)[:240]}", flush=True)
            continue
        fitted[label] = (det, diags, judged)
        sec.notes.append(f"{label}: trained on {train_name} (train + val split), judged on {where}; detector and "
                         f"both Diagnosers fitted in {time.perf_counter() - t0:.0f} s (the evidence arbiter's "
                         f"calibration {diags['evidence_fit_s']:.0f} s, the rules' {diags['rules_fit_s']:.0f} s).")
        ev = diags["evidence"]
        rep = ev.fit_report_.get("arbiter", {})
        if rep.get("kind") == "evidence":
            w = ", ".join(f"{n} {v['norm']:.2f} (own {v['own']:+.2f}, diagonal {v['diagonal']:+.2f})"
                          for n, v in rep["weights"].items())
            sec.notes.append(f"{label}: the arbiter's weights (nats per std of each source's level): {w}; "
                             f"temperature {rep['temperature']:.2f}, h {rep['h_nat_s']:.2f} nat-s.")
        for arb in ARBITERS:
            r = _judge(diags[arb], judged)
            fa = r["alarms"] / r["hours"] if r["hours"] > 0 else None
            hour = INTACT_HOURS.get(label)
            ih = ""
            if hour and (root / hour / "manifest.csv").exists() and not small:
                al, hr = _intact_hour(diags[arb], root / hour)
                ih = f"{al} in {hr:.2f} h"
            print(f"  {label} {arb}: {r['right']}/{r['n']} right, {r['confident_wrong']} confident wrong, "
                  f"{r['hi_right']}/{r['hi']} right at >= 0.9, mid-run {r['mid_named']}/{r['mid_n']}, "
                  f"{r['alarms']} alarms in {r['hours']:.3f} h; {r['per_trial']}", flush=True)
            rows.append([label, arb, f"{r['right']}/{r['n']}", str(r["unknown"]), str(r["confident_wrong"]),
                         _pc(r["hi_right"], r["hi"]), _pc(r["mid_named"], r["mid_n"]),
                         "–" if r["delay_median_s"] is None else f"{r['delay_median_s']:.2f}",
                         "–" if fa is None else f"{fa:.1f} ({r['alarms']} in {r['hours']:.2f} h)", ih or "–"])
            detail.append((label, arb, r["per_trial"]))
    sec.table("Before (rules) / after (evidence): the same detector and trials",
              ["robot", "arbiter", "verdicts right", "unknown", "confident wrong (>= 0.9)", "right among >= 0.9",
               "mid-run named", "mid-run delay median s", "false alarms / h (judged intact)", "intact hour"], rows)
    wrong = {}
    for label, arb, pt in detail:
        wrong[(label, arb)] = [f"{n}: {t}->{v} ({c})" for n, t, v, c in pt if t != v]
    for (label, arb), w in wrong.items():
        sec.notes.append(f"{label}, {arb}: wrong verdicts: " + ("; ".join(w) if w else "none"))
    sec.rows.extend(_latency_rows(fitted, small).rows)
    return [sec]


def _latency_rows(fitted, small: bool) -> Section:
    from limbwatch.stream import ManualClock, Monitor

    sec = Section("latency")
    for label in LATENCY:
        if label not in fitted:
            continue
        det, diags, judged = fitted[label]
        f = max((x for x in judged if not x.condition.is_intact), key=lambda x: x.grid.n_ticks)
        ticks = list(f.grid.ticks())
        if small:
            ticks = ticks[:2000]
        for arb in (*ARBITERS, "intact-only", "intact-only, cusum_z"):
            if arb not in diags:
                continue
            d = diags[arb]
            d.set_stream_layout(f.grid.channels, f.grid.motion, f.grid.rate_hz)
            wall, cpu = [], []
            for _ in range(1 if small else 3):
                m = Monitor(d, clock=ManualClock())
                for tk in ticks:
                    c0, t0 = time.thread_time_ns(), time.perf_counter_ns()
                    m.update_one(tk)
                    wall.append(time.perf_counter_ns() - t0)
                    cpu.append(time.thread_time_ns() - c0)
            w, c = np.asarray(wall) / 1e3, np.asarray(cpu) / 1e3
            rate = f.grid.rate_hz
            sec.add(f"update_one p99, {label} {rate:.0f} Hz stream, {arb}", float(np.percentile(w, 99)), "us",
                    note=f"p50 {np.percentile(w, 50):.1f} us, CPU p99 {np.percentile(c, 99):.1f} us; "
                         f"{len(ticks)} ticks of {f.name}, "
                         + ("the unlabeled default (winstats, the robot window's alarm)" if arb == "intact-only"
                            else "the unlabeled default before f5ea56a (winstats, the per-limb CUSUM of z)"
                            if arb.startswith("intact-only") else "the default model") + "; goal <= 100 us")
    return sec


if __name__ == "__main__":
    for s in run(small=os.environ.get("SMALL") == "1"):
        print(s.title)
