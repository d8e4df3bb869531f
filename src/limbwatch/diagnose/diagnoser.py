"""From per-limb anomaly scores to a verdict: ``N``, the lost limb, or ``unknown``.

The rule (the same tick by tick in batch and in streaming; ``docs/diagnosis.md``):

1. **Gate.** Evidence is taken only while the robot is in steady motion, judged
   causally (:class:`MotionGate`): the trailing ``gate_window_s`` RMS of the extension
   velocity exceeds ``gate_velocity_rms_mps`` and ``steady_ratio`` times the trailing
   ``steady_window_s`` RMS, past the first ``warmup_ticks`` of a bout. At rest, while
   landing for good and in the first hops, nothing changes.
2. **Normalise.** Per limb, ``z = (log(score + eps) - mu) / sd`` with ``mu, sd`` of
   the log-scores of that limb's intact samples (validation trials): each limb is
   judged against its own intact distribution, so a limb that reconstructs *better*
   than usual (a lost limb swinging free can) shows as a negative ``z``.
3. **Evidence.** Per limb, EWMAs of ``z`` over the gated samples, one per span in
   ``spans_ticks`` (fast to slow; the last is the isolation fallback's); the feature
   vector is ``sign(E) log(1 + |E|)`` of the ``4 x len(spans_ticks)``.
4. **Detect, learned (default when the calibration trials have intact and fault
   trials).** A multinomial logistic regression (balanced classes) on the feature
   vector, classes N and each lost limb, is learned from the gated ticks of the
   validation and training trials (the detector saw only the intact ticks of the
   latter). Per tick, ``llr = log P(some limb lost) - log P(N)`` (clipped to
   ``llr_clip``); a CUSUM ``L = max(0, L + llr - llr_k)`` raises the alarm when
   ``L > h``. ``h`` is ``h_margin`` times the largest ``L`` over the intact ticks,
   computed out of fold (``calibration_folds`` folds of trials: the classifier that
   scores a trial was fitted without it), and at least ``h_min``. Single noisy samples cannot raise it; a sustained change does.
   **Fallback (``cusum_z``, no fault labels):** per limb ``S = max(0, S + min(z, z_clip) - cusum_k)``,
   alarm when ``max(S) > h``.
5. **Isolate.** While alarmed, the verdict names the limb with the largest posterior
   among the lost-limb classes of the same classifier: losing one limb disturbs the
   other three too, and the classifier learns each loss's whole pattern, so the lost
   limb is named rather than the most disturbed one. (Fallback: the largest slow ``E``.)
   The alarm latches until :meth:`Diagnoser.reset`; a limb named on ``confirm_ticks``
   gated ticks in a row is locked in (the robot stopping does not undo a confirmed loss).
6. **Unknown.** ``unknown`` when the top limb posterior is below ``unknown_below``
   (several limbs look lost), or when the data is too poor: a used limb had records
   at fewer than ``min_present_share`` of the last ``presence_window_ticks`` ticks (a
   silent limb is missing data, never called lost on that ground), or the trial has
   no scorable sample.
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
from limbwatch.diagnose._kernels import gate_raw, learned_step, tick_inputs, z_scores
from limbwatch.detect.features import STATE_INDEX, TrialFeatures
from limbwatch.errors import ModelError
from limbwatch.limbs import ARRAY_ORDER, Condition, Limb
from limbwatch.trial import LOG_V1_CHANNELS, MINITAUR_MOTION, Channel, MotionSpec
from limbwatch.verdict import Assessment, LimbEvidence, Tick, Verdict

DIAGNOSER_JSON = "diagnoser.json"
FORMAT = "limbwatch-diagnoser"
FORMAT_VERSION = 1

#: Per-tick verdict codes of a trace: index into this tuple.
TRACE_VERDICTS: tuple[Verdict, ...] = (Verdict.N, Verdict.LF, Verdict.RF, Verdict.LB, Verdict.RB, Verdict.UNKNOWN)
_CODE = {v: i for i, v in enumerate(TRACE_VERDICTS)}
#: The CUSUM references ``fit`` tries for the learned llr (the one with the fewest missed faults, then the
#: smallest p95 and median delay on the calibration trials, out of fold, wins).
LLR_K_GRID = (0.0, 0.5, 1.0, 2.0, 3.0, 5.0)


@dataclass(frozen=True)
class DiagnoserConfig:
    gate_window_s: float = 0.25
    # None: the data's own motion threshold (Grid.motion, from the robot profile; the Minitaur's 0.1 m/s
    # of extension velocity). The gate's channel is always the data's motion channel.
    gate_velocity_rms_mps: float | None = None
    steady_window_s: float = 1.0
    # The 0.25 s RMS must stay >= 0.6 x the 1 s RMS: no evidence while the robot lands to stand
    # (where the unsteady signals raised false alarms; docs/diagnosis.md). 0: off.
    steady_ratio: float = 0.6
    rest_ticks: int = 30
    warmup_ticks: int = 0
    evidence_clip: float = 60.0  # z is clipped to +-this before the EWMAs
    spans_ticks: tuple[int, ...] = (5, 30)
    detection: str = "auto"  # "auto" | "learned" | "cusum_z"
    llr_k: float | None = None  # CUSUM reference of the learned llr; None: chosen by fit() from LLR_K_GRID
    llr_clip: float = 10.0  # one tick adds at most this to the learned CUSUM
    calibration_folds: int = 4  # h from out-of-fold log-likelihood ratios (folds of trials)
    z_clip: float = 12.0  # cusum_z: one wild sample adds at most z_clip - cusum_k
    cusum_k: float = 2.5  # cusum_z reference, in intact standard deviations
    cusum_h: float | None = None  # None: calibrated by fit()
    h_margin: float = 1.5
    h_min: float = 8.0
    unknown_below: float = 0.5
    confirm_ticks: int = 15  # a limb named on this many gated ticks in a row is locked in until reset()
    min_present_share: float = 0.5
    presence_window_ticks: int = 60
    use_limbs: tuple[str, ...] | None = None  # restrict the evidence to these limbs (e.g. one model alone)
    classifier: str = "auto"  # "linear" (multinomial logistic regression) | "mlp" (one hidden ReLU layer)
    # | "auto": the one with fewer missed faults, better isolation, shorter delays, out of fold
    classifier_c: float = 1.0  # linear: inverse regularisation
    mlp_hidden: int = 16
    mlp_alpha: float = 1e-3
    mlp_epochs: int = 60
    max_classifier_ticks: int = 40_000
    seed: int = 0

    def __post_init__(self) -> None:
        if self.classifier not in ("auto", "mlp", "linear"):
            raise ValueError("classifier must be 'auto', 'mlp' or 'linear'")
        if self.detection not in ("auto", "learned", "cusum_z"):
            raise ValueError("detection must be 'auto', 'learned' or 'cusum_z'")
        if not self.spans_ticks or min(*self.spans_ticks, self.presence_window_ticks, self.confirm_ticks) < 1:
            raise ValueError("spans, presence_window_ticks and confirm_ticks must be >= 1")
        if not 0 <= self.min_present_share <= 1 or not 0 <= self.unknown_below <= 1:
            raise ValueError("min_present_share and unknown_below must be in [0, 1]")
        if self.use_limbs is not None:
            for n in self.use_limbs:
                Limb.parse(n)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["use_limbs"] = None if self.use_limbs is None else list(self.use_limbs)
        d["spans_ticks"] = list(self.spans_ticks)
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
        if "spans_ticks" in d:
            d["spans_ticks"] = tuple(d["spans_ticks"])
        try:
            return cls(**d)
        except (TypeError, ValueError) as exc:
            raise ModelError(f"{DIAGNOSER_JSON}: {exc}") from None


@dataclass(frozen=True, eq=False)
class VerdictTrace:
    """Per tick of a trial: the verdict code (index into :data:`TRACE_VERDICTS`), confidence, gate, statistic."""

    verdict: np.ndarray  # (T,) int8
    confidence: np.ndarray  # (T,) float
    gate: np.ndarray  # (T,) bool
    time_ms: np.ndarray  # (T,)
    statistic: np.ndarray  # (T,) the detection statistic divided by h (alarm above 1)
    #: (T, 4) per limb (array order) the slow EWMA of the normalised log-score ``z`` after the tick: the
    #: evidence the isolation and the fallback use (NaN for a limb the diagnoser does not use).
    evidence: np.ndarray | None = None
    #: (T, 4) the isolation posterior over the limbs after the tick (0 before any gated tick).
    posterior: np.ndarray | None = None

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


class MotionGate:
    """The causal in-motion gate, one tick at a time (the same object serves batch and streaming).

    Per tick, from each limb's extension velocity: ``short`` and ``long`` = the RMS over the
    last ``gate_window_s`` and ``steady_window_s`` (mean over the limbs with records). Raw
    motion: ``short > gate_velocity_rms_mps`` and ``short >= steady_ratio * long`` (the
    second drops within a few ticks when the robot lands for good, while a trailing window
    alone would still count the settling as motion). A *bout* starts when raw motion
    follows at least ``rest_ticks`` ticks without; its first ``warmup_ticks`` ticks are
    not evidence (the first hops after standing). The gate is raw motion past the warm-up.
    """

    def __init__(self, config: DiagnoserConfig, rate_hz: float = 60.0, motion: MotionSpec = MINITAUR_MOTION):
        self.ws = max(1, int(round(config.gate_window_s * rate_hz)))
        self.wl = max(self.ws, int(round(config.steady_window_s * rate_hz)))
        self.thr = float(config.gate_velocity_rms_mps if config.gate_velocity_rms_mps is not None
                         else motion.rms_threshold)
        self.ratio = float(config.steady_ratio)
        self.rest = config.rest_ticks
        self.warm = config.warmup_ticks
        self.reset()

    def reset(self) -> None:
        self.v2 = np.zeros((self.wl, 4))
        self.n = np.zeros((self.wl, 4))
        self.pos = 0
        self.off_run = self.rest
        self.since_on = 0

    def _raw(self, short: np.ndarray, long: np.ndarray) -> np.ndarray:
        """Raw motion from the windowed RMS values (short, long), any leading shape."""
        return (short > self.thr) & ((self.ratio <= 0) | (short >= self.ratio * long))

    def _bout(self, raw: bool) -> bool:
        if not raw:
            self.off_run += 1
            return False
        if self.off_run >= self.rest:
            self.since_on = 0
        self.off_run = 0
        self.since_on += 1
        return self.since_on > self.warm

    def step(self, velocity: np.ndarray, present: np.ndarray) -> bool:
        """One tick: velocities (4,) and presence (4,) in array order; True when the tick is evidence.

        The ring holds ``nan_to_num(v) ** 2`` of the present limbs; the windows are summed oldest
        first, as :meth:`run` sums them (compiled: :func:`limbwatch.diagnose._kernels.gate_raw`)."""
        raw, self.pos = gate_raw(self.v2, self.n, self.pos, np.asarray(velocity, dtype=np.float64),
                                 np.asarray(present, dtype=np.bool_), self.ws, self.wl, self.thr, self.ratio)
        return self._bout(raw)

    def run(self, velocity: np.ndarray, present: np.ndarray) -> np.ndarray:
        """The gate over a whole trial, velocities (T, 4) and presence (T, 4): what :meth:`step` gives tick by tick."""
        T = len(present)
        v2 = np.where(present, np.nan_to_num(velocity) ** 2, 0.0)
        n = present.astype(np.float64)

        def window_sums(w):
            acc, cnt = np.zeros((T, 4)), np.zeros((T, 4))
            for k in range(w - 1, -1, -1):  # oldest first, as the ring is summed
                if k < T:
                    acc[k:] += v2[:T - k]
                    cnt[k:] += n[:T - k]
            return acc, cnt

        short = _windowed_rms(*window_sums(self.ws))
        long = _windowed_rms(*window_sums(self.wl)) if self.ratio > 0 else np.zeros(T)
        raw = self._raw(short, long)
        self.reset()
        return np.array([self._bout(bool(r)) for r in raw], dtype=bool)


def _windowed_rms(acc: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Mean over the limbs with records of sqrt(sum v^2 / count); (..., 4) -> (...)."""
    have = n > 0.5
    rms = np.sqrt(np.where(have, np.maximum(acc, 0.0) / np.where(have, n, 1.0), 0.0))
    k = have.sum(axis=-1)
    return np.where(k > 0, rms.sum(axis=-1) / np.maximum(k, 1), 0.0)


def motion_gate(velocity: np.ndarray, present: np.ndarray, config: DiagnoserConfig,
                motion: MotionSpec = MINITAUR_MOTION) -> np.ndarray:
    """The :class:`MotionGate` over a whole trial: velocities (T, 4), presence (T, 4) -> (T,) bool."""
    return MotionGate(config, motion=motion).run(velocity, present)


def _phi(e: np.ndarray) -> np.ndarray:
    return np.sign(e) * np.log1p(np.abs(e))


def _logsumexp(x: np.ndarray, axis=-1) -> np.ndarray:
    m = np.max(x, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    return (m + np.log(np.sum(np.exp(x - m), axis=axis, keepdims=True))).squeeze(axis)


def _ewma_trace(z: np.ndarray, gate: np.ndarray, span: int) -> np.ndarray:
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


class Diagnoser:
    """A verdict from a fitted detector's per-limb scores; batch (:meth:`diagnose_trial`) and streaming.

    Implements :class:`limbwatch.verdict.StreamScorer` (``reset``, ``update_one``).
    ``fit(val, train)`` learns the normalisation, the classifier and ``h``.
    """

    def __init__(self, detector: Detector, config: DiagnoserConfig | None = None):
        self.detector = detector
        self.config = config if config is not None else DiagnoserConfig()
        self._gate = MotionGate(self.config)
        self._stream = None
        self._stream_channels: tuple[str, ...] = tuple(c.name for c in LOG_V1_CHANNELS)
        self._stream_motion = MINITAUR_MOTION
        self._set_defaults()
        self.reset()

    # ------------------------------------------------------------------ learned state
    def _set_defaults(self) -> None:
        """Uncalibrated state: normalise by the detector's own training mean/std; ``cusum_z`` detection."""
        self.mu_ = np.zeros(4)
        self.sd_ = np.ones(4)
        self.eps_ = np.full(4, 1e-12)
        self.active_ = np.zeros(4, dtype=bool)
        for lb in self._used_limbs():
            ch = self.detector.thresholds_.get(lb)
            if ch is None:
                continue
            m = max(ch.train_mean, 1e-12)
            cv = ch.train_std / m
            self.mu_[lb.code] = math.log(m)
            self.sd_[lb.code] = max(math.sqrt(math.log1p(cv * cv)), 1e-3)
            self.eps_[lb.code] = 1e-3 * m
            self.active_[lb.code] = True
        self.detection_ = "cusum_z"
        self.llr_k_ = self.config.llr_k if self.config.llr_k is not None else 0.0
        self.h_ = self.config.cusum_h if self.config.cusum_h is not None else 4.0 * self.config.h_min
        self.classes_: list[Verdict] = []
        self.coef_: np.ndarray | None = None
        self.hidden_: tuple[np.ndarray, np.ndarray] | None = None
        self.classifier_: str | None = None
        self.intercept_: np.ndarray | None = None
        self.feat_mean_ = np.zeros(self.n_features)
        self.feat_scale_ = np.ones(self.n_features)
        self.fit_report_: dict = {"calibrated": False}
        self._prep()

    @property
    def n_features(self) -> int:
        return 4 * len(self.config.spans_ticks)

    def _prep(self) -> None:
        """Derived constants for the per-tick step."""
        self._alpha = np.array([2.0 / (sp + 1.0) for sp in self.config.spans_ticks])[:, None]
        self._fault_rows = np.array([i for i, v in enumerate(self.classes_) if v is not Verdict.N], dtype=int)
        self._n_row = next((i for i, v in enumerate(self.classes_) if v is Verdict.N), None)
        self._fault_codes = np.array([self.classes_[i].limb.code for i in self._fault_rows], dtype=int)
        thr = np.full(4, np.inf)
        for lb, c in getattr(self.detector, "thresholds_", {}).items():
            thr[lb.code] = c.threshold
        self._thr = thr
        # the compiled step's constants (contiguous float64 / int64; no hidden layer: 0 rows)
        nf = self.n_features
        self._k_alpha = np.ascontiguousarray(self._alpha[:, 0])
        self._k_fault_rows = np.ascontiguousarray(self._fault_rows, dtype=np.int64)
        self._k_fault_codes = np.ascontiguousarray(self._fault_codes, dtype=np.int64)
        if self.hidden_ is not None:
            self._k_hw = np.ascontiguousarray(self.hidden_[0], dtype=np.float64)
            self._k_hb = np.ascontiguousarray(self.hidden_[1], dtype=np.float64)
        else:
            self._k_hw, self._k_hb = np.zeros((0, nf)), np.zeros(0)
        if self.coef_ is not None:
            self._k_coef = np.ascontiguousarray(self.coef_, dtype=np.float64)
            self._k_intercept = np.ascontiguousarray(self.intercept_, dtype=np.float64)
        else:
            self._k_coef, self._k_intercept = np.zeros((0, nf)), np.zeros(0)
        self._k_work = np.zeros(nf + self._k_hw.shape[0] + self._k_coef.shape[0])
        self._k_mean = np.ascontiguousarray(self.feat_mean_, dtype=np.float64) if hasattr(self, "feat_mean_") \
            else np.zeros(nf)
        self._k_scale = np.ascontiguousarray(self.feat_scale_, dtype=np.float64) if hasattr(self, "feat_scale_") \
            else np.ones(nf)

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
            ci = g.channel_index(g.motion.channel)
        except KeyError:
            return np.zeros(g.n_ticks, dtype=bool)
        for j, lb in enumerate(g.limbs):
            vel[:, lb.code] = g.values[:, j, ci]
            pres[:, lb.code] = g.present[:, j]
        # the gate's windows are in seconds: at the grid's rate (15 and 60 ticks at the Minitaur's 60 Hz)
        rate = g.rate_hz if np.isfinite(g.rate_hz) and g.rate_hz > 0 else 60.0
        return MotionGate(self.config, rate, g.motion).run(vel, pres)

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
        s = np.asarray(scores, dtype=np.float64)
        s2 = np.ascontiguousarray(s.reshape(-1, s.shape[-1]) if s.ndim != 2 else s)
        out = np.empty_like(s2)
        z_scores(s2, self.eps_, self.mu_, self.sd_, float(self.config.evidence_clip), out)
        return out.reshape(s.shape)

    def _presence(self, features: TrialFeatures) -> np.ndarray:
        g = features.grid
        p = np.zeros((g.n_ticks, 4), dtype=bool)
        for j, lb in enumerate(g.limbs):
            p[:, lb.code] = g.present[:, j]
        return p

    def _logits(self, feats: np.ndarray) -> np.ndarray:
        """Class logits for feature rows (..., n_features)."""
        x = (feats - self.feat_mean_) * self.feat_scale_
        if self.hidden_ is not None:
            x = np.maximum(x @ self.hidden_[0].T + self.hidden_[1], 0.0)
        return x @ self.coef_.T + self.intercept_

    # ------------------------------------------------------------------ the recursion
    def reset(self) -> None:
        """Forget the stream: statistics, alarm, buffers."""
        self.S_ = np.zeros(4)
        self.L_ = 0.0
        self.E_ = np.zeros((len(self.config.spans_ticks), 4))
        self.post_ = np.zeros(4)
        self.n_upd_ = np.zeros(4, dtype=np.int64)
        self.alarmed_ = False
        self.alarm_time_ms_: float | None = None
        self.sum_score_ = np.zeros(4)
        self.n_scored_ = np.zeros(4, dtype=np.int64)
        self.n_flagged_ = np.zeros(4, dtype=np.int64)
        W = self.config.presence_window_ticks
        self._pres_ring = np.zeros((W, 4), dtype=np.int64)
        self._pres_count = np.zeros(4, dtype=np.int64)
        self._pres_pos = 0
        self._pres_n = 0
        self._vals = self._pres = self._vel = None  # the per-tick buffers (sized on the first tick)
        self._gate.reset()
        self.last_verdict_ = Verdict.N
        self.locked_: Verdict | None = None
        self.locked_conf_ = 0.0
        self._run_v: Verdict | None = None
        self._run_n = 0
        if self._stream is not None:
            self._stream.reset()

    def statistic(self) -> float:
        """The detection statistic over ``h`` (the alarm is raised above 1)."""
        return (self.L_ if self.detection_ == "learned" else float(self.S_.max())) / self.h_

    def _advance(self, scores: np.ndarray, z: np.ndarray, gate: bool, present_share_ok: bool,
                 time_ms: float) -> tuple[Verdict, float]:
        """One tick of the rule; ``scores``/``z`` (4,) with NaN where unscored."""
        cfg = self.config
        if gate and self.detection_ == "learned":
            _, self.L_ = learned_step(
                self.E_, self._k_alpha, z, scores, self._thr, self.n_upd_, self.sum_score_, self.n_scored_,
                self.n_flagged_, self._k_mean, self._k_scale, self._k_hw, self._k_hb, self._k_coef,
                self._k_intercept, self._k_fault_rows, self._n_row, self._k_fault_codes, self.post_,
                float(self.L_), float(self.llr_k_), float(cfg.llr_clip), float(self.h_), self._k_work)
            if not self.alarmed_ and self.L_ > self.h_:
                self.alarmed_ = True
        elif gate:
            ok = np.isfinite(z)
            if ok.any():
                zz = np.where(ok, z, 0.0)
                self.E_ = np.where(ok, self.E_ + self._alpha * (zz - self.E_), self.E_)
                self.n_upd_ += ok
                sc = np.where(ok, scores, 0.0)
                self.sum_score_ += sc
                self.n_scored_ += ok
                self.n_flagged_ += ok & (sc > self._thr)
                if self.detection_ == "learned":
                    lg = self._logits(_phi(self.E_).reshape(-1))
                    fl = lg[self._fault_rows]
                    llr = float(np.clip(_logsumexp(fl) - lg[self._n_row], -cfg.llr_clip, cfg.llr_clip))
                    self.L_ = min(max(self.L_ + llr - self.llr_k_, 0.0), 10.0 * self.h_)
                    p = np.exp(fl - fl.max())
                    post = np.zeros(4)
                    post[self._fault_codes] = p / p.sum()
                    self.post_ = post
                    if not self.alarmed_ and self.L_ > self.h_:
                        self.alarmed_ = True
                else:
                    zc = np.clip(zz, -cfg.z_clip, cfg.z_clip)
                    self.S_ = np.where(ok, np.minimum(np.maximum(self.S_ + zc - cfg.cusum_k, 0.0), 10.0 * self.h_),
                                       self.S_)
                    act = self.active_
                    e = np.where(act, self.E_[-1], -np.inf)
                    p = np.where(act, np.exp(e - e[act].max()), 0.0) if act.any() else np.zeros(4)
                    self.post_ = p / p.sum() if p.sum() > 0 else p
                    if not self.alarmed_ and float(self.S_.max()) > self.h_:
                        self.alarmed_ = True
        if not present_share_ok and self.locked_ is None:
            v, conf = Verdict.UNKNOWN, 0.0
        elif self.locked_ is not None:
            v = self.locked_
            if gate:
                self.locked_conf_ = max(self.locked_conf_, float(self.post_[v.limb.code]))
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
            v, conf = Verdict.N, 1.0 - 0.5 * min(self.statistic(), 1.0)
        if v is not Verdict.N and self.alarm_time_ms_ is None:
            self.alarm_time_ms_ = time_ms
        self.last_verdict_ = v
        return v, conf

    def posteriors(self) -> np.ndarray:
        """(4,) the isolation posterior over the limbs (array order) after the last gated tick."""
        return self.post_.copy()

    def _isolate(self) -> tuple[Verdict, float]:
        p = self.post_
        if not p.any():
            return Verdict.UNKNOWN, 0.0
        j = int(np.argmax(p))
        if p[j] < self.config.unknown_below:
            return Verdict.UNKNOWN, float(1.0 - p[j])
        return Verdict.of(ARRAY_ORDER[j]), float(p[j])

    def evidence(self) -> dict[Limb, LimbEvidence]:
        return _evidence(self.active_, self.sum_score_, self.n_scored_, self.n_flagged_)

    # ------------------------------------------------------------------ batch
    def diagnose_trial(self, features: TrialFeatures) -> TrialAssessment:
        """The verdict over a whole trial (its last tick's) and the verdict at every tick."""
        scores, gate = self.trial_scores(features)
        return self._run(features, scores, gate)

    def _run(self, features: TrialFeatures, scores: np.ndarray, gate: np.ndarray, *,
             rearm: bool = False) -> TrialAssessment:
        """The per-tick rule over a trial; ``rearm`` restarts detection after each alarm (counts in ``alarms_``)."""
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
        stat = np.zeros(T)
        evid = np.full((T, 4), np.nan)
        post = np.zeros((T, 4))
        self.alarms_: list[int] = []
        for k in range(T):
            v, cf = self._advance(scores[k], z[k], bool(gate[k]), bool(ok_share[k]), float(time_ms[k]))
            if rearm and self.alarmed_:
                self.alarms_.append(k)
                self.S_[:] = 0.0
                self.L_ = 0.0
                self.alarmed_ = False
                self.last_verdict_ = Verdict.N
                self.locked_, self._run_v, self._run_n = None, None, 0
            verdict[k] = _CODE[v]
            conf[k] = cf
            stat[k] = self.statistic()
            evid[k] = self.E_[-1]
            post[k] = self.post_
        evid[:, ~self.active_] = np.nan
        trace = VerdictTrace(verdict, conf, gate, time_ms, stat, evid, post)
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
    def set_stream_layout(self, channels: Sequence[Channel | str], motion: MotionSpec = MINITAUR_MOTION,
                          rate_hz: float = 60.0) -> None:
        """The channels of the ticks :meth:`update_one` will get, in order, and the data's motion channel
        (default: gait log format v1, the Minitaur's). A robot profile's stream sets its own."""
        self._stream_channels = tuple(c.name if isinstance(c, Channel) else str(c) for c in channels)
        self._stream_motion = motion
        self._gate = MotionGate(self.config, rate_hz, motion)
        self._stream = None
        self.reset()

    def _stream_scorer(self):
        if self._stream is None:
            have = list(self._stream_channels)
            try:
                self._ch_idx = [have.index(n) for n in self.detector.channels_]
                self._vel_idx = have.index(self._stream_motion.channel)
            except ValueError:
                raise ModelError(f"the model needs channels {list(self.detector.channels_)} and the motion "
                                 f"channel {self._stream_motion.channel!r}; the stream carries {have}") from None
            self._stream = stream_scorer_for(self.detector)
        return self._stream

    def update_one(self, tick: Tick) -> Assessment:
        """Score one tick and advance the rule; the current assessment."""
        scorer = self._stream_scorer()
        if self._vals is None:
            self._vals = np.full((4, len(self._ch_idx)), np.nan)
            self._pres = np.zeros(4, dtype=np.bool_)
            self._vel = np.zeros(4)
            self._k_ch_idx = np.asarray(self._ch_idx, dtype=np.int64)
            self._k_limbs: tuple | None = None
        if tick.limbs is not self._k_limbs:  # the layout of the tick's rows (the same tuple every tick)
            self._k_limbs = tick.limbs
            self._k_codes = np.asarray([lb.code for lb in tick.limbs], dtype=np.int64)
        vals, pres = self._vals, self._pres
        self._pres_pos, self._pres_n, ok_share = tick_inputs(
            np.asarray(tick.values, dtype=np.float64), np.asarray(tick.present, dtype=np.bool_), self._k_codes,
            self._k_ch_idx, self._vel_idx, vals, pres, self._vel, self._pres_ring, self._pres_count, self._pres_pos,
            self._pres_n, self.active_, float(self.config.min_present_share))
        gate = self._gate.step(self._vel, pres)
        s = np.asarray(scorer.score(vals, pres, gate), dtype=np.float64)
        if gate:
            s[~self.active_] = np.nan
        else:
            s = np.full(4, np.nan)
        z = self.z_of(s)
        t = float(tick.time_ms)
        v, conf = self._advance(s, z, gate, ok_share, t)
        return Assessment(verdict=v, confidence=conf, per_limb=_Evidence(self), time_ms=t)

    # ------------------------------------------------------------------ fit
    def _features_trace(self, z: np.ndarray, gate: np.ndarray) -> np.ndarray:
        cfg = self.config
        return np.concatenate([_phi(_ewma_trace(z, gate, sp)) for sp in cfg.spans_ticks], axis=1)

    def fit(self, val: Sequence[TrialFeatures], train: Sequence[TrialFeatures] = ()) -> Diagnoser:
        """Calibrate from labelled trials (see the module doc): normalisation, classifier, ``h``."""
        cfg = self.config
        n_idx = STATE_INDEX[Condition.N]
        val, train = list(val), list(train)
        if not val and not train:
            return self
        runs = [(f, *self.trial_scores(f)) for f in val + train]
        is_val = [True] * len(val) + [False] * len(train)
        used = self._used_limbs()
        # 1. normalisation from the intact gated samples (validation; all trials if it has none)
        src = [r for r, v in zip(runs, is_val, strict=True) if v] or runs
        for lb in used:
            x = np.concatenate([s[gate & (f.state == n_idx) & np.isfinite(s[:, lb.code]), lb.code]
                                for f, s, gate in src])
            if x.size < 10:
                continue
            self.eps_[lb.code] = max(1e-3 * float(np.median(x)), 1e-12)
            lx = np.log(np.maximum(x, 0) + self.eps_[lb.code])
            self.mu_[lb.code] = float(lx.mean())
            self.sd_[lb.code] = max(float(lx.std()), 1e-6)
            self.active_[lb.code] = True
        used_codes = {lb.code for lb in used if self.active_[lb.code]}
        # 2. per-tick feature traces and labels
        traces = []
        for (f, s, gate), v in zip(runs, is_val, strict=True):
            z = self.z_of(s)
            X = self._features_trace(z, gate)
            lab = np.full(len(z), -1)
            lab[gate & (f.state == n_idx)] = 0
            if f.condition is not None and not f.condition.is_intact and f.condition.limb.code in used_codes:
                lab[gate & f.damaged] = 1 + f.condition.limb.code
            if f.condition is not None and not f.condition.is_intact and f.condition.limb.code not in used_codes:
                lab[:] = -1  # a loss this diagnoser cannot name: not a training example
            traces.append((f, z, gate, X, lab, v))
        report: dict = {"calibrated": True}
        # the classifier learns from every calibration trial (the detector never saw their faults; it
        # saw the training trials' intact ticks, whence the out-of-fold calibration of h below)
        lab_all = [lab for *_, lab, _ in traces]
        y_all = np.concatenate(lab_all) if traces else np.zeros(0, int)
        present = set(y_all[y_all >= 0].tolist())
        fault_classes = sorted(present - {0})
        mode = cfg.detection
        if mode == "auto":
            mode = "learned" if (0 in present and fault_classes) else "cusum_z"
        if mode == "learned" and not (0 in present and fault_classes):
            raise ValueError("learned detection needs intact and fault ticks in the calibration trials")
        self.detection_ = mode
        report["detection"] = mode
        if mode == "learned":
            X = np.concatenate([X[lab >= 0] for _, _, _, X, lab, _ in traces])
            y = np.concatenate([lab[lab >= 0] for _, _, _, X, lab, _ in traces])
            owner = np.concatenate([np.full(int((lab >= 0).sum()), i) for i, (*_, lab, _) in enumerate(traces)])
            midrun = np.array([bool(t[0].info is not None and t[0].info.is_midrun) for t in traces])
            # balance the classes, and within a lost limb the mid-run faults against the whole-trial ones
            # (few trials, but the case that matters online: the transition from four limbs to three)
            grp = y * 2 + (midrun[owner] & (y > 0))
            self._weights = np.zeros(len(y))
            classes_present = np.unique(y)
            for c in classes_present:
                gs = np.unique(grp[y == c])
                for g_ in gs:
                    m = grp == g_
                    self._weights[m] = len(y) / (len(classes_present) * len(gs) * m.sum())
            kinds = [cfg.classifier] if cfg.classifier != "auto" else ["linear", "mlp"]
            results = [self._calibrate_kind(kind, traces, X, y, owner, used_codes) for kind in kinds]
            best = min(results, key=lambda r: r["key"])
            report["classifier_choice"] = [{k: v for k, v in r.items() if k not in ("state", "key")}
                                           for r in results]
            (self.classes_, self.coef_, self.intercept_, self.feat_mean_, self.feat_scale_,
             self.hidden_) = best["state"]
            self.classifier_ = best["kind"]
            self._prep()
            self.llr_k_, peak = best["k"], best["intact_peak"]
            report["classifier"] = best["kind"]
        else:
            self.classes_, self.coef_, self.intercept_ = [], None, None
            self._prep()
            peak = 0.0
            for f, z, gate, X, lab, v in traces:
                sel = gate & (f.state == n_idx)
                for c in used_codes:
                    col = z[sel, c]
                    col = np.clip(col[np.isfinite(col)], -cfg.z_clip, cfg.z_clip)
                    peak = max(peak, _cusum_peak(col.tolist(), cfg.cusum_k))
        self.h_ = cfg.cusum_h if cfg.cusum_h is not None else max(cfg.h_min, cfg.h_margin * peak)
        report.update({"h": self.h_, "llr_k": self.llr_k_, "intact_peak": peak,
                       "classes": [c.value for c in self.classes_]})
        self.fit_report_ = report
        self.reset()
        return self

    def _calibrate_kind(self, kind: str, traces: list, X: np.ndarray, y: np.ndarray, owner: np.ndarray,
                        used_codes: set[int]) -> dict:
        """Fit a classifier of ``kind`` and choose ``k`` by out-of-fold delays; score it for the choice of kind."""
        cfg = self.config
        n_idx = STATE_INDEX[Condition.N]
        self._fit_classifier(X, y, kind, self._weights)
        final = (self.classes_, self.coef_, self.intercept_, self.feat_mean_, self.feat_scale_, self.hidden_)
        # out-of-fold llr and isolation: h, k and the kind are set on trials the classifier did not see
        nf = max(2, min(cfg.calibration_folds, len(traces)))
        fold = np.random.default_rng(cfg.seed).permutation(len(traces)) % nf
        oof: list[np.ndarray] = [np.zeros(0)] * len(traces)
        iso_right = iso_n = 0
        for q in range(nf):
            held = np.flatnonzero(fold == q)
            tr_m = ~np.isin(owner, held)
            if set(y[tr_m].tolist()) != set(y.tolist()):
                (self.classes_, self.coef_, self.intercept_, self.feat_mean_, self.feat_scale_,
                 self.hidden_) = final
                self._prep()
            else:
                self._fit_classifier(X[tr_m], y[tr_m], kind, self._weights[tr_m])
            for i in held:
                f, z, gate, Xi, lab, _ = traces[i]
                ev = gate & np.isfinite(z[:, sorted(used_codes)]).any(axis=1)
                llr = np.full(len(z), np.nan)
                if ev.any():
                    llr[ev] = self._llr(Xi[ev])
                oof[i] = llr
                fm = lab > 0
                if fm.any():
                    fl = self._logits(Xi[fm])[:, self._fault_rows]
                    iso_right += int(np.sum(self._fault_codes[np.argmax(fl, axis=1)] + 1 == lab[fm]))
                    iso_n += int(fm.sum())
        (self.classes_, self.coef_, self.intercept_, self.feat_mean_, self.feat_scale_, self.hidden_) = final
        self._prep()
        ks = [cfg.llr_k] if cfg.llr_k is not None else list(LLR_K_GRID)
        best = None
        grid = []
        for kk in ks:
            pk = 0.0
            for (f, *_), llr in zip(traces, oof, strict=True):
                sel = np.isfinite(llr) & (f.state == n_idx)
                if sel.any():
                    pk = max(pk, _cusum_peak(llr[sel].tolist(), kk))
            hh = cfg.cusum_h if cfg.cusum_h is not None else max(cfg.h_min, cfg.h_margin * pk)
            delays = []
            for (f, *_), llr in zip(traces, oof, strict=True):
                if f.condition is None or f.condition.is_intact or f.condition.limb.code not in used_codes:
                    continue
                delays.append(_cusum_delay(llr, f.damaged, kk, hh))
            d = np.array(delays, float) if delays else np.zeros(0)
            fin = d[np.isfinite(d)]
            key = (int((~np.isfinite(d)).sum()), float(np.quantile(fin, 0.95)) if fin.size else 1e9,
                   float(np.median(fin)) if fin.size else 1e9)
            grid.append({"k": kk, "h": hh, "intact_peak": pk, "missed": key[0], "p95_delay": key[1],
                         "median_delay": key[2]})
            if best is None or key < best[0]:
                best = (key, kk, pk)
        iso = iso_right / iso_n if iso_n else 0.0
        key, kk, pk = best
        # the kind: fewest missed faults, then the better out-of-fold isolation (to 1 %), then the delays
        return {"kind": kind, "state": final, "k": kk, "intact_peak": pk, "k_grid": grid,
                "oof_isolation_tick_accuracy": iso, "key": (key[0], round(1.0 - iso, 2), key[1], key[2])}

    def _fit_classifier(self, X: np.ndarray, y: np.ndarray, kind: str, weights: np.ndarray | None = None) -> None:
        from sklearn.linear_model import LogisticRegression

        cfg = self.config
        idx = np.sort(np.random.default_rng(cfg.seed).permutation(len(y))[:cfg.max_classifier_ticks])
        Xs, ys = X[idx], y[idx]
        if weights is None:
            vals, counts = np.unique(ys, return_counts=True)
            cw = {int(v): len(ys) / (len(vals) * c) for v, c in zip(vals, counts, strict=True)}
            ws = np.array([cw[int(v)] for v in ys])
        else:
            ws = weights[idx] * (len(idx) / max(weights[idx].sum(), 1e-12))
        self.feat_mean_ = Xs.mean(axis=0)
        sd = Xs.std(axis=0)
        self.feat_scale_ = np.where(sd > 1e-9, 1.0 / np.where(sd > 1e-9, sd, 1.0), 0.0)
        from threadpoolctl import threadpool_limits

        xs = (Xs - self.feat_mean_) * self.feat_scale_
        self.hidden_ = None
        with threadpool_limits(1):  # tiny problem: BLAS threads only contend
            if kind == "mlp":
                from sklearn.neural_network import MLPClassifier

                clf = MLPClassifier(hidden_layer_sizes=(cfg.mlp_hidden,), alpha=cfg.mlp_alpha, max_iter=cfg.mlp_epochs,
                                    batch_size=256, random_state=cfg.seed, tol=1e-4, n_iter_no_change=8)
                import warnings

                from sklearn.exceptions import ConvergenceWarning

                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", ConvergenceWarning)
                    clf.fit(xs, ys, sample_weight=ws)
                self.hidden_ = (np.asarray(clf.coefs_[0], float).T.copy(), np.asarray(clf.intercepts_[0], float))
                out_w, out_b = np.asarray(clf.coefs_[1], float).T, np.asarray(clf.intercepts_[1], float)
            else:
                clf = LogisticRegression(C=cfg.classifier_c, max_iter=500)
                clf.fit(xs, ys, sample_weight=ws)
                out_w, out_b = np.asarray(clf.coef_, float), np.asarray(clf.intercept_, float)
        classes = [int(c) for c in clf.classes_]
        if len(classes) == 2:
            coef = np.vstack([np.zeros(out_w.shape[1]), out_w[0]])
            inter = np.array([0.0, float(out_b[0])])
        else:
            coef, inter = out_w, out_b
        self.classes_ = [Verdict.N if c == 0 else Verdict.of(Limb.from_code(c - 1)) for c in classes]
        self.coef_, self.intercept_ = coef, inter
        self._prep()

    def _llr(self, feats: np.ndarray) -> np.ndarray:
        """Per feature row: log P(some limb lost) - log P(N), clipped to +-llr_clip."""
        lg = self._logits(feats)
        llr = _logsumexp(lg[..., self._fault_rows]) - lg[..., self._n_row]
        return np.clip(llr, -self.config.llr_clip, self.config.llr_clip)

    @property
    def isolation_(self) -> str:
        return "classifier" if self.detection_ == "learned" else "argmax"

    # ------------------------------------------------------------------ persistence
    def to_dict(self) -> dict:
        return {
            "format": FORMAT, "format_version": FORMAT_VERSION, "model": self.detector.name,
            "config": self.config.to_dict(),
            "state": {
                "mu": self.mu_.tolist(), "sd": self.sd_.tolist(), "eps": self.eps_.tolist(),
                "active": self.active_.tolist(), "h": self.h_, "llr_k": self.llr_k_, "detection": self.detection_,
                "classes": [c.value for c in self.classes_],
                "coef": None if self.coef_ is None else self.coef_.tolist(),
                "hidden_w": None if self.hidden_ is None else self.hidden_[0].tolist(),
                "hidden_b": None if self.hidden_ is None else self.hidden_[1].tolist(),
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
        try:
            config = DiagnoserConfig.from_dict(d.get("config", {}))
        except ModelError as exc:
            raise ModelError(f"{where}: {str(exc).removeprefix(DIAGNOSER_JSON + ': ')} (written by another "
                             f"limbwatch version? refit it)") from None
        diag = cls(detector, config)
        try:
            st = d["state"]
            diag.mu_ = _vec(st["mu"])
            diag.sd_ = _vec(st["sd"])
            diag.eps_ = _vec(st["eps"])
            diag.active_ = np.asarray(st["active"], dtype=bool).reshape(4)
            diag.h_ = float(st["h"])
            diag.llr_k_ = float(st["llr_k"])
            diag.detection_ = str(st["detection"])
            diag.classes_ = [Verdict.parse(c) for c in st["classes"]]
            k = len(diag.classes_)
            nf = diag.n_features
            if st.get("hidden_w") is not None:
                hw = np.asarray(st["hidden_w"], float)
                diag.hidden_ = (_mat(hw, (hw.shape[0], nf)), _mat(st["hidden_b"], (hw.shape[0],)))
            width = nf if diag.hidden_ is None else diag.hidden_[0].shape[0]
            diag.coef_ = None if st["coef"] is None else _mat(st["coef"], (k, width))
            diag.intercept_ = None if st["intercept"] is None else _mat(st["intercept"], (k,))
            diag.feat_mean_ = _mat(st["feat_mean"], (nf,))
            diag.feat_scale_ = _mat(st["feat_scale"], (nf,))
            diag.fit_report_ = dict(st.get("fit_report", {}))
            diag.classifier_ = diag.fit_report_.get("classifier")
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelError(f"{where}: the diagnoser state is incomplete or malformed ({exc!r})") from None
        learned_ok = diag.coef_ is not None and Verdict.N in diag.classes_ and len(diag.classes_) >= 2 \
            and Verdict.UNKNOWN not in diag.classes_
        if diag.detection_ not in ("learned", "cusum_z") or not (diag.h_ > 0) \
                or (diag.detection_ == "learned" and not learned_ok):
            raise ModelError(f"{where}: inconsistent diagnoser state")
        diag._prep()
        diag.reset()
        return diag

    def save(self, folder: str | Path) -> Path:
        """Write ``diagnoser.json`` into a bundle folder (atomic) and list its sha256 in ``bundle.json``."""
        from limbwatch.detect.bundle import attach_file

        text = json.dumps(self.to_dict(), indent=1, sort_keys=True) + "\n"
        return attach_file(folder, DIAGNOSER_JSON, text.encode("utf-8"))


def _mat(v, shape) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64).reshape(shape)
    if not np.all(np.isfinite(a)):
        raise ValueError("non-finite value")
    return a


def _cusum_delay(llr: np.ndarray, damaged: np.ndarray, k: float, h: float) -> float:
    """Ticks from the first evidence tick of the fault to the CUSUM alarm (inf when never)."""
    ev = np.flatnonzero(np.isfinite(llr))
    onset = ev[damaged[ev]]
    if onset.size == 0:
        return float("inf")
    L = 0.0
    for t in ev:
        L = max(L + float(llr[t]) - k, 0.0)
        if L > h and t >= onset[0]:
            return float(t - onset[0])
    return float("inf")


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


class _Evidence(Mapping):
    """:meth:`Diagnoser.evidence` at one tick, built when first read (a tick's assessment costs no dicts)."""

    __slots__ = ("_sums", "_d")

    def __init__(self, diag: Diagnoser):
        self._sums = (diag.active_.copy(), diag.sum_score_.copy(), diag.n_scored_.copy(), diag.n_flagged_.copy())
        self._d: dict | None = None

    def _get(self) -> dict:
        if self._d is None:
            self._d = _evidence(*self._sums)
        return self._d

    def __getitem__(self, k):
        return self._get()[k]

    def __iter__(self):
        return iter(self._get())

    def __len__(self) -> int:
        return len(self._get())

    def __repr__(self) -> str:
        return repr(self._get())


def _evidence(active: np.ndarray, sum_score: np.ndarray, n_scored: np.ndarray,
              n_flagged: np.ndarray) -> dict[Limb, LimbEvidence]:
    out = {}
    for lb in ARRAY_ORDER:
        n = int(n_scored[lb.code])
        if not active[lb.code]:
            continue
        out[lb] = LimbEvidence(score=float(sum_score[lb.code] / n) if n else float("nan"),
                               flagged_share=float(n_flagged[lb.code] / n) if n else 0.0)
    return out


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


def load_diagnoser(folder: str | Path, detector: Detector | None = None, *,
                   uncalibrated: bool = False) -> Diagnoser:
    """The Diagnoser of a bundle folder, from its ``diagnoser.json`` (checked against the sha256 that
    ``bundle.json`` lists for it).

    A bundle without one, or whose ``diagnoser.json`` is missing, altered or not its own, is a
    :class:`ModelError` naming the file. ``uncalibrated=True`` (the CLI's ``--uncalibrated``) asks for
    the uncalibrated defaults instead (``fit_report_["calibrated"]`` is False) and ignores the file."""
    from limbwatch.detect.bundle import BUNDLE_JSON, load_bundle, read_bundle_json, read_listed_file

    folder = Path(folder)
    det = detector if detector is not None else load_bundle(folder).detector
    if uncalibrated:
        return Diagnoser(det)
    path = folder / DIAGNOSER_JSON
    raw = read_listed_file(folder, DIAGNOSER_JSON, read_bundle_json(folder))
    if raw is None:
        raise ModelError(f"{path}: missing: {folder / BUNDLE_JSON} lists no calibrated Diagnoser for this model; "
                         f"retrain it (`limbwatch train`), or pass --uncalibrated to judge with uncalibrated defaults")
    try:
        d = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelError(f"{path}: not valid JSON ({exc})") from None
    return Diagnoser.from_dict(det, d, where=str(path))


def is_calibrated(diagnoser: Diagnoser) -> bool:
    """False for the uncalibrated defaults (``load_diagnoser(..., uncalibrated=True)``)."""
    return diagnoser.fit_report_.get("calibrated", True) is not False


__all__ = ["DIAGNOSER_JSON", "Diagnoser", "DiagnoserConfig", "TRACE_VERDICTS", "TrialAssessment",
           "MotionGate", "VerdictTrace", "attach_diagnoser", "is_calibrated", "load_diagnoser", "motion_gate",
           "stream_scorer_for"]
