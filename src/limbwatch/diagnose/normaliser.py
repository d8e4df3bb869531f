"""Score -> z: each limb's anomaly score judged against that limb's own intact distribution.

``z = clip((log(max(score, 0) + eps) - mu) / sd, -evidence_clip, evidence_clip)`` per limb,
with ``mu, sd`` the mean and standard deviation of the log-scores of the limb's intact
gated samples and ``eps`` a thousandth of their median. A limb that reconstructs *better*
than usual (a lost limb swinging free can) shows as a negative ``z``. Without intact
samples (too few, or no calibration at all) the detector's own training mean and
standard deviation of the score give ``mu, sd`` (a log-normal with that mean and spread).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from limbwatch.diagnose._kernels import z_scores
from limbwatch.limbs import Limb

#: A limb needs at least this many intact samples to be normalised by its own intact scores.
MIN_INTACT_SAMPLES = 10


class LogScoreNormaliser:
    """Per-limb log-score normalisation; ``fit`` learns ``mu_, sd_, eps_`` and the limbs it judges (``active_``).

    ``fit(intact, prior)``: ``prior`` maps a limb to the detector's (training mean, training std)
    of its score (the uncalibrated normalisation, which makes the limb active); ``intact`` maps a
    limb to its intact gated scores, which override the prior where there are enough of them.
    """

    def __init__(self, evidence_clip: float = 60.0):
        self.evidence_clip = float(evidence_clip)

    def fit(self, intact: Mapping[Limb, np.ndarray], prior: Mapping[Limb, tuple[float, float]]) -> LogScoreNormaliser:
        self.mu_ = np.zeros(4)
        self.sd_ = np.ones(4)
        self.eps_ = np.full(4, 1e-12)
        self.active_ = np.zeros(4, dtype=bool)
        for lb, (mean, std) in prior.items():
            m = max(mean, 1e-12)
            cv = std / m
            self.mu_[lb.code] = math.log(m)
            self.sd_[lb.code] = max(math.sqrt(math.log1p(cv * cv)), 1e-3)
            self.eps_[lb.code] = 1e-3 * m
            self.active_[lb.code] = True
        for lb, x in intact.items():
            if x.size < MIN_INTACT_SAMPLES:
                continue
            self.eps_[lb.code] = max(1e-3 * float(np.median(x)), 1e-12)
            lx = np.log(np.maximum(x, 0) + self.eps_[lb.code])
            self.mu_[lb.code] = float(lx.mean())
            self.sd_[lb.code] = max(float(lx.std()), 1e-6)
            self.active_[lb.code] = True
        return self

    @classmethod
    def from_state(cls, mu: np.ndarray, sd: np.ndarray, eps: np.ndarray, active: np.ndarray,
                   evidence_clip: float) -> LogScoreNormaliser:
        """A fitted normaliser from saved arrays (each (4,), array order); a scale ``sd`` or floor ``eps`` that
        is not a positive finite number (a fit never gives one) is a :class:`ModelError`."""
        from limbwatch.errors import ModelError

        for name, v in (("sd", sd), ("eps", eps)):
            a = np.asarray(v, dtype=np.float64)
            if not (np.isfinite(a).all() and (a > 0).all()):
                raise ModelError(f"{name} = {a.tolist()!r}: the intact score scale must be positive and finite")
        n = cls(evidence_clip)
        n.mu_, n.sd_, n.eps_ = mu, sd, eps
        n.active_ = np.asarray(active, dtype=bool).reshape(4)
        return n

    def transform(self, scores: np.ndarray) -> np.ndarray:
        """z of scores (..., 4), NaN where unscored (compiled: :func:`limbwatch.diagnose._kernels.z_scores`)."""
        s = np.asarray(scores, dtype=np.float64)
        s2 = np.ascontiguousarray(s.reshape(-1, s.shape[-1]) if s.ndim != 2 else s)
        out = np.empty_like(s2)
        z_scores(s2, self.eps_, self.mu_, self.sd_, self.evidence_clip, out)
        return out.reshape(s.shape)


__all__ = ["MIN_INTACT_SAMPLES", "LogScoreNormaliser"]
