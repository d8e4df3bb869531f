"""The Diagnoser over a whole trial: the same tick (:meth:`_advance`) at every tick, the trace, the verdict."""

from __future__ import annotations

import numpy as np

from limbwatch.detect.features import TrialFeatures
from limbwatch.diagnose.ceiling import ceiling_trial_inputs
from limbwatch.diagnose.config import rate_or_default
from limbwatch.diagnose.gate import trial_presence
from limbwatch.diagnose.joint_signature import joint_trial_inputs
from limbwatch.diagnose.signature import trial_inputs
from limbwatch.diagnose.trace import TRACE_VERDICTS, TrialAssessment, VerdictTrace
from limbwatch.diagnose.trace import VERDICT_CODE as _CODE
from limbwatch.verdict import Gait, Verdict


class BatchRun:
    """``diagnose_trial`` and the batch methods around the per-tick rule (:meth:`_run`)."""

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
        """(T,) every used limb had records at ``min_present_share`` of the last ``presence_window_s``."""
        pres = trial_presence(features)
        T = len(pres)
        W = self.config.ticks(rate_or_default(features.grid.rate_hz)).presence_window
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
        z = self.z_of(scores)
        ok_share = self._share_ok(features)
        time_ms = g.t0_ms + 1000.0 * g.time_s
        self._run_rate = rate_or_default(g.rate_hz)  # the trial's windows and h follow its rate
        try:
            return self._run_ticks(features, scores, gate, z, ok_share, time_ms, rearm, gait)
        finally:
            self._run_rate = None
            self.reset()

    def _run_ticks(self, features, scores, gate, z, ok_share, time_ms, rearm, gait):
        g = features.grid
        T = g.n_ticks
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
            fault = self._trial_fault(features, final, trace.first_alarm() or 0)
        a = TrialAssessment(verdict=final, confidence=fconf, per_limb=self.evidence(),
                            time_ms=float(time_ms[-1]) if T else None, trace=trace,
                            alarm_time_ms=st.alarm_time_ms, name=features.name, fault=fault)
        return a, st.alarms


__all__ = ["BatchRun"]
