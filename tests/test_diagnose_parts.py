"""The Diagnoser's parts, each alone: the motion gate, the normaliser, the evidence, the classifier,
the sequential test (CUSUM) and the isolation lock; and the facade's fitted / stream state split.

Expected values are computed by hand from the rules in the modules' docstrings (no model, no data set).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from limbwatch.diagnose.classifier import EvidenceClassifier
from limbwatch.diagnose.config import DiagnoserConfig
from limbwatch.diagnose.evidence import EvidenceState, evidence_features, ewma_alphas, phi
from limbwatch.diagnose.gate import MotionGate
from limbwatch.diagnose.isolation import IsolationLock, argmax_posterior, isolate
from limbwatch.diagnose.normaliser import LogScoreNormaliser
from limbwatch.diagnose.sequential import SequentialTest, cusum_delay, cusum_peak
from limbwatch.limbs import ARRAY_ORDER, Limb
from limbwatch.verdict import Verdict


# ------------------------------------------------------------------ the motion gate
def _step_signal(v: float, rest: int = 100, move: int = 100, after: int = 60) -> np.ndarray:
    """(T, 4): every limb at rest, then at constant velocity ``v``, then at rest again."""
    x = np.zeros(rest + move + after)
    x[rest:rest + move] = v
    return np.repeat(x[:, None], 4, axis=1)


def _gate_both(cfg: DiagnoserConfig, vel: np.ndarray, pres: np.ndarray) -> np.ndarray:
    batch = MotionGate(cfg).run(vel, pres)
    g = MotionGate(cfg)
    stream = np.array([g.step(vel[t], pres[t]) for t in range(len(vel))])
    np.testing.assert_array_equal(batch, stream)  # the same gate, batch and tick by tick
    return batch


def test_gate_on_a_hand_made_velocity_signal():
    # 60 Hz: short window 15 ticks, long 60; threshold 0.1 m/s. Moving at 0.5 m/s from tick 100:
    # short RMS at tick 100 = 0.5 sqrt(1/15) = 0.129 > 0.1 and >= 0.6 x 0.5 sqrt(1/60): on at once.
    # Stopping at tick 200: at 200 + j, short = 0.5 sqrt((14-j)/15), long = 0.5 sqrt((59-j)/60);
    # short >= 0.6 long  <=>  j <= 9.55, so the last gated tick is 209 (the steady-ratio rule), while
    # the threshold alone (short > 0.1 <=> j <= 13) would keep it to 213.
    vel = _step_signal(0.5)
    pres = np.ones_like(vel, dtype=bool)
    cfg = DiagnoserConfig()
    want = np.zeros(len(vel), dtype=bool)
    want[100:210] = True
    np.testing.assert_array_equal(_gate_both(cfg, vel, pres), want)
    want_no_ratio = np.zeros(len(vel), dtype=bool)
    want_no_ratio[100:214] = True
    np.testing.assert_array_equal(_gate_both(DiagnoserConfig(steady_ratio=0.0), vel, pres), want_no_ratio)


def test_gate_warm_up_starts_only_after_a_rest():
    # warm-up 5 ticks: the bout at 100 is gated from 105; a 10-tick pause (< rest_s 0.5 s: 30 ticks) does not
    # restart the warm-up, a 40-tick one does. No steady-ratio rule, so the gate follows the threshold.
    cfg = DiagnoserConfig(warmup_s=5 / 60, steady_ratio=0.0, gate_window_s=1 / 60)  # short window: 1 tick
    x = np.zeros(300)
    x[100:150] = 0.5
    x[160:200] = 0.5  # after a 10-tick pause
    x[240:280] = 0.5  # after a 40-tick pause
    vel = np.repeat(x[:, None], 4, axis=1)
    got = _gate_both(cfg, vel, np.ones_like(vel, dtype=bool))
    want = np.zeros(300, dtype=bool)
    want[105:150] = True
    want[160:200] = True
    want[245:280] = True
    np.testing.assert_array_equal(got, want)


def test_gate_a_rest_of_exactly_rest_s_restarts_the_warm_up():
    """The boundary (a mutant ``>`` for ``>=`` survived the suite, issue 32): 29 ticks without motion keep the
    bout, exactly ``rest_s`` (30 ticks) start a new one, whose first ``warmup_s`` are not evidence."""
    cfg = DiagnoserConfig(warmup_s=5 / 60, steady_ratio=0.0, gate_window_s=1 / 60, rest_s=0.5)
    x = np.zeros(300)
    x[100:150] = 0.5
    x[179:200] = 0.5  # after a 29-tick pause: the same bout
    x[230:260] = 0.5  # after a 30-tick pause: a new bout
    vel = np.repeat(x[:, None], 4, axis=1)
    got = _gate_both(cfg, vel, np.ones_like(vel, dtype=bool))
    want = np.zeros(300, dtype=bool)
    want[105:150] = True
    want[179:200] = True
    want[235:260] = True
    np.testing.assert_array_equal(got, want)


def test_gate_averages_only_the_limbs_with_records():
    # one limb moving, the other three without records: the mean RMS is that limb's; with the other
    # three present and still it is a quarter (0.5 sqrt(1/15) / 4 = 0.032 < 0.1 at the first tick).
    x = _step_signal(0.5)
    vel = np.zeros_like(x)
    vel[:, 0] = x[:, 0]
    alone = np.zeros_like(vel, dtype=bool)
    alone[:, 0] = True
    cfg = DiagnoserConfig(steady_ratio=0.0)
    g_alone = _gate_both(cfg, vel, alone)
    g_all = _gate_both(cfg, vel, np.ones_like(vel, dtype=bool))
    assert g_alone[100] and not g_all[100]
    # four present limbs: 0.5 sqrt(k/15) / 4 > 0.1 <=> k > 9.6, so on at the 10th moving tick
    assert not g_all[108] and g_all[109]


# ------------------------------------------------------------------ the normaliser
def test_normaliser_judges_each_limb_against_its_intact_scores():
    rng = np.random.default_rng(0)
    lf, rb = Limb.LF, Limb.RB
    x = np.exp(rng.normal(1.0, 0.5, size=2000))
    n = LogScoreNormaliser(evidence_clip=5.0).fit({lf: x, rb: x[:5]}, {rb: (2.0, 1.0)})
    eps = 1e-3 * float(np.median(x))
    lx = np.log(x + eps)
    assert n.eps_[lf.code] == pytest.approx(eps)
    assert n.mu_[lf.code] == pytest.approx(lx.mean()) and n.sd_[lf.code] == pytest.approx(lx.std())
    # RB: five samples are too few, the detector's statistics give a log-normal of mean 2, std 1
    assert n.mu_[rb.code] == pytest.approx(math.log(2.0))
    assert n.sd_[rb.code] == pytest.approx(math.sqrt(math.log1p(0.25)))
    assert n.active_.tolist() == [lb in (lf, rb) for lb in ARRAY_ORDER]
    s = np.full((3, 4), np.nan)
    s[0, lf.code] = math.exp(n.mu_[lf.code]) - eps  # the mean log-score: z = 0
    s[1, lf.code] = math.exp(n.mu_[lf.code] + 2 * n.sd_[lf.code]) - eps  # two sd above: z = 2
    s[2, lf.code] = 1e9  # clipped
    z = n.transform(s)
    np.testing.assert_allclose(z[:, lf.code], [0.0, 2.0, 5.0], atol=1e-9)
    assert np.isnan(z[:, rb.code]).all()  # unscored stays unscored


def test_normaliser_state_round_trip():
    n = LogScoreNormaliser(3.0).fit({Limb.RF: np.linspace(0.1, 2.0, 50)}, {})
    m = LogScoreNormaliser.from_state(n.mu_.copy(), n.sd_.copy(), n.eps_.copy(), n.active_.tolist(), 3.0)
    s = np.abs(np.random.default_rng(1).normal(size=(20, 4)))
    np.testing.assert_array_equal(n.transform(s), m.transform(s))
    assert not hasattr(LogScoreNormaliser(), "mu_")  # fitted state only after fit


# ------------------------------------------------------------------ the evidence
def test_evidence_stream_matches_the_batch_features():
    rng = np.random.default_rng(2)
    T = 80
    z = rng.normal(size=(T, 4))
    z[rng.random((T, 4)) < 0.2] = np.nan
    gate = rng.random(T) < 0.7
    spans = (3, 10)
    X = evidence_features(z, gate, spans)
    ev = EvidenceState(len(spans))
    alpha = ewma_alphas(spans)
    for t in range(T):
        if gate[t]:
            ev.update(z[t], np.ones(4), alpha, np.full(4, np.inf))
        np.testing.assert_allclose(phi(ev.E).reshape(-1), X[t], atol=1e-12)
    # the first span's EWMA of limb 0 by hand, over its gated finite samples only
    e, a = 0.0, 2.0 / 4.0
    for t in range(T):
        if gate[t] and np.isfinite(z[t, 0]):
            e += a * (z[t, 0] - e)
    assert ev.E[0, 0] == pytest.approx(e)
    assert ev.n_upd[0] == int((gate & np.isfinite(z[:, 0])).sum())


def test_evidence_sums_and_flagged_share():
    ev = EvidenceState(1)
    thr = np.array([1.0, 1.0, np.inf, 1.0])
    for s in ([0.5, 2.0, 3.0, np.nan], [1.5, 2.0, 3.0, np.nan]):
        s = np.array(s)
        ev.update(np.where(np.isfinite(s), 0.0, np.nan), s, ewma_alphas((1,)), thr)
    got = ev.summary(np.array([True, True, True, False]))
    assert set(got) == {Limb.from_code(0), Limb.from_code(1), Limb.from_code(2)}
    assert got[Limb.from_code(0)].score == pytest.approx(1.0) and got[Limb.from_code(0)].flagged_share == 0.5
    assert got[Limb.from_code(1)].flagged_share == 1.0 and got[Limb.from_code(2)].flagged_share == 0.0


# ------------------------------------------------------------------ the classifier
def _blobs(seed: int = 0):
    rng = np.random.default_rng(seed)
    centres = {0: np.zeros(8), 1: np.r_[3.0, np.zeros(7)], 3: np.r_[0.0, 0.0, 3.0, np.zeros(5)]}
    X = np.concatenate([c + rng.normal(scale=0.5, size=(200, 8)) for c in centres.values()])
    y = np.repeat(list(centres), 200)
    return X, y


@pytest.mark.parametrize("kind", ["linear", "mlp"])
def test_classifier_alone(kind):
    X, y = _blobs()
    clf = EvidenceClassifier(kind, mlp_epochs=200).fit(X, y)
    assert clf.classes_ == [Verdict.N, Verdict.of(Limb.from_code(0)), Verdict.of(Limb.from_code(2))]
    # judged on fresh draws of the same blobs (another seed): samples the fit never saw
    Xh, yh = _blobs(seed=1)
    llr = clf.llr(Xh, clip=10.0)
    assert np.mean(llr[yh == 0] < 0) > 0.95 and np.mean(llr[yh > 0] > 0) > 0.95
    iso = clf.isolated_limbs(Xh[yh > 0])
    assert np.mean(iso + 1 == yh[yh > 0]) > 0.95
    again = EvidenceClassifier.from_state(clf.classes_, clf.coef_, clf.intercept_, clf.feat_mean_,
                                          clf.feat_scale_, clf.hidden_)
    np.testing.assert_array_equal(again.logits(X), clf.logits(X))
    assert again.kind == kind


def test_classifiers_are_independent_objects():
    """Out-of-fold calibration fits fresh classifiers: fitting one leaves another untouched."""
    X, y = _blobs()
    a = EvidenceClassifier("linear").fit(X, y)
    before = a.logits(X).copy()
    EvidenceClassifier("linear").fit(X[::2], y[::2])
    np.testing.assert_array_equal(a.logits(X), before)
    assert not hasattr(EvidenceClassifier(), "coef_")


# ------------------------------------------------------------------ the sequential test
def test_cusum_z_against_a_hand_computation():
    t = SequentialTest("cusum_z", k=0.0, h=5.0, z_clip=3.0, cusum_k=1.0)
    S = np.zeros(4)
    ok = np.array([True, True, True, False])
    seq = [[2.0, 0.0, 10.0, 99.0], [2.0, 0.0, 10.0, 99.0], [-5.0, 0.5, 10.0, 99.0], [10.0, 4.0, 10.0, 99.0]]
    # limb 0: 1, 2, max(2 - 3 - 1, 0) = 0 (-5 clipped to -3), 0 + 3 - 1 = 2
    # limb 2: clip(10) = 3 each tick: 2, 4, 6, 8; limb 3 not scored: stays 0
    want = [[1, 0, 2, 0], [2, 0, 4, 0], [0, 0, 6, 0], [2, 2, 8, 0]]
    for z, w in zip(seq, want, strict=True):
        S = t.step_z(S, np.where(ok, z, 0.0), ok)
        np.testing.assert_allclose(S, w)
    assert t.statistic(0.0, S) == pytest.approx(8 / 5) and t.alarm(0.0, S)
    # the statistic is capped at 10 h
    assert t.step_z(np.full(4, 49.5), np.full(4, 3.0), np.ones(4, bool)).tolist() == [50.0] * 4


def test_the_alarm_is_raised_above_h_not_at_it():
    """``statistic() > 1`` alarms, ``== 1`` does not (a mutant ``>=`` survived the suite, issue 32)."""
    for det in ("cusum_z", "learned"):
        t = SequentialTest(det, k=0.0, h=5.0, z_clip=3.0, cusum_k=1.0)
        at, above = (5.0, np.zeros(4)), (5.0 + 1e-9, np.zeros(4))
        if det == "cusum_z":
            at, above = (0.0, np.array([5.0, 0.0, 1.0, 0.0])), (0.0, np.array([5.0 + 1e-9, 0.0, 1.0, 0.0]))
        assert t.statistic(*at) == 1.0 and not t.alarm(*at)
        assert t.alarm(*above)


def test_learned_cusum_against_a_hand_computation():
    t = SequentialTest("learned", k=0.5, h=2.0, llr_clip=3.0)
    L = 0.0
    for llr, want in [(1.0, 0.5), (4.0, 3.0), (-10.0, 0.0), (2.0, 1.5)]:  # 4 -> 3 and -10 -> -3 clipped
        L = t.step_llr(L, llr)
        assert L == pytest.approx(want)
    assert not t.alarm(1.5, np.zeros(4)) and t.alarm(2.5, np.zeros(4))
    assert t.statistic(1.0, np.full(4, 100.0)) == pytest.approx(0.5)  # learned: L, not S


def test_cusum_peak_and_delay():
    assert cusum_peak([1.0, 2.0, -5.0, 3.0, 0.5], k=1.0) == pytest.approx(2.0)  # S: 0, 1, 0, 2, 1.5
    llr = np.array([0.0, np.nan, 1.0, 3.0, np.nan, 3.0, 3.0])
    damaged = np.array([False, False, True, True, True, True, True])
    # evidence ticks 0, 2, 3, 5, 6; onset at tick 2; k=1: L = 0, 0, 2, 4, 6; h=3: alarm at tick 5
    assert cusum_delay(llr, damaged, k=1.0, h=3.0) == 3.0
    assert cusum_delay(llr, damaged, k=1.0, h=100.0) == math.inf
    assert cusum_delay(llr, np.zeros(7, bool), k=1.0, h=3.0) == math.inf


# ------------------------------------------------------------------ the isolation lock
def _post(limb: Limb, p: float = 0.9) -> np.ndarray:
    post = np.full(4, (1.0 - p) / 3)
    post[limb.code] = p
    return post


def test_isolation_lock_hysteresis():
    lf, rf = Verdict.of(Limb.LF), Verdict.of(Limb.RF)
    lock = IsolationLock(confirm_ticks=3, unknown_below=0.5)
    assert lock.step(_post(Limb.LF), gate=True, alarmed=False, present_ok=True) is None  # no alarm: N rules
    seq = [(Limb.LF, True), (Limb.LF, True), (Limb.RF, True),  # the run of LF broken by RF
           (Limb.LF, True), (Limb.LF, False), (Limb.LF, True)]  # an ungated tick does not count
    for limb, gate in seq:
        v, _ = lock.step(_post(limb), gate=gate, alarmed=True, present_ok=True)
        assert v is Verdict.of(limb) and lock.locked is None
    v, conf = lock.step(_post(Limb.LF, 0.8), gate=True, alarmed=True, present_ok=True)  # the third LF in a row
    assert v is lf and lock.locked is lf and conf == pytest.approx(0.8)
    # locked: RF's overwhelming posterior, poor data, no alarm do not undo it; the confidence only grows
    assert lock.step(_post(Limb.RF, 0.99), True, True, True) == (lf, pytest.approx(0.8))
    assert lock.step(_post(Limb.LF, 0.95), True, False, False) == (lf, pytest.approx(0.95))
    assert lock.step(_post(Limb.LF, 0.99), False, True, True) == (lf, pytest.approx(0.95))  # ungated: held
    lock.release()
    assert lock.locked is None
    assert lock.step(_post(Limb.RF), True, True, True)[0] is rf


def test_isolation_unknown_and_poor_data():
    lock = IsolationLock(confirm_ticks=2, unknown_below=0.5)
    flat = np.full(4, 0.25)
    for _ in range(5):  # several limbs look lost: unknown, never locked
        assert lock.step(flat, True, True, True) == (Verdict.UNKNOWN, 0.75)
    assert lock.locked is None
    assert lock.step(_post(Limb.LB), True, True, False) == (Verdict.UNKNOWN, 0.0)  # data too poor
    assert isolate(np.zeros(4), 0.5) == (Verdict.UNKNOWN, 0.0)
    # the boundary (a mutant '<=' for '<' survived the suite, issue 32): a posterior of exactly unknown_below names
    # the limb; just under it is unknown
    assert isolate(np.array([0.5, 0.5 - 1e-9, 0.0, 0.0]), 0.5) == (Verdict.LF, 0.5)
    assert isolate(np.array([0.5 - 1e-9, 0.0, 0.0, 0.0]), 0.5)[0] is Verdict.UNKNOWN
    p = argmax_posterior(np.array([0.0, math.log(3.0), 5.0, 0.0]), np.array([True, True, False, False]))
    np.testing.assert_allclose(p, [0.25, 0.75, 0.0, 0.0])  # softmax over the active limbs only


# ------------------------------------------------------------------ the facade
def _fake_detector():
    thr = SimpleNamespace(train_mean=2.0, train_std=1.0, threshold=5.0)
    return SimpleNamespace(name="fake", limbs_=(Limb.LF, Limb.RF), thresholds_={Limb.LF: thr, Limb.RF: thr},
                           channels_=("a",))


def test_fitted_state_only_after_fit_and_stream_state_apart():
    from sklearn.exceptions import NotFittedError

    from limbwatch.diagnose import Diagnoser

    d = Diagnoser(_fake_detector())
    for name in ("mu_", "h_", "normaliser_", "classifier_", "sequential_", "fit_report_", "detection_"):
        assert not hasattr(d, name), name
    with pytest.raises(NotFittedError):
        d.to_dict()
    with pytest.raises(TypeError):
        d.fit([], [])  # val is keyword-only: the old fit(val, train) order cannot be used by mistake
    assert d.fit() is d  # no trials: the uncalibrated defaults
    assert d.fit_report_ == {"calibrated": False} and d.detection_ == "cusum_z" and d.h_ == 4 * 8.0
    assert d.active_.tolist() == [lb in (Limb.LF, Limb.RF) for lb in ARRAY_ORDER]
    assert d.mu_[Limb.LF.code] == pytest.approx(math.log(2.0))
    first = d.stream_state
    first.L = 3.0
    d.reset()
    assert d.stream_state is not first and d.stream_state.L == 0.0
    assert not any(k.endswith("_") and not k.startswith("_") for k in vars(first))  # no fitted names there
    again = Diagnoser.from_dict(_fake_detector(), d.to_dict())
    assert again.to_dict() == d.to_dict()


def test_calibrated_h_is_the_margin_over_the_peak_never_below_h_min():
    """``h = max(h_min, h_margin x peak)`` unless ``cusum_h`` is given (the floor's mutant survived, issue 32)."""
    from limbwatch.diagnose.sequential import calibrated_h

    cfg = DiagnoserConfig(h_margin=1.5, h_min=8.0)
    assert calibrated_h(cfg, 10.0) == 15.0
    assert calibrated_h(cfg, 2.0) == 8.0  # quiet intact trials: the floor, not 3.0
    assert calibrated_h(DiagnoserConfig(cusum_h=4.0), 100.0) == 4.0


def test_each_rule_reads_its_settings_as_its_own_frozen_dataclass_saved_with_the_config():
    import dataclasses
    import json

    from limbwatch.diagnose.ceiling import CeilingTest
    from limbwatch.diagnose.rules.ceiling import CeilingConfig
    from limbwatch.diagnose.rules.joint_signature import JointSignatureConfig
    from limbwatch.diagnose.rules.lock import LockConfig

    c = DiagnoserConfig(ceiling_bin_a=0.2, ceiling=False, rule_confidence=0.9, joint_signature_clip=2.0)
    part = c.part(CeilingConfig, "ceiling_")
    assert (part.on, part.bin_a, part.every_s) == (False, 0.2, c.ceiling_every_s)
    assert CeilingTest(**c.settings(part)).bin_a == 0.2
    assert c.part(JointSignatureConfig, "joint_signature_").clip == 2.0
    assert c.part(LockConfig, "").rule_confidence == 0.9
    with pytest.raises(dataclasses.FrozenInstanceError):
        part.bin_a = 1.0
    assert DiagnoserConfig.from_dict(json.loads(json.dumps(c.to_dict()))) == c
    with pytest.raises(ValueError, match="rule_confidence"):
        DiagnoserConfig(rule_confidence=1.5)
