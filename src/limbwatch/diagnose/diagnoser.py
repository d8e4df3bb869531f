"""From per-limb anomaly scores to a verdict: ``N``, the lost limb, or ``unknown``.

The rule (the same tick by tick in batch and in streaming; ``docs/diagnosis.md``):

1. **Gate.** Evidence is taken only while the robot is in motion, judged causally:
   the trailing ``gate_window_s`` RMS of the extension velocity, averaged over the
   limbs with records, exceeds ``gate_velocity_rms_mps``. At rest nothing changes.
2. **Normalise.** Per limb, ``z = (log(score + eps) - mu) / sd`` with ``mu, sd`` of
   the log-scores of that limb's intact samples (validation data): each limb is
   judged against its own intact distribution. ``z`` is clipped to ``[-evidence_clip, evidence_clip]``,
   and to ``[-z_clip, z_clip]`` where it enters the CUSUM.
3. **Detect (CUSUM).** Per limb ``S = min(max(0, S + z - cusum_k), cap)``; an alarm
   is raised when ``max(S) > cusum_h`` (``h`` calibrated on the intact training and
   validation trials: ``h_margin`` times the largest ``S`` seen there, at least
   ``h_min``). Single noisy samples cannot raise it; a lost limb (z >> k) does in a
   few samples. The alarm latches until :meth:`Diagnoser.reset` (a limb does not grow back).
4. **Isolate.** While alarmed, the verdict names the limb from the per-limb evidence
   ``E`` (EWMA of ``z`` over ``ewma_span_ticks`` gated samples): ``classifier`` = a
   4-way multinomial logistic regression on ``E`` learned from the validation fault
   trials (losing one limb also disturbs the other three in a characteristic way);
   ``argmax`` = the limb with the largest ``E``. ``auto`` keeps the one that names
   the lost limb more often on the validation fault ticks. A limb named on
   ``confirm_ticks`` gated ticks in a row is locked in (the robot stopping, or a
   later lull in the evidence, does not undo a confirmed loss).
5. **Unknown.** ``unknown`` when the top posterior is below ``unknown_below`` (several
   limbs look lost), or when the data is too poor: a fitted limb had records at fewer
   than ``min_present_share`` of the last ``presence_window_ticks`` ticks (a silent
   limb is missing data, never called lost on that ground), or the trial has no
   scorable sample.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from limbwatch.detect.base import Detector
from limbwatch.detect.features import STATE_INDEX, TrialFeatures
from limbwatch.errors import ModelError
from limbwatch.fsutil import atomic_write_text
from limbwatch.limbs import ARRAY_ORDER, Condition, Limb
from limbwatch.trial import LOG_V1_CHANNELS
from limbwatch.verdict import Assessment, LimbEvidence, Tick, Verdict

DIAGNOSER_JSON = "diagnoser.json"
FORMAT = "limbwatch-diagnoser"
FORMAT_VERSION = 1

#: Per-tick verdict codes of a trace: index into this tuple.
TRACE_VERDICTS: tuple[Verdict, ...] = (Verdict.N, Verdict.LF, Verdict.RF, Verdict.LB, Verdict.RB, Verdict.UNKNOWN)
_CODE = {v: i for i, v in enumerate(TRACE_VERDICTS)}
_VEL = [c.name for c in LOG_V1_CHANNELS].index("velocity_mps")


@dataclass(frozen=True)
class DiagnoserConfig:
    gate_window_s: float = 0.25
    gate_velocity_rms_mps: float = 0.1
    z_clip: float = 12.0  # CUSUM input clip: one wild sample adds at most z_clip - k
    evidence_clip: float = 60.0  # clip of z in the isolation evidence (wide: the lost limb must stand out)
    cusum_k: float = 2.5
    cusum_h: float | None = None  # None: calibrated by fit()
    h_margin: float = 1.5
    h_min: float = 8.0
    ewma_span_ticks: int = 20
    isolation: str = "auto"  # "auto" | "classifier" | "argmax"
    unknown_below: float = 0.5
    confirm_ticks: int = 15  # a limb named on this many gated ticks in a row is locked in until reset()
    min_present_share: float = 0.5
    presence_window_ticks: int = 60
    use_limbs: tuple[str, ...] | None = None  # restrict the evidence to these limbs (e.g. one model alone)
    classifier_c: float = 1.0
    max_classifier_ticks: int = 100_000
    seed: int = 0

    def __post_init__(self) -> None:
        if self.isolation not in ("auto", "classifier", "argmax"):
            raise ValueError("isolation must be 'auto', 'classifier' or 'argmax'")
        if self.ewma_span_ticks < 1 or self.presence_window_ticks < 1:
            raise ValueError("ewma_span_ticks and presence_window_ticks must be >= 1")
        if not 0 <= self.min_present_share <= 1 or not 0 <= self.unknown_below <= 1:
            raise ValueError("min_present_share and unknown_below must be in [0, 1]")
        if self.use_limbs is not None:
            for n in self.use_limbs:
                Limb.parse(n)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["use_limbs"] = None if self.use_limbs is None else list(self.use_limbs)
        return d

    @classmethod
    def from_dict(cls, d: Mapping) -> DiagnoserConfig:
        d = dict(d)
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ModelError(f"{DIAGNOSER_JSON}: unknown settings {unknown}")
        if d.get("use_limbs") is not None:
            d["use_limbs"] = tuple(d["use_limbs"])
        try:
            return cls(**d)
        except (TypeError, ValueError) as exc:
            raise ModelError(f"{DIAGNOSER_JSON}: {exc}") from None


@dataclass(frozen=True, eq=False)
class VerdictTrace:
    """Per tick of a trial: the verdict code (index into :data:`TRACE_VERDICTS`), confidence, gate."""

    verdict: np.ndarray  # (T,) int8
    confidence: np.ndarray  # (T,) float
    gate: np.ndarray  # (T,) bool
    time_ms: np.ndarray  # (T,)
    cusum_max: np.ndarray  # (T,) max over limbs of the CUSUM statistic

    def verdict_at(self, t: int) -> Verdict:
        return TRACE_VERDICTS[int(self.verdict[t])]

    def first_alarm(self) -> int | None:
        """The first tick whose verdict is not N, or None."""
        idx = np.flatnonzero(self.verdict != _CODE[Verdict.N])
        return int(idx[0]) if idx.size else None


@dataclass(frozen=True)
class TrialAssessment(Assessment):
    """An :class:`Assessment` of a whole trial, with the per-tick verdict trace."""

    trace: VerdictTrace | None = None
    alarm_time_ms: float | None = None
    name: str = ""


def motion_gate(velocity: np.ndarray, present: np.ndarray, window: int, threshold: float) -> np.ndarray:
    """Causal motion gate per tick from velocities (T, L) and presence (T, L); see the module doc."""
    T, L = present.shape
    v2 = np.where(present, np.nan_to_num(velocity) ** 2, 0.0)
    cnt = present.astype(np.float64)
    acc = np.zeros((T, L))
    n = np.zeros((T, L))
    for k in range(window - 1, -1, -1):  # oldest first, as the streaming ring does
        if k >= T:
            continue
        acc[k:] += v2[:T - k] if k else v2
        n[k:] += cnt[:T - k] if k else cnt
    return _gate_from_sums(acc, n, threshold)


def _gate_from_sums(acc: np.ndarray, n: np.ndarray, threshold: float) -> np.ndarray:
    have = n > 0
    rms = np.sqrt(np.where(have, acc / np.where(have, n, 1.0), 0.0))
    k = have.sum(axis=-1)
    mean = np.where(k > 0, rms.sum(axis=-1) / np.maximum(k, 1), 0.0)
    return (k > 0) & (mean > threshold)


class Diagnoser:
    """A verdict from a fitted detector's per-limb scores; batch (:meth:`diagnose_trial`) and streaming.

    Implements :class:`limbwatch.verdict.StreamScorer` (``reset``, ``update_one``).
    ``fit(val, train)`` learns the normalisation, ``h`` and the isolation classifier.
    """

    def __init__(self, detector: Detector, config: DiagnoserConfig | None = None):
        self.detector = detector
        self.config = config if config is not None else DiagnoserConfig()
        rate = 60.0
        self.gate_ticks_ = max(1, int(round(self.config.gate_window_s * rate)))
        self._set_defaults()
        self._stream = None
        self.reset()

    # ------------------------------------------------------------------ learned state
    def _set_defaults(self) -> None:
        """Uncalibrated state: normalise by the detector's own training mean/std of the score."""
        det = self.detector
        use = self._used_limbs()
        self.mu_ = np.zeros(4)
        self.sd_ = np.ones(4)
        self.eps_ = np.full(4, 1e-12)
        self.active_ = np.zeros(4, dtype=bool)
        for lb in use:
            ch = det.thresholds_.get(lb)
            if ch is None:
                continue
            m = max(ch.train_mean, 1e-12)
            cv = ch.train_std / m if m > 0 else 1.0
            self.mu_[lb.code] = math.log(m)
            self.sd_[lb.code] = max(math.sqrt(math.log1p(cv * cv)), 1e-3)
            self.eps_[lb.code] = 1e-3 * m
            self.active_[lb.code] = True
        self.h_ = self.config.cusum_h if self.config.cusum_h is not None else 4.0 * self.config.h_min
        self.coef_: np.ndarray | None = None
        self.intercept_: np.ndarray | None = None
        self.feat_mean_ = np.zeros(4)
        self.feat_scale_ = np.ones(4)
        self.isolation_ = "argmax"
        self.fit_report_: dict = {"calibrated": False}

    def _used_limbs(self) -> tuple[Limb, ...]:
        limbs = tuple(self.detector.limbs_)
        if self.config.use_limbs is not None:
            want = {Limb.parse(n) for n in self.config.use_limbs}
            limbs = tuple(lb for lb in limbs if lb in want)
        return limbs

    # ------------------------------------------------------------------ batch pieces
    def gate_of(self, features: TrialFeatures) -> np.ndarray:
        g = features.grid
        vel = np.full((g.n_ticks, 4), np.nan)
        pres = np.zeros((g.n_ticks, 4), dtype=bool)
        try:
            ci = g.channel_index("velocity_mps")
        except KeyError:
            return np.zeros(g.n_ticks, dtype=bool)
        for j, lb in enumerate(g.limbs):
            vel[:, lb.code] = g.values[:, j, ci]
            pres[:, lb.code] = g.present[:, j]
        return motion_gate(vel, pres, self.gate_ticks_, self.config.gate_velocity_rms_mps)

    def trial_scores(self, features: TrialFeatures) -> tuple[np.ndarray, np.ndarray]:
        """(scores (T, 4) at the gated ticks, gate (T,)): the detector scores the gated ticks."""
        gate = self.gate_of(features)
        f = dataclasses.replace(features, motion=gate)
        s = np.asarray(self.detector.score_trial(f), dtype=np.float64)
        s[~gate] = np.nan
        s[:, ~self.active_] = np.nan
        return s, gate

    def z_of(self, scores: np.ndarray) -> np.ndarray:
        """Normalised log-scores, clipped to ``evidence_clip`` (NaN where unscored)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            z = (np.log(np.maximum(scores, 0.0) + self.eps_) - self.mu_) / self.sd_
        c = self.config.evidence_clip
        return np.clip(z, -c, c)

    def _presence(self, features: TrialFeatures) -> np.ndarray:
        g = features.grid
        p = np.zeros((g.n_ticks, 4), dtype=bool)
        for j, lb in enumerate(g.limbs):
            p[:, lb.code] = g.present[:, j]
        return p

    # ------------------------------------------------------------------ the recursion
    def reset(self) -> None:
        """Forget the stream: statistics, alarm, buffers."""
        self.S_ = np.zeros(4)
        self.E_ = np.zeros(4)
        self.n_upd_ = np.zeros(4, dtype=np.int64)
        self.alarmed_ = False
        self.alarm_time_ms_: float | None = None
        self.sum_score_ = np.zeros(4)
        self.n_scored_ = np.zeros(4, dtype=np.int64)
        self.n_flagged_ = np.zeros(4, dtype=np.int64)
        W = self.config.presence_window_ticks
        self._pres_ring = np.zeros((W, 4), dtype=bool)
        self._pres_pos = 0
        self._pres_n = 0
        self._gate_v2 = np.zeros((self.gate_ticks_, 4))
        self._gate_n = np.zeros((self.gate_ticks_, 4))
        self._gate_pos = 0
        self.last_verdict_ = Verdict.N
        self.locked_: Verdict | None = None
        self.locked_conf_ = 0.0
        self._run_v: Verdict | None = None
        self._run_n = 0
        if self._stream is not None:
            self._stream.reset()
        thr = np.full(4, np.inf)
        for lb, c in getattr(self.detector, "thresholds_", {}).items():
            thr[lb.code] = c.threshold
        self._thr = thr

    def _advance(self, scores: np.ndarray, z: np.ndarray, gate: bool, present_share_ok: bool,
                 time_ms: float) -> tuple[Verdict, float]:
        """One tick of the rule; ``scores``/``z`` (4,) with NaN where unscored."""
        cfg = self.config
        if gate:
            ok = np.isfinite(z)
            if ok.any():
                a = 2.0 / (cfg.ewma_span_ticks + 1.0)
                zz = np.where(ok, z, 0.0)
                zc = np.clip(zz, -cfg.z_clip, cfg.z_clip)
                self.S_ = np.where(ok, np.minimum(np.maximum(self.S_ + zc - cfg.cusum_k, 0.0), 10.0 * self.h_),
                                   self.S_)
                self.E_ = np.where(ok, self.E_ + a * (zz - self.E_), self.E_)
                self.n_upd_ += ok
                sc = np.where(ok, scores, 0.0)
                self.sum_score_ += sc
                self.n_scored_ += ok
                self.n_flagged_ += ok & (sc > self._thr)
                if not self.alarmed_ and float(self.S_.max()) > self.h_:
                    self.alarmed_ = True
        if not present_share_ok and not (self.alarmed_ and self.last_verdict_ not in (Verdict.N, Verdict.UNKNOWN)):
            v, conf = Verdict.UNKNOWN, 0.0
        elif self.locked_ is not None:
            v = self.locked_
            if gate:
                self.locked_conf_ = max(self.locked_conf_, float(self.posteriors()[v.limb.code]))
            conf = self.locked_conf_
        elif self.alarmed_:
            v, conf = self._isolate()
            if gate:
                if v is self._run_v and v is not Verdict.UNKNOWN:
                    self._run_n += 1
                else:
                    self._run_v, self._run_n = v, 1
                if v is not Verdict.UNKNOWN and self._run_n >= cfg.confirm_ticks:
                    self.locked_, self.locked_conf_ = v, conf
        elif not self.n_upd_[self.active_].any():
            v, conf = Verdict.N, 0.5
        else:
            v, conf = Verdict.N, 1.0 - 0.5 * min(float(self.S_.max()) / self.h_, 1.0)
        if v is not Verdict.N and self.alarm_time_ms_ is None:
            self.alarm_time_ms_ = time_ms
        self.last_verdict_ = v
        return v, conf

    def posteriors(self) -> np.ndarray:
        """(4,) the isolation posterior over the limbs (array order) from the current evidence."""
        act = self.active_
        if self.isolation_ == "classifier" and self.coef_ is not None:
            x = (self.E_ - self.feat_mean_) * self.feat_scale_
            logit = self.coef_ @ x + self.intercept_
        else:
            logit = self.E_.copy()
        logit = np.where(act, logit, -np.inf)
        m = logit[act].max() if act.any() else 0.0
        p = np.where(act, np.exp(logit - m), 0.0)
        return p / p.sum() if p.sum() > 0 else p

    def _isolate(self) -> tuple[Verdict, float]:
        p = self.posteriors()
        if not p.any():
            return Verdict.UNKNOWN, 0.0
        j = int(np.argmax(p))
        if p[j] < self.config.unknown_below:
            return Verdict.UNKNOWN, float(1.0 - p[j])
        return Verdict.of(ARRAY_ORDER[j]), float(p[j])

    def evidence(self) -> dict[Limb, LimbEvidence]:
        out = {}
        for lb in ARRAY_ORDER:
            n = int(self.n_scored_[lb.code])
            if not self.active_[lb.code]:
                continue
            out[lb] = LimbEvidence(score=float(self.sum_score_[lb.code] / n) if n else float("nan"),
                                   flagged_share=float(self.n_flagged_[lb.code] / n) if n else 0.0)
        return out

    # ------------------------------------------------------------------ batch
    def diagnose_trial(self, features: TrialFeatures) -> TrialAssessment:
        """The verdict over a whole trial (its last tick's) and the verdict at every tick."""
        scores, gate = self.trial_scores(features)
        return self._run(features, scores, gate)

    def _run(self, features: TrialFeatures, scores: np.ndarray, gate: np.ndarray, *,
             rearm: bool = False) -> TrialAssessment:
        g = features.grid
        T = g.n_ticks
        z = self.z_of(scores)
        pres = self._presence(features)
        W = self.config.presence_window_ticks
        c = np.concatenate([np.zeros((1, 4)), np.cumsum(pres, axis=0)])
        t = np.arange(T)
        lo = np.maximum(t + 1 - W, 0)
        share = (c[t + 1] - c[lo]) / (t + 1 - lo)[:, None]
        need = self.active_
        ok_share = (share[:, need] >= self.config.min_present_share).all(axis=1) if need.any() else \
            np.zeros(T, dtype=bool)
        time_ms = g.t0_ms + 1000.0 * g.time_s
        self.reset()
        verdict = np.zeros(T, dtype=np.int8)
        conf = np.zeros(T)
        smax = np.zeros(T)
        self.alarms_: list[int] = []
        for k in range(T):
            v, cf = self._advance(scores[k], z[k], bool(gate[k]), bool(ok_share[k]), float(time_ms[k]))
            if rearm and self.alarmed_:
                self.alarms_.append(k)
                self.S_[:] = 0.0
                self.alarmed_ = False
                self.last_verdict_ = Verdict.N
                self.locked_, self._run_v, self._run_n = None, None, 0
            verdict[k] = _CODE[v]
            conf[k] = cf
            smax[k] = self.S_.max()
        trace = VerdictTrace(verdict, conf, gate, time_ms, smax)
        if T == 0 or not np.isfinite(scores[:, need]).any():
            final, fconf = Verdict.UNKNOWN, 0.0  # nothing to judge
        else:
            final, fconf = TRACE_VERDICTS[int(verdict[-1])], float(conf[-1])
        a = TrialAssessment(verdict=final, confidence=fconf, per_limb=self.evidence(),
                            time_ms=float(time_ms[-1]) if T else None, trace=trace,
                            alarm_time_ms=self.alarm_time_ms_, name=features.name)
        self.reset()
        return a

    # ------------------------------------------------------------------ streaming
    def _stream_scorer(self):
        if self._stream is None:
            self._stream = stream_scorer_for(self.detector)
            try:
                self._ch_idx = [[c.name for c in LOG_V1_CHANNELS].index(n) for n in self.detector.channels_]
            except ValueError:
                raise ModelError(f"the model needs channels {list(self.detector.channels_)}; a stream "
                                 f"carries {[c.name for c in LOG_V1_CHANNELS]}") from None
        return self._stream

    def update_one(self, tick: Tick) -> Assessment:
        """Score one tick and advance the rule; the current assessment."""
        scorer = self._stream_scorer()
        vals = np.full((4, len(self._ch_idx)), np.nan)
        pres = np.zeros(4, dtype=bool)
        tv = np.asarray(tick.values, dtype=np.float64)
        tp = np.asarray(tick.present, dtype=bool)
        vel = np.zeros(4)
        for j, lb in enumerate(tick.limbs):
            if tp[j]:
                row = tv[j]
                vals[lb.code] = row[self._ch_idx]
                pres[lb.code] = bool(np.isfinite(vals[lb.code]).all())
                vel[lb.code] = row[_VEL] if pres[lb.code] else 0.0
        # gate ring (same arithmetic as motion_gate)
        i = self._gate_pos
        self._gate_v2[i] = np.where(pres, vel * vel, 0.0)
        self._gate_n[i] = pres
        self._gate_pos = (i + 1) % self.gate_ticks_
        order = [(self._gate_pos + k) % self.gate_ticks_ for k in range(self.gate_ticks_)]
        acc = np.zeros(4)
        n = np.zeros(4)
        for r in order:
            acc += self._gate_v2[r]
            n += self._gate_n[r]
        gate = bool(_gate_from_sums(acc[None], n[None], self.config.gate_velocity_rms_mps)[0])
        # presence
        self._pres_ring[self._pres_pos] = pres
        self._pres_pos = (self._pres_pos + 1) % self.config.presence_window_ticks
        self._pres_n = min(self._pres_n + 1, self.config.presence_window_ticks)
        share = self._pres_ring.sum(axis=0) / self._pres_n
        ok_share = bool((share[self.active_] >= self.config.min_present_share).all()) if self.active_.any() \
            else False
        s = scorer.score(vals, pres, gate)
        s = np.where(self.active_ & gate, s, np.nan)
        z = self.z_of(s[None])[0]
        v, conf = self._advance(s, z, gate, ok_share, float(tick.time_ms))
        return Assessment(verdict=v, confidence=conf, per_limb=self.evidence(), time_ms=float(tick.time_ms))

    # ------------------------------------------------------------------ fit
    def fit(self, val: Sequence[TrialFeatures], train: Sequence[TrialFeatures] = ()) -> Diagnoser:
        """Calibrate from labelled trials: normalisation and ``h`` from intact ticks, isolation from faults."""
        cfg = self.config
        n_idx = STATE_INDEX[Condition.N]
        calib = list(val) + list(train)
        if not calib:
            return self
        runs = []
        for f in calib:
            s, gate = self.trial_scores(f)
            runs.append((f, s, gate))
        # 1. normalisation: log-scores of intact gated samples, per limb (validation first)
        src = [r for r, f in zip(runs, calib, strict=True) if f in val] or runs
        for lb in self._used_limbs():
            vals = []
            for f, s, gate in src:
                m = gate & (f.state == n_idx) & np.isfinite(s[:, lb.code])
                vals.append(s[m, lb.code])
            x = np.concatenate(vals) if vals else np.zeros(0)
            if x.size < 10:
                continue
            med = float(np.median(x))
            self.eps_[lb.code] = max(1e-3 * med, 1e-12)
            lx = np.log(np.maximum(x, 0) + self.eps_[lb.code])
            self.mu_[lb.code] = float(lx.mean())
            self.sd_[lb.code] = max(float(lx.std()), 1e-6)
            self.active_[lb.code] = True
        # 2. h: CUSUM over the intact ticks (never alarming) of every calibration trial
        peak = 0.0
        for f, s, gate in runs:
            z = self.z_of(s)
            sel = gate & (f.state == n_idx)
            for lb in self._used_limbs():
                col = z[sel, lb.code]
                col = np.clip(col[np.isfinite(col)], -cfg.z_clip, cfg.z_clip)
                peak = max(peak, _cusum_peak(col.tolist(), cfg.cusum_k))
        self.h_ = cfg.cusum_h if cfg.cusum_h is not None else max(cfg.h_min, cfg.h_margin * peak)
        # 3. isolation: evidence vectors at the fault ticks of the validation trials
        feats, labels = [], []
        for f, s, gate in src:
            if f.condition is None or f.condition.is_intact:
                continue
            tr = self._evidence_trace(f, s, gate)
            m = gate & f.damaged & np.isfinite(tr).all(axis=1)
            feats.append(tr[m])
            labels.append(np.full(int(m.sum()), f.condition.limb.code))
        X = np.concatenate(feats) if feats else np.zeros((0, 4))
        y = np.concatenate(labels) if labels else np.zeros(0, int)
        report = {"calibrated": True, "h": self.h_, "intact_cusum_peak": peak, "n_isolation_ticks": int(len(y))}
        act_codes = [lb.code for lb in self._used_limbs() if self.active_[lb.code]]
        argmax_acc = float(np.mean(np.argmax(np.where(self.active_, X, -np.inf), axis=1) == y)) if len(y) else None
        report["argmax_val_accuracy"] = argmax_acc
        classes = sorted(set(y.tolist()))
        self.isolation_ = "argmax"
        if cfg.isolation != "argmax" and len(act_codes) > 1 and classes == sorted(act_codes):
            from sklearn.linear_model import LogisticRegression

            idx = np.random.default_rng(cfg.seed).permutation(len(y))[:cfg.max_classifier_ticks]
            Xs, ys = X[idx], y[idx]
            self.feat_mean_ = Xs.mean(axis=0)
            sd = Xs.std(axis=0)
            self.feat_scale_ = np.where(sd > 1e-9, 1.0 / np.where(sd > 1e-9, sd, 1.0), 1.0)
            clf = LogisticRegression(C=cfg.classifier_c, max_iter=1000)
            clf.fit((Xs - self.feat_mean_) * self.feat_scale_, ys)
            coef = np.zeros((4, 4))
            inter = np.full(4, -1e9)
            for ci, c in enumerate(clf.classes_):
                coef[int(c)] = clf.coef_[ci] if len(clf.classes_) > 2 else (clf.coef_[0] * (1 if ci else -1) / 2)
                inter[int(c)] = clf.intercept_[ci] if len(clf.classes_) > 2 else \
                    (clf.intercept_[0] * (1 if ci else -1) / 2)
            pred = np.argmax((X - self.feat_mean_) * self.feat_scale_ @ coef.T + inter, axis=1)
            clf_acc = float(np.mean(pred == y))
            report["classifier_val_accuracy"] = clf_acc
            if cfg.isolation == "classifier" or clf_acc > (argmax_acc or 0.0):
                self.coef_, self.intercept_ = coef, inter
                self.isolation_ = "classifier"
        report["isolation"] = self.isolation_
        self.fit_report_ = report
        return self

    def _evidence_trace(self, f: TrialFeatures, s: np.ndarray, gate: np.ndarray) -> np.ndarray:
        """(T, 4) the EWMA evidence after each tick (NaN for a limb not yet updated)."""
        z = self.z_of(s)
        a = 2.0 / (self.config.ewma_span_ticks + 1.0)
        E = np.zeros(4)
        n = np.zeros(4, dtype=bool)
        out = np.full((len(z), 4), np.nan)
        for t in range(len(z)):
            if gate[t]:
                ok = np.isfinite(z[t])
                E = np.where(ok, E + a * (np.where(ok, z[t], 0.0) - E), E)
                n |= ok
            out[t] = np.where(n | ~self.active_, E, np.nan)
        return out

    # ------------------------------------------------------------------ persistence
    def to_dict(self) -> dict:
        return {
            "format": FORMAT, "format_version": FORMAT_VERSION, "model": self.detector.name,
            "config": self.config.to_dict(),
            "state": {
                "mu": self.mu_.tolist(), "sd": self.sd_.tolist(), "eps": self.eps_.tolist(),
                "active": self.active_.tolist(), "h": self.h_, "isolation": self.isolation_,
                "coef": None if self.coef_ is None else self.coef_.tolist(),
                "intercept": None if self.intercept_ is None else self.intercept_.tolist(),
                "feat_mean": self.feat_mean_.tolist(), "feat_scale": self.feat_scale_.tolist(),
                "fit_report": self.fit_report_,
            },
        }

    @classmethod
    def from_dict(cls, detector: Detector, d: Mapping, *, where: str = DIAGNOSER_JSON) -> Diagnoser:
        if not isinstance(d, Mapping) or d.get("format") != FORMAT:
            raise ModelError(f"{where}: not a limbwatch diagnoser file")
        if d.get("format_version") != FORMAT_VERSION:
            raise ModelError(f"{where}: format version {d.get('format_version')!r}, expected {FORMAT_VERSION}")
        if d.get("model") != detector.name:
            raise ModelError(f"{where}: made for model {d.get('model')!r}, the bundle holds {detector.name!r}")
        diag = cls(detector, DiagnoserConfig.from_dict(d.get("config", {})))
        try:
            st = d["state"]
            diag.mu_ = _vec(st["mu"])
            diag.sd_ = _vec(st["sd"])
            diag.eps_ = _vec(st["eps"])
            diag.active_ = np.asarray(st["active"], dtype=bool).reshape(4)
            diag.h_ = float(st["h"])
            diag.isolation_ = str(st["isolation"])
            diag.coef_ = None if st["coef"] is None else np.asarray(st["coef"], float).reshape(4, 4)
            diag.intercept_ = None if st["intercept"] is None else _vec(st["intercept"])
            diag.feat_mean_ = _vec(st["feat_mean"])
            diag.feat_scale_ = _vec(st["feat_scale"])
            diag.fit_report_ = dict(st.get("fit_report", {}))
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelError(f"{where}: the diagnoser state is incomplete or malformed ({exc!r})") from None
        if diag.isolation_ not in ("classifier", "argmax") or not (diag.h_ > 0) \
                or (diag.isolation_ == "classifier" and diag.coef_ is None):
            raise ModelError(f"{where}: inconsistent diagnoser state")
        diag.reset()
        return diag

    def save(self, folder: str | Path) -> Path:
        """Write ``diagnoser.json`` into a bundle folder (atomic)."""
        path = Path(folder) / DIAGNOSER_JSON
        atomic_write_text(path, json.dumps(self.to_dict(), indent=1, sort_keys=True) + "\n")
        return path


def _cusum_peak(z: list[float], k: float) -> float:
    """The largest value of the one-sided CUSUM ``S = max(0, S + z - k)`` over a sequence."""
    S = 0.0
    peak = 0.0
    for v in z:
        S = S + v - k
        if S < 0.0:
            S = 0.0
        elif S > peak:
            peak = S
    return peak


def _vec(v) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64).reshape(4)
    if not np.all(np.isfinite(a)):
        raise ValueError("non-finite value")
    return a


def stream_scorer_for(detector: Detector):
    """An object with ``reset()`` and ``score(values (4, C), present (4,), gate) -> (4,)`` for ``detector``."""
    if hasattr(detector, "stream_scorer"):
        return detector.stream_scorer()
    models = getattr(detector, "models_", None)
    if isinstance(models, Mapping) and all(hasattr(m, "score") for m in models.values()):
        from limbwatch.detect.models.baselines import _PerLimbStream

        return _PerLimbStream({lb.code: m.score for lb, m in models.items()})
    raise ModelError(f"model {detector.name!r} has no streaming scorer")


def attach_diagnoser(folder: str | Path, detector: Detector, val: Sequence[TrialFeatures],
                     train: Sequence[TrialFeatures] = (), config: DiagnoserConfig | None = None) -> Diagnoser:
    """Fit a Diagnoser for ``detector`` (calibrated on ``val`` + ``train``) and write it into the bundle ``folder``."""
    diag = Diagnoser(detector, config).fit(val, train)
    diag.save(folder)
    return diag


def load_diagnoser(folder: str | Path, detector: Detector | None = None) -> Diagnoser:
    """The Diagnoser of a bundle folder: ``diagnoser.json`` if present, else uncalibrated defaults."""
    from limbwatch.detect.bundle import load_bundle

    folder = Path(folder)
    det = detector if detector is not None else load_bundle(folder).detector
    path = folder / DIAGNOSER_JSON
    if not path.is_file():
        return Diagnoser(det)
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelError(f"{path}: not valid JSON ({exc})") from None
    return Diagnoser.from_dict(det, d, where=str(path))


__all__ = ["DIAGNOSER_JSON", "Diagnoser", "DiagnoserConfig", "TRACE_VERDICTS", "TrialAssessment",
           "VerdictTrace", "attach_diagnoser", "load_diagnoser", "motion_gate", "stream_scorer_for"]
