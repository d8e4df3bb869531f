"""From per-limb anomaly scores to a verdict: ``N``, the lost limb, or ``unknown`` (``docs/diagnosis.md``).

The rule, the same tick by tick in batch and in streaming:

1. **Gate** (:mod:`.gate`): evidence only while the robot is in steady motion, judged causally.
2. **Normalise** (:mod:`.normaliser`): per limb ``z = (log(score + eps) - mu) / sd`` against its intact scores.
3. **Evidence** (:mod:`.evidence`): per limb, EWMAs of ``z`` over the gated ticks, one per span of ``spans_s``.
4. **Detect** (:mod:`.classifier`, :mod:`.sequential`; :mod:`.rules.learned`): the learned classifier's llr in a
   CUSUM against ``h`` calibrated out of fold (:mod:`.calibration`), or without fault labels a per-limb CUSUM of z.
5. **Isolate** (:mod:`.isolation`): while alarmed, the limb with the largest posterior; a limb named on
   ``confirm_s`` gated seconds in a row is locked in until :meth:`Diagnoser.reset` (:mod:`.rules.lock`).
6. **Unknown**: the top posterior below ``unknown_below``, or data too poor to judge.
7. **Kind** (:mod:`.kind`, :mod:`.rules.kind`): the named limb's fault kind.
8. **Loss signature**, when the gait is told (:mod:`.signature`, :mod:`.rules.loss_signature`).
9. **Joint signature**, for data with joint channels (:mod:`.joint_signature`, :mod:`.rules.joint_signature`).
10. **Current ceiling**, a weak motor (:mod:`.ceiling`, :mod:`.rules.ceiling`).

Rules 8-10 each fire the lock when they name a limb (:meth:`Diagnoser._fire`); their precedence is the call order
in :meth:`Diagnoser._advance`. :class:`Diagnoser` is the facade: it holds the settings and the fitted parts
(``normaliser_``, ``classifier_``, ``sequential_``, ``kind_``, ``signature_``, ``joint_signature_``, ``ceiling_``,
only after :meth:`Diagnoser.fit`) and gets its methods from one module per part under :mod:`.rules`: the fit
(:mod:`.rules.fit`), the tick (:mod:`.rules.learned`, :mod:`.rules.lock`), each rule, the batch run
(:mod:`.rules.batch`), the stream (:mod:`.rules.stream`) and ``diagnoser.json`` (:mod:`.rules.persist`).
One stream's state is a :class:`~.stream_state.StreamState`. Every window, span and hold is in seconds and
follows the data's rate (:meth:`DiagnoserConfig.ticks`; the trial's in batch, the stream layout's in streaming),
and so does ``h``: the fitted one times the data's rate over the calibration data's (``rate_hz_``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from limbwatch.detect.base import Detector
from limbwatch.detect.features import TrialFeatures
from limbwatch.diagnose.ceiling import CeilingTest
from limbwatch.diagnose.classifier import EvidenceClassifier
from limbwatch.diagnose.config import DIAGNOSER_JSON, DiagnoserConfig, same_rate
from limbwatch.diagnose.evidence import ewma_alphas
from limbwatch.diagnose.gate import MotionGate, motion_gate, trial_gate
from limbwatch.diagnose.joint_signature import JointSignatureTest
from limbwatch.diagnose.kind import FaultKindClassifier
from limbwatch.diagnose.normaliser import LogScoreNormaliser
from limbwatch.diagnose.rules.batch import BatchRun
from limbwatch.diagnose.rules.ceiling import CeilingRule
from limbwatch.diagnose.rules.fit import FitMixin
from limbwatch.diagnose.rules.joint_signature import JointSignatureRule
from limbwatch.diagnose.rules.kind import KindRule
from limbwatch.diagnose.rules.learned import LearnedRule
from limbwatch.diagnose.rules.lock import LockConfig, LockRule
from limbwatch.diagnose.rules.loss_signature import LossSignatureRule
from limbwatch.diagnose.rules.persist import Persist
from limbwatch.diagnose.rules.stream import StreamRun, stream_scorer_for
from limbwatch.diagnose.sequential import LLR_K_GRID, SequentialTest
from limbwatch.diagnose.signature import SignatureTest
from limbwatch.diagnose.stream_state import StreamState
from limbwatch.diagnose.trace import TRACE_VERDICTS, TrialAssessment, VerdictTrace
from limbwatch.diagnose.trace import VERDICT_CODE as _CODE  # noqa: F401 (read as diagnoser._CODE)
from limbwatch.limbs import FaultKind, Limb
from limbwatch.trial import LOG_V1_CHANNELS, MINITAUR_MOTION, MotionSpec


class Diagnoser(FitMixin, LearnedRule, LossSignatureRule, JointSignatureRule, CeilingRule, LockRule, KindRule,
                BatchRun, StreamRun, Persist):
    """A verdict from a fitted detector's per-limb scores; batch (:meth:`diagnose_trial`) and streaming.

    Implements :class:`limbwatch.verdict.StreamScorer` (``reset``, ``update_one``).
    ``fit(train, val=...)`` learns the parts: the normalisation (``normaliser_``), the
    classifier (``classifier_``, None for ``cusum_z``) and the sequential test (``sequential_``:
    detection, ``k``, ``h``); ``fit()`` with no trials gives the uncalibrated defaults. The
    stream's state (:class:`~limbwatch.diagnose.stream_state.StreamState`) is made by
    :meth:`reset` or the first :meth:`update_one`.
    """

    #: The motion gate of a stream (the NumPy reference swaps in its own).
    gate_class: type[MotionGate] = MotionGate

    def __new__(cls, detector: Detector = None, config: DiagnoserConfig | None = None):
        # ``arbiter="evidence"`` selects the evidence arbiter wherever a Diagnoser is made (train, compare, load)
        if cls is Diagnoser and (config if config is not None else DiagnoserConfig()).arbiter == "evidence":
            from limbwatch.diagnose.evidence_diagnoser import EvidenceDiagnoser

            return super().__new__(EvidenceDiagnoser)
        return super().__new__(cls)

    def __init__(self, detector: Detector, config: DiagnoserConfig | None = None):
        self.detector = detector
        self.config = config if config is not None else DiagnoserConfig()
        self._lock_cfg = self.config.part(LockConfig, "")
        self._layout: tuple[tuple[str, ...], MotionSpec, float] = (
            tuple(c.name for c in LOG_V1_CHANNELS), MINITAUR_MOTION, 60.0)
        self._scorer = None  # the detector's stream scorer, made on the first tick of the layout
        self._fused = None  # (scorer, its compiled walk's arguments) when the tick runs in one call
        self._sig_idx: tuple[int, int, int] | None = None  # the stream's loss-signature channels
        self._jsig_idx: np.ndarray | None = None  # the stream's joint-signature channels
        self._ceil_idx: np.ndarray | None = None  # the stream's current channels of the current ceiling
        self._state: StreamState | None = None
        self._run_rate: float | None = None  # batch: the rate of the trial being run (else the layout's)
        self._ticks = None
        self._at_rate(self._layout[2])

    # ------------------------------------------------------------------ fitted state
    def _fitted(self, normaliser: LogScoreNormaliser, classifier: EvidenceClassifier | None,
                sequential: SequentialTest, report: dict, kind: FaultKindClassifier | None = None,
                signature: SignatureTest | None = None,
                joint_signature: JointSignatureTest | None = None, ceiling: CeilingTest | None = None,
                rate_hz: float | None = None) -> Diagnoser:
        self.rate_hz_ = rate_hz  # the calibration data's rate (None: uncalibrated, no data)
        # the loss signature (None: off, not fittable on the data, or an older model folder)
        self.signature_ = signature if signature is not None and signature.levels_ else None
        # the joint signature (None: off, data without joint channels, or an older model folder)
        self.joint_signature_ = joint_signature if joint_signature is not None and joint_signature.levels_ \
            else None
        # the current ceiling (None: off, no current channel, or an older model folder)
        self.ceiling_ = ceiling if ceiling is not None and ceiling.levels_ is not None else None
        self._judged = {}
        self.normaliser_ = normaliser
        self.classifier_ = classifier
        self.sequential_ = sequential
        self.fit_report_ = report
        # the fault-kind stage (7); without one (uncalibrated, or an older model folder) every fault is lost
        self.kind_ = kind if kind is not None else FaultKindClassifier.only(FaultKind.LOST)
        thr = np.full(4, np.inf)
        for lb, c in getattr(self.detector, "thresholds_", {}).items():
            thr[lb.code] = c.threshold
        self._thr = thr
        self.reset()
        return self

    def _check_fitted(self) -> None:
        if not hasattr(self, "sequential_"):
            from sklearn.exceptions import NotFittedError

            raise NotFittedError("this Diagnoser is not fitted: call fit(train, val=...) first (fit() with no "
                                 "trials gives the uncalibrated defaults)")

    mu_ = property(lambda self: self.normaliser_.mu_, doc="(4,) per limb the mean intact log-score")
    sd_ = property(lambda self: self.normaliser_.sd_, doc="(4,) per limb the std of the intact log-score")
    eps_ = property(lambda self: self.normaliser_.eps_, doc="(4,) per limb the offset of the log")
    active_ = property(lambda self: self.normaliser_.active_, doc="(4,) the limbs the diagnoser judges")
    detection_ = property(lambda self: self.sequential_.detection, doc="'learned' or 'cusum_z'")
    llr_k_ = property(lambda self: self.sequential_.k, doc="the CUSUM reference of the learned llr")

    @property
    def h_(self) -> float:
        """The alarm level of the sequential test."""
        return self.sequential_.h

    @h_.setter
    def h_(self, h: float) -> None:
        self.sequential_.h = h

    def _clf(self, name: str, default):
        clf = self.classifier_
        return default if clf is None else getattr(clf, name)

    classes_ = property(lambda self: self._clf("classes_", []))
    coef_ = property(lambda self: self._clf("coef_", None))
    intercept_ = property(lambda self: self._clf("intercept_", None))
    hidden_ = property(lambda self: self._clf("hidden_", None))
    feat_mean_ = property(lambda self: self._clf("feat_mean_", np.zeros(self.n_features)))
    feat_scale_ = property(lambda self: self._clf("feat_scale_", np.ones(self.n_features)))

    @property
    def isolation_(self) -> str:
        return "classifier" if self.detection_ == "learned" else "argmax"

    @property
    def n_features(self) -> int:
        return self.config.n_features

    def _used_limbs(self) -> tuple[Limb, ...]:
        limbs = tuple(self.detector.limbs_)
        if self.config.use_limbs is not None:
            want = {Limb.parse(n) for n in self.config.use_limbs}
            limbs = tuple(lb for lb in limbs if lb in want)
        return limbs

    # ------------------------------------------------------------------ batch pieces
    def gate_of(self, features: TrialFeatures) -> np.ndarray:
        """The motion gate of a trial (T,)."""
        return trial_gate(features, self.config)

    def _scores(self, features: TrialFeatures, active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        gate = self.gate_of(features)
        f = dataclasses.replace(features, motion=gate)
        s = np.asarray(self.detector.score_trial(f), dtype=np.float64)
        s[~gate] = np.nan
        s[:, ~active] = np.nan
        return s, gate

    def trial_scores(self, features: TrialFeatures) -> tuple[np.ndarray, np.ndarray]:
        """(scores (T, 4) at the gated ticks, gate (T,)): the detector scores the gated ticks."""
        self._check_fitted()
        return self._scores(features, self.active_)

    def z_of(self, scores: np.ndarray) -> np.ndarray:
        """Normalised log-scores, clipped to ``evidence_clip`` (NaN where unscored)."""
        return self.normaliser_.transform(scores)

    # ------------------------------------------------------------------ the recursion
    def _at_rate(self, rate_hz: float) -> None:
        """The windows in ticks at the data's rate, and the sequential test's ``h`` in ticks of it: the fitted
        ``h`` times the data's rate over the calibration data's (the same motion, the same statistic per second)."""
        t = self.config.ticks(rate_hz)
        if t != self._ticks:
            self._ticks = t
            self._alpha = ewma_alphas(t.spans)
            self._k_alpha = np.ascontiguousarray(self._alpha[:, 0])
        seq, fit_rate = getattr(self, "sequential_", None), getattr(self, "rate_hz_", None)
        self._seq = seq if seq is None or same_rate(t.rate_hz, fit_rate) else SequentialTest.from_config(
            self.config, seq.detection, seq.k, seq.h * (t.rate_hz / fit_rate))

    def reset(self) -> None:
        """Forget the stream: a fresh stream state (statistics, alarm, buffers, gate, lock)."""
        channels, motion, rate = self._layout
        rate = self._run_rate if self._run_rate is not None else rate
        self._at_rate(rate)
        sig = self.signature_.state() if getattr(self, "signature_", None) is not None else None
        self._state = StreamState(self.config, self.gate_class(self.config, rate, motion), sig, self._ticks)
        if getattr(self, "joint_signature_", None) is not None:
            self._state.jsig = self.joint_signature_.state()
        if getattr(self, "ceiling_", None) is not None:
            self._state.ceil = self.ceiling_.state(rate)
        if self._scorer is not None:
            self._scorer.reset()


def is_calibrated(diagnoser: Diagnoser) -> bool:
    """False for the uncalibrated defaults (``Diagnoser(detector).fit()``: no trials)."""
    return diagnoser.fit_report_.get("calibrated", True) is not False


__all__ = ["DIAGNOSER_JSON", "LLR_K_GRID", "Diagnoser", "DiagnoserConfig", "TRACE_VERDICTS", "TrialAssessment",
           "MotionGate", "VerdictTrace", "is_calibrated", "motion_gate",
           "stream_scorer_for"]
