"""The Diagnoser of evidence (``DiagnoserConfig(arbiter="evidence")``, issue 27): no rule writes the verdict.

Every source (:mod:`.sources`) gives per-limb evidence levels per tick; the arbiter (:mod:`.arbiter`) weighs
them, with weights and a temperature fitted out of fold on the calibration trials, into one posterior over
{N, LF, LB, RF, RB}; one sequential test on that posterior raises the alarm; the verdict and its confidence are
read from the posterior:

* **alarm**: ``L = max(0, L + (llr - k) dt)`` over the gated ticks, ``llr = log P(some limb) - log P(N)``
  (nat-seconds, so the same motion gives the same ``L`` at any rate); up when ``L > h`` (``h`` from the
  out-of-fold intact ticks), down again when ``L`` returns to 0 with no limb locked in;
* **verdict** while alarmed: the limb with the largest posterior when that posterior is at least
  ``arbiter_name_above``, else ``unknown`` (two limbs the evidence cannot tell apart, e.g. a limb and its
  diagonal partner, share the posterior and neither reaches it); the confidence is that posterior;
* **lock**: a limb named over ``arbiter_confirm_s`` gated seconds in a row is locked in (the robot stopping does
  not undo it); it is **released** when another class (a limb, or N) has the larger posterior over
  ``arbiter_release_s`` gated seconds;
* **hard evidence, first**: while the controller says it runs a tripod without X (:meth:`set_gait`), the verdict
  is X (confidence ``GaitConfig.told_confidence``) and the weighted sources stand still, as in the rules' arbiter.

Without fault labels in the calibration trials the weights cannot be fitted: the Diagnoser then runs the
rules' arbiter (its parent class), and says so in ``fit_report_["arbiter"]``.
"""

from __future__ import annotations

import numpy as np

from limbwatch.diagnose.arbiter import ArbiterConfig, StackedArbiter
from limbwatch.diagnose.diagnoser import Diagnoser
from limbwatch.diagnose.sources import SOURCES, Run
from limbwatch.diagnose.sources.gait import GaitSource
from limbwatch.errors import ModelError
from limbwatch.limbs import ARRAY_ORDER
from limbwatch.verdict import Verdict

_LIMB_VERDICT = tuple(Verdict.of(lb) for lb in ARRAY_ORDER)


class _ArbiterState:
    """One stream's state of the evidence arbiter (sources' states, levels, statistic, alarm, lock)."""

    __slots__ = ("states", "levels", "L", "alarmed", "locked", "run_j", "run_s", "contra_s", "k", "dt", "gait",
                 "stump", "p", "seen")

    def __init__(self, sources, channels, rate_hz):
        self.states = [s.start(channels, rate_hz) for s in sources]
        self.levels = np.zeros((len(sources), 4))
        self.L = 0.0
        self.alarmed = False
        self.locked: int | None = None  # the limb code locked in
        self.run_j = -1
        self.run_s = 0.0
        self.contra_s = 0.0
        self.k = 0  # batch: the tick index
        self.dt = 1.0 / rate_hz
        self.gait = GaitSource().fit([]).start(channels, rate_hz)
        self.stump = None
        self.p = np.array([1.0, 0.0, 0.0, 0.0, 0.0])
        self.seen = False


class EvidenceDiagnoser(Diagnoser):
    """See the module doc. ``sources_`` the fitted weighed sources, ``arbiter_`` the fitted
    :class:`~.arbiter.StackedArbiter` (None: no fault labels, the rules' arbiter runs)."""

    arbiter_: StackedArbiter | None = None
    sources_: list = []

    def _arbiter_config(self) -> ArbiterConfig:
        c = self.config
        return ArbiterConfig(l2=c.arbiter_l2, folds=c.arbiter_folds, name_above=c.arbiter_name_above,
                             confirm_s=c.arbiter_confirm_s, release_s=c.arbiter_release_s,
                             h_margin=c.arbiter_h_margin, h_min_nat_s=c.arbiter_h_min_nat_s)

    # ------------------------------------------------------------------ fit
    def _after_fit(self, runs) -> None:
        """Out-of-fold source levels on the calibration runs, then the arbiter's weights, temperature and ``h``."""
        self.arbiter_, self.sources_ = None, []
        cfg = self.config
        if self.detection_ != "learned":  # no fault labels (or too few): the rules' arbiter runs
            self.fit_report_["arbiter"] = {"kind": "rules", "why": "no fault labels to weigh the sources on"}
            return
        active = self.normaliser_.active_
        rs = [Run(f, s, gate, self.normaliser_.transform(s)) for f, s, gate in runs]
        nf = max(2, min(cfg.arbiter_folds, len(rs)))
        fold = np.random.default_rng(cfg.seed).permutation(len(rs)) % nf
        names = list(cfg.evidence_sources)
        oof = [np.zeros((r.features.grid.n_ticks, len(names), 4)) for r in rs]
        for q in range(nf):
            tr = [r for r, f_ in zip(rs, fold, strict=True) if f_ != q]
            fitted = [SOURCES[n]().fit(tr) for n in names]
            for i in np.flatnonzero(fold == q):
                for s, src in enumerate(fitted):
                    oof[i][:, s] = src.levels(rs[i]) if src.fitted else 0.0
        labels, intact, dts = [], [], []
        for r in rs:
            f = r.features
            lab = np.full(f.grid.n_ticks, -1)
            lab[r.gate & (f.state == 0)] = 0
            c = f.condition
            if c is not None and not c.is_intact:
                if active[c.limb.code]:
                    lab[r.gate & f.damaged] = 1 + c.limb.code
                else:
                    lab[:] = -1
            labels.append(lab)
            d = np.flatnonzero(f.damaged) if c is not None and not c.is_intact else np.zeros(0, int)
            it = r.gate.copy()
            if d.size:
                it[d[0]:] = False
            intact.append(it)
            dts.append(1.0 / r.rate_hz)
        arb = StackedArbiter(self._arbiter_config()).fit(oof, labels, names, active, fold, dts, intact)
        self.sources_ = [SOURCES[n]().fit(rs) for n in names]
        self.arbiter_ = arb
        # the rules' own tests are sources now: their states are not kept beside the arbiter's
        self.signature_ = self.joint_signature_ = self.ceiling_ = None
        self.fit_report_["arbiter"] = {"kind": "evidence", "weights": arb.weights(),
                                       "temperature": arb.temperature_, "h_nat_s": arb.h_,
                                       "fitted": {n: s.fitted for n, s in zip(names, self.sources_, strict=True)}}
        self.reset()

    def carrying_weight(self, at_least: float = 0.05) -> list[str]:
        """The weighed sources whose weight norm is at least ``at_least`` (nats per standard deviation)."""
        if self.arbiter_ is None:
            return []
        return [n for n, w in self.arbiter_.weights().items() if w["norm"] >= at_least]

    # ------------------------------------------------------------------ the tick loop
    def reset(self) -> None:
        super().reset()
        if self.arbiter_ is None:
            return
        b = getattr(self, "_batch", None)
        channels, rate = (b[3], b[4]) if b is not None else (self._layout[0], self._layout[2])
        self._state.arb = _ArbiterState(self.sources_, channels, rate)

    def _stream_scorer(self):
        sc = super()._stream_scorer()
        if self.arbiter_ is not None:
            self._fused = None  # the one-call path is the rules' arbiter's; the evidence runs the tick loop
        return sc

    def update_one(self, tick):
        self._tick = tick
        return super().update_one(tick)

    def _run(self, features, scores, gate, *, rearm=False, gait=None):
        if self.arbiter_ is None:
            return super()._run(features, scores, gate, rearm=rearm, gait=gait)
        g = features.grid
        rate = g.rate_hz if np.isfinite(g.rate_hz) and g.rate_hz > 0 else 60.0
        self._batch = (g.values, g.present, np.asarray([lb.code for lb in g.limbs], dtype=np.int64),
                       tuple(c.name for c in g.channels), float(rate))
        try:
            return super()._run(features, scores, gate, rearm=rearm, gait=gait)
        finally:
            self._batch = None
            self.reset()

    def _advance(self, scores, z, gate, present_share_ok, time_ms):
        if self.arbiter_ is None:
            return super()._advance(scores, z, gate, present_share_ok, time_ms)
        v, conf = self._evidence_tick(scores, z, gate, present_share_ok)
        st = self._state
        if v is not Verdict.N and st.alarm_time_ms is None:
            st.alarm_time_ms = time_ms
        st.verdict = v
        return v, conf

    def _evidence_tick(self, scores, z, gate, present_share_ok):
        """One tick of the sources, the arbiter, the sequential test and the lock: (verdict, confidence)."""
        st = self._state
        a = st.arb
        b = getattr(self, "_batch", None)
        if b is not None:
            k = a.k
            a.k += 1
            values, present, codes = b[0][k], b[1][k], b[2]
        else:
            t = self._tick
            values, present, codes = np.asarray(t.values, dtype=np.float64), np.asarray(t.present, bool), st.codes
        g = gate and a.stump is None  # a told tripod: the weighted sources stand still
        for i, src in enumerate(self.sources_):
            if a.states[i] is not None:
                a.levels[i] = src.step(a.states[i], values, present, codes, g, z)
        if g:
            upd = st.evidence.update(z, scores, self._alpha, self._thr)
            if upd is not None:
                a.seen = True
        arb = self.arbiter_
        p = arb.posterior_fast(a.levels, a.p)
        st.post = p[1:]
        if a.stump is not None:  # hard evidence first
            st.alarmed = True
            return Verdict.of(a.stump), GaitSource().config.told_confidence
        if g:
            a.L = min(max(0.0, a.L + (float(arb.llr(p)) - arb.config.llr_k_nats) * a.dt), 10.0 * arb.h_)
            if a.L > arb.h_:
                a.alarmed = True
            elif a.L == 0.0 and a.locked is None:
                a.alarmed = False
            self._track_lock(p, a)
        st.alarmed = a.alarmed
        if not present_share_ok and a.locked is None:
            return Verdict.UNKNOWN, 0.0
        if a.locked is not None:
            return _LIMB_VERDICT[a.locked], float(p[1 + a.locked])
        if a.alarmed:
            j = int(np.argmax(p[1:]))
            if p[1 + j] >= arb.config.name_above:
                return _LIMB_VERDICT[j], float(p[1 + j])
            return Verdict.UNKNOWN, float(1.0 - p[0])
        if not a.seen:
            return Verdict.N, 0.5
        return Verdict.N, float(p[0])

    def _track_lock(self, p: np.ndarray, a: _ArbiterState) -> None:
        """One gated tick of the lock: confirm a named limb, or release a contradicted one."""
        cfg = self.arbiter_.config
        if a.locked is not None:
            if int(np.argmax(p)) != 1 + a.locked:
                a.contra_s += a.dt
                if a.contra_s >= cfg.release_s - 1e-9:
                    a.locked, a.contra_s, a.run_j, a.run_s = None, 0.0, -1, 0.0
            else:
                a.contra_s = 0.0
            return
        j = int(np.argmax(p[1:]))
        named = a.alarmed and p[1 + j] >= cfg.name_above
        if not named:
            a.run_j, a.run_s = -1, 0.0
            return
        a.run_s = a.run_s + a.dt if j == a.run_j else a.dt
        a.run_j = j
        if a.run_s >= cfg.confirm_s - 1e-9:
            a.locked, a.contra_s = j, 0.0

    def statistic(self) -> float:
        if self.arbiter_ is None:
            return super().statistic()
        return float(self.stream_state.arb.L / self.arbiter_.h_)

    def set_gait(self, gait) -> None:
        if self.arbiter_ is None:
            return super().set_gait(gait)
        st = self.stream_state
        st.gait = gait
        stump = gait.missing_limb if gait is not None else None
        st.arb.stump = stump if stump is not None and self.normaliser_.active_[stump.code] else None
        for src, s in zip(self.sources_, st.arb.states, strict=True):
            if s is not None and hasattr(src, "set_gait"):
                src.set_gait(s, gait)

    def posterior5(self) -> np.ndarray:
        """(5,) the arbiter's posterior [N, LF, LB, RF, RB] after the last tick."""
        return self.stream_state.arb.p.copy()

    # ------------------------------------------------------------------ persistence
    def to_dict(self) -> dict:
        d = super().to_dict()
        d["state"]["evidence_arbiter"] = None if self.arbiter_ is None else {
            "sources": [s.to_json() for s in self.sources_], "arbiter": self.arbiter_.to_json()}
        return d

    def _load_extra(self, st, where) -> None:
        ea = st.get("evidence_arbiter")
        self.arbiter_, self.sources_ = None, []
        if ea is None:
            return
        try:
            self.sources_ = [SOURCES[s["name"]].from_json(s) for s in ea["sources"]]
            self.arbiter_ = StackedArbiter.from_json(ea["arbiter"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelError(f"{where}: the evidence arbiter's state is malformed ({exc!r})") from None
        if list(self.arbiter_.names_) != [s.name for s in self.sources_]:
            raise ModelError(f"{where}: the evidence arbiter's sources do not match its weights")
        self.reset()


__all__ = ["EvidenceDiagnoser"]
