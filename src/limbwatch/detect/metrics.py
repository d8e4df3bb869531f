"""Pure metrics on scores and labels (no state)."""

from __future__ import annotations

import numpy as np

from limbwatch.limbs import CONDITIONS, Limb

#: The study's published figures (percent): share of intact samples flagged intact (TNR) and share of
#: the limb's damaged samples flagged anomalous (TPR). LB and RB were not published.
STUDY_FIGURES: dict[Limb, dict[str, float]] = {
    Limb.LF: {"tnr": 84.39, "tpr": 99.89},
    Limb.RF: {"tnr": 82.48, "tpr": 96.86},
}


def _nan_if_empty(x: np.ndarray, f) -> float:
    return float(f(x)) if x.size else float("nan")


def true_negative_rate(intact_scores: np.ndarray, threshold: float) -> float:
    """Share of intact samples at or below the threshold (flagged intact)."""
    s = np.asarray(intact_scores)
    return _nan_if_empty(s, lambda a: np.mean(a <= threshold))


def true_positive_rate(fault_scores: np.ndarray, threshold: float) -> float:
    """Share of damaged samples above the threshold (flagged anomalous)."""
    s = np.asarray(fault_scores)
    return _nan_if_empty(s, lambda a: np.mean(a > threshold))


def roc_auc(intact_scores: np.ndarray, fault_scores: np.ndarray) -> float:
    """ROC-AUC of fault (positive) vs intact; NaN unless both are present."""
    from sklearn.metrics import roc_auc_score

    a, b = np.asarray(intact_scores), np.asarray(fault_scores)
    if a.size == 0 or b.size == 0:
        return float("nan")
    y = np.r_[np.zeros(a.size), np.ones(b.size)]
    return float(roc_auc_score(y, np.r_[a, b]))


def pr_auc(intact_scores: np.ndarray, fault_scores: np.ndarray) -> float:
    """PR-AUC as scikit-learn's average precision, faults positive; NaN unless both are present."""
    from sklearn.metrics import average_precision_score

    a, b = np.asarray(intact_scores), np.asarray(fault_scores)
    if a.size == 0 or b.size == 0:
        return float("nan")
    y = np.r_[np.zeros(a.size), np.ones(b.size)]
    return float(average_precision_score(y, np.r_[a, b]))


def flagged_share_by_state(scores: np.ndarray, state: np.ndarray, threshold: float) -> dict[str, float]:
    """Per condition (N, LF, RF, LB, RB): the share of samples in that state flagged anomalous."""
    out = {}
    for i, c in enumerate(CONDITIONS):
        sel = np.asarray(scores)[np.asarray(state) == i]
        out[c.value] = _nan_if_empty(sel, lambda a: np.mean(a > threshold))
    return out
