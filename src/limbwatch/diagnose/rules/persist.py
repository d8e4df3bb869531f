"""``diagnoser.json``: the Diagnoser's fitted state to and from JSON (no pickle)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np

from limbwatch.detect.base import Detector
from limbwatch.diagnose.ceiling import CeilingTest
from limbwatch.diagnose.classifier import EvidenceClassifier
from limbwatch.diagnose.config import DEFAULT_RATE_HZ, DIAGNOSER_JSON, DiagnoserConfig
from limbwatch.diagnose.joint_signature import JointSignatureTest
from limbwatch.diagnose.kind import FaultKindClassifier
from limbwatch.diagnose.normaliser import LogScoreNormaliser
from limbwatch.diagnose.sequential import SequentialTest
from limbwatch.diagnose.signature import SignatureTest
from limbwatch.errors import ModelError
from limbwatch.verdict import Verdict

if TYPE_CHECKING:
    from limbwatch.diagnose.diagnoser import Diagnoser

FORMAT = "limbwatch-diagnoser"
FORMAT_VERSION = 1


class Persist:
    """:meth:`to_dict` and :meth:`from_dict` (``save``/``load`` of the model folder go through them)."""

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
                "rate_hz": self.rate_hz_,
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
            fit_rate = _fit_rate_of(d.get("state"))
        except (TypeError, ValueError) as exc:
            raise ModelError(f"{where}: the diagnoser state's rate_hz is malformed ({exc!r})") from None
        try:  # settings once in ticks (a file written before they were in seconds) are ticks of the fit's rate
            config = DiagnoserConfig.from_dict(d.get("config", {}), ticks_rate_hz=fit_rate or DEFAULT_RATE_HZ)
        except ModelError as exc:
            raise ModelError(f"{where}: {str(exc).removeprefix(DIAGNOSER_JSON + ': ')} (written by another "
                             f"limbwatch version? refit it)") from None
        try:
            st = d["state"]
            norm, clf_state, detection, h, k = _parts_of(st, config)
            report = dict(st.get("fit_report", {}))
        except ModelError as exc:
            raise ModelError(f"{where}: {exc}") from None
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
                                            kind, sig, jsig, ceil, rate_hz=fit_rate)
        load_extra = getattr(out, "_load_extra", None)
        if load_extra is not None:
            load_extra(st, where)
        return out



def _fit_rate_of(st) -> float | None:
    """The calibration data's rate (Hz) a ``diagnoser.json`` state names (None: uncalibrated). One written before the
    rate was saved: the rate its current ceiling's or joint signature's levels were fitted at, else
    :data:`DEFAULT_RATE_HZ` (its settings in ticks were ticks of the data it was fitted on)."""
    if not isinstance(st, Mapping):
        return None
    if "rate_hz" in st:
        if st["rate_hz"] is None:
            return None
        r = float(st["rate_hz"])
        if not (np.isfinite(r) and r > 0):
            raise ValueError(f"rate_hz {r!r}")
        return r
    report = st.get("fit_report")
    if isinstance(report, Mapping) and report.get("calibrated", True) is False:
        return None
    for key in ("ceiling", "joint_signature"):
        try:
            r = float(st[key]["levels"]["rate_hz"])
        except (KeyError, TypeError, ValueError):
            continue
        if np.isfinite(r) and r > 0:
            return r
    return DEFAULT_RATE_HZ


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



__all__ = ["FORMAT", "FORMAT_VERSION", "Persist"]
