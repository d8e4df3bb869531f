"""Per-limb evidence: EWMAs of ``z`` over the gated samples and the features the classifier reads.

Per limb, one EWMA of ``z`` per span (``spans_s`` in ticks at the data's rate) (fast to slow; the slowest is the
isolation fallback's), updated only on gated ticks where the limb was scored, held between
them. The feature vector is ``phi(E) = sign(E) log(1 + |E|)`` of the ``spans x 4`` EWMAs
(row-major: span, then limb). Batch: :func:`evidence_features` over a trial; streaming:
:class:`EvidenceState` (per-stream) one tick at a time, the same numbers.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from limbwatch.limbs import ARRAY_ORDER, Limb
from limbwatch.verdict import LimbEvidence


def phi(e: np.ndarray) -> np.ndarray:
    """``sign(e) log(1 + |e|)``: the evidence as a feature (large EWMAs compressed)."""
    return np.sign(e) * np.log1p(np.abs(e))


def ewma_alphas(spans_ticks: Sequence[int]) -> np.ndarray:
    """(spans, 1) the EWMA weights ``2 / (span + 1)``."""
    return np.array([2.0 / (sp + 1.0) for sp in spans_ticks])[:, None]


def ewma_trace(z: np.ndarray, gate: np.ndarray, span: int) -> np.ndarray:
    """(T, 4) EWMA of ``z`` over the gated finite samples of each limb, held between them (0 before)."""
    from scipy.signal import lfilter

    a = 2.0 / (span + 1.0)
    T = len(z)
    out = np.zeros((T, z.shape[1]))
    for j in range(z.shape[1]):
        idx = np.flatnonzero(gate & np.isfinite(z[:, j]))
        if idx.size == 0:
            continue
        e = lfilter([a], [1.0, -(1.0 - a)], z[idx, j])
        pos = np.searchsorted(idx, np.arange(T), side="right") - 1
        out[:, j] = np.where(pos >= 0, e[np.maximum(pos, 0)], 0.0)
    return out


def evidence_features(z: np.ndarray, gate: np.ndarray, spans_ticks: Sequence[int]) -> np.ndarray:
    """(T, 4 x spans) the feature vector after each tick of a trial (``phi`` of the EWMAs)."""
    return np.concatenate([phi(ewma_trace(z, gate, sp)) for sp in spans_ticks], axis=1)


class EvidenceState:
    """One stream's evidence: the EWMAs ``E`` (spans, 4), the per-limb update count and score sums.

    The learned rule's compiled step updates these arrays in place; :meth:`update` is the
    NumPy update of the fallback rule (the same arithmetic)."""

    __slots__ = ("E", "n_upd", "sum_score", "n_scored", "n_flagged")

    def __init__(self, n_spans: int):
        self.E = np.zeros((n_spans, 4))
        self.n_upd = np.zeros(4, dtype=np.int64)
        self.sum_score = np.zeros(4)
        self.n_scored = np.zeros(4, dtype=np.int64)
        self.n_flagged = np.zeros(4, dtype=np.int64)

    def update(self, z: np.ndarray, scores: np.ndarray, alpha: np.ndarray, thr: np.ndarray):
        """One gated tick: (ok (4,), z with 0 where not finite), or None when no limb was scored."""
        ok = np.isfinite(z)
        if not ok.any():
            return None
        zz = np.where(ok, z, 0.0)
        self.E = np.where(ok, self.E + alpha * (zz - self.E), self.E)
        self.n_upd += ok
        sc = np.where(ok, scores, 0.0)
        self.sum_score += sc
        self.n_scored += ok
        self.n_flagged += ok & (sc > thr)
        return ok, zz

    def summary(self, active: np.ndarray) -> LazyEvidence:
        """Per active limb the mean score and flagged share so far (a copy, built when read)."""
        return LazyEvidence(active.copy(), self.sum_score.copy(), self.n_scored.copy(), self.n_flagged.copy())


def limb_evidence(active: np.ndarray, sum_score: np.ndarray, n_scored: np.ndarray,
                  n_flagged: np.ndarray) -> dict[Limb, LimbEvidence]:
    out = {}
    for lb in ARRAY_ORDER:
        n = int(n_scored[lb.code])
        if not active[lb.code]:
            continue
        out[lb] = LimbEvidence(score=float(sum_score[lb.code] / n) if n else float("nan"),
                               flagged_share=float(n_flagged[lb.code] / n) if n else 0.0)
    return out


class LazyEvidence(Mapping):
    """:func:`limb_evidence` at one tick, built when first read (a tick's assessment costs no dicts)."""

    __slots__ = ("_sums", "_d")

    def __init__(self, active, sum_score, n_scored, n_flagged):
        self._sums = (active, sum_score, n_scored, n_flagged)
        self._d: dict | None = None

    def _get(self) -> dict:
        if self._d is None:
            self._d = limb_evidence(*self._sums)
        return self._d

    def __getitem__(self, k):
        return self._get()[k]

    def __iter__(self):
        return iter(self._get())

    def __len__(self) -> int:
        return len(self._get())

    def __repr__(self) -> str:
        return repr(self._get())


__all__ = ["EvidenceState", "LazyEvidence", "evidence_features", "ewma_alphas", "ewma_trace", "limb_evidence",
           "phi"]
