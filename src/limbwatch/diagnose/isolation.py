"""Isolation: which limb is lost, once the alarm is up, and the lock that keeps a confirmed loss named.

While alarmed, the verdict names the limb with the largest isolation posterior, or
``unknown`` when that posterior is below ``unknown_below`` (several limbs look lost). A limb
named on ``confirm_ticks`` gated ticks in a row is locked in until the stream is reset
(the robot stopping does not undo a confirmed loss). A limb's data too poor to judge
(``present_ok`` False) gives ``unknown``, unless a loss is locked in.

:class:`IsolationLock` is per-stream state (a fresh lock per stream); the posterior
comes from the classifier (learned detection) or :func:`argmax_posterior` (fallback).
"""

from __future__ import annotations

import numpy as np

from limbwatch.limbs import ARRAY_ORDER
from limbwatch.verdict import Verdict


def argmax_posterior(slow_evidence: np.ndarray, active: np.ndarray) -> np.ndarray:
    """The fallback isolation posterior (4,): the softmax of the slow EWMA of ``z`` over the active limbs."""
    e = np.where(active, slow_evidence, -np.inf)
    p = np.where(active, np.exp(e - e[active].max()), 0.0) if active.any() else np.zeros(4)
    return p / p.sum() if p.sum() > 0 else p


def isolate(post: np.ndarray, unknown_below: float) -> tuple[Verdict, float]:
    """The verdict the posterior (4,) names, and its confidence: the top limb, or ``unknown``."""
    if not post.any():
        return Verdict.UNKNOWN, 0.0
    j = int(np.argmax(post))
    if post[j] < unknown_below:
        return Verdict.UNKNOWN, float(1.0 - post[j])
    return Verdict.of(ARRAY_ORDER[j]), float(post[j])


class IsolationLock:
    """The alarmed verdict of one stream, with hysteresis: ``confirm_ticks`` gated ticks in a row lock it."""

    __slots__ = ("confirm_ticks", "unknown_below", "locked", "locked_conf", "run_v", "run_n", "by_rule")

    def __init__(self, confirm_ticks: int = 15, unknown_below: float = 0.5):
        self.confirm_ticks = confirm_ticks
        self.unknown_below = unknown_below
        self.release()

    def release(self) -> None:
        """Forget the lock and the run of the same verdict (the stream's reset, or re-arming after an alarm)."""
        self.locked: Verdict | None = None
        self.locked_conf = 0.0
        #: the lock came from :meth:`lock_in` (a rule that names a limb from its own signals, or the
        #: controller having acted), not from the learned isolation's run of ticks
        self.by_rule = False
        self.run_v: Verdict | None = None
        self.run_n = 0

    def lock_in(self, verdict: Verdict, confidence: float) -> bool:
        """Lock ``verdict`` in now (evidence that needs no run of ticks: the loss signature, or the controller
        having acted on it), unless it is locked already; True when the lock changed."""
        self.by_rule = True
        if self.locked is verdict:
            return False
        self.locked, self.locked_conf = verdict, float(confidence)
        return True

    def step(self, post: np.ndarray, gate: bool, alarmed: bool, present_ok: bool) -> tuple[Verdict, float] | None:
        """The verdict and confidence at this tick, or None when the quiet rule (no alarm: ``N``) decides."""
        if not present_ok and self.locked is None:
            return Verdict.UNKNOWN, 0.0
        if self.locked is not None:
            v = self.locked
            if gate:
                self.locked_conf = max(self.locked_conf, float(post[v.limb.code]))
            return v, self.locked_conf
        if not alarmed:
            return None
        v, conf = isolate(post, self.unknown_below)
        if gate:
            if v is self.run_v and v is not Verdict.UNKNOWN:
                self.run_n += 1
            else:
                self.run_v, self.run_n = v, 1
            if v is not Verdict.UNKNOWN and self.run_n >= self.confirm_ticks:
                self.locked, self.locked_conf, self.by_rule = v, conf, False
        return v, conf


__all__ = ["IsolationLock", "argmax_posterior", "isolate"]
