"""The lock and the verdict of a tick: a rule that names one limb from its own signals (rules 8-10) fires the
lock (:meth:`LockRule._fire`), the controller's gait locks its stump (:meth:`LockRule.set_gait`), and
:meth:`LockRule._decide` reads the verdict and its confidence from the lock, the alarm and the posterior."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from limbwatch.diagnose.signature import gait_key
from limbwatch.limbs import Limb
from limbwatch.verdict import Gait, Verdict

@dataclass(frozen=True)
class LockConfig:
    """The lock's and the tick verdict's settings (``DiagnoserConfig``'s fields of the same names)."""

    confirm_s: float  # a limb named over this many gated seconds in a row is locked in
    unknown_below: float  # ``unknown`` when the top limb posterior is below this
    rule_confidence: float  # the confidence of a verdict a rule naming one limb from its own signals locked in
    n_confidence_unseen: float  # N's confidence before any active limb has evidence
    n_confidence_at_h: float  # N's confidence when the statistic reaches h (1 at 0)


class LockRule:
    """The lock, the gait told, and the tick's verdict."""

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
        if not st.lock.lock_in(Verdict.of(limb), self._lock_cfg.rule_confidence):
            return False
        st.post = np.zeros(4)
        st.post[limb.code] = 1.0
        return True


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
        test = self._seq
        out = st.lock.step(st.post, gate, st.alarmed, present_share_ok)
        if not st.seen:  # n_upd only grows: once an active limb has evidence it keeps it (until reset)
            st.seen = bool(st.evidence.n_upd[self.normaliser_.active_].any())
        if out is not None:
            v, conf = out
        elif not st.seen:
            v, conf = Verdict.N, self._lock_cfg.n_confidence_unseen
        else:
            v, conf = Verdict.N, 1.0 - (1.0 - self._lock_cfg.n_confidence_at_h) * min(test.statistic(st.L, st.S), 1.0)
        if v is not Verdict.N and st.alarm_time_ms is None:
            st.alarm_time_ms = time_ms
        st.verdict = v
        return v, conf



__all__ = ["LockConfig", "LockRule"]
