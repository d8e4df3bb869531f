"""The compiled per-tick path (issue 14) gives the scores and verdicts of the NumPy code it replaced.

The reference is the previous implementation, kept callable: the forests' NumPy walks
(``_Forest.score_numpy`` / ``_ForestStream.score_numpy``) and the Diagnoser's NumPy step
(:class:`limbwatch.diagnose._reference.NumpyReferenceDiagnoser`). Batch (``diagnose_trial``) and streaming (``update_one``) must agree exactly, and
both with the reference to 1e-12.
"""

from __future__ import annotations

import numpy as np
import pytest

from limbwatch.detect import registry
from limbwatch.diagnose import Diagnoser
from limbwatch.diagnose.diagnoser import _CODE
from limbwatch.limbs import ARRAY_ORDER, Condition


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    from helpers import synthetic_split

    _, (tr, va, te) = synthetic_split(tmp_path_factory.mktemp("fast") / "data", seed=7, duration_s=8.0,
                                      trials_per_condition={Condition.N: 5, Condition.LF: 2, Condition.RF: 2,
                                                            Condition.LB: 2, Condition.RB: 2}, midrun_per_fault=1)
    cls = registry.get_detector_class("iforest")
    det = cls(cls.quick_config(seed=0)).fit(tr, va)
    return det, tr, va, te


def _ticks(f):
    return f.grid.ticks()


# ------------------------------------------------------------------ the tests
def test_forest_walks_equal_the_numpy_walk_and_scikit_learn():
    from pyod.models.iforest import IForest

    from limbwatch.detect.models.baselines import _Forest, _ForestStream

    rng = np.random.default_rng(3)
    forests = {}
    for lb in ARRAY_ORDER:
        clf = IForest(n_estimators=37, max_samples=200, random_state=lb.code).fit(rng.normal(size=(800, 4)))
        forests[lb] = _Forest.from_sklearn(clf.detector_)
    probe = rng.normal(scale=2.0, size=(501, 4))
    probe[3, 1] = np.nan  # NaN goes right, as in scikit-learn
    f = forests[ARRAY_ORDER[-1]]
    np.testing.assert_allclose(f.score(probe), f.score_numpy(probe), rtol=0, atol=1e-12)
    ok = np.isfinite(probe).all(axis=1)
    np.testing.assert_allclose(f.score(probe[ok]), -clf.detector_.score_samples(probe[ok]), rtol=1e-9)
    st = _ForestStream(forests)
    for k in range(300):
        v = rng.normal(scale=2.0, size=(4, 4))
        if k % 5 == 0:
            v[k % 4, k % 3] = np.nan
        pres = rng.random(4) < 0.8
        gate = k % 11 != 0
        a, b = st.score(v, pres, gate), st.score_numpy(v, pres, gate)
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
        np.testing.assert_allclose(a[~np.isnan(a)], b[~np.isnan(b)], rtol=0, atol=1e-12)


@pytest.mark.parametrize("kind", ["linear", "mlp"])
def test_batch_stream_and_the_numpy_reference_agree(fitted, kind):
    from limbwatch.diagnose import DiagnoserConfig
    from limbwatch.diagnose._reference import NumpyReferenceDiagnoser

    det, tr, va, te = fitted
    d = Diagnoser(det, DiagnoserConfig(classifier=kind, arbiter="rules")).fit(tr, val=va)
    assert d.detection_ == "learned" and d.classifier_.kind == kind
    ref = NumpyReferenceDiagnoser.of(d)
    # equality, not accuracy, is checked: any trial with a mid-run fault serves
    trials = [f for f in te + va + tr if f.info.is_midrun][:1] + [f for f in te if f.condition is Condition.N][:1]
    assert len(trials) == 2
    for f in trials:
        batch = d.diagnose_trial(f)
        d.reset()
        ref.reset()
        codes, conf, stat = [], [], []
        alarmed = 0
        for k, tk in enumerate(_ticks(f)):
            a = d.update_one(tk)
            b = ref.update_one(tk)
            codes.append(_CODE[a.verdict])
            conf.append(a.confidence)
            stat.append(d.statistic())
            assert a.verdict is b.verdict, k
            ds, rs = d.stream_state, ref.stream_state
            assert ds.gate.since_on == rs.gate.since_on and ds.gate.pos == rs.gate.pos
            np.testing.assert_allclose(a.confidence, b.confidence, rtol=0, atol=1e-12)
            np.testing.assert_allclose(ds.E, rs.E, rtol=0, atol=1e-12)
            np.testing.assert_allclose(ds.L, rs.L, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(ds.post, rs.post, rtol=0, atol=1e-12)
            np.testing.assert_array_equal(ds.evidence.n_flagged, rs.evidence.n_flagged)
            assert list(a.per_limb) == list(b.per_limb)
            np.testing.assert_allclose([e.score for e in a.per_limb.values()],
                                       [e.score for e in b.per_limb.values()], rtol=0, atol=1e-12)  # NaN = NaN
            assert [e.flagged_share for e in a.per_limb.values()] == [e.flagged_share for e in b.per_limb.values()]
            alarmed += ds.alarmed
        np.testing.assert_array_equal(np.array(codes), batch.trace.verdict)
        np.testing.assert_array_equal(np.array(conf), batch.trace.confidence)
        np.testing.assert_array_equal(np.array(stat), batch.trace.statistic)
        if f.info.is_midrun:
            assert alarmed > 0  # the trial exercised the alarm and the isolation, not only the quiet rule
        d.reset()


def test_threshold_rounded_down_to_float32_keeps_scikit_learns_test():
    from limbwatch.detect.models._forest_kernels import threshold_f32_down

    rng = np.random.default_rng(5)
    t = np.concatenate([rng.normal(scale=3.0, size=2000), [0.0, -0.0, 1e-45, -1e-45, 3.5e38, -3.5e38, 1e300,
                                                            -1e300, np.inf, -np.inf]])
    with np.errstate(over="ignore"):
        t = np.concatenate([t, t.astype(np.float32).astype(np.float64)])  # thresholds that are float32 values too
        x32 = t.astype(np.float32)
    f = threshold_f32_down(t)
    assert f.dtype == np.float32
    # float32 values at, just below and just above each threshold, and the specials
    xs = np.stack([x32, np.nextafter(x32, np.float32(-np.inf)), np.nextafter(x32, np.float32(np.inf)),
                   np.full_like(x32, np.nan), np.full_like(x32, np.inf), np.full_like(x32, -np.inf)])
    with np.errstate(invalid="ignore"):
        np.testing.assert_array_equal(xs.astype(np.float64) <= t, xs <= f)


def _stack_forests(sizes, seed=0, n_trees=23):
    from pyod.models.iforest import IForest

    from limbwatch.detect.models.baselines import _Forest

    rng = np.random.default_rng(seed)
    out = {}
    for lb, n in zip(ARRAY_ORDER, sizes):
        x = rng.normal(size=(n, 4))
        clf = IForest(n_estimators=n_trees, max_samples=min(n, 256), random_state=lb.code).fit(x)
        out[lb] = _Forest.from_sklearn(clf.detector_)
    return out, clf, rng


def _boundary_probe(forest, rng, n=400):
    """Samples whose values sit exactly at the trees' thresholds (as float32) and one float32 step either side."""
    thr = forest.threshold[forest.feature >= 0]
    cand = np.concatenate([thr.astype(np.float32), np.nextafter(thr.astype(np.float32), np.float32(np.inf)),
                           np.nextafter(thr.astype(np.float32), np.float32(-np.inf))]).astype(np.float64)
    return rng.choice(cand, size=(n, 4))


def test_level_order_walk_equals_the_node_walk_bit_for_bit():
    """The level-order rows (issue 14's per-tick tail) give the node walk's scores exactly: batch, per tick, a
    stack of forests of different depths (the shallower filled to the deepest), samples on the thresholds."""
    from limbwatch.detect.models._forest_kernels import forest_scores, stacked_scores
    from limbwatch.detect.models.baselines import _ForestStream

    forests, clf, rng = _stack_forests([3000, 40, 600, 9])  # depths 8, 6, 8, 4
    depths = [f.max_depth for f in forests.values()]
    assert len(set(depths)) > 2 and all(f.levels_ is not None for f in forests.values())
    for f in forests.values():
        probe = np.concatenate([rng.normal(scale=2.0, size=(300, 4)), _boundary_probe(f, rng)])
        probe[5, 2] = np.nan
        probe[6, 0] = np.inf
        node = np.empty(len(probe))
        forest_scores(np.ascontiguousarray(probe, dtype=np.float32), *f.walk_, f.denom, node)
        np.testing.assert_array_equal(f.score(probe), node)
        np.testing.assert_allclose(f.score(probe), f.score_numpy(probe), rtol=0, atol=1e-12)
    st = _ForestStream(forests)
    assert st._kernel is not stacked_scores and st._walk[3] == max(depths)
    node_walk = tuple(np.concatenate([np.pad(f.walk_[k], [(0, 0), (0, st.feature.shape[1] - f.walk_[k].shape[1])]
                                             + [(0, 0)] * (f.walk_[k].ndim - 2)) for f in forests.values()])
                      for k in (0, 1)) + (max(f.walk_[2] for f in forests.values()),)
    fs = list(forests.values())
    for k in range(400):
        v = _boundary_probe(fs[k % 4], rng, 4) if k % 2 else rng.normal(scale=2.0, size=(4, 4))
        if k % 7 == 0:
            v[k % 4, k % 3] = np.nan
        pres = rng.random(4) < 0.85
        a = st.score(v, pres, True)
        b = np.empty(4)
        stacked_scores(v, pres, st._codes, st._tree_start, st._n_trees, *node_walk, st._denom, b)
        np.testing.assert_array_equal(a, b)
        c = st.score_numpy(v, pres, True)
        np.testing.assert_allclose(a[pres], c[pres], rtol=0, atol=1e-12)


def test_trees_deeper_than_the_level_limit_take_the_node_walk():
    from pyod.models.iforest import IForest

    from limbwatch.detect.models._forest_kernels import MAX_LEVEL_DEPTH, stacked_scores
    from limbwatch.detect.models.baselines import _Forest, _ForestStream

    rng = np.random.default_rng(2)
    x = rng.normal(size=(1 << (MAX_LEVEL_DEPTH + 2), 4))
    deep = _Forest.from_sklearn(IForest(n_estimators=5, max_samples=len(x), random_state=0).fit(x).detector_)
    assert deep.max_depth > MAX_LEVEL_DEPTH and deep.levels_ is None
    probe = rng.normal(scale=2.0, size=(200, 4))
    np.testing.assert_allclose(deep.score(probe), deep.score_numpy(probe), rtol=0, atol=1e-12)
    forests, _, _ = _stack_forests([300, 300, 300, 300])
    forests[ARRAY_ORDER[0]] = deep
    st = _ForestStream(forests)
    assert st._kernel is stacked_scores
    v = rng.normal(size=(4, 4))
    pres = np.ones(4, bool)
    np.testing.assert_allclose(st.score(v, pres, True), st.score_numpy(v, pres, True), rtol=0, atol=1e-12)


class _PerLimbRuleMonitor:
    """The monitor's silence and presence rule as it was before its common-tick shortcut (commit 310aabc,
    verbatim, but for the one tick convention's rule that a tick with no limb present, a gap of the whole stream,
    changes no silence): every limb updated at every tick. The reference the shortcut is held to."""

    @staticmethod
    def tick_events(self, tick):
        from limbwatch.stream.monitor import Event
        from limbwatch.verdict import Verdict

        cfg = self.config
        self.stats.ticks += 1
        present = tuple(bool(p) for p in tick.present)
        t = float(tick.time_ms)
        events = []
        epoch = self.assembler.epoch_
        absent = self._absent_since_ms
        if epoch != self._epoch_of_silence:
            self._epoch_of_silence = epoch
            absent[:] = [None] * len(absent)
        period = self._period_ms
        silent_now = []
        if not any(present):  # since the one tick convention: a gap of the whole stream is no limb's silence
            silent_now = list(self._silent)
        for j, p in enumerate(present if any(present) else ()):
            if p:
                absent[j] = None
            elif absent[j] is None:
                absent[j] = t
            a = absent[j]
            silent_now.append(a is not None and (t - a) + period >= cfg.silent_limb_ms)
        wall = self.clock.now()
        was = self._silent
        if silent_now != was:
            for j, (now, before) in enumerate(zip(silent_now, was)):
                if now and not before:
                    events.append(Event(t, wall, epoch, sensor_fault="silent_limb", limb=self._limbs[j],
                                        detail=f"no record for {cfg.silent_limb_ms:g} ms"))
            for j, (now, before) in enumerate(zip(silent_now, was)):
                if before and not now:
                    events.append(Event(t, wall, epoch, sensor_fault="limb_resumed", limb=self._limbs[j],
                                        detail="records again"))
        self._silent = silent_now
        psum = self._present_sum
        if len(self._presence) == self._presence.maxlen:
            for j, p in enumerate(self._presence[0]):
                psum[j] -= p
        self._presence.append(present)
        for j, p in enumerate(present):
            psum[j] += p
        a = self.scorer.update_one(tick)
        verdict, detail = a.verdict, ""
        if verdict is not self.verdict_:
            lb = verdict.limb
            if lb is not None and lb in self._limbs:
                j = self._limbs.index(lb)
                share = psum[j] / len(self._presence)
                if share < cfg.guard_min_presence or not present[j]:
                    verdict = Verdict.UNKNOWN
                    detail = (f"the scorer named {lb.name}, but {lb.name} sent records in only "
                              f"{share:.0%} of the last {len(self._presence)} ticks: not evidence of a loss")
        self.assessment_ = a
        if verdict is not self.verdict_:
            self.verdict_ = verdict
            events.append(Event(t, wall, epoch, verdict=verdict, confidence=float(a.confidence), detail=detail))
        self.stats.events += len(events)
        return events


def test_monitor_common_tick_shortcut_changes_no_event():
    """A stream with runs of silence (short and past ``silent_limb_ms``), resumptions, a controller reset and
    verdicts naming present and absent limbs gives, tick by tick, the events and state of the per-limb rule."""
    import types

    from limbwatch.stream import ManualClock, Monitor
    from limbwatch.verdict import Assessment, Tick, Verdict

    class Scripted:
        def reset(self):
            self.k = 0

        def update_one(self, tick):
            self.k += 1
            v = [Verdict.N, Verdict.LF, Verdict.N, Verdict.RB, Verdict.LB][(self.k // 37) % 5]
            return Assessment(v, 0.9, time_ms=tick.time_ms)

    rng = np.random.default_rng(11)
    limbs = tuple(ARRAY_ORDER)
    present = np.ones(4, bool)
    ticks = []
    for k in range(3000):
        if rng.random() < 0.02:  # a limb drops out or comes back, for runs of a few to ~60 ticks
            j = rng.integers(4)
            present = present.copy()
            present[j] = not present[j]
        if k % 400 == 399:
            present = np.ones(4, bool)
        ticks.append(Tick(1000.0 + k * 1000.0 / 60.0, np.zeros((4, 3)), present, limbs))
    fast = Monitor(Scripted(), clock=ManualClock())
    ref = Monitor(Scripted(), clock=ManualClock())
    ref._tick_events = types.MethodType(_PerLimbRuleMonitor.tick_events, ref)
    kinds = set()
    for k, tk in enumerate(ticks):
        if k == 1700:  # a controller reset: silence is measured afresh
            fast.assembler.epoch_ += 1
            ref.assembler.epoch_ += 1
        a, b = fast.update_one(tk), ref.update_one(tk)
        assert [e.to_json() for e in fast.last_events] == [e.to_json() for e in ref.last_events], k
        assert (a is None) == (b is None)
        assert list(fast._silent) == list(ref._silent) and fast._present_sum == ref._present_sum, k
        kinds.update(e.sensor_fault or str(e.verdict) for e in fast.last_events)
    # the stream exercised the rule: silences, resumptions, guarded and accepted verdicts
    assert {"silent_limb", "limb_resumed", "unknown", "LF", "N"} <= kinds, kinds


@pytest.mark.parametrize("kind", ["linear", "mlp"])
def test_the_one_call_tick_equals_the_separate_calls_exactly(fitted, kind, monkeypatch):
    """The default configuration's tick in one compiled call (``fused_forest_tick``) gives, tick by tick, the
    state and assessment of the separate calls (the same functions in the same order): equal, not close."""
    import limbwatch.diagnose.rules.stream as dmod
    from limbwatch.diagnose import DiagnoserConfig

    det, tr, va, te = fitted
    one = Diagnoser(det, DiagnoserConfig(classifier=kind, arbiter="rules")).fit(tr, val=va)
    sep = Diagnoser.from_dict(det, one.to_dict())
    sep._stream_scorer()
    sep._fused = None  # the separate calls
    calls = []
    real = dmod.fused_forest_tick
    monkeypatch.setattr(dmod, "fused_forest_tick", lambda *a: calls.append(1) or real(*a))
    f = [f for f in te + va + tr if f.info.is_midrun][0]
    alarmed = gated = 0
    for k, tk in enumerate(_ticks(f)):
        a, b = one.update_one(tk), sep.update_one(tk)
        x, y = one.stream_state, sep.stream_state
        assert (a.verdict, a.confidence, a.time_ms) == (b.verdict, b.confidence, b.time_ms), k
        assert dict(a.per_limb).keys() == dict(b.per_limb).keys()
        np.testing.assert_array_equal([(e.score, e.flagged_share) for e in a.per_limb.values()],
                                      [(e.score, e.flagged_share) for e in b.per_limb.values()])
        assert (x.L, x.alarmed, x.pres_pos, x.pres_n) == (y.L, y.alarmed, y.pres_pos, y.pres_n), k
        assert (x.gate.pos, x.gate.off_run, x.gate.since_on) == (y.gate.pos, y.gate.off_run, y.gate.since_on), k
        for name in ("E", "n_upd", "sum_score", "n_scored", "n_flagged"):
            np.testing.assert_array_equal(getattr(x.evidence, name), getattr(y.evidence, name))
        np.testing.assert_array_equal(x.post, y.post)
        np.testing.assert_array_equal(x.gate.v2, y.gate.v2)
        alarmed += x.alarmed
        gated += x.gate.since_on > x.gate.warm
    assert len(calls) == k + 1  # every tick took the one call
    assert alarmed > 0 and gated > 0
