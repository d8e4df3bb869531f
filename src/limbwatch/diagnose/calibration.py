"""How :meth:`Diagnoser.fit <limbwatch.diagnose.diagnoser.Diagnoser.fit>` calibrates the detection.

From labelled calibration trials (their scores and gates, normalised to ``z``):

1. per tick, the evidence features and a label (0 intact, 1 + limb code for the lost limb,
   -1 not an example: ungated, or a loss this diagnoser cannot name): :func:`label_traces`;
2. learned detection (intact and fault ticks present): per classifier kind, a classifier on
   all ticks (weights balance the classes, and within a lost limb the mid-run faults
   against the whole-trial ones), and, out of fold (fresh classifiers fitted without the
   held-out trials), the log-likelihood ratios that choose the CUSUM reference ``k`` (fewest
   missed faults, then p95 and median delay) and the intact peak ``h`` is set from; the kind
   with fewer missed faults, better isolation, shorter delays wins (:func:`calibrate_learned`);
3. fallback ``cusum_z``: the largest per-limb CUSUM of ``z`` over the intact ticks
   (:func:`cusum_z_peak`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from limbwatch.detect.features import STATE_INDEX, TrialFeatures
from limbwatch.diagnose.classifier import EvidenceClassifier
from limbwatch.diagnose.config import DiagnoserConfig
from limbwatch.diagnose.evidence import evidence_features
from limbwatch.diagnose.sequential import LLR_K_GRID, calibrated_h, cusum_delay, cusum_peak
from limbwatch.limbs import Condition

_N_IDX = STATE_INDEX[Condition.N]


@dataclass(frozen=True, eq=False)
class CalibrationTrace:
    """One calibration trial, tick by tick: z (T, 4), gate (T,), features (T, F), label (T,)."""

    features: TrialFeatures
    z: np.ndarray
    gate: np.ndarray
    X: np.ndarray
    label: np.ndarray


def tick_labels(f: TrialFeatures, gate: np.ndarray, usable=None) -> np.ndarray:
    """(T,) each tick's class for learning the faulty limb: 0 a gated intact tick, 1 + code a gated tick of the
    fault, -1 no example. A trial whose faulty limb is not in ``usable`` (limb codes; None: every limb) is no
    example at all: a loss the learner cannot name."""
    lab = np.full(len(gate), -1)
    lab[gate & (f.state == _N_IDX)] = 0
    c = f.condition
    if c is not None and not c.is_intact:
        if usable is None or c.limb.code in usable:
            lab[gate & f.damaged] = 1 + c.limb.code
        else:
            lab[:] = -1
    return lab


def label_traces(runs, z_of, spans_ticks, used_codes: set[int]) -> list[CalibrationTrace]:
    """``runs``: (features, scores, gate) per trial; ``z_of`` the fitted normalisation."""
    traces = []
    for f, s, gate in runs:
        z = z_of(s)
        X = evidence_features(z, gate, spans_ticks)
        traces.append(CalibrationTrace(f, z, gate, X, tick_labels(f, gate, used_codes)))
    return traces


def tick_weights(traces: list[CalibrationTrace], y: np.ndarray, owner: np.ndarray) -> np.ndarray:
    """Balanced classes, and within a lost limb the mid-run faults against the whole-trial ones
    (few trials, but the case that matters online: the transition from four limbs to three)."""
    midrun = np.array([bool(t.features.info is not None and t.features.info.is_midrun) for t in traces])
    grp = y * 2 + (midrun[owner] & (y > 0))
    w = np.zeros(len(y))
    classes_present = np.unique(y)
    for c in classes_present:
        gs = np.unique(grp[y == c])
        for g_ in gs:
            m = grp == g_
            w[m] = len(y) / (len(classes_present) * len(gs) * m.sum())
    return w


def calibrate_learned(traces: list[CalibrationTrace], config: DiagnoserConfig, used_codes: set[int]) -> dict:
    """The chosen kind's result (``state``: its classifier, ``k``, ``intact_peak``) and ``classifier_choice``."""
    X = np.concatenate([t.X[t.label >= 0] for t in traces])
    y = np.concatenate([t.label[t.label >= 0] for t in traces])
    owner = np.concatenate([np.full(int((t.label >= 0).sum()), i) for i, t in enumerate(traces)])
    w = tick_weights(traces, y, owner)
    kinds = [config.classifier] if config.classifier != "auto" else ["linear", "mlp"]
    results = [calibrate_kind(kind, traces, X, y, w, owner, used_codes, config) for kind in kinds]
    best = min(results, key=lambda r: r["key"])
    choice = [{k: v for k, v in r.items() if k not in ("state", "key")} for r in results]
    return {**best, "classifier_choice": choice}


def _out_of_fold(kind, final, traces, X, y, w, owner, used_codes, config):
    """Per trial the llr of a classifier fitted without its fold (NaN off the evidence); the isolation accuracy."""
    nf = max(2, min(config.calibration_folds, len(traces)))
    fold = np.random.default_rng(config.seed).permutation(len(traces)) % nf
    oof: list[np.ndarray] = [np.zeros(0)] * len(traces)
    iso_right = iso_n = 0
    cols = sorted(used_codes)
    for q in range(nf):
        held = np.flatnonzero(fold == q)
        tr_m = ~np.isin(owner, held)
        if set(y[tr_m].tolist()) != set(y.tolist()):
            clf = final  # a class would be missing: the classifier of all trials
        else:
            clf = EvidenceClassifier.from_config(config, kind).fit(X[tr_m], y[tr_m], w[tr_m])
        for i in held:
            t = traces[i]
            ev = t.gate & np.isfinite(t.z[:, cols]).any(axis=1)
            llr = np.full(len(t.z), np.nan)
            if ev.any():
                llr[ev] = clf.llr(t.X[ev], config.llr_clip)
            oof[i] = llr
            fm = t.label > 0
            if fm.any():
                iso_right += int(np.sum(clf.isolated_limbs(t.X[fm]) + 1 == t.label[fm]))
                iso_n += int(fm.sum())
    return oof, (iso_right / iso_n if iso_n else 0.0)


def _k_grid(traces, oof, used_codes, config):
    """Per candidate ``k``: the intact peak, ``h``, missed faults and delays; the best (key, k, peak)."""
    ks = [config.llr_k] if config.llr_k is not None else list(LLR_K_GRID)
    best = None
    grid = []
    for kk in ks:
        pk = 0.0
        for t, llr in zip(traces, oof, strict=True):
            sel = np.isfinite(llr) & (t.features.state == _N_IDX)
            if sel.any():
                pk = max(pk, cusum_peak(llr[sel].tolist(), kk))
        hh = calibrated_h(config, pk)
        delays = []
        for t, llr in zip(traces, oof, strict=True):
            c = t.features.condition
            if c is None or c.is_intact or c.limb.code not in used_codes:
                continue
            delays.append(cusum_delay(llr, t.features.damaged, kk, hh))
        d = np.array(delays, float) if delays else np.zeros(0)
        fin = d[np.isfinite(d)]
        key = (int((~np.isfinite(d)).sum()), float(np.quantile(fin, 0.95)) if fin.size else 1e9,
               float(np.median(fin)) if fin.size else 1e9)
        grid.append({"k": kk, "h": hh, "intact_peak": pk, "missed": key[0], "p95_delay": key[1],
                     "median_delay": key[2]})
        if best is None or key < best[0]:
            best = (key, kk, pk)
    return best, grid


def calibrate_kind(kind: str, traces: list[CalibrationTrace], X: np.ndarray, y: np.ndarray, w: np.ndarray,
                   owner: np.ndarray, used_codes: set[int], config: DiagnoserConfig) -> dict:
    """Fit a classifier of ``kind`` and choose ``k`` by out-of-fold delays; score it for the choice of kind."""
    final = EvidenceClassifier.from_config(config, kind).fit(X, y, w)
    # out-of-fold llr and isolation: h, k and the kind are set on trials the classifier did not see
    oof, iso = _out_of_fold(kind, final, traces, X, y, w, owner, used_codes, config)
    (key, kk, pk), grid = _k_grid(traces, oof, used_codes, config)
    # the kind: fewest missed faults, then the better out-of-fold isolation (to 1 %), then the delays
    return {"kind": kind, "state": final, "k": kk, "intact_peak": pk, "k_grid": grid,
            "oof_isolation_tick_accuracy": iso, "key": (key[0], round(1.0 - iso, 2), key[1], key[2])}


def cusum_z_peak(traces: list[CalibrationTrace], used_codes: set[int], config: DiagnoserConfig) -> float:
    """The largest per-limb ``cusum_z`` statistic over the intact gated ticks of the calibration trials."""
    peak = 0.0
    for t in traces:
        sel = t.gate & (t.features.state == _N_IDX)
        for c in used_codes:
            col = t.z[sel, c]
            col = np.clip(col[np.isfinite(col)], -config.z_clip, config.z_clip)
            peak = max(peak, cusum_peak(col.tolist(), config.cusum_k))
    return peak




def detection_mode(traces: list[CalibrationTrace], config: DiagnoserConfig) -> str:
    """``learned`` when the calibration ticks hold intact and fault examples (``auto``), else ``cusum_z``."""
    y_all = np.concatenate([t.label for t in traces]) if traces else np.zeros(0, int)
    present = set(y_all[y_all >= 0].tolist())
    both = 0 in present and bool(present - {0})
    mode = config.detection
    if mode == "auto":
        mode = "learned" if both else "cusum_z"
    if mode == "learned" and not both:
        raise ValueError("learned detection needs intact and fault ticks in the calibration trials")
    return mode


__all__ = ["CalibrationTrace", "calibrate_kind", "calibrate_learned", "cusum_z_peak", "detection_mode",
           "label_traces", "tick_labels", "tick_weights"]
