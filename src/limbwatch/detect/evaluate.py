"""The study's table and more, on the by-trial test split.

Per limb ``L`` (its own model): TNR = share of the *intact* samples flagged intact,
TPR = share of the samples taken while ``L`` was lost flagged anomalous, ROC-AUC
and PR-AUC (average precision) of those two groups. Intact samples are the samples
of intact trials and the pre-fault samples of mid-run fault trials; post-fault
samples count as damaged. Samples of a trial with *another* limb lost are in
neither group: the cross table shows them (model of limb ``i``, rows; condition
``j``, columns: share of samples flagged).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from limbwatch.detect.base import Detector
from limbwatch.detect.features import STATE_INDEX, TrialFeatures
from limbwatch.detect.metrics import (
    STUDY_FIGURES,
    flagged_share_by_state,
    pr_auc,
    roc_auc,
    true_negative_rate,
    true_positive_rate,
)
from limbwatch.limbs import CONDITIONS, DISPLAY_ORDER, Condition

MIDRUN_RULE = "mid-run fault trials: samples before fault_time_ms count as intact, from it on as damaged"


def _f(v: float) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


def evaluate_detector(detector: Detector, features: Sequence[TrialFeatures], *,
                      pooled: dict | None = None) -> dict:
    """The evaluation as a JSON-able dict (rates as fractions; None where undefined)."""
    pooled = pooled if pooled is not None else detector.pooled_scores(features)
    n_idx = STATE_INDEX[Condition.N]
    per_limb: dict[str, dict] = {}
    cross: dict[str, dict] = {}
    for limb in DISPLAY_ORDER:
        if limb not in detector.thresholds_:
            continue
        choice = detector.thresholds_[limb]
        scores, state = pooled[limb]
        intact = scores[state == n_idx]
        fault = scores[state == STATE_INDEX[Condition.of(limb)]]
        study = STUDY_FIGURES.get(limb, {})
        per_limb[limb.name] = {
            "tnr": _f(true_negative_rate(intact, choice.threshold)),
            "tpr": _f(true_positive_rate(fault, choice.threshold)),
            "roc_auc": _f(roc_auc(intact, fault)),
            "pr_auc": _f(pr_auc(intact, fault)),
            "threshold": choice.threshold,
            "x": choice.x,
            "x_rule": choice.rule,
            "x_target_reached": choice.reached,
            "n_intact": int(intact.size),
            "n_damaged": int(fault.size),
            "study_tnr": study["tnr"] / 100 if "tnr" in study else None,
            "study_tpr": study["tpr"] / 100 if "tpr" in study else None,
        }
        cross[limb.name] = {k: _f(v) for k, v in flagged_share_by_state(scores, state, choice.threshold).items()}
    trials = {c.value: sum(1 for f in features if f.condition is c) for c in CONDITIONS}
    return {
        "model": detector.name,
        "per_limb": per_limb,
        "cross_table": cross,
        "cross_table_note": "rows: the model of a limb; columns: the condition in effect; "
                            "cells: share of samples flagged anomalous",
        "trials": trials,
        "n_trials": len(features),
        "midrun": MIDRUN_RULE,
    }


def _pct(v: float | None) -> str:
    return "    -" if v is None else f"{100 * v:6.2f}"


def _num(v: float | None, fmt: str = "{:.3f}") -> str:
    return "    -" if v is None else fmt.format(v)


def render_table(ev: dict) -> str:
    """The study's table (our numbers beside its published ones), then ROC/PR-AUC and the cross table."""
    lines = []
    split = ev.get("split", {})
    if split:
        lines.append(f"split: {split.get('name')} ({split.get('description', '')}); "
                     f"{ev['n_trials']} trials: " + ", ".join(f"{k} {v}" for k, v in ev["trials"].items()))
    lines.append(f"model: {ev['model']}; {ev['midrun']}")
    lines.append("")
    lines.append("limb   TNR %  (study)    TPR %  (study)   ROC-AUC  PR-AUC   threshold      x  rule"
                 "                 n_intact  n_damaged")
    for name, r in ev["per_limb"].items():
        rule = r["x_rule"] + ("" if r["x_target_reached"] else " (target not reached)")
        lines.append(
            f"{name:4s} {_pct(r['tnr'])}  ({_pct(r['study_tnr']).strip():>5s})   {_pct(r['tpr'])}  "
            f"({_pct(r['study_tpr']).strip():>5s})   {_num(r['roc_auc'])}   {_num(r['pr_auc'])}  "
            f"{r['threshold']:10.3g}  {r['x']:5.2f}  {rule:20s} {r['n_intact']:9d}  {r['n_damaged']:9d}")
    lines.append("")
    lines.append("cross table: share of samples flagged (%), model of limb (rows) x condition in effect (columns)")
    lines.append("model " + "".join(f"{c.value:>8s}" for c in CONDITIONS))
    for name, row in ev["cross_table"].items():
        lines.append(f"{name:5s} " + "".join(f"{_pct(row[c.value]):>8s}" for c in CONDITIONS))
    return "\n".join(lines)


def describe_scores(scores: np.ndarray) -> dict:
    s = np.asarray(scores)
    if s.size == 0:
        return {"n": 0}
    return {"n": int(s.size), "mean": float(s.mean()), "std": float(s.std()),
            "p50": float(np.median(s)), "p99": float(np.quantile(s, 0.99))}
