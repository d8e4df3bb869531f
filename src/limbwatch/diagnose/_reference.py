"""The Diagnoser's per-tick arithmetic as it was before it was compiled (issue 14): the reference.

:class:`NumpyReferenceDiagnoser` is a :class:`Diagnoser` whose per-tick step is the
previous NumPy code, verbatim: the motion gate's ring, the normalised log-score, the
learned rule's step and the forest's NumPy walk (``score_numpy``). Tests hold the
compiled path to it (1e-12) and the benchmark times both side by side. Not for use on a
robot: it is the slow path.
"""

from __future__ import annotations

import numpy as np

from limbwatch.detect.base import Detector
from limbwatch.diagnose.classifier import logsumexp
from limbwatch.diagnose.diagnoser import Diagnoser
from limbwatch.diagnose.evidence import phi
from limbwatch.diagnose.gate import MotionGate, _windowed_rms
from limbwatch.verdict import Assessment, Tick, Verdict


class _NumpyGate(MotionGate):
    def step(self, velocity: np.ndarray, present: np.ndarray) -> bool:
        """One tick: velocities (4,) and presence (4,) in array order; True when the tick is evidence."""
        self.v2[self.pos] = np.where(present, np.nan_to_num(velocity) ** 2, 0.0)
        self.n[self.pos] = present
        self.pos = (self.pos + 1) % self.wl
        order = np.r_[self.pos:self.wl, 0:self.pos]  # oldest first
        v2, n = self.v2[order], self.n[order]
        short = _windowed_rms(v2[-self.ws:].sum(axis=0), n[-self.ws:].sum(axis=0))
        long = _windowed_rms(v2.sum(axis=0), n.sum(axis=0)) if self.ratio > 0 else 0.0
        return self._bout(bool(self._raw(np.asarray(short), np.asarray(long))))


class NumpyReferenceDiagnoser(Diagnoser):
    """The previous per-tick implementation over the learned state of a fitted :class:`Diagnoser`."""

    gate_class = _NumpyGate

    @classmethod
    def of(cls, diag: Diagnoser, detector: Detector | None = None) -> NumpyReferenceDiagnoser:
        return cls.from_dict(detector if detector is not None else diag.detector, diag.to_dict())

    def reset(self) -> None:
        super().reset()
        W = self._ticks.presence_window
        self._state.pres_ring = np.zeros((W, 4), dtype=bool)

    def z_of(self, scores: np.ndarray) -> np.ndarray:
        """Normalised log-scores, clipped to ``evidence_clip`` (NaN where unscored)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            z = (np.log(np.maximum(scores, 0.0) + self.eps_) - self.mu_) / self.sd_
        c = self.config.evidence_clip
        return np.clip(z, -c, c)

    def _advance(self, scores: np.ndarray, z: np.ndarray, gate: bool, present_share_ok: bool,
                 time_ms: float) -> tuple[Verdict, float]:
        """One tick of the rule; ``scores``/``z`` (4,) with NaN where unscored."""
        cfg = self.config
        st = self._state
        ev = st.evidence
        lock = st.lock
        if gate:
            ok = np.isfinite(z)
            if ok.any():
                zz = np.where(ok, z, 0.0)
                ev.E = np.where(ok, ev.E + self._alpha * (zz - ev.E), ev.E)
                ev.n_upd += ok
                sc = np.where(ok, scores, 0.0)
                ev.sum_score += sc
                ev.n_scored += ok
                ev.n_flagged += ok & (sc > self._thr)
                if self.detection_ == "learned":
                    clf = self.classifier_
                    lg = clf.logits(phi(ev.E).reshape(-1))
                    fl = lg[clf.fault_rows]
                    llr = float(np.clip(logsumexp(fl) - lg[clf.n_row], -cfg.llr_clip, cfg.llr_clip))
                    st.L = min(max(st.L + llr - self.llr_k_, 0.0), 10.0 * self.h_)
                    p = np.exp(fl - fl.max())
                    post = np.zeros(4)
                    post[clf.fault_codes] = p / p.sum()
                    st.post = post
                    if not st.alarmed and st.L > self.h_:
                        st.alarmed = True
                else:
                    zc = np.clip(zz, -cfg.z_clip, cfg.z_clip)
                    st.S = np.where(ok, np.minimum(np.maximum(st.S + zc - cfg.cusum_k, 0.0), 10.0 * self.h_), st.S)
                    act = self.active_
                    e = np.where(act, ev.E[-1], -np.inf)
                    p = np.where(act, np.exp(e - e[act].max()), 0.0) if act.any() else np.zeros(4)
                    st.post = p / p.sum() if p.sum() > 0 else p
                    if not st.alarmed and float(st.S.max()) > self.h_:
                        st.alarmed = True
        if not present_share_ok and lock.locked is None:
            v, conf = Verdict.UNKNOWN, 0.0
        elif lock.locked is not None:
            v = lock.locked
            if gate:
                lock.locked_conf = max(lock.locked_conf, float(st.post[v.limb.code]))
            conf = lock.locked_conf
        elif st.alarmed:
            v, conf = self._isolate()
            if gate:
                if v is lock.run_v and v is not Verdict.UNKNOWN:
                    lock.run_n += 1
                else:
                    lock.run_v, lock.run_n = v, 1
                if v is not Verdict.UNKNOWN and lock.run_n >= self._ticks.confirm:
                    lock.locked, lock.locked_conf, lock.by_rule = v, conf, False
        elif not ev.n_upd[self.active_].any():
            v, conf = Verdict.N, 0.5
        else:
            v, conf = Verdict.N, 1.0 - 0.5 * min(self.statistic(), 1.0)
        if v is not Verdict.N and st.alarm_time_ms is None:
            st.alarm_time_ms = time_ms
        st.verdict = v
        return v, conf

    def _isolate(self) -> tuple[Verdict, float]:
        from limbwatch.limbs import ARRAY_ORDER

        p = self._state.post
        if not p.any():
            return Verdict.UNKNOWN, 0.0
        j = int(np.argmax(p))
        if p[j] < self.config.unknown_below:
            return Verdict.UNKNOWN, float(1.0 - p[j])
        return Verdict.of(ARRAY_ORDER[j]), float(p[j])

    def update_one(self, tick: Tick) -> Assessment:
        """Score one tick and advance the rule; the current assessment."""
        scorer = self._stream_scorer()
        st = self.stream_state
        vals = np.full((4, len(self._ch_idx)), np.nan)
        pres = np.zeros(4, dtype=bool)
        tv = np.asarray(tick.values, dtype=np.float64)
        tp = np.asarray(tick.present, dtype=bool)
        vel = np.zeros(4)
        for j, lb in enumerate(tick.limbs):
            if tp[j]:
                row = tv[j]
                vals[lb.code] = row[self._ch_idx]
                pres[lb.code] = bool(np.isfinite(vals[lb.code]).all())
                vel[lb.code] = row[self._vel_idx] if pres[lb.code] else 0.0
        gate = st.gate.step(vel, pres)
        # presence
        st.pres_ring[st.pres_pos] = pres
        st.pres_pos = (st.pres_pos + 1) % self._ticks.presence_window
        st.pres_n = min(st.pres_n + 1, self._ticks.presence_window)
        share = st.pres_ring.sum(axis=0) / st.pres_n
        ok_share = bool((share[self.active_] >= self.config.min_present_share).all()) if self.active_.any() \
            else False
        s = np.asarray(scorer.score_numpy(vals, pres, gate) if hasattr(scorer, "score_numpy") else
                       scorer.score(vals, pres, gate), dtype=np.float64)
        s = np.where(self.active_ & gate, s, np.nan)
        z = self.z_of(s)
        v, conf = self._advance(s, z, gate, ok_share, float(tick.time_ms))
        return Assessment(verdict=v, confidence=conf, per_limb=self.evidence(), time_ms=float(tick.time_ms))
