"""Rules 3-5 of a tick: the evidence, the sequential test (the learned classifier's CUSUM, or the per-limb
``cusum_z`` fallback) and the isolation posterior, then the rules 8-10 and the decision (:mod:`.lock`)."""

from __future__ import annotations

import numpy as np

from limbwatch.diagnose._kernels import learned_step
from limbwatch.diagnose.evidence import limb_evidence
from limbwatch.diagnose.isolation import argmax_posterior
from limbwatch.limbs import Limb
from limbwatch.verdict import LimbEvidence, Verdict


class LearnedRule:
    """The evidence and the sequential test of a tick (:meth:`_advance`), and what they read out."""

    def statistic(self) -> float:
        """The detection statistic over ``h`` (the alarm is raised above 1)."""
        st = self.stream_state
        return self._seq.statistic(st.L, st.S)

    def _advance(self, scores: np.ndarray, z: np.ndarray, gate: bool, present_share_ok: bool,
                 time_ms: float) -> tuple[Verdict, float]:
        """One tick of the rule; ``scores``/``z`` (4,) with NaN where unscored. The loss signature reads the
        tick's inputs its caller put in ``stream_state.sig``. While a tripod runs, the quadrupedal evidence
        stands still (its models know only the four-legged gait): only the signature judges."""
        st = self._state
        test = self._seq  # the fitted test, h in ticks of the data's rate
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


    def posteriors(self) -> np.ndarray:
        """(4,) the isolation posterior over the limbs (array order) after the last gated tick."""
        return self.stream_state.post.copy()

    def evidence(self) -> dict[Limb, LimbEvidence]:
        ev = self.stream_state.evidence
        return limb_evidence(self.active_, ev.sum_score, ev.n_scored, ev.n_flagged)


__all__ = ["LearnedRule"]
