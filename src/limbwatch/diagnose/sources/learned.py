"""The learned per-limb anomaly evidence: the detector's normalised scores ``z``, EWMAs over spans in seconds,
a multinomial logistic regression (classes N and each lost limb) on ``sign(E) log(1 + |E|)``; a limb's level is
its log-odds against N, ``logit(limb) - logit(N)`` clipped to ``+-llr_clip_nats`` (today's path, as a source).

Batch :meth:`LearnedSource.levels` is vectorised (``scipy.signal.lfilter`` EWMAs); a test holds it equal to
the tick loop (:meth:`step`, the compiled step of the rules' Diagnoser).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from limbwatch.diagnose._kernels import learned_step
from limbwatch.diagnose.calibration import label_traces, tick_weights
from limbwatch.diagnose.classifier import EvidenceClassifier
from limbwatch.diagnose.evidence import evidence_features
from limbwatch.diagnose.sources.base import EvidenceSource, Run
from limbwatch.verdict import Verdict


@dataclass(frozen=True)
class LearnedConfig:
    # the EWMA spans of z (60 Hz's 5 and 30 ticks, in seconds)
    spans_s: tuple[float, ...] = (5 / 60, 30 / 60)
    classifier_c: float = 1.0  # inverse L2 regularisation of the logistic regression
    llr_clip_nats: float = 10.0
    max_ticks: int = 40_000  # the classifier's training ticks at most (a seeded subsample)


def spans_ticks(spans_s: Sequence[float], rate_hz: float) -> tuple[int, ...]:
    return tuple(max(1, int(round(s * rate_hz))) for s in spans_s)


class _State:
    __slots__ = ("E", "n_upd", "sum_score", "n_scored", "n_flagged", "post", "level", "alpha", "thr", "seen")

    def __init__(self, n_spans: int, alpha: np.ndarray):
        self.E = np.zeros((n_spans, 4))
        self.n_upd = np.zeros(4, dtype=np.int64)
        self.sum_score = np.zeros(4)
        self.n_scored = np.zeros(4, dtype=np.int64)
        self.n_flagged = np.zeros(4, dtype=np.int64)
        self.post = np.zeros(4)
        self.level = np.zeros(4)
        self.alpha = alpha
        self.thr = np.full(4, np.inf)
        self.seen = False


@njit(cache=True, nogil=True)
def _levels_from_logits(work, lo, fault_rows, n_row, fault_codes, clip, level):  # pragma: no cover - compiled
    """``level[code] = clip(logit(limb) - logit(N))`` from the compiled step's logits at ``work[lo:]``."""
    for i in range(fault_rows.shape[0]):
        v = work[lo + fault_rows[i]] - work[lo + n_row]
        level[fault_codes[i]] = min(max(v, -clip), clip)


class LearnedSource(EvidenceSource):
    name = "learned"
    config_class = LearnedConfig

    def fit(self, runs: Sequence[Run]) -> LearnedSource:
        """A linear classifier on the gated ticks of ``runs`` (classes N and the lost limbs present)."""
        self.fitted_ = False
        if not runs:
            return self
        rate = runs[0].rate_hz
        used = {c for c in range(4) if any(np.isfinite(r.z[:, c]).any() for r in runs)}
        tr = label_traces([(r.features, r.scores, r.gate) for r in runs], _Identity(runs), spans_ticks(
            self.config.spans_s, rate), used)
        X = np.concatenate([t.X[t.label >= 0] for t in tr]) if tr else np.zeros((0, 0))
        y = np.concatenate([t.label[t.label >= 0] for t in tr]) if tr else np.zeros(0, int)
        if len(set(y.tolist())) < 2 or 0 not in set(y.tolist()):
            return self
        owner = np.concatenate([np.full(int((t.label >= 0).sum()), i) for i, t in enumerate(tr)])
        w = tick_weights(tr, y, owner)
        clf = EvidenceClassifier("linear", c=self.config.classifier_c, max_ticks=self.config.max_ticks)
        self.clf_ = clf.fit(X, y, w)
        self.fitted_ = True
        return self

    # ---------------------------------------------------------------- per tick
    def start(self, channels, rate_hz):
        if not self.fitted:
            return None
        return _State(len(self.config.spans_s), np.array([2.0 / (s + 1.0) for s in spans_ticks(
            self.config.spans_s, rate_hz)]))

    def step(self, state, values, present, codes, gate, z):
        if not gate:
            return state.level
        clf = self.clf_
        # z stands in for the scores: the step's score sums are not read here
        upd, _ = learned_step(state.E, state.alpha, z, z, state.thr, state.n_upd, state.sum_score, state.n_scored,
                              state.n_flagged, *clf.kernel_args, state.post, 0.0, 0.0, 1.0, 1.0, clf.work)
        if not upd:
            return state.level
        ka = clf.kernel_args
        _levels_from_logits(clf.work, len(clf.feat_mean_) + ka[2].shape[0], ka[6], int(ka[7]), ka[8],
                            float(self.config.llr_clip_nats), state.level)
        return state.level

    def _levels_of(self, lg: np.ndarray) -> np.ndarray:
        clf, c = self.clf_, self.config.llr_clip_nats
        out = np.zeros((len(lg), 4))
        for r, code in zip(clf.fault_rows, clf.fault_codes, strict=True):
            out[:, code] = np.clip(lg[:, r] - lg[:, clf.n_row], -c, c)
        return out

    def levels(self, run: Run, gait=None) -> np.ndarray:  # judges no gait: ``gait`` is ignored
        """Vectorised: the EWMAs of a whole trial, the logits at every tick, held before the first update."""
        T = len(run.z)
        if not self.fitted or T == 0:
            return np.zeros((T, 4))
        X = evidence_features(run.z, run.gate, spans_ticks(self.config.spans_s, run.rate_hz))
        out = self._levels_of(self.clf_.logits(X))
        first = np.flatnonzero(run.gate & np.isfinite(run.z).any(axis=1))
        out[:first[0] if first.size else T] = 0.0
        return out

    # ---------------------------------------------------------------- JSON
    def _state_json(self) -> dict:
        c = self.clf_
        return {"classes": [v.value for v in c.classes_], "coef": c.coef_.tolist(), "intercept": c.intercept_.tolist(),
                "feat_mean": c.feat_mean_.tolist(), "feat_scale": c.feat_scale_.tolist()}

    def _load_state(self, d: Mapping) -> None:
        self.clf_ = EvidenceClassifier.from_state(
            [Verdict.parse(v) for v in d["classes"]], np.asarray(d["coef"], float), np.asarray(d["intercept"], float),
            np.asarray(d["feat_mean"], float), np.asarray(d["feat_scale"], float), None)


class _Identity:
    """``label_traces`` takes a normalisation; a Run carries its ``z`` already."""

    def __init__(self, runs: Sequence[Run]):
        self._z = {id(r.scores): r.z for r in runs}

    def __call__(self, scores):
        return self._z[id(scores)]


__all__ = ["LearnedConfig", "LearnedSource"]
