"""An interim streaming scorer over a detector's per-sample flags (k-of-n vote).

Used by ``limbwatch monitor`` only when :mod:`limbwatch.diagnose` (the diagnosis,
which owns the real rule) is not installed. The rule, stated:

1. *In motion*: the mean over present limbs of the velocity RMS over the last
   ``motion_window_ticks`` ticks exceeds ``velocity_rms_mps`` (the batch rule of
   :mod:`limbwatch.motion`, made causal). At rest nothing is scored; the verdict holds.
2. Per limb with a record: the sample is *flagged* when the detector's score
   exceeds that limb's threshold. A limb without a record adds nothing.
3. Over each limb's last ``window`` samples: a limb with at least ``k_on`` flags is
   lost (the one with the most flags, if several); the verdict returns to ``N`` when
   every limb has at most ``k_off`` flags.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from limbwatch.errors import ModelError
from limbwatch.limbs import Limb
from limbwatch.trial import LOG_V1_CHANNELS
from limbwatch.verdict import Assessment, LimbEvidence, Tick, Verdict


@dataclass(frozen=True)
class VoteConfig:
    window: int = 30
    k_on: int = 20
    k_off: int = 10
    motion_window_ticks: int = 30
    velocity_rms_mps: float = 0.1


class VoteScorer:
    """k-of-n vote over a detector's per-sample flags (see the module docstring)."""

    def __init__(self, detector, config: VoteConfig = VoteConfig()):
        if not hasattr(detector, "score_one") or not hasattr(detector, "thresholds_"):
            raise ModelError(f"model {getattr(detector, 'name', '?')!r} cannot score one sample at a time; "
                             "the monitor needs limbwatch.diagnose for it")
        self.detector = detector
        self.config = config
        names = [c.name for c in LOG_V1_CHANNELS]
        try:
            self._idx = [names.index(c) for c in detector.channels_]
        except ValueError:
            raise ModelError(f"the model's channels {list(detector.channels_)} are not all in log format v1") from None
        self._thr = {lb: float(c.threshold) for lb, c in detector.thresholds_.items()}
        self._vel = names.index("velocity_mps")
        self.reset()

    def reset(self) -> None:
        c = self.config
        self._flags = {lb: deque(maxlen=c.window) for lb in self._thr}
        self._sq: deque[float] = deque(maxlen=c.motion_window_ticks)
        self._sq_sum = 0.0
        self._verdict = Verdict.N
        self._scores: dict[Limb, float] = {}

    def update_one(self, tick: Tick) -> Assessment:
        c = self.config
        present = np.asarray(tick.present, bool)
        if present.any():
            v = tick.values[present, self._vel]
            sq = float(np.mean(v * v))
            if len(self._sq) == self._sq.maxlen:
                self._sq_sum -= self._sq[0]
            self._sq.append(sq)
            self._sq_sum += sq
        moving = bool(self._sq) and np.sqrt(max(self._sq_sum, 0.0) / len(self._sq)) > c.velocity_rms_mps
        if moving:
            for j, lb in enumerate(tick.limbs):
                if present[j] and lb in self._thr:
                    s = self.detector.score_one(lb, tick.values[j, self._idx])
                    self._scores[lb] = s
                    self._flags[lb].append(s > self._thr[lb])
        counts = {lb: int(sum(f)) for lb, f in self._flags.items()}
        top = max(counts, key=lambda lb: (counts[lb], -lb.code)) if counts else None
        if top is not None and counts[top] >= c.k_on:
            self._verdict = Verdict.of(top)
        elif all(n <= c.k_off for n in counts.values()):
            self._verdict = Verdict.N
        per = {lb: LimbEvidence(self._scores.get(lb, float("nan")), counts[lb] / max(1, len(self._flags[lb])))
               for lb in self._flags}
        if self._verdict is Verdict.N:
            conf = 1.0 - (max(counts.values()) / c.window if counts else 0.0)
        else:
            conf = counts[self._verdict.limb] / c.window
        return Assessment(self._verdict, float(conf), per, time_ms=tick.time_ms)
