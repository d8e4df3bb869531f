"""The Diagnoser tick by tick (:meth:`update_one`, the :class:`limbwatch.verdict.StreamScorer` protocol): the
stream's layout, its scorer, the one-call default tick and the separate calls."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from limbwatch.detect.base import Detector
from limbwatch.detect.models._forest_kernels import level_stacked_scores
from limbwatch.diagnose._kernels import fused_forest_tick, tick_inputs, tick_z
from limbwatch.diagnose.ceiling import ceiling_inputs
from limbwatch.diagnose.gate import MotionGate
from limbwatch.diagnose.joint_signature import joint_inputs, joint_signature_index
from limbwatch.diagnose.signature import signature_index, signature_inputs
from limbwatch.diagnose.stream_state import StreamState
from limbwatch.errors import ModelError
from limbwatch.limbs import ARRAY_ORDER
from limbwatch.trial import MINITAUR_MOTION, Channel, MotionSpec
from limbwatch.verdict import Assessment, Gait, Tick, Verdict

_NAN4 = np.full(4, np.nan)
_NAN4.flags.writeable = False  # the scores and z of a tick off the gate


class StreamRun:
    """The streaming half of the Diagnoser."""

    def warm_up(self, ticks: int = 3) -> None:
        """Run the streaming path on made-up ticks, at rest and in motion, then forget them (a fresh stream
        state): Numba compiles each kernel on its first call (about 4 s on a fresh install, once per
        machine: the compiled code is cached), so without this a live stream stalls at its first ticks of
        motion. The monitor calls it before the first real tick."""
        saved = self._layout
        _, motion, rate = saved
        channels = list(self.detector.channels_)  # the model's own channels: any stream layout compiles the same
        if motion.channel not in channels:
            channels.append(motion.channel)
        self._layout, self._scorer = (tuple(channels), motion, rate), None
        try:
            self._stream_scorer()
            limbs = tuple(ARRAY_ORDER)
            rng = np.random.default_rng(0)
            self.reset()
            gate = self._state.gate
            for moving in (None, True, Gait.PRONK):  # the real gate first (its kernel), then the in-motion path,
                if moving is not None:  # then with a gait told (the loss signature's own kernels)
                    gate.step = lambda velocity, present: True
                if isinstance(moving, Gait):
                    self.set_gait(moving)
                for k in range(ticks):
                    self.update_one(Tick(float(k), rng.random((len(limbs), len(channels))), np.ones(len(limbs), bool),
                                         limbs))
        finally:
            self._layout, self._scorer = saved, None
            self.reset()
        self._prepare_stream()

    def _prepare_stream(self) -> None:
        """Build the stream scorer of the current layout now, not at the first tick (the default model's
        stacked forests: ~2 ms), when the layout has the model's channels (else the first tick says so)."""
        try:
            self._stream_scorer()
        except ModelError:
            self._scorer = None

    @property
    def stream_state(self) -> StreamState:
        """The state of the current stream (made by :meth:`reset`, or here when there is none yet)."""
        if self._state is None:
            self.reset()
        return self._state


    def set_stream_layout(self, channels: Sequence[Channel | str], motion: MotionSpec = MINITAUR_MOTION,
                          rate_hz: float = 60.0) -> None:
        """The channels of the ticks :meth:`update_one` will get, in order, and the data's motion channel
        (default: gait log format v1, the Minitaur's). A robot profile's stream sets its own."""
        self._layout = (tuple(c.name if isinstance(c, Channel) else str(c) for c in channels), motion, rate_hz)
        self._sig_idx = None
        self._jsig_idx = None
        self._ceil_idx = None
        self._scorer = None
        self.reset()
        if hasattr(self, "sequential_"):
            self._prepare_stream()

    def _stream_scorer(self):
        if self._scorer is None:
            self._check_fitted()
            have, motion, _ = self._layout
            have = list(have)
            try:
                self._ch_idx = np.asarray([have.index(n) for n in self.detector.channels_], dtype=np.int64)
                self._vel_idx = have.index(motion.channel)
            except ValueError:
                raise ModelError(f"the model needs channels {list(self.detector.channels_)} and the motion "
                                 f"channel {motion.channel!r}; the stream carries {have}") from None
            self._scorer = stream_scorer_for(self.detector)
            self._sig_idx = signature_index(have)
            self._jsig_idx = joint_signature_index(have)
            ceil = getattr(self, "ceiling_", None)
            self._ceil_idx = None if ceil is None or not set(ceil.levels_.channels) <= set(have) else \
                np.asarray([have.index(c) for c in ceil.levels_.channels], dtype=np.int64)
            walk = getattr(self._scorer, "_walk", None)
            fused = walk is not None and getattr(self._scorer, "_kernel", None) is level_stacked_scores
            self._fused = (self._scorer, self._scorer._codes, self._scorer._tree_start, self._scorer._n_trees,
                           *walk, self._scorer._denom) if fused else None
        return self._scorer

    def update_one(self, tick: Tick) -> Assessment:
        """Score one tick and advance the rule; the current assessment."""
        scorer = self._scorer if self._scorer is not None else self._stream_scorer()
        st = self._state if self._state is not None else self.stream_state
        if st.vals is None:
            st.vals = np.full((4, len(self._ch_idx)), np.nan)
            st.pres = np.zeros(4, dtype=np.bool_)
            st.vel = np.zeros(4)
            st.z = np.full(4, np.nan)
            st.s = np.full(4, np.nan)
        if tick.limbs is not st.limbs:  # the layout of the tick's rows (the same tuple every tick)
            st.limbs = tick.limbs
            st.codes = np.asarray([lb.code for lb in tick.limbs], dtype=np.int64)
        vals, pres, active = st.vals, st.pres, self.normaliser_.active_
        g = st.gate
        fz = self._fused
        tv = np.asarray(tick.values, dtype=np.float64)  # the tick's rows, for every kernel below
        tp = np.asarray(tick.present, dtype=np.bool_)
        sg = st.sig
        if sg is not None:
            if self._sig_idx is None:  # the stream lacks the signature's channels
                st.sig = sg = None
            else:
                signature_inputs(tv, tp, st.codes, *self._sig_idx, sg.x, sg.cur2, sg.pres)
        js = st.jsig
        if js is not None:
            if self._jsig_idx is None:  # the stream lacks the joint signature's channels
                st.jsig = js = None
            else:
                joint_inputs(tv, tp, st.codes, self._jsig_idx, js.vals, js.pres)
        cs = st.ceil
        if cs is not None:
            if self._ceil_idx is None:  # the stream lacks the model's current channels
                st.ceil = cs = None
            else:
                ceiling_inputs(tv, tp, st.codes, self._ceil_idx, cs.cur, cs.pres)
        if fz is not None and fz[0] is scorer and g.__class__ is MotionGate and "step" not in g.__dict__ \
                and self._seq.detection == "learned" and (st.gait is None or st.gait.missing_limb is None):
            # the default configuration: the whole tick's arithmetic in one compiled call (the same functions)
            n, test, clf, ev = self.normaliser_, self._seq, self.classifier_, st.evidence
            st.pres_pos, st.pres_n, ok_share, g.pos, g.off_run, g.since_on, gate, st.L = fused_forest_tick(
                tv, tp, st.codes,
                self._ch_idx, self._vel_idx, vals, pres, st.vel, st.pres_ring, st.pres_count, st.pres_pos,
                st.pres_n, active, float(self.config.min_present_share),
                g.v2, g.n, g.pos, g.off_run, g.since_on, g.ws, g.wl, g.thr, g.ratio, g.rest, g.warm,
                *fz[1:], st.s, n.eps_, n.mu_, n.sd_, n.evidence_clip, st.z,
                ev.E, self._k_alpha, self._thr, ev.n_upd, ev.sum_score, ev.n_scored, ev.n_flagged, *clf.kernel_args,
                st.post, float(st.L), float(test.k), float(self.config.llr_clip), float(test.h), clf.work)
            t = float(tick.time_ms)
            if gate and not st.alarmed and st.L > test.h:
                st.alarmed = True
            if sg is not None:
                self._signature(gate)
            if js is not None:
                self._joint_signature(gate)
            if cs is not None:
                self._ceiling(gate)
            v, conf = self._decide(gate, ok_share, t)
            fault = None if v is Verdict.N or v is Verdict.UNKNOWN else self._stream_fault(tick, v, gate)
            return Assessment(verdict=v, confidence=conf, per_limb=ev.summary(active), time_ms=t, fault=fault)
        st.pres_pos, st.pres_n, ok_share = tick_inputs(
            tv, tp, st.codes,
            self._ch_idx, self._vel_idx, vals, pres, st.vel, st.pres_ring, st.pres_count, st.pres_pos,
            st.pres_n, active, float(self.config.min_present_share))
        gate = st.gate.step(st.vel, pres)
        s = scorer.score(vals, pres, gate)  # called at every tick: a scorer with a window keeps it filled
        t = float(tick.time_ms)
        if gate:
            s = np.asarray(s, dtype=np.float64)  # masked in place, as before (a scorer returns a fresh row)
            z = st.z
            n = self.normaliser_
            tick_z(s, active, n.eps_, n.mu_, n.sd_, n.evidence_clip, z)
            v, conf = self._advance(s, z, gate, ok_share, t)
        else:  # the rule reads neither scores nor z off the gate
            v, conf = self._advance(_NAN4, _NAN4, gate, ok_share, t)
        fault = None if v is Verdict.N or v is Verdict.UNKNOWN else self._stream_fault(tick, v, gate)
        return Assessment(verdict=v, confidence=conf, per_limb=st.evidence.summary(active), time_ms=t, fault=fault)



def stream_scorer_for(detector: Detector):
    """The detector's per-tick scorer (every detector declares one: :meth:`Detector.stream_scorer`)."""
    return detector.stream_scorer()



__all__ = ["StreamRun", "stream_scorer_for"]
