"""How well a detector + :class:`Diagnoser` diagnose: the measures of issues 5 and 6, on test trials.

Per model (all on the test trials given):

* ``per_sample``: the study's measure, per limb: TNR (intact samples flagged intact)
  and TPR (that limb's damaged samples flagged) by the detector's own thresholds,
  ROC-AUC, and the cross table (from :func:`limbwatch.detect.evaluate.evaluate_detector`).
* ``per_sample_diagnosed``: the same samples judged by the Diagnoser's verdict at that
  tick: TNR = share of intact samples whose verdict is ``N``; TPR per limb = share of
  that limb's damaged samples whose verdict names it.
* ``window_auc``: 1 s windows (60 ticks, non-overlapping, all in motion, one state):
  per limb, ROC-AUC of the window mean of the limb's normalised score, intact vs
  that limb lost; ``any``: the largest of the four, intact vs any limb lost.
* ``trial``: 5-way accuracy (the verdict at the trial's end) and the confusion matrix
  (rows: true N, LF, RF, LB, RB; columns: N, LF, RF, LB, RB, unknown).
* ``false_alarms``: alarms raised on intact ticks (intact trials, and mid-run trials
  before the fault), the CUSUM re-armed after each; per hour of intact motion, and
  the trials with at least one.
* ``delay``: mid-run fault trials: ticks from the fault onset to the first tick whose
  verdict names the lost limb (median, p95, max; samples and seconds); missed faults.
* ``timing``: scoring time per tick (batch), and the fit time when given.
* ``fault_kind`` (when the trials' manifest has a ``fault`` column): the limb x kind confusion, per kind
  the flagged and named-right shares and the mid-run delays (:mod:`limbwatch.diagnose.kind_report`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence

import numpy as np

from limbwatch.detect.base import Detector
from limbwatch.detect.features import STATE_INDEX, TrialFeatures
from limbwatch.diagnose.diagnoser import _CODE, TRACE_VERDICTS, Diagnoser, DiagnoserConfig
from limbwatch.diagnose.kind import fault_text
from limbwatch.diagnose.kind_report import format_kind_section, has_kinds, kind_section, true_label
from limbwatch.limbs import ARRAY_ORDER, CONDITIONS, DISPLAY_ORDER, Condition, Limb
from limbwatch.verdict import Verdict

WINDOW_TICKS = 60
CONFUSION_COLUMNS = ("N", "LF", "RF", "LB", "RB", "unknown")
CONFUSION_ROWS = ("N", "LF", "RF", "LB", "RB")


def _f(v) -> float | None:
    return None if v is None or not math.isfinite(float(v)) else float(v)


def _auc(neg: np.ndarray, pos: np.ndarray) -> float | None:
    from limbwatch.detect.metrics import roc_auc

    neg, pos = np.asarray(neg), np.asarray(pos)
    neg, pos = neg[np.isfinite(neg)], pos[np.isfinite(pos)]
    return _f(roc_auc(neg, pos)) if neg.size and pos.size else None


def _windows(f: TrialFeatures, z: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """Non-overlapping windows of ``WINDOW_TICKS`` in-motion ticks of one state: (state, mean z (4,))."""
    out = []
    st = f.state
    m = f.motion
    T = len(m)
    for s in range(0, T - WINDOW_TICKS + 1, WINDOW_TICKS):
        sl = slice(s, s + WINDOW_TICKS)
        if not m[sl].all() or (st[sl] != st[s]).any():
            continue
        w = z[sl]
        ok = np.isfinite(w)
        n = ok.sum(axis=0)
        mean = np.where(n > 0, np.where(ok, w, 0.0).sum(axis=0) / np.maximum(n, 1), np.nan)
        out.append((int(st[s]), mean))
    return out


class _Tally:
    """The per-trial counts of :func:`diagnosis_report`, summed over the test trials."""

    def __init__(self) -> None:
        self.confusion = {r: {c: 0 for c in CONFUSION_COLUMNS} for r in CONFUSION_ROWS}
        self.trials: list[dict] = []
        self.diag_intact = [0, 0]  # [verdict N, total] on intact motion ticks
        self.diag_fault = {lb: [0, 0] for lb in ARRAY_ORDER}
        self.fa_count = 0
        self.fa_trials: list[str] = []
        self.intact_motion_ticks = 0
        self.delays: list[int] = []
        self.missed: list[str] = []
        self.win: list[tuple[int, np.ndarray]] = []
        self.rate = None
        self.diag_s = 0.0

    def add(self, diagnoser: Diagnoser, f: TrialFeatures) -> None:
        n_idx = STATE_INDEX[Condition.N]
        t1 = time.perf_counter()
        scores, gate = diagnoser.trial_scores(f)
        a = diagnoser.diagnose_scores(f, scores, gate)
        alarms = diagnoser.alarm_ticks(f, scores, gate)
        self.diag_s += time.perf_counter() - t1
        self.rate = self.rate or f.grid.rate_hz
        self.win.extend(_windows(f, diagnoser.z_of(scores)))
        tr = a.trace
        st = f.state
        intact_m = f.motion & (st == n_idx)
        self.diag_intact[0] += int((tr.verdict[intact_m] == _CODE[Verdict.N]).sum())
        self.diag_intact[1] += int(intact_m.sum())
        if f.condition is not None and not f.condition.is_intact:
            lb = f.condition.limb
            dm = f.motion & f.damaged
            self.diag_fault[lb][0] += int((tr.verdict[dm] == _CODE[Verdict.of(lb)]).sum())
            self.diag_fault[lb][1] += int(dm.sum())
        self.intact_motion_ticks += int(intact_m.sum())
        n_fa = sum(1 for k in alarms if st[k] == n_idx)
        self.fa_count += n_fa
        if n_fa:
            self.fa_trials.append(f.name)
        delay = self._delay(f, tr)
        truth = "N" if f.condition is None or f.condition.is_intact else f.condition.value
        if f.condition is not None:
            self.confusion[truth][a.verdict.value] += 1
        rec = {"name": f.name, "truth": truth if f.condition is not None else None,
               "verdict": a.verdict.value, "fault": a.fault_text, "confidence": a.confidence,
               "alarm_time_ms": a.alarm_time_ms, "false_alarms": n_fa, "delay_samples": delay}
        if f.condition is not None:
            rec["truth_label"], rec["kind"] = true_label(f)
            rec["midrun"] = f.info is not None and f.info.is_midrun
            limited = (f.info.meta.get("weak_limited_s") or "") if f.info is not None else ""
            if limited:  # a simulated weak motor's ground truth: seconds its driver clipped at the weak limit
                rec["weak_limited_s"] = float(limited)
            if f.condition.limb is not None:  # the kind stage alone: told the true limb, from the fault onset
                onset = np.flatnonzero(f.damaged)
                rec["fault_given_limb"] = fault_text(diagnoser.kind_.predict(
                    f, f.condition.limb, int(onset[0]) if onset.size else 0))
        self.trials.append(rec)

    def _delay(self, f: TrialFeatures, tr) -> int | None:
        """Mid-run fault: ticks from the onset to the first verdict naming the lost limb (None: not one, or missed)."""
        if not (f.info is not None and f.info.is_midrun and f.condition is not None and not f.condition.is_intact):
            return None
        onset = np.flatnonzero(f.damaged)
        if not onset.size:
            return None
        o = int(onset[0])
        hit = np.flatnonzero(tr.verdict[o:] == _CODE[Verdict.of(f.condition.limb)])
        if hit.size:
            self.delays.append(int(hit[0]))
            return int(hit[0])
        self.missed.append(f.name)
        return None


def _window_aucs(win: list[tuple[int, np.ndarray]], used: list[Limb]) -> dict[str, float | None]:
    """Per used limb the window ROC-AUC intact vs that limb lost; ``any``: the largest, intact vs any loss."""
    n_idx = STATE_INDEX[Condition.N]
    wauc: dict[str, float | None] = {}
    if win:
        wst = np.array([w[0] for w in win])
        wz = np.array([w[1] for w in win])
        for lb in used:
            wauc[lb.name] = _auc(wz[wst == n_idx, lb.code], wz[wst == STATE_INDEX[Condition.of(lb)], lb.code])
        cols = [lb.code for lb in used]
        sub = np.where(np.isfinite(wz[:, cols]), wz[:, cols], -np.inf) if cols else np.full((len(wz), 1), -np.inf)
        anyscore = sub.max(axis=1)
        anyscore[~np.isfinite(anyscore)] = np.nan
        wauc["any"] = _auc(anyscore[wst == n_idx], anyscore[wst != n_idx])
    return wauc


def _pct(a, b):
    return None if b == 0 else a / b


def _delay_summary(t: _Tally, rate: float) -> dict:
    d = np.asarray(t.delays, dtype=float)

    def q(p):
        return None if d.size == 0 else float(np.quantile(d, p))

    return {"n_midrun": len(t.delays) + len(t.missed), "detected": len(t.delays), "missed": t.missed,
            "median_samples": q(0.5), "p95_samples": q(0.95), "max_samples": None if not d.size else float(d.max()),
            "median_s": None if q(0.5) is None else q(0.5) / rate,
            "p95_s": None if q(0.95) is None else q(0.95) / rate, "rate_hz": rate}


def diagnosis_report(detector: Detector, test_features: Sequence[TrialFeatures], *,
                     diagnoser_config: DiagnoserConfig | None = None, diagnoser: Diagnoser | None = None,
                     val_features: Sequence[TrialFeatures] | None = None, fit_time_s: float | None = None,
                     name: str | None = None) -> dict:
    """The diagnosis measures of ``detector`` on ``test_features`` as a JSON-able dict.

    The Diagnoser is ``diagnoser`` if given, else one with ``diagnoser_config`` fitted
    on ``val_features`` (if given; uncalibrated otherwise). Pure: reads, never writes.
    """
    from limbwatch.detect.evaluate import evaluate_detector

    feats = list(test_features)
    if diagnoser is None:
        diagnoser = Diagnoser(detector, diagnoser_config).fit(val=list(val_features or ()))
    t0 = time.perf_counter()
    pooled = detector.pooled_scores(feats)
    score_s = time.perf_counter() - t0
    n_ticks_scored = sum(f.grid.n_ticks for f in feats)
    ev = evaluate_detector(detector, feats, pooled=pooled)

    used = [lb for lb in DISPLAY_ORDER if diagnoser.active_[lb.code]]
    t = _Tally()
    for f in feats:
        t.add(diagnoser, f)
    rate = t.rate or 60.0
    labelled = [r for r in t.trials if r["truth"] is not None]
    correct = sum(1 for r in labelled if r["truth"] == r["verdict"])
    hours = t.intact_motion_ticks / rate / 3600.0
    fa_per_hour = None if hours == 0 else t.fa_count / hours
    out = {
        "model": name or detector.name,
        "detector": detector.name,
        "n_trials": len(feats),
        "trials_by_condition": {c.value: sum(1 for f in feats if f.condition is c) for c in CONDITIONS},
        "diagnoser": {"config": diagnoser.config.to_dict(), "h": diagnoser.h_, "isolation": diagnoser.isolation_,
                      "limbs": [lb.name for lb in used], "fit_report": diagnoser.fit_report_},
        "per_sample": {"per_limb": {k: {kk: r[kk] for kk in ("tnr", "tpr", "roc_auc", "threshold", "n_intact",
                                                              "n_damaged", "study_tnr", "study_tpr")}
                                    for k, r in ev["per_limb"].items() if Limb[k] in used},
                       "cross_table": {k: v for k, v in ev["cross_table"].items() if Limb[k] in used}},
        "per_sample_diagnosed": {
            "tnr": _pct(*t.diag_intact), "n_intact": t.diag_intact[1],
            "tpr": {lb.name: _pct(*t.diag_fault[lb]) for lb in DISPLAY_ORDER},
            "n_damaged": {lb.name: t.diag_fault[lb][1] for lb in DISPLAY_ORDER}},
        "window_auc": _window_aucs(t.win, used),
        "trial": {"accuracy": _pct(correct, len(labelled)), "n": len(labelled), "correct": correct,
                  "confusion": t.confusion, "rows": list(CONFUSION_ROWS), "columns": list(CONFUSION_COLUMNS),
                  "wrong": [r for r in labelled if r["truth"] != r["verdict"]]},
        "confusion_matrix": t.confusion,
        "false_alarms": {"count": t.fa_count, "intact_motion_hours": hours,
                         "per_hour": fa_per_hour, "trials": t.fa_trials},
        "delay": _delay_summary(t, rate),
        "timing": {"fit_s": fit_time_s, "score_us_per_tick": 1e6 * score_s / max(n_ticks_scored, 1),
                   "diagnose_us_per_tick": 1e6 * t.diag_s / max(n_ticks_scored, 1)},
        "trials": t.trials,
    }
    if has_kinds(feats):
        out["fault_kind"] = kind_section(t.trials, rate, fa_per_hour)
    return out


def _p(v, w=6) -> str:
    return f"{'-':>{w}s}" if v is None else f"{100 * v:{w}.2f}"


def _n(v, fmt="{:.1f}", w=6) -> str:
    return f"{'-':>{w}s}" if v is None else f"{fmt.format(v):>{w}s}"


def format_diagnosis(report: Mapping) -> str:
    """A text rendering of one :func:`diagnosis_report`."""
    r = report
    L = []
    dg = r["diagnoser"]
    arb = (dg.get("fit_report") or {}).get("arbiter") or {}
    if arb.get("kind") == "evidence":  # the evidence arbiter: its own test and the sources it weighs
        w = [n for n, v in arb.get("weights", {}).items() if v.get("norm", 0.0) >= 0.05]
        how = f"evidence arbiter, h {arb['h_nat_s']:.2f} nat-s, sources weighed: {', '.join(w) or 'none'}"
    elif arb.get("kind") == "intact":
        how = "intact arbiter (the robot's 1 s window, no fault labels)"
    else:
        how = f"rules, CUSUM h {dg['h']:.1f}, isolation {dg['isolation']}"
    L.append(f"diagnosis: model {r['model']} on {r['n_trials']} trials "
             f"({', '.join(f'{k} {v}' for k, v in r['trials_by_condition'].items())}); {how}")
    L.append("per sample (%)      " + "".join(f"{lb:>16s}" for lb in r["per_sample"]["per_limb"]))
    L.append("  detector TNR/TPR  " + "".join(f"{_p(v['tnr'])} / {_p(v['tpr'])}  "
                                              for v in r["per_sample"]["per_limb"].values()))
    ds = r["per_sample_diagnosed"]
    L.append("  verdict  TNR/TPR  " + "".join(f"{_p(ds['tnr'])} / {_p(ds['tpr'].get(k))}  "
                                              for k in r["per_sample"]["per_limb"]))
    L.append("  window ROC-AUC    " + "".join(f"{_n(r['window_auc'].get(k), '{:.4f}', 16)}"
                                              for k in r["per_sample"]["per_limb"])
             + f"   any {_n(r['window_auc'].get('any'), '{:.4f}')}")
    t = r["trial"]
    L.append(f"trial verdicts: {t['correct']}/{t['n']} right ({_p(t['accuracy']).strip()} %)")
    L.append("  true \\ verdict " + "".join(f"{c:>8s}" for c in t["columns"]))
    for row in t["rows"]:
        L.append(f"  {row:14s} " + "".join(f"{t['confusion'][row][c]:8d}" for c in t["columns"]))
    fa = r["false_alarms"]
    L.append(f"false alarms: {fa['count']} in {fa['intact_motion_hours']:.2f} h of intact motion "
             f"({_n(fa['per_hour'], '{:.2f}', 0).strip()} per hour); trials with one: {len(fa['trials'])}")
    dl = r["delay"]
    L.append(f"detection delay (mid-run, {dl['detected']}/{dl['n_midrun']} detected): median "
             f"{_n(dl['median_samples'], '{:.0f}', 0)} samples ({_n(dl['median_s'], '{:.3f}', 0)} s), p95 "
             f"{_n(dl['p95_samples'], '{:.1f}', 0)} ({_n(dl['p95_s'], '{:.3f}', 0)} s), max "
             f"{_n(dl['max_samples'], '{:.0f}', 0)}")
    if "fault_kind" in r:
        L.append(format_kind_section(r["fault_kind"]))
    tm = r["timing"]
    L.append(f"timing: fit {_n(tm['fit_s'], '{:.1f}', 0)} s; scoring {tm['score_us_per_tick']:.1f} us/tick; "
             f"diagnosis {tm['diagnose_us_per_tick']:.1f} us/tick (batch)")
    return "\n".join(L)


def verdict_of_code(code: int) -> Verdict:
    return TRACE_VERDICTS[code]
