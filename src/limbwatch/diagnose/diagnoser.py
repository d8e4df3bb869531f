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
7. **Kind.** A trial whose verdict names a limb gets the fault's kind (``lost``, ``lower``, ``locked``,
   ``weak``, or the set of those the logs cannot tell apart) from that limb's raw channels since the
   first alarm (:mod:`.kind`, fitted on the calibration trials' ``fault`` labels); a model folder
   saved before the stage says ``lost``.
8. **Loss signature, when the gait is told** (:mod:`.signature`, :meth:`Diagnoser.set_gait`): a limb
   unloaded and extended beyond the others at the same tick, a CUSUM per limb against levels fitted per
   gait; when it fires, the alarm is up and that limb is locked in (within the first stance after a
   loss, where 4 needs a sustained change). While a tripod runs, the four-legged evidence (3, 4) stands
   still and only the signature judges the three working legs, against the tripod's own levels. A log or
   stream of unknown gait is judged by 1-7 alone.
9. **Joint signature, for data with joint channels** (:mod:`.joint_signature`, the A1's logs): a limb whose
   knee carries no load, or one of whose joints does not move, against the other limbs over the last
   quarter second; a CUSUM per limb against levels fitted on the intact calibration ticks; when it fires, the
   alarm is up and that limb is locked in. Off for the Minitaur's logs (they have no joint channels).
10. **Current ceiling** (:mod:`.ceiling`, a weak motor): a motor whose current sits at a plateau, or whose mirror
   leg's motor draws more than it ever does, over the recent gated ticks (forgotten at a 3 s half-life; after 10 s of
   motion), against levels above the intact calibration trials' largest; when it fires and no verdict is
   locked in yet, the alarm is up and that limb is locked in. Both robots (every current channel).

The parts, each in its own module and testable alone: :mod:`.gate` (1), :mod:`.normaliser` (2),
:mod:`.evidence` (3), :mod:`.classifier` and :mod:`.sequential` (4), :mod:`.isolation` (5, 6), fitted
together by :mod:`.calibration`; one stream's state is a :class:`~.stream_state.StreamState`.
:class:`Diagnoser` is the facade that holds the fitted parts (``normaliser_``, ``classifier_``,
``sequential_``, only after :meth:`Diagnoser.fit`) and runs the rule tick by tick.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from limbwatch.detect.base import Detector
from limbwatch.detect.features import STATE_INDEX, TrialFeatures
from limbwatch.detect.models._forest_kernels import level_stacked_scores
from limbwatch.diagnose._kernels import fused_forest_tick, learned_step, tick_inputs, tick_z
from limbwatch.diagnose.calibration import (
    calibrate_learned,
    cusum_z_peak,
    detection_mode,
    label_traces,
)
from limbwatch.diagnose.ceiling import CeilingTest, ceiling_inputs, ceiling_trial_inputs, current_channels
from limbwatch.diagnose.classifier import EvidenceClassifier
from limbwatch.diagnose.config import DIAGNOSER_JSON, DiagnoserConfig
from limbwatch.diagnose.evidence import ewma_alphas, limb_evidence
from limbwatch.diagnose.gate import MotionGate, motion_gate, trial_gate, trial_presence
from limbwatch.diagnose.isolation import argmax_posterior
from limbwatch.diagnose.joint_signature import JointSignatureTest, joint_inputs, joint_signature_index, \
    joint_trial_inputs
from limbwatch.diagnose.kind import FaultKindClassifier, StreamKind, trial_kind
from limbwatch.diagnose.normaliser import LogScoreNormaliser
from limbwatch.diagnose.sequential import LLR_K_GRID, SequentialTest, calibrated_h
from limbwatch.diagnose.signature import QUAD, SignatureTest, gait_key, signature_index, signature_inputs, \
    trial_inputs, tripod_condition
from limbwatch.diagnose.stream_state import StreamState
from limbwatch.diagnose.trace import TRACE_VERDICTS, TrialAssessment, VerdictTrace
from limbwatch.diagnose.trace import VERDICT_CODE as _CODE
from limbwatch.errors import ModelError
from limbwatch.limbs import ARRAY_ORDER, Condition, FaultKind, Limb
from limbwatch.trial import LOG_V1_CHANNELS, MINITAUR_MOTION, Channel, MotionSpec
from limbwatch.verdict import Assessment, Gait, LimbEvidence, Tick, Verdict

_LIMB_OF = {v: v.limb for v in Verdict}
FORMAT = "limbwatch-diagnoser"
FORMAT_VERSION = 1
_N_IDX = STATE_INDEX[Condition.N]
_NAN4 = np.full(4, np.nan)
_NAN4.flags.writeable = False  # the scores and z of a tick off the gate
#: The confidence of a verdict the loss signature named (it names one limb, from that limb's own signals).
SIGNATURE_CONFIDENCE = 0.95


class Diagnoser:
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
        if cls is Diagnoser and config is not None and config.arbiter == "evidence":
            from limbwatch.diagnose.evidence_diagnoser import EvidenceDiagnoser

            return super().__new__(EvidenceDiagnoser)
        return super().__new__(cls)

    def __init__(self, detector: Detector, config: DiagnoserConfig | None = None):
        self.detector = detector
        self.config = config if config is not None else DiagnoserConfig()
        self._layout: tuple[tuple[str, ...], MotionSpec, float] = (
            tuple(c.name for c in LOG_V1_CHANNELS), MINITAUR_MOTION, 60.0)
        self._scorer = None  # the detector's stream scorer, made on the first tick of the layout
        self._fused = None  # (scorer, its compiled walk's arguments) when the tick runs in one call
        self._sig_idx: tuple[int, int, int] | None = None  # the stream's loss-signature channels
        self._jsig_idx: np.ndarray | None = None  # the stream's joint-signature channels
        self._ceil_idx: np.ndarray | None = None  # the stream's current channels of the current ceiling
        self._state: StreamState | None = None
        self._alpha = ewma_alphas(self.config.spans_ticks)
        self._k_alpha = np.ascontiguousarray(self._alpha[:, 0])

    # ------------------------------------------------------------------ fitted state
    def _fitted(self, normaliser: LogScoreNormaliser, classifier: EvidenceClassifier | None,
                sequential: SequentialTest, report: dict, kind: FaultKindClassifier | None = None,
                signature: SignatureTest | None = None,
                joint_signature: JointSignatureTest | None = None, ceiling: CeilingTest | None = None) -> Diagnoser:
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

    # ------------------------------------------------------------------ fit
    def fit(self, train: Sequence[TrialFeatures] = (), *, val: Sequence[TrialFeatures] = ()) -> Diagnoser:
        """Calibrate from labelled trials (see the module doc): normalisation, classifier, ``h``.

        ``train``: trials the detector was fitted on (only their intact ticks); ``val``: held-out
        trials (the normalisation is learned from their intact ticks; from all when there are none).
        With no trials: the uncalibrated defaults (the detector's own score statistics, ``cusum_z``)."""
        cfg = self.config
        val, train = list(val), list(train)
        used = self._used_limbs()
        prior = {lb: (c.train_mean, c.train_std) for lb in used
                 if (c := self.detector.thresholds_.get(lb)) is not None}
        uncalibrated = LogScoreNormaliser(cfg.evidence_clip).fit({}, prior)
        k0 = cfg.llr_k if cfg.llr_k is not None else 0.0
        if not val and not train:
            h0 = cfg.cusum_h if cfg.cusum_h is not None else 4.0 * cfg.h_min
            return self._fitted(uncalibrated, None, SequentialTest.from_config(cfg, "cusum_z", k0, h0),
                                {"calibrated": False})
        runs = [(f, *self._scores(f, uncalibrated.active_)) for f in val + train]
        src = runs[:len(val)] or runs  # the intact gated samples of the validation trials (all if none)
        intact = {lb: np.concatenate([s[gate & (f.state == _N_IDX) & np.isfinite(s[:, lb.code]), lb.code]
                                      for f, s, gate in src]) for lb in used}
        norm = LogScoreNormaliser(cfg.evidence_clip).fit(intact, prior)
        used_codes = {lb.code for lb in used if norm.active_[lb.code]}
        traces = label_traces(runs, norm.transform, cfg.spans_ticks, used_codes)
        mode = detection_mode(traces, cfg)
        report: dict = {"calibrated": True, "detection": mode}
        clf, k = None, k0
        if mode == "learned":
            # the classifier learns from every calibration trial (the detector never saw their faults; it
            # saw the training trials' intact ticks, whence the out-of-fold calibration of h)
            best = calibrate_learned(traces, cfg, used_codes)
            report["classifier_choice"] = best["classifier_choice"]
            clf, k, peak = best["state"], best["k"], best["intact_peak"]
            report["classifier"] = best["kind"]
        else:
            peak = cusum_z_peak(traces, used_codes, cfg)
        test = SequentialTest.from_config(cfg, mode, k, calibrated_h(cfg, peak))
        report.update({"h": test.h, "llr_k": test.k, "intact_peak": peak,
                       "classes": [c.value for c in (clf.classes_ if clf is not None else [])]})
        kind = fit_kind_stage(val + train, cfg.seed)
        report["fault_kind"] = kind.report()
        sig = self._fit_signature(runs) if cfg.signature else None
        report["signature"] = sig.report() if sig is not None else None
        jsig = self._fit_joint_signature(runs, norm.active_) if cfg.joint_signature else None
        report["joint_signature"] = jsig.report() if jsig is not None else None
        ceil = self._fit_ceiling(runs, norm.active_) if cfg.ceiling else None
        report["ceiling"] = ceil.report() if ceil is not None else None
        self._fitted(norm, clf, test, report, kind, sig, jsig, ceil)
        self._after_fit(runs)
        return self

    def _after_fit(self, runs) -> None:
        """A subclass's own calibration on the scored calibration runs ``(features, scores, gate)`` (the evidence
        arbiter's); nothing here."""

    def _fit_signature(self, runs) -> SignatureTest | None:
        """The loss signature's levels per gait from the calibration trials (None: a trial lacks its channels)."""
        cfg = self.config
        got = _run_inputs(runs, lambda g, names: trial_inputs(g.values, g.present, g.limbs, names))
        if got is None:
            return None
        rows = [(*inp, gate, _before_fault(f), tripod_condition(f, trial_kind(f))) for f, gate, inp in got]
        test = SignatureTest(window_ticks=cfg.signature_window_ticks, k=cfg.signature_k,
                             load_quantile=cfg.signature_load_quantile,
                             extension_quantile=cfg.signature_extension_quantile, margin=cfg.signature_margin,
                             current_a=cfg.signature_current_a).fit(rows)
        return test if test.levels_ else None

    def _fit_joint_signature(self, runs, judged: np.ndarray) -> JointSignatureTest | None:
        """The joint signature's levels from the intact ticks of the calibration trials (None: a trial lacks its
        channels, or too little intact motion)."""
        cfg = self.config
        got = _run_inputs(runs, lambda g, names: joint_trial_inputs(g.values, g.present, g.limbs, names))
        if got is None:
            return None
        rows = [(inp[0], gate, _before_fault(f), f.grid.rate_hz) for f, gate, inp in got]
        test = JointSignatureTest(window_s=cfg.joint_signature_window_s, quantile=cfg.joint_signature_quantile,
                                  factor=cfg.joint_signature_factor, hold_s=cfg.joint_signature_hold_s,
                                  margin=cfg.joint_signature_margin).fit(rows, judged)
        return test if test.levels_ is not None else None

    def _fit_ceiling(self, runs, judged: np.ndarray) -> CeilingTest | None:
        """The current ceiling's levels from the intact ticks of the calibration trials (None: no current channel,
        trials with other channels, or too little intact motion)."""
        cfg = self.config
        want = current_channels([c.name for c in runs[0][0].grid.channels]) if runs else ()
        got = _run_inputs(runs, lambda g, names: ceiling_trial_inputs(g.values, g.present, g.limbs, names, want)) \
            if want else None
        if got is None:
            return None
        rows = [(*inp, gate, _before_fault(f), f.grid.rate_hz) for f, gate, inp in got]
        test = CeilingTest(min_motion_s=cfg.ceiling_min_motion_s, margin=cfg.ceiling_margin,
                           confirm=cfg.ceiling_confirm, half_life_s=cfg.ceiling_half_life_s,
                           over_learned=cfg.ceiling_over_learned).fit(rows, judged, want)
        return test if test.levels_ is not None else None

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
    def reset(self) -> None:
        """Forget the stream: a fresh stream state (statistics, alarm, buffers, gate, lock)."""
        channels, motion, rate = self._layout
        sig = self.signature_.state() if getattr(self, "signature_", None) is not None else None
        self._state = StreamState(self.config, self.gate_class(self.config, rate, motion), sig)
        if getattr(self, "joint_signature_", None) is not None:
            self._state.jsig = self.joint_signature_.state()
        if getattr(self, "ceiling_", None) is not None:
            self._state.ceil = self.ceiling_.state()
        if self._scorer is not None:
            self._scorer.reset()

    def warm_up(self, ticks: int = 3) -> None:
        """Run the streaming path on made-up ticks, at rest and in motion, then forget them (a fresh stream
        state): Numba compiles each kernel on its first call (about 4 s on a fresh install, once per
        machine: the compiled code is cached), so without this a live stream stalls at its first ticks of
        motion. The monitor calls it before the first real tick."""
        saved = self._layout
        _, motion, rate = saved
        channels = list(self.detector.channels_)  # the model's own channels: any stream layout compiles the same
        if motion.channel not in channels:
            channels.append(motion.channel)
        self._layout, self._scorer = (tuple(channels), motion, rate), None
        try:
            self._stream_scorer()
            limbs = tuple(ARRAY_ORDER)
            rng = np.random.default_rng(0)
            self.reset()
            gate = self._state.gate
            for moving in (None, True, Gait.PRONK):  # the real gate first (its kernel), then the in-motion path,
                if moving is not None:  # then with a gait told (the loss signature's own kernels)
                    gate.step = lambda velocity, present: True
                if isinstance(moving, Gait):
                    self.set_gait(moving)
                for k in range(ticks):
                    self.update_one(Tick(float(k), rng.random((len(limbs), len(channels))), np.ones(len(limbs), bool),
                                         limbs))
        finally:
            self._layout, self._scorer = saved, None
            self.reset()
        self._prepare_stream()

    def _prepare_stream(self) -> None:
        """Build the stream scorer of the current layout now, not at the first tick (the default model's
        stacked forests: ~2 ms), when the layout has the model's channels (else the first tick says so)."""
        try:
            self._stream_scorer()
        except ModelError:
            self._scorer = None

    @property
    def stream_state(self) -> StreamState:
        """The state of the current stream (made by :meth:`reset`, or here when there is none yet)."""
        if self._state is None:
            self.reset()
        return self._state

    def statistic(self) -> float:
        """The detection statistic over ``h`` (the alarm is raised above 1)."""
        st = self.stream_state
        return self.sequential_.statistic(st.L, st.S)

    def _advance(self, scores: np.ndarray, z: np.ndarray, gate: bool, present_share_ok: bool,
                 time_ms: float) -> tuple[Verdict, float]:
        """One tick of the rule; ``scores``/``z`` (4,) with NaN where unscored. The loss signature reads the
        tick's inputs its caller put in ``stream_state.sig``. While a tripod runs, the quadrupedal evidence
        stands still (its models know only the four-legged gait): only the signature judges."""
        st = self._state
        test = self.sequential_
        sig_gate = gate
        if st.gait is not None and st.gait.missing_limb is not None:
            gate = False
        if gate and test.detection == "learned":
            ev, clf = st.evidence, self.classifier_
            _, st.L = learned_step(
                ev.E, self._k_alpha, z, scores, self._thr, ev.n_upd, ev.sum_score, ev.n_scored, ev.n_flagged,
                *clf.kernel_args, st.post, float(st.L), float(test.k), float(self.config.llr_clip), float(test.h),
                clf.work)
            if not st.alarmed and st.L > test.h:
                st.alarmed = True
        elif gate:
            upd = st.evidence.update(z, scores, self._alpha, self._thr)
            if upd is not None:
                st.S = test.step_z(st.S, upd[1], upd[0])
                st.post = argmax_posterior(st.evidence.E[-1], self.normaliser_.active_)
                if not st.alarmed and float(st.S.max()) > test.h:
                    st.alarmed = True
        if st.sig is not None:
            self._signature(sig_gate)
        if st.jsig is not None:
            self._joint_signature(gate)
        if st.ceil is not None:
            self._ceiling(gate)
        return self._decide(gate, present_share_ok, time_ms)

    def _judged_of(self, key: str) -> np.ndarray:
        """(4,) the limbs the signature judges in a gait: the active ones but a tripod's stump."""
        j = self._judged.get(key)
        if j is None:
            j = self.normaliser_.active_.copy()
            stump = Gait(key).missing_limb if key is not None and key != QUAD else None
            if stump is not None:
                j[stump.code] = False
            self._judged[key] = j
        return j

    def _signature(self, gate: bool) -> None:
        """One tick of the loss signature (inputs already in ``sig``); when it first fires in the running
        gait, the alarm is up and the limb it names is locked in."""
        st = self._state
        sg = st.sig
        self._fire(sg, self.signature_.step(sg, sg.x, sg.cur2, sg.pres, self._judged_of(sg.gait), gate))

    def _fire(self, rule_state, limb: Limb | None, *, unless_locked: bool = False, over_learned: bool = False) -> bool:
        """A rule that names one limb from its own signals (rules 8-10) fired for ``limb`` (None: it did not):
        the first time, the alarm is up and the limb is locked in (``unless_locked``: only when no verdict is
        locked yet; with ``over_learned`` also when the learned isolation's run locked another limb). True when
        this call locked it in."""
        if limb is None or rule_state.fired is not None:
            return False
        rule_state.fired = limb
        st = self._state
        lk = st.lock
        if unless_locked and lk.locked is not None and (lk.by_rule or not over_learned or lk.locked.limb is limb):
            return False
        st.alarmed = True
        if not st.lock.lock_in(Verdict.of(limb), SIGNATURE_CONFIDENCE):
            return False
        st.post = np.zeros(4)
        st.post[limb.code] = 1.0
        return True

    def _joint_signature(self, gate: bool) -> None:
        """One tick of the joint signature (inputs already in ``jsig``; off while a tripod runs, as the
        quadrupedal evidence); when it first fires, the alarm is up and the limb it names is locked in."""
        js = self._state.jsig
        self._fire(js, self.joint_signature_.step(js, self.normaliser_.active_, gate))

    def _ceiling(self, gate: bool) -> None:
        """One tick of the current ceiling (inputs already in ``ceil``); when it first fires, the alarm is up and
        the limb it names is locked in, unless a verdict is locked in already by rules 8-9 or the controller (a
        stump's flat current is no weak motor) or, with ``over_learned`` off, by the learned isolation."""
        cs = self._state.ceil
        if self._fire(cs, self.ceiling_.step(cs, self.normaliser_.active_, gate), unless_locked=True,
                      over_learned=self.ceiling_.over_learned):
            cs.locked = True

    def set_gait(self, gait: Gait | None) -> None:
        """The gait the controller runs from this tick on (streaming; None: not told, the quadrupedal gait).

        A tripod without X means the controller has acted on X: X's loss is locked in, the quadrupedal
        evidence stands still, and the loss signature judges the three working legs against the tripod's
        own levels (fitted on whole-trial X trials), so the verdict does not move because the gait changed;
        it moves to another limb Y only when Y shows the loss signature under that tripod."""
        st = self.stream_state
        st.gait = gait
        stump = gait.missing_limb if gait is not None else None
        if stump is not None and self.normaliser_.active_[stump.code]:
            st.alarmed = True
            st.lock.lock_in(Verdict.of(stump), max(st.lock.locked_conf, float(st.post[stump.code])))
        if st.sig is not None:
            key = gait_key(gait)
            if st.sig.gait != key:
                st.sig.gait = key
                st.sig.rearm()

    def _decide(self, gate: bool, present_share_ok: bool, time_ms: float) -> tuple[Verdict, float]:
        """The rest of a tick of the rule, after the evidence and the statistic: lock, verdict, confidence."""
        st = self._state
        test = self.sequential_
        out = st.lock.step(st.post, gate, st.alarmed, present_share_ok)
        if not st.seen:  # n_upd only grows: once an active limb has evidence it keeps it (until reset)
            st.seen = bool(st.evidence.n_upd[self.normaliser_.active_].any())
        if out is not None:
            v, conf = out
        elif not st.seen:
            v, conf = Verdict.N, 0.5
        else:
            v, conf = Verdict.N, 1.0 - 0.5 * min(test.statistic(st.L, st.S), 1.0)
        if v is not Verdict.N and st.alarm_time_ms is None:
            st.alarm_time_ms = time_ms
        st.verdict = v
        return v, conf

    def posteriors(self) -> np.ndarray:
        """(4,) the isolation posterior over the limbs (array order) after the last gated tick."""
        return self.stream_state.post.copy()

    def evidence(self) -> dict[Limb, LimbEvidence]:
        ev = self.stream_state.evidence
        return limb_evidence(self.active_, ev.sum_score, ev.n_scored, ev.n_flagged)

    # ------------------------------------------------------------------ batch
    def diagnose_trial(self, features: TrialFeatures, *, gait: Gait | None = None) -> TrialAssessment:
        """The verdict over a whole trial (its last tick's) and the verdict at every tick. ``gait``: the gait
        the trial ran, when known (as :meth:`set_gait`: the loss signature judges only a told gait)."""
        scores, gate = self.trial_scores(features)
        return self.diagnose_scores(features, scores, gate, gait=gait)

    def diagnose_scores(self, features: TrialFeatures, scores: np.ndarray, gate: np.ndarray, *,
                        gait: Gait | None = None) -> TrialAssessment:
        """:meth:`diagnose_trial` from the trial's :meth:`trial_scores` (scores, gate)."""
        return self._run(features, scores, gate, gait=gait)[0]

    def alarm_ticks(self, features: TrialFeatures, scores: np.ndarray, gate: np.ndarray, *,
                    gait: Gait | None = None) -> list[int]:
        """The ticks of every alarm over the trial, the test re-armed after each (false alarms per hour)."""
        return self._run(features, scores, gate, rearm=True, gait=gait)[1]

    def _share_ok(self, features: TrialFeatures) -> np.ndarray:
        """(T,) every used limb had records at ``min_present_share`` of the last ``presence_window_ticks``."""
        pres = trial_presence(features)
        T = len(pres)
        W = self.config.presence_window_ticks
        c = np.concatenate([np.zeros((1, 4)), np.cumsum(pres, axis=0)])
        t = np.arange(T)
        lo = np.maximum(t + 1 - W, 0)
        share = (c[t + 1] - c[lo]) / (t + 1 - lo)[:, None]
        need = self.active_
        return (share[:, need] >= self.config.min_present_share).all(axis=1) if need.any() else \
            np.zeros(T, dtype=bool)

    def _run(self, features: TrialFeatures, scores: np.ndarray, gate: np.ndarray, *,
             rearm: bool = False, gait: Gait | None = None) -> tuple[TrialAssessment, list[int]]:
        """The per-tick rule over a trial; ``rearm`` restarts detection after each alarm (and lists them)."""
        g = features.grid
        T = g.n_ticks
        z = self.z_of(scores)
        ok_share = self._share_ok(features)
        time_ms = g.t0_ms + 1000.0 * g.time_s
        self.reset()
        st = self._state
        sig_in = None
        if st.sig is not None:
            sig_in = trial_inputs(g.values, g.present, g.limbs, [c.name for c in g.channels])
            if sig_in is None:  # the trial lacks the signature's channels
                st.sig = None
        jsig_in = None
        if st.jsig is not None:
            jsig_in = joint_trial_inputs(g.values, g.present, g.limbs, [c.name for c in g.channels])
            if jsig_in is None:  # the trial lacks the joint signature's channels
                st.jsig = None
        ceil_in = None
        if st.ceil is not None:
            ceil_in = ceiling_trial_inputs(g.values, g.present, g.limbs, [c.name for c in g.channels],
                                           self.ceiling_.levels_.channels)
            if ceil_in is None:  # the trial lacks the model's current channels
                st.ceil = None
        if gait is not None:
            self.set_gait(gait)
        verdict = np.zeros(T, dtype=np.int8)
        conf = np.zeros(T)
        stat = np.zeros(T)
        evid = np.full((T, 4), np.nan)
        post = np.zeros((T, 4))
        for k in range(T):
            if sig_in is not None:
                sg = st.sig
                sg.x[:], sg.cur2[:], sg.pres[:] = sig_in[0][k], sig_in[1][k], sig_in[2][k]
            if jsig_in is not None:
                js = st.jsig
                js.vals[:], js.pres[:] = jsig_in[0][k], jsig_in[1][k]
            if ceil_in is not None:
                cs = st.ceil
                cs.cur[:], cs.pres[:] = ceil_in[0][k], ceil_in[1][k]
            v, cf = self._advance(scores[k], z[k], bool(gate[k]), bool(ok_share[k]), float(time_ms[k]))
            if rearm and st.alarmed:
                st.alarms.append(k)
                st.rearm()
            verdict[k] = _CODE[v]
            conf[k] = cf
            stat[k] = self.statistic()
            evid[k] = st.E[-1]
            post[k] = st.post
        evid[:, ~self.active_] = np.nan
        trace = VerdictTrace(verdict, conf, gate, time_ms, stat, evid, post)
        if T == 0 or not np.isfinite(scores[:, self.active_]).any():
            final, fconf = Verdict.UNKNOWN, 0.0  # nothing to judge
        else:
            final, fconf = TRACE_VERDICTS[int(verdict[-1])], float(conf[-1])
        fault = None
        if final.limb is not None:  # the kind, from the named limb's channels since the first alarm
            fault = _with_ceiling(self.kind_.predict(features, final.limb, trace.first_alarm() or 0), st, final,
                                  self.kind_.kinds_)
        a = TrialAssessment(verdict=final, confidence=fconf, per_limb=self.evidence(),
                            time_ms=float(time_ms[-1]) if T else None, trace=trace,
                            alarm_time_ms=st.alarm_time_ms, name=features.name, fault=fault)
        self.reset()
        return a, st.alarms

    # ------------------------------------------------------------------ streaming
    def set_stream_layout(self, channels: Sequence[Channel | str], motion: MotionSpec = MINITAUR_MOTION,
                          rate_hz: float = 60.0) -> None:
        """The channels of the ticks :meth:`update_one` will get, in order, and the data's motion channel
        (default: gait log format v1, the Minitaur's). A robot profile's stream sets its own."""
        self._layout = (tuple(c.name if isinstance(c, Channel) else str(c) for c in channels), motion, rate_hz)
        self._sig_idx = None
        self._jsig_idx = None
        self._ceil_idx = None
        self._scorer = None
        self.reset()
        if hasattr(self, "sequential_"):
            self._prepare_stream()

    def _stream_scorer(self):
        if self._scorer is None:
            self._check_fitted()
            have, motion, _ = self._layout
            have = list(have)
            try:
                self._ch_idx = np.asarray([have.index(n) for n in self.detector.channels_], dtype=np.int64)
                self._vel_idx = have.index(motion.channel)
            except ValueError:
                raise ModelError(f"the model needs channels {list(self.detector.channels_)} and the motion "
                                 f"channel {motion.channel!r}; the stream carries {have}") from None
            self._scorer = stream_scorer_for(self.detector)
            self._sig_idx = signature_index(have)
            self._jsig_idx = joint_signature_index(have)
            ceil = getattr(self, "ceiling_", None)
            self._ceil_idx = None if ceil is None or not set(ceil.levels_.channels) <= set(have) else \
                np.asarray([have.index(c) for c in ceil.levels_.channels], dtype=np.int64)
            walk = getattr(self._scorer, "_walk", None)
            fused = walk is not None and getattr(self._scorer, "_kernel", None) is level_stacked_scores
            self._fused = (self._scorer, self._scorer._codes, self._scorer._tree_start, self._scorer._n_trees,
                           *walk, self._scorer._denom) if fused else None
        return self._scorer

    def update_one(self, tick: Tick) -> Assessment:
        """Score one tick and advance the rule; the current assessment."""
        scorer = self._scorer if self._scorer is not None else self._stream_scorer()
        st = self._state if self._state is not None else self.stream_state
        if st.vals is None:
            st.vals = np.full((4, len(self._ch_idx)), np.nan)
            st.pres = np.zeros(4, dtype=np.bool_)
            st.vel = np.zeros(4)
            st.z = np.full(4, np.nan)
            st.s = np.full(4, np.nan)
        if tick.limbs is not st.limbs:  # the layout of the tick's rows (the same tuple every tick)
            st.limbs = tick.limbs
            st.codes = np.asarray([lb.code for lb in tick.limbs], dtype=np.int64)
        vals, pres, active = st.vals, st.pres, self.normaliser_.active_
        g = st.gate
        fz = self._fused
        tv = np.asarray(tick.values, dtype=np.float64)  # the tick's rows, for every kernel below
        tp = np.asarray(tick.present, dtype=np.bool_)
        sg = st.sig
        if sg is not None:
            if self._sig_idx is None:  # the stream lacks the signature's channels
                st.sig = sg = None
            else:
                signature_inputs(tv, tp, st.codes, *self._sig_idx, sg.x, sg.cur2, sg.pres)
        js = st.jsig
        if js is not None:
            if self._jsig_idx is None:  # the stream lacks the joint signature's channels
                st.jsig = js = None
            else:
                joint_inputs(tv, tp, st.codes, self._jsig_idx, js.vals, js.pres)
        cs = st.ceil
        if cs is not None:
            if self._ceil_idx is None:  # the stream lacks the model's current channels
                st.ceil = cs = None
            else:
                ceiling_inputs(tv, tp, st.codes, self._ceil_idx, cs.cur, cs.pres)
        if fz is not None and fz[0] is scorer and g.__class__ is MotionGate and "step" not in g.__dict__ \
                and self.sequential_.detection == "learned" and (st.gait is None or st.gait.missing_limb is None):
            # the default configuration: the whole tick's arithmetic in one compiled call (the same functions)
            n, test, clf, ev = self.normaliser_, self.sequential_, self.classifier_, st.evidence
            st.pres_pos, st.pres_n, ok_share, g.pos, g.off_run, g.since_on, gate, st.L = fused_forest_tick(
                tv, tp, st.codes,
                self._ch_idx, self._vel_idx, vals, pres, st.vel, st.pres_ring, st.pres_count, st.pres_pos,
                st.pres_n, active, float(self.config.min_present_share),
                g.v2, g.n, g.pos, g.off_run, g.since_on, g.ws, g.wl, g.thr, g.ratio, g.rest, g.warm,
                *fz[1:], st.s, n.eps_, n.mu_, n.sd_, n.evidence_clip, st.z,
                ev.E, self._k_alpha, self._thr, ev.n_upd, ev.sum_score, ev.n_scored, ev.n_flagged, *clf.kernel_args,
                st.post, float(st.L), float(test.k), float(self.config.llr_clip), float(test.h), clf.work)
            t = float(tick.time_ms)
            if gate and not st.alarmed and st.L > test.h:
                st.alarmed = True
            if sg is not None:
                self._signature(gate)
            if js is not None:
                self._joint_signature(gate)
            if cs is not None:
                self._ceiling(gate)
            v, conf = self._decide(gate, ok_share, t)
            fault = None if v is Verdict.N or v is Verdict.UNKNOWN else self._stream_fault(tick, v, gate)
            return Assessment(verdict=v, confidence=conf, per_limb=ev.summary(active), time_ms=t, fault=fault)
        st.pres_pos, st.pres_n, ok_share = tick_inputs(
            tv, tp, st.codes,
            self._ch_idx, self._vel_idx, vals, pres, st.vel, st.pres_ring, st.pres_count, st.pres_pos,
            st.pres_n, active, float(self.config.min_present_share))
        gate = st.gate.step(st.vel, pres)
        s = scorer.score(vals, pres, gate)  # called at every tick: a scorer with a window keeps it filled
        t = float(tick.time_ms)
        if gate:
            s = np.asarray(s, dtype=np.float64)  # masked in place, as before (a scorer returns a fresh row)
            z = st.z
            n = self.normaliser_
            tick_z(s, active, n.eps_, n.mu_, n.sd_, n.evidence_clip, z)
            v, conf = self._advance(s, z, gate, ok_share, t)
        else:  # the rule reads neither scores nor z off the gate
            v, conf = self._advance(_NAN4, _NAN4, gate, ok_share, t)
        fault = None if v is Verdict.N or v is Verdict.UNKNOWN else self._stream_fault(tick, v, gate)
        return Assessment(verdict=v, confidence=conf, per_limb=st.evidence.summary(active), time_ms=t, fault=fault)

    def _stream_fault(self, tick: Tick, v: Verdict, gate: bool):
        """The kind of the named limb's fault in the stream (:class:`~.kind.StreamKind`; only while named)."""
        st = self._state
        if st.kind is None:
            st.kind = StreamKind(self.kind_, self._layout[0], self._layout[2])
        return _with_ceiling(st.kind.update(tick.values, tick.present, st.codes, gate, _LIMB_OF[v]), st, v,
                             self.kind_.kinds_)

    # ------------------------------------------------------------------ persistence
    def to_dict(self) -> dict:
        self._check_fitted()
        n = self.normaliser_
        return {
            "format": FORMAT, "format_version": FORMAT_VERSION, "model": self.detector.name,
            "config": self.config.to_dict(),
            "state": {
                "mu": n.mu_.tolist(), "sd": n.sd_.tolist(), "eps": n.eps_.tolist(),
                "active": n.active_.tolist(), "h": self.h_, "llr_k": self.llr_k_, "detection": self.detection_,
                "classes": [c.value for c in self.classes_],
                "coef": None if self.coef_ is None else self.coef_.tolist(),
                "hidden_w": None if self.hidden_ is None else self.hidden_[0].tolist(),
                "hidden_b": None if self.hidden_ is None else self.hidden_[1].tolist(),
                "intercept": None if self.intercept_ is None else self.intercept_.tolist(),
                "feat_mean": self.feat_mean_.tolist(), "feat_scale": self.feat_scale_.tolist(),
                "fit_report": self.fit_report_,
                "fault_kind": self.kind_.to_state(),
                "signature": None if self.signature_ is None else self.signature_.to_state(),
                "joint_signature": None if self.joint_signature_ is None else self.joint_signature_.to_state(),
                "ceiling": None if self.ceiling_ is None else self.ceiling_.to_state(),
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
        try:
            st = d["state"]
            norm, clf_state, detection, h, k = _parts_of(st, config)
            report = dict(st.get("fit_report", {}))
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelError(f"{where}: the diagnoser state is incomplete or malformed ({exc!r})") from None
        classes = clf_state[0] if clf_state is not None else []
        learned_ok = clf_state is not None and Verdict.N in classes and len(classes) >= 2 \
            and Verdict.UNKNOWN not in classes
        if detection not in ("learned", "cusum_z") or not (h > 0) or (detection == "learned" and not learned_ok):
            raise ModelError(f"{where}: inconsistent diagnoser state")
        try:
            clf = EvidenceClassifier.from_state(*clf_state) if clf_state is not None else None
        except (AttributeError, ValueError) as exc:
            raise ModelError(f"{where}: the diagnoser state is incomplete or malformed ({exc!r})") from None
        # a diagnoser.json written before the fault-kind stage has none: every fault is lost
        kind = FaultKindClassifier.from_state(st["fault_kind"], where=where) if st.get("fault_kind") is not None \
            else None
        # one written before the loss signature (or with it off) has none
        try:
            sig = SignatureTest.from_state(st["signature"]) if st.get("signature") is not None else None
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelError(f"{where}: the loss signature's state is malformed ({exc!r})") from None
        # and one written before the joint signature, or for data without joint channels, none of that
        try:
            jsig = JointSignatureTest.from_state(st["joint_signature"]) if st.get("joint_signature") is not None \
                else None
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelError(f"{where}: the joint signature's state is malformed ({exc!r})") from None
        try:
            ceil = CeilingTest.from_state(st["ceiling"]) if st.get("ceiling") is not None else None
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelError(f"{where}: the current ceiling's state is malformed ({exc!r})") from None
        out = cls(detector, config)._fitted(norm, clf, SequentialTest.from_config(config, detection, k, h), report,
                                            kind, sig, jsig, ceil)
        load_extra = getattr(out, "_load_extra", None)
        if load_extra is not None:
            load_extra(st, where)
        return out


def _parts_of(st: Mapping, config: DiagnoserConfig):
    """The fitted parts saved in a ``diagnoser.json`` state: (normaliser, the classifier's state or None,
    detection, h, k)."""
    norm = LogScoreNormaliser.from_state(_vec(st["mu"]), _vec(st["sd"]), _vec(st["eps"]),
                                         np.asarray(st["active"], dtype=bool).reshape(4), config.evidence_clip)
    h, k, detection = float(st["h"]), float(st["llr_k"]), str(st["detection"])
    classes = [Verdict.parse(c) for c in st["classes"]]
    nf = config.n_features
    hidden = None
    if st.get("hidden_w") is not None:
        hw = np.asarray(st["hidden_w"], float)
        hidden = (_mat(hw, (hw.shape[0], nf)), _mat(st["hidden_b"], (hw.shape[0],)))
    width = nf if hidden is None else hidden[0].shape[0]
    coef = None if st["coef"] is None else _mat(st["coef"], (len(classes), width))
    intercept = None if st["intercept"] is None else _mat(st["intercept"], (len(classes),))
    feat_mean, feat_scale = _mat(st["feat_mean"], (nf,)), _mat(st["feat_scale"], (nf,))
    clf = None if coef is None or intercept is None else (classes, coef, intercept, feat_mean, feat_scale, hidden)
    return norm, clf, detection, h, k


def _run_inputs(runs, inputs_of):
    """Per calibration run ``(features, scores, gate)``: ``(features, gate, inputs_of(grid, channel names))``; None
    when a run lacks the inputs (its channels)."""
    out = []
    for f, _, gate in runs:
        inp = inputs_of(f.grid, [c.name for c in f.grid.channels])
        if inp is None:
            return None
        out.append((f, gate, inp))
    return out


def _with_ceiling(fault, st: StreamState, verdict: Verdict, kinds) -> tuple[FaultKind, ...]:
    """The kinds reported for the named limb, with ``weak`` joined in when the current ceiling named it (a current
    cut off at a limit is a weak motor's, which the kind stage may not see: it judges the limb's channels since
    the alarm, not their top) and the model knows the kind."""
    cs = st.ceil
    if fault is None or cs is None or not cs.locked or cs.fired is not verdict.limb or FaultKind.WEAK not in kinds \
            or FaultKind.WEAK in fault:
        return fault
    return tuple(k for k in kinds if k in fault or k is FaultKind.WEAK)


def _before_fault(f: TrialFeatures) -> np.ndarray:
    """(T,) the ticks of a trial before its fault's first damaged tick (every tick of an intact trial): after
    a mid-run loss, ticks off the motion mask are not damaged, yet not intact either."""
    d = np.flatnonzero(f.damaged)
    out = np.ones(f.grid.n_ticks, dtype=bool)
    if d.size and f.condition is not None and not f.condition.is_intact:
        out[d[0]:] = False
    return out


def _mat(v, shape) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64).reshape(shape)
    if not np.all(np.isfinite(a)):
        raise ValueError("non-finite value")
    return a


def _vec(v) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64).reshape(4)
    if not np.all(np.isfinite(a)):
        raise ValueError("non-finite value")
    return a


def fit_kind_stage(trials: Sequence[TrialFeatures], seed: int = 0) -> FaultKindClassifier:
    """The fault-kind stage fitted on labelled trials; ``lost`` only when they cannot fit it (no intact motion)."""
    try:
        return FaultKindClassifier(seed=seed).fit(trials)
    except ValueError:
        return FaultKindClassifier.only(FaultKind.LOST)


def stream_scorer_for(detector: Detector):
    """The detector's per-tick scorer (every detector declares one: :meth:`Detector.stream_scorer`)."""
    return detector.stream_scorer()


def is_calibrated(diagnoser: Diagnoser) -> bool:
    """False for the uncalibrated defaults (``Diagnoser(detector).fit()``: no trials)."""
    return diagnoser.fit_report_.get("calibrated", True) is not False


__all__ = ["DIAGNOSER_JSON", "LLR_K_GRID", "Diagnoser", "DiagnoserConfig", "TRACE_VERDICTS", "TrialAssessment",
           "MotionGate", "VerdictTrace", "is_calibrated", "motion_gate",
           "stream_scorer_for"]
