"""The Diagnoser's per-tick arithmetic as it was before it was compiled (issue 14): the reference.

:class:`NumpyReferenceDiagnoser` is a :class:`Diagnoser` whose per-tick step is the
previous NumPy code, verbatim: the motion gate's ring, the normalised log-score, the
learned rule's step and the forest's NumPy walk (``score_numpy``). Tests hold the
compiled path to it (1e-12) and the benchmark times both side by side. Not for use on a
robot: it is the slow path.
"""

from __future__ import annotations

import numpy as np

from limbwatch.diagnose.diagnoser import (
    Diagnoser,
    MotionGate,
    _logsumexp,
    _phi,
    _windowed_rms,
)
from limbwatch.detect.base import Detector
from limbwatch.limbs import ARRAY_ORDER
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

    @classmethod
    def of(cls, diag: Diagnoser, detector: Detector | None = None) -> NumpyReferenceDiagnoser:
        return cls.from_dict(detector if detector is not None else diag.detector, diag.to_dict())

    def __init__(self, detector: Detector, config=None):
        super().__init__(detector, config)
        self._gate = _NumpyGate(self.config)
        self.reset()

    def reset(self) -> None:
        super().reset()
        W = self.config.presence_window_ticks
        self._pres_ring = np.zeros((W, 4), dtype=bool)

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
        if gate:
            ok = np.isfinite(z)
            if ok.any():
                zz = np.where(ok, z, 0.0)
                self.E_ = np.where(ok, self.E_ + self._alpha * (zz - self.E_), self.E_)
                self.n_upd_ += ok
                sc = np.where(ok, scores, 0.0)
                self.sum_score_ += sc
                self.n_scored_ += ok
                self.n_flagged_ += ok & (sc > self._thr)
                if self.detection_ == "learned":
                    lg = self._logits(_phi(self.E_).reshape(-1))
                    fl = lg[self._fault_rows]
                    llr = float(np.clip(_logsumexp(fl) - lg[self._n_row], -cfg.llr_clip, cfg.llr_clip))
                    self.L_ = min(max(self.L_ + llr - self.llr_k_, 0.0), 10.0 * self.h_)
                    p = np.exp(fl - fl.max())
                    post = np.zeros(4)
                    post[self._fault_codes] = p / p.sum()
                    self.post_ = post
                    if not self.alarmed_ and self.L_ > self.h_:
                        self.alarmed_ = True
                else:
                    zc = np.clip(zz, -cfg.z_clip, cfg.z_clip)
                    self.S_ = np.where(ok, np.minimum(np.maximum(self.S_ + zc - cfg.cusum_k, 0.0), 10.0 * self.h_),
                                       self.S_)
                    act = self.active_
                    e = np.where(act, self.E_[-1], -np.inf)
                    p = np.where(act, np.exp(e - e[act].max()), 0.0) if act.any() else np.zeros(4)
                    self.post_ = p / p.sum() if p.sum() > 0 else p
                    if not self.alarmed_ and float(self.S_.max()) > self.h_:
                        self.alarmed_ = True
        if not present_share_ok and self.locked_ is None:
            v, conf = Verdict.UNKNOWN, 0.0
        elif self.locked_ is not None:
            v = self.locked_
            if gate:
                self.locked_conf_ = max(self.locked_conf_, float(self.post_[v.limb.code]))
            conf = self.locked_conf_
        elif self.alarmed_:
            v, conf = self._isolate()
            if gate:
                if v is self._run_v and v is not Verdict.UNKNOWN:
                    self._run_n += 1
                else:
                    self._run_v, self._run_n = v, 1
                if v is not Verdict.UNKNOWN and self._run_n >= cfg.confirm_ticks:
                    self.locked_, self.locked_conf_ = v, conf
        elif not self.n_upd_[self.active_].any():
            v, conf = Verdict.N, 0.5
        else:
            v, conf = Verdict.N, 1.0 - 0.5 * min(self.statistic(), 1.0)
        if v is not Verdict.N and self.alarm_time_ms_ is None:
            self.alarm_time_ms_ = time_ms
        self.last_verdict_ = v
        return v, conf

    def update_one(self, tick: Tick) -> Assessment:
        """Score one tick and advance the rule; the current assessment."""
        scorer = self._stream_scorer()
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
        gate = self._gate.step(vel, pres)
        # presence
        self._pres_ring[self._pres_pos] = pres
        self._pres_pos = (self._pres_pos + 1) % self.config.presence_window_ticks
        self._pres_n = min(self._pres_n + 1, self.config.presence_window_ticks)
        share = self._pres_ring.sum(axis=0) / self._pres_n
        ok_share = bool((share[self.active_] >= self.config.min_present_share).all()) if self.active_.any() \
            else False
        s = np.asarray(scorer.score_numpy(vals, pres, gate) if hasattr(scorer, "score_numpy") else
                       scorer.score(vals, pres, gate), dtype=np.float64)
        s = np.where(self.active_ & gate, s, np.nan)
        z = self.z_of(s)
        v, conf = self._advance(s, z, gate, ok_share, float(tick.time_ms))
        return Assessment(verdict=v, confidence=conf, per_limb=self.evidence(), time_ms=float(tick.time_ms))
