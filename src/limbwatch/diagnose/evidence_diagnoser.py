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
rules' arbiter (its parent class), and says so in ``fit_report_["arbiter"]``; or, fitted by
:meth:`EvidenceDiagnoser.fit_intact` (``DiagnoserConfig(intact_alarm="robot_window")``), the intact arbiter of
:mod:`.intact_arbiter` on the whole robot's window distance.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from limbwatch.diagnose.arbiter import ST_ALARMED, ST_CONTRA_S, ST_L, ST_LOCKED, ArbiterConfig, StackedArbiter, \
    arbiter_tick, decision_state, named_limb
from limbwatch.diagnose.calibration import tick_labels
from limbwatch.diagnose.config import same_rate
from limbwatch.diagnose.diagnoser import Diagnoser
from limbwatch.diagnose.intact_arbiter import IntactArbiterConfig, IntactState, intact_tick, intact_verdict
from limbwatch.diagnose.sources import SOURCES, Run
from limbwatch.diagnose.sources.gait import GaitSource
from limbwatch.diagnose.sources.robot_window import RobotWindowConfig, RobotWindowSource
from limbwatch.diagnose.sources.window import shared_channels
from limbwatch.errors import ModelError
from limbwatch.limbs import ARRAY_ORDER
from limbwatch.verdict import Gait, Verdict

_LIMB_VERDICT = tuple(Verdict.of(lb) for lb in ARRAY_ORDER)
_TOLD_CONFIDENCE = GaitSource().config.told_confidence


class _ArbiterState:
    """One stream's state of the evidence arbiter (sources' states, levels, statistic, alarm, lock)."""

    __slots__ = ("states", "levels", "dec", "k", "dt", "gait", "stump", "told", "p", "seen", "alpha", "wa")

    def __init__(self, sources, channels, rate_hz, weighed=None):
        # a source the arbiter gives no weight at all (every role 0) cannot move the posterior: it is not run
        self.states = [s.start(channels, rate_hz) if weighed is None or weighed[i] else None
                       for i, s in enumerate(sources)]
        self.levels = np.zeros((len(sources), 4))
        self.dec = decision_state()  # the statistic, the alarm, the lock (:func:`~.arbiter.arbiter_tick`)
        self.k = 0  # batch: the tick index
        self.dt = 1.0 / rate_hz
        self.gait = GaitSource().fit([]).start(channels, rate_hz)
        self.stump = None
        self.told = -1  # the limb a told tripod locked in (kept when the controller then stands), else -1
        self.p = np.array([1.0, 0.0, 0.0, 0.0, 0.0])
        self.seen = False
        self.wa = None  # the robot window's alarm beside the arbiter's test (``arbiter_window_alarm``)

    def rearm(self) -> None:
        """After an alarm in batch with re-arming: the sequential test, the alarm and the lock start again (the
        sources' states and the posterior go on, as the rules keep their windows)."""
        self.dec[:] = decision_state()
        if self.wa is not None:
            self.wa.rearm()


@njit(cache=True, nogil=True)
def _evidence_sums(E, alpha, z, scores, thr, n_upd, sum_score, n_scored, n_flagged):  # pragma: no cover
    """:meth:`EvidenceState.update` compiled (the per-limb summary the assessment carries): True when a limb
    was scored."""
    any_ok = False
    for j in range(E.shape[1]):
        if np.isfinite(z[j]):
            any_ok = True
            for s in range(E.shape[0]):
                E[s, j] = E[s, j] + alpha[s] * (z[j] - E[s, j])
            n_upd[j] += 1
            sum_score[j] += scores[j]
            n_scored[j] += 1
            if scores[j] > thr[j]:
                n_flagged[j] += 1
    return any_ok


def _oof_levels(rs, fold: np.ndarray, names, only=None, told=None) -> list[np.ndarray]:
    """Per run (T, S, 4) the sources' levels from sources refitted without the run's fold (zeros for a run not in
    ``only``, when given), every run told the gait ``told`` (None: not told).

    Leaving one trial out gives the weights and the temperature levels as strong as the final sources' (fitted on
    every calibration trial), but an intact trial held out alone still has its near twins (the same speed, the
    same controller) in the fit, so its statistic is lower than on motion the calibration never saw, and the alarm
    level ``h``, 1.5 x the largest intact statistic, came out at its floor (measured on the A1: thousands of
    false alarms on another seed's intact trials). So ``h`` is read from ``arbiter_folds`` stratified folds, which
    leave a quarter of the trials out at once (the intact runs alone are scored)."""
    out = [np.zeros((r.features.grid.n_ticks, len(names), 4)) for r in rs]
    for q in np.unique(fold):
        held = [i for i in np.flatnonzero(fold == q) if only is None or only[i]]
        if not held:
            continue
        tr = [r for r, f_ in zip(rs, fold, strict=True) if f_ != q]
        fitted = [SOURCES[n]().fit(tr) for n in names]
        for i in held:
            for s, src in enumerate(fitted):
                out[i][:, s] = src.levels(rs[i], told) if src.fitted else 0.0
    return out


def _robot_window_support(rs, classes) -> tuple[int, int]:
    """(intact windows, whole-robot features) the robot window would be fitted on from these calibration runs."""
    src = RobotWindowSource()
    intact = [r for r, c in zip(rs, classes, strict=True) if c == 0]
    if not intact:
        return 0, 1
    names = shared_channels(intact)
    if names is None:
        return 0, 1
    src.channels_ = names
    n = 0
    for r in intact:
        _, e = src.windows(r)
        n += int(len(e))
    return n, 8 * len(names)


def _class_of(f) -> int:
    """0 an intact trial, 1 + code the faulty limb."""
    c = f.condition
    return 0 if c is None or c.is_intact else 1 + c.limb.code


def calibration_folds(classes, folds: int, loto_max_trials: int, seed: int = 0) -> np.ndarray:
    """(trials,) the fold of each calibration trial for the out-of-fold levels and the temperature.

    Up to ``loto_max_trials`` trials, one fold per trial (leave one trial out): with a few trials per limb, a
    source refitted without a quarter of them is much weaker than the one fitted on all, its out-of-fold levels
    say too little, the weights come out too small and the posterior too flat. Above it, ``folds`` folds,
    stratified by class (every fold holds at most ``ceil(n_c / folds)`` of a class's ``n_c`` trials, so no fold
    is left without a limb's trials while the others have several), the order within a class seeded."""
    classes = np.asarray(classes, dtype=np.int64)
    n = len(classes)
    if n <= max(2, loto_max_trials):
        return np.arange(n)
    nf = max(2, min(folds, n))
    rng = np.random.default_rng(seed)
    out = np.empty(n, dtype=np.int64)
    start = 0
    for c in np.unique(classes):
        idx = np.flatnonzero(classes == c)
        idx = idx[rng.permutation(len(idx))]
        out[idx] = (start + np.arange(len(idx))) % nf
        start += len(idx)  # the next class starts where this one stopped: the folds stay balanced in size
    return out


class EvidenceDiagnoser(Diagnoser):
    """See the module doc. ``sources_`` the fitted weighed sources, ``arbiter_`` the fitted
    :class:`~.arbiter.StackedArbiter` (None: no fault labels, the rules' arbiter runs)."""

    arbiter_: StackedArbiter | None = None
    sources_: list = []
    #: the robot window of the intact arbiter (:meth:`fit_intact`; None: not fitted so)
    intact_: RobotWindowSource | None = None
    #: labelled: the robot window whose alarm stands beside the arbiter's test (``arbiter_window_alarm``)
    window_alarm_: RobotWindowSource | None = None

    def _intact_config(self) -> IntactArbiterConfig:
        c = self.config
        hop = self.intact_.config.hop_s if self.intact_ is not None else 0.25
        return IntactArbiterConfig(confirm_windows=c.intact_confirm_windows, separation=c.intact_separation,
                                   name_within_windows=max(1, int(round(c.intact_name_within_s / hop))),
                                   told_confidence=_TOLD_CONFIDENCE)

    def fit_intact(self, fit, cal) -> bool:
        """The intact arbiter (:mod:`.intact_arbiter`): the robot window's covariances on the intact trials
        ``fit``, its levels on the intact trials ``cal`` (none: out of fold over ``fit``). After :meth:`fit`;
        False (and nothing changed) when the trials give no window to fit on."""
        def runs(fs):
            out = []
            for f in fs:
                if f.condition is not None and not f.condition.is_intact:
                    continue
                T = f.grid.n_ticks
                nan = np.full((T, 4), np.nan)
                out.append(Run(f, nan, self.gate_of(f), nan))
            return out

        fr, cr = runs(fit), runs(cal)
        if not fr:
            fr, cr = cr, []
        src = RobotWindowSource(RobotWindowConfig(min_gated_share=self.config.intact_min_gated_share,
                                                  margin=self.config.intact_margin))
        src.fit_split(fr, cr or None)
        if not src.fitted:
            return False
        self.intact_ = src
        self.arbiter_, self.sources_ = None, []
        self.signature_ = self.joint_signature_ = self.ceiling_ = None
        self.fit_report_ = dict(self.fit_report_)
        self.fit_report_["arbiter"] = {"kind": "intact", "source": "robot_window", **src.report_,
                                       "fit_trials": len(fr), "confirm_windows": self.config.intact_confirm_windows,
                                       "margin": src.config.margin,
                                       "separation": self.config.intact_separation,
                                       "name_within_s": self.config.intact_name_within_s}
        self.reset()
        return True

    def _arbiter_config(self) -> ArbiterConfig:
        c = self.config
        return ArbiterConfig(l2=c.arbiter_l2, folds=c.arbiter_folds, name_above=c.arbiter_name_above,
                             confirm_s=c.arbiter_confirm_s, release_s=c.arbiter_release_s,
                             h_margin=c.arbiter_h_margin, h_min_nat_s=c.arbiter_h_min_nat_s,
                             centre=c.arbiter_centre)

    # ------------------------------------------------------------------ fit
    def _after_fit(self, runs, n_val: int | None = None) -> None:
        """Out-of-fold source levels on the calibration runs, then the arbiter's weights, temperature and ``h``."""
        self.arbiter_, self.sources_, self.window_alarm_ = None, [], None
        self._window_alarm_off = self._window_source_off = None
        cfg = self.config
        if self.detection_ != "learned":  # no fault labels (or too few): the rules' arbiter runs
            self.fit_report_["arbiter"] = {"kind": "rules", "why": "no fault labels to weigh the sources on"}
            return
        active = self.normaliser_.active_
        rs = [Run(f, s, gate, self.normaliser_.transform(s)) for f, s, gate in runs]
        classes = [_class_of(r.features) for r in rs]
        fold = calibration_folds(classes, cfg.arbiter_folds, cfg.arbiter_loto_max_trials, cfg.seed)
        names = list(cfg.evidence_sources)
        if "robot_window" in names:  # the robot window on too few intact windows says more noise than evidence
            n_win, n_feat = _robot_window_support(rs, classes)
            if n_win < cfg.arbiter_window_min_per_feature * n_feat:
                names.remove("robot_window")
                self._window_source_off = (f"{n_win} intact windows for {n_feat} features "
                                           f"(< {cfg.arbiter_window_min_per_feature:g} per feature)")
        # the sources that judge only a told gait (the loss signature) are weighed on the calibration trials told
        # ``arbiter_calibration_gait`` (the pronk): their weight is then what they say when the controller tells
        # it (``monitor --gait``, the closed loop); not told, their level is 0 and they move nothing
        told = Gait(cfg.arbiter_calibration_gait) if cfg.arbiter_calibration_gait is not None else None
        oof = _oof_levels(rs, fold, names, told=told)
        labels, intact, dts = [], [], []
        usable = {j for j in range(4) if active[j]}
        for r in rs:
            f = r.features
            c = f.condition
            labels.append(tick_labels(f, r.gate, usable))
            d = np.flatnonzero(f.damaged) if c is not None and not c.is_intact else np.zeros(0, int)
            it = r.gate.copy()
            if d.size:
                it[d[0]:] = False
            intact.append(it)
            dts.append(1.0 / r.rate_hz)
        h_levels = None
        if len(rs) > cfg.arbiter_folds and int(fold.max()) + 1 == len(rs):
            # left one trial out: the alarm level comes from coarser folds (see :func:`_oof_levels`)
            hf = calibration_folds(classes, cfg.arbiter_folds, 0, cfg.seed)
            h_levels = _oof_levels(rs, hf, names, only=[bool(it.any()) for it in intact], told=told)
        arb = StackedArbiter(self._arbiter_config()).fit(oof, labels, names, active, fold, dts, intact,
                                                         h_levels=h_levels)
        self.sources_ = [SOURCES[n]().fit(rs) for n in names]
        self.arbiter_ = arb
        if cfg.arbiter_window_alarm:
            # intact trials only, as the unlabeled path: covariances on the detector's (the trials after the first
            # n_val), levels on the validation trials' (out of fold over all when there is no such split). Folds of
            # every calibration trial set the robot's level at 30 000 on the development B2: a fold held the only
            # trials of one controller, so its windows were further from the others than any fault
            wa = RobotWindowSource(RobotWindowConfig(min_gated_share=cfg.intact_min_gated_share,
                                                     margin=cfg.intact_margin))
            ok = [c == 0 for c in classes]
            nv = len(rs) if n_val is None else n_val
            va_i = [r for r, o in zip(rs[:nv], ok[:nv], strict=True) if o]
            tr_i = [r for r, o in zip(rs[nv:], ok[nv:], strict=True) if o]
            wa.fit_split(tr_i, va_i) if tr_i and va_i else wa.fit(tr_i + va_i)
            self.window_alarm_ = wa if wa.fitted else None
            if wa.fitted and wa.report_["fit_windows"] < cfg.arbiter_window_min_per_feature * 8 * len(wa.channels_):
                self.window_alarm_ = None
                self._window_alarm_off = (f"{wa.report_['fit_windows']} intact windows for {8 * len(wa.channels_)} "
                                          f"features (< {cfg.arbiter_window_min_per_feature:g} per feature)")
        # the rules' own tests are sources now: their states are not kept beside the arbiter's
        self.signature_ = self.joint_signature_ = self.ceiling_ = None
        for g in arb.k_grid_:  # the calibration trial whose intact motion sets h (by name: the user can look)
            t = g.pop("peak_trial", None)
            g["h_set_by"] = None if t is None else rs[t].features.name
        self.fit_report_["arbiter"] = {"kind": "evidence", "weights": arb.weights(),
                                       "temperature": arb.temperature_, "h_nat_s": arb.h_, "k_nats": arb.k_,
                                       "k_grid": arb.k_grid_,
                                       "fitted": {n: s.fitted for n, s in zip(names, self.sources_, strict=True)}}
        if self.window_alarm_ is not None:
            self.fit_report_["arbiter"]["window_alarm"] = self.window_alarm_.report_
        elif getattr(self, "_window_alarm_off", None):
            self.fit_report_["arbiter"]["window_alarm"] = {"off": self._window_alarm_off}
        if getattr(self, "_window_source_off", None):
            self.fit_report_["arbiter"]["robot_window_source_off"] = self._window_source_off
        self.reset()

    def carrying_weight(self, at_least: float = 0.05) -> list[str]:
        """The weighed sources whose weight norm is at least ``at_least`` (nats per standard deviation)."""
        if self.arbiter_ is None:
            return []
        return [n for n, w in self.arbiter_.weights().items() if w["norm"] >= at_least]

    # ------------------------------------------------------------------ the tick loop
    def reset(self) -> None:
        super().reset()
        if self.arbiter_ is None and self.intact_ is None:
            return
        b = getattr(self, "_batch", None)
        channels, rate = (b[3], b[4]) if b is not None else (self._layout[0], self._layout[2])
        # a trial's measured rate (60.00025 Hz) and a stream's nominal one (60) are one rate: the calibration
        # data's, so that batch and stream accumulate the same seconds per tick (the lock's confirm and release
        # holds, the test's nat-seconds) and agree tick for tick, as the rules' ticks do (:func:`same_rate`)
        fit_rate = getattr(self, "rate_hz_", None)
        if fit_rate is not None and same_rate(rate, fit_rate):
            rate = float(fit_rate)
        if self.intact_ is not None:
            self._state.arb = IntactState(self.intact_.start(channels, rate))
            self._state.arb.alpha = np.ascontiguousarray(np.asarray(self._alpha, dtype=np.float64).reshape(-1))
            self._icfg = self._intact_config()
            return
        th = self.arbiter_.theta_
        weighed = [bool(np.any(th[4 * i:4 * i + 4] != 0.0)) if 4 * i + 4 < len(th) else True
                   for i in range(len(self.sources_))]
        self._state.arb = _ArbiterState(self.sources_, channels, rate, weighed)
        if self.window_alarm_ is not None:
            self._state.arb.wa = IntactState(self.window_alarm_.start(channels, rate))
            self._icfg = self._intact_config()
        self._state.arb.alpha = np.ascontiguousarray(np.asarray(self._alpha, dtype=np.float64).reshape(-1))

    def _stream_scorer(self):
        sc = super()._stream_scorer()
        if self.arbiter_ is not None or self.intact_ is not None:
            self._fused = None  # the one-call path is the rules' arbiter's; the evidence runs the tick loop
        return sc

    _batch = None

    def update_one(self, tick):
        self._tick_values = np.asarray(tick.values, dtype=np.float64)
        self._tick_present = np.asarray(tick.present, dtype=np.bool_)
        return super().update_one(tick)

    def _run(self, features, scores, gate, *, rearm=False, gait=None):
        if self.arbiter_ is None and self.intact_ is None:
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
        if self.intact_ is not None:
            v, conf = self._intact_tick(scores, z, gate, present_share_ok)
        elif self.arbiter_ is None:
            return super()._advance(scores, z, gate, present_share_ok, time_ms)
        else:
            v, conf = self._evidence_tick(scores, z, gate, present_share_ok)
        st = self._state
        if v is not Verdict.N and st.alarm_time_ms is None:
            st.alarm_time_ms = time_ms
        st.verdict = v
        return v, conf

    def _intact_tick(self, scores, z, gate, present_share_ok):
        """One tick of the robot window and the intact arbiter: (verdict, confidence). The detector's scores feed
        only the per-limb evidence summary of the assessment (each limb's flagged share), not the verdict."""
        st = self._state
        a = st.arb
        if gate:
            ev = st.evidence
            _evidence_sums(ev.E, a.alpha, z, scores, self._thr, ev.n_upd, ev.sum_score, ev.n_scored, ev.n_flagged)
        if a.src is not None:
            values, present, codes = self._tick_rows(a)
            self.intact_.step(a.src, values, present, codes, bool(gate) and a.stump is None, None)
            intact_tick(a, a.src.judged, a.src.ratio, self._icfg)
        st.post = a.p[1:]
        st.alarmed = a.alarmed or a.stump is not None
        return intact_verdict(a, present_share_ok, self._icfg)

    def _tick_rows(self, a):
        """(values, present, codes) of this tick: the batch trial's row ``a.k`` (then the next), or the stream's."""
        b = self._batch
        if b is not None:
            k = a.k
            a.k = k + 1
            return b[0][k], b[1][k], b[2]
        return self._tick_values, self._tick_present, self._state.codes

    def _evidence_tick(self, scores, z, gate, present_share_ok):
        """One tick of the sources, the arbiter, the sequential test and the lock: (verdict, confidence)."""
        st = self._state
        a = st.arb
        values, present, codes = self._tick_rows(a)
        g = gate and a.stump is None  # a told tripod: the weighted sources stand still
        levels, states = a.levels, a.states
        for i, src in enumerate(self.sources_):
            s = states[i]
            if s is not None:
                levels[i] = src.step(s, values, present, codes, g, z)
        if g:
            ev = st.evidence
            if _evidence_sums(ev.E, a.alpha, z, scores, self._thr, ev.n_upd, ev.sum_score, ev.n_scored,
                              ev.n_flagged):
                a.seen = True
        arb = self.arbiter_
        c, dec, p = arb.config, a.dec, a.p
        M, bias, active, temp = arb.compiled()
        arbiter_tick(levels, M, bias, active, temp, p, dec, g, a.dt, arb.k_, c.llr_clip_nats, arb.h_,
                     c.name_above, c.confirm_s, c.release_s)
        st.post = p[1:]
        wa = a.wa
        if wa is not None and wa.src is not None:  # the robot window's alarm, beside the test
            self.window_alarm_.step(wa.src, values, present, codes, g, None)
            intact_tick(wa, wa.src.judged, wa.src.ratio, self._icfg)
        if a.stump is not None:  # hard evidence first
            st.alarmed = True
            return Verdict.of(a.stump), _TOLD_CONFIDENCE
        st.alarmed = alarmed = dec[ST_ALARMED] > 0.0 or (wa is not None and wa.alarmed)
        locked = int(dec[ST_LOCKED])
        if locked >= 0:
            # the limb the controller told stays the verdict, at the told confidence, until evidence releases it
            return _LIMB_VERDICT[locked], _TOLD_CONFIDENCE if locked == a.told else float(p[1 + locked])
        a.told = -1
        if not present_share_ok:
            return Verdict.UNKNOWN, 0.0
        if alarmed:
            j = named_limb(p, c.name_above)
            if j >= 0:
                return _LIMB_VERDICT[j], float(p[1 + j])
            if dec[ST_ALARMED] <= 0.0 and wa.named >= 0:  # the window's alarm alone, and it tells the limb
                return _LIMB_VERDICT[wa.named], float(p[1 + wa.named])
            return Verdict.UNKNOWN, float(1.0 - p[0])
        if not a.seen:
            return Verdict.N, 0.5
        return Verdict.N, float(p[0])

    def statistic(self) -> float:
        if self.intact_ is not None:
            return float(self.stream_state.arb.r[0])
        if self.arbiter_ is None:
            return super().statistic()
        return float(self.stream_state.arb.dec[ST_L] / self.arbiter_.h_)

    def set_gait(self, gait) -> None:
        if self.arbiter_ is None and self.intact_ is None:
            return super().set_gait(gait)
        st = self.stream_state
        st.gait = gait
        stump = gait.missing_limb if gait is not None else None
        st.arb.stump = stump if stump is not None and self.normaliser_.active_[stump.code] else None
        if st.arb.stump is not None:  # the controller's word is a lock: a later stand or stop does not undo it
            if self.intact_ is not None:
                st.arb.named, st.arb.conf = stump.code, _TOLD_CONFIDENCE
            else:
                d = st.arb.dec
                d[ST_ALARMED], d[ST_LOCKED], d[ST_CONTRA_S] = 1.0, float(stump.code), 0.0
                st.arb.told = stump.code
        if self.intact_ is not None:
            return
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
            "sources": [s.to_json() for s in self.sources_], "arbiter": self.arbiter_.to_json(),
            "window_alarm": None if self.window_alarm_ is None else self.window_alarm_.to_json()}
        d["state"]["intact_arbiter"] = None if self.intact_ is None else {"source": self.intact_.to_json()}
        return d

    def _load_extra(self, st, where) -> None:
        ea = st.get("evidence_arbiter")
        self.arbiter_, self.sources_, self.intact_, self.window_alarm_ = None, [], None, None
        ia = st.get("intact_arbiter")
        if ia is not None:
            try:
                self.intact_ = RobotWindowSource.from_json(ia["source"])
            except (KeyError, TypeError, ValueError) as exc:
                raise ModelError(f"{where}: the intact arbiter's state is malformed ({exc!r})") from None
            if not self.intact_.fitted:
                raise ModelError(f"{where}: the intact arbiter's robot window is not fitted")
            self.reset()
            return
        if ea is None:
            return
        try:
            self.sources_ = [SOURCES[s["name"]].from_json(s) for s in ea["sources"]]
            self.arbiter_ = StackedArbiter.from_json(ea["arbiter"])
            wa = ea.get("window_alarm")
            self.window_alarm_ = None if wa is None else RobotWindowSource.from_json(wa)
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelError(f"{where}: the evidence arbiter's state is malformed ({exc!r})") from None
        if list(self.arbiter_.names_) != [s.name for s in self.sources_]:
            raise ModelError(f"{where}: the evidence arbiter's sources do not match its weights")
        self.reset()


__all__ = ["EvidenceDiagnoser"]
