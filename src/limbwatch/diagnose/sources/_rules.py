"""What the three rule sources (loss signature, joint signature, current ceiling) share: the ticks before a
fault, and their level from a per-limb statistic over the rule's own firing level ``h``."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from limbwatch.detect.features import TrialFeatures


def before_fault(f: TrialFeatures) -> np.ndarray:
    """(T,) the ticks of a trial before its fault's first damaged tick (every tick of an intact trial)."""
    d = np.flatnonzero(f.damaged)
    out = np.ones(f.grid.n_ticks, dtype=bool)
    if d.size and f.condition is not None and not f.condition.is_intact:
        out[d[0]:] = False
    return out


def ratio_level(stat: np.ndarray, h: float, clip_nats: float) -> np.ndarray:
    """(4,) ``log1p(stat / h)`` (0 where the statistic is NaN or negative), at most ``clip_nats``: 0 intact,
    log 2 at the rule's own firing level."""
    r = np.where(np.isfinite(stat), np.maximum(stat, 0.0), 0.0) / h
    return np.minimum(np.log1p(r), clip_nats)


@njit(cache=True, nogil=True)
def ratio_level_into(stat, h, clip_nats, out):  # pragma: no cover - compiled
    """:func:`ratio_level` of one tick into ``out`` (4,), compiled (the tick loop's)."""
    for j in range(4):
        v = stat[j]
        r = v / h if np.isfinite(v) and v > 0.0 else 0.0
        out[j] = min(math.log1p(r), clip_nats)
