"""The Diagnoser's calibration (:meth:`Diagnoser.fit`): the normalisation, the detection (learned or
``cusum_z``) and its sequential test, then every rule's own fit (:mod:`.kind`, :mod:`.loss_signature`,
:mod:`.joint_signature`, :mod:`.ceiling`) on the same scored calibration runs."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from limbwatch.detect.features import STATE_INDEX, TrialFeatures
from limbwatch.diagnose.config import rate_or_default
from limbwatch.diagnose.calibration import calibrate_learned, cusum_z_peak, detection_mode, label_traces
from limbwatch.diagnose.normaliser import LogScoreNormaliser
from limbwatch.diagnose.rules.kind import fit_kind_stage
from limbwatch.diagnose.sequential import SequentialTest, calibrated_h
from limbwatch.limbs import Condition

if TYPE_CHECKING:
    from limbwatch.diagnose.diagnoser import Diagnoser

_N_IDX = STATE_INDEX[Condition.N]


def _rate(f: TrialFeatures) -> float:
    return rate_or_default(f.grid.rate_hz)


class FitMixin:
    """:meth:`fit` and the hook :meth:`_after_fit` of a subclass (the evidence arbiter's)."""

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
            h0 = cfg.cusum_h if cfg.cusum_h is not None else cfg.uncalibrated_h_over_h_min * cfg.h_min
            return self._fitted(uncalibrated, None, SequentialTest.from_config(cfg, "cusum_z", k0, h0),
                                {"calibrated": False})
        runs = [(f, *self._scores(f, uncalibrated.active_)) for f in val + train]
        src = runs[:len(val)] or runs  # the intact gated samples of the validation trials (all if none)
        intact = {lb: np.concatenate([s[gate & (f.state == _N_IDX) & np.isfinite(s[:, lb.code]), lb.code]
                                      for f, s, gate in src]) for lb in used}
        norm = LogScoreNormaliser(cfg.evidence_clip).fit(intact, prior)
        used_codes = {lb.code for lb in used if norm.active_[lb.code]}
        # each run's EWMA spans in ticks of its own rate
        traces = [tr for r in runs for tr in label_traces([r], norm.transform, cfg.ticks(_rate(r[0])).spans,
                                                           used_codes)]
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
        self._fitted(norm, clf, test, report, kind, sig, jsig, ceil, rate_hz=self._fit_rate(runs))
        self._after_fit(runs, n_val=len(val))
        return self

    def _fit_rate(self, runs) -> float:
        """The calibration data's rate (the median of its trials'): ``h`` and the rules' levels are in its ticks."""
        return float(np.median([_rate(f) for f, _, _ in runs]))

    def _after_fit(self, runs, n_val: int | None = None) -> None:
        """A subclass's own calibration on the scored calibration runs ``(features, scores, gate)`` (the evidence
        arbiter's), the first ``n_val`` of them the validation trials, the rest the detector's; nothing here."""



__all__ = ["FitMixin"]
