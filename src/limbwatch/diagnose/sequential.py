"""The sequential test: a one-sided CUSUM that raises the alarm on a sustained change.

Learned detection: ``L = min(max(0, L + llr - k), 10 h)`` over the classifier's
log-likelihood ratio (clipped to ``llr_clip``); fallback ``cusum_z`` (no fault labels): per
limb ``S = min(max(0, S + clip(z, z_clip) - cusum_k), 10 h)``, the statistic ``max(S)``.
The alarm is the statistic above ``h``. The fitted test holds ``detection``, ``k`` and ``h``;
the statistic itself is per-stream state (``L``, ``S`` of the stream), passed in.
:func:`cusum_peak` and :func:`cusum_delay` are what ``fit`` calibrates ``h`` and ``k`` with.
"""

from __future__ import annotations

import numpy as np

#: The CUSUM references ``fit`` tries for the learned llr (the one with the fewest missed faults, then the
#: smallest p95 and median delay on the calibration trials, out of fold, wins).
LLR_K_GRID = (0.0, 0.5, 1.0, 2.0, 3.0, 5.0)


class SequentialTest:
    """``detection`` "learned" (CUSUM of the llr, reference ``k``) or "cusum_z" (per-limb CUSUM of z)."""

    def __init__(self, detection: str, k: float, h: float, *, llr_clip: float = 10.0, z_clip: float = 12.0,
                 cusum_k: float = 2.5):
        if detection not in ("learned", "cusum_z"):
            raise ValueError("detection must be 'learned' or 'cusum_z'")
        self.detection = detection
        self.k = k  # kept as given: diagnoser.json writes them as they were computed
        self.h = h
        self.llr_clip = llr_clip
        self.z_clip = z_clip
        self.cusum_k = cusum_k

    @classmethod
    def from_config(cls, config, detection: str, k: float, h: float) -> SequentialTest:
        return cls(detection, k, h, llr_clip=config.llr_clip, z_clip=config.z_clip, cusum_k=config.cusum_k)

    @property
    def learned(self) -> bool:
        return self.detection == "learned"

    def step_llr(self, L: float, llr: float) -> float:
        """The learned statistic after one tick's log-likelihood ratio."""
        llr = float(np.clip(llr, -self.llr_clip, self.llr_clip))
        return min(max(L + llr - self.k, 0.0), 10.0 * self.h)

    def step_z(self, S: np.ndarray, z: np.ndarray, ok: np.ndarray) -> np.ndarray:
        """The per-limb ``cusum_z`` statistics after one tick (``z`` 0 where not ``ok``; those limbs hold)."""
        zc = np.clip(z, -self.z_clip, self.z_clip)
        return np.where(ok, np.minimum(np.maximum(S + zc - self.cusum_k, 0.0), 10.0 * self.h), S)

    def statistic(self, L: float, S: np.ndarray) -> float:
        """The detection statistic over ``h`` (the alarm is raised above 1)."""
        return (L if self.learned else float(S.max())) / self.h

    def alarm(self, L: float, S: np.ndarray) -> bool:
        return (L if self.learned else float(S.max())) > self.h


def calibrated_h(config, peak: float) -> float:
    """``cusum_h`` when set, else ``h_margin`` times the largest intact statistic, at least ``h_min``."""
    return config.cusum_h if config.cusum_h is not None else max(config.h_min, config.h_margin * peak)


def cusum_peak(z: list[float], k: float) -> float:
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


def cusum_delay(llr: np.ndarray, damaged: np.ndarray, k: float, h: float) -> float:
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


__all__ = ["LLR_K_GRID", "SequentialTest", "calibrated_h", "cusum_delay", "cusum_peak"]
