"""The evidence sources' contract, the arbiter on hand-computed cases, calibration on held-out trials, a noise
source's weight, the partner case, lock release and rate invariance (issue 27)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from limbwatch.detect.features import TrialFeatures
from limbwatch.diagnose.arbiter import ArbiterConfig, StackedArbiter, design, softmax
from limbwatch.diagnose.diagnoser import Diagnoser, DiagnoserConfig
from limbwatch.diagnose.sources import SOURCES, Run
from limbwatch.diagnose.sources.base import EvidenceSource
from limbwatch.diagnose.sources.window import WindowConfig, WindowSource
from limbwatch.limbs import Condition
from limbwatch.verdict import Verdict

CFG = DiagnoserConfig(arbiter="evidence", classifier="linear")


@pytest.fixture(scope="module")
def split(tmp_path_factory):
    import helpers

    return helpers.synthetic_split(tmp_path_factory.mktemp("arbiter") / "data", seed=3, duration_s=12.0,
                                   trials_per_condition={Condition.N: 6, Condition.LF: 3, Condition.RF: 3,
                                                         Condition.LB: 3, Condition.RB: 3}, midrun_per_fault=1)[1]


@pytest.fixture(scope="module")
def fitted(split):
    from limbwatch.workflow.defaults import DEFAULT_MODEL
    from limbwatch.workflow.training import detector_for

    tr, va, te = split
    det = detector_for(DEFAULT_MODEL, quick=True)
    det.fit(tr, va)
    return det, Diagnoser(det, CFG).fit(tr, val=va), (tr, va, te)


def _runs(diag, trials):
    out = []
    for f in trials:
        s, g = diag.trial_scores(f)
        out.append(Run(f, s, g, diag.normaliser_.transform(s)))
    return out


# ---------------------------------------------------------------------------------------------- the contract
@pytest.mark.parametrize("name", sorted(SOURCES))
def test_every_source_keeps_the_contract(fitted, name):
    det, diag, (tr, va, te) = fitted
    runs = _runs(diag, tr + va)
    src = SOURCES[name]().fit(runs)
    assert isinstance(src, EvidenceSource) and src.name == name
    assert dataclasses.is_dataclass(src.config) and type(src.config).__dataclass_params__.frozen
    # every window, span and hold of a source is in seconds
    for f in dataclasses.fields(src.config):
        if any(w in f.name for w in ("span", "window", "hold", "half_life", "every", "motion")):
            assert f.name.endswith("_s"), f.name
    judged = _runs(diag, te)[0]
    lv = src.levels(judged)
    inc = src.increments(judged)
    assert lv.shape == inc.shape == (judged.features.grid.n_ticks, 4)
    assert np.isfinite(lv).all()
    np.testing.assert_allclose(np.cumsum(inc, axis=0), lv, atol=1e-9)  # the increments sum to the level
    back = type(src).from_json(__import__("json").loads(__import__("json").dumps(src.to_json())))
    assert back.get_params() == src.get_params()
    np.testing.assert_allclose(back.levels(judged), lv, atol=1e-12)


def test_the_learned_and_window_sources_carry_evidence_on_faults(fitted):
    """On a held-out lost-limb trial the own limb's level of the learned and window sources is the largest at the
    end."""
    det, diag, (tr, va, te) = fitted
    runs = _runs(diag, tr + va)
    for name in ("learned", "window", "window_class"):
        src = SOURCES[name]().fit(runs)
        assert src.fitted
        right = 0
        faults = [r for r in _runs(diag, te) if not r.features.condition.is_intact]
        for r in faults:
            right += int(np.argmax(src.levels(r)[-1]) == r.features.condition.limb.code)
        assert right >= len(faults) - 1, name


@pytest.mark.parametrize("name", ["learned", "window", "window_class"])
def test_vectorised_levels_equal_the_tick_loop(fitted, name):
    det, diag, (tr, va, te) = fitted
    src = SOURCES[name]().fit(_runs(diag, tr + va))
    for r in _runs(diag, te)[:2]:
        np.testing.assert_allclose(src.levels(r), EvidenceSource.levels(src, r), atol=1e-7)


# ---------------------------------------------------------------------------------------------- the arbiter
def _arbiter(theta, names=("a", "b"), temperature=1.0, **cfg) -> StackedArbiter:
    a = StackedArbiter(ArbiterConfig(**cfg))
    a.names_, a.scale_ = tuple(names), np.ones(len(names))
    a.theta_, a.temperature_ = np.asarray(theta, float), float(temperature)
    a.active_, a.h_, a.k_ = np.ones(4, bool), 0.5, 0.0
    return a


def test_two_sources_known_weights_give_the_hand_computed_posterior():
    # source a: own weight 1; source b: own 2 and diagonal-partner -1; bias -1; temperature 2
    theta = np.zeros(9)
    theta[0], theta[4], theta[5], theta[8] = 1.0, 2.0, -1.0, -1.0
    arb = _arbiter(theta, temperature=2.0)
    e = np.array([[0.5, 0.0, 0.0, 0.0],    # a: LF
                  [0.0, 0.0, 1.0, 0.0]])   # b: RF (LB is its diagonal partner: codes 1 <-> 2)
    # logits: LF = -1 + 0.5; LB = -1 - 1 (RF's b through the partner weight); RF = -1 + 2; RB = -1; N = 0
    lg = np.array([0.0, -0.5, -2.0, 1.0, -1.0]) / 2.0
    want = np.exp(lg) / np.exp(lg).sum()
    np.testing.assert_allclose(arb.posterior(e), want, rtol=1e-12)
    np.testing.assert_allclose(arb.posterior_fast(e, np.zeros(5)), want, rtol=1e-12)


def _synthetic_levels(rng, n_trials, noise_source=True, sep=1.2):
    """Per trial (T, S, 4) levels: source 0 carries the faulty limb's evidence (a shift of ``sep`` on it and half
    on its diagonal partner, AR(1) noise), source 1 pure noise; labels 0 N or 1 + limb."""
    levels, labels = [], []
    for i in range(n_trials):
        c = i % 5
        T = 200
        e = np.zeros((T, 2 if noise_source else 1, 4))
        x = np.zeros(4)
        for t in range(T):
            x = 0.8 * x + rng.normal(0, 0.6, 4)
            e[t, 0] = x
        if c > 0:
            e[:, 0, c - 1] += sep
            e[:, 0, (c - 1) ^ 3] += sep / 2
        if noise_source:
            e[:, 1] = rng.normal(0, 1.0, (T, 4))
        levels.append(e)
        labels.append(np.full(T, c))
    return levels, labels


def test_a_noise_source_gets_about_zero_weight():
    rng = np.random.default_rng(0)
    lv, lb = _synthetic_levels(rng, 60)
    arb = StackedArbiter().fit(lv, lb, ("signal", "noise"), np.ones(4, bool), np.arange(60) % 4)
    w = arb.weights()
    assert w["signal"]["norm"] > 1.0
    assert w["noise"]["norm"] < 0.05 * w["signal"]["norm"]


def test_confidence_is_calibrated_on_held_out_trials():
    """Of the held-out ticks named at >= 0.9, at least 90 % are right (and there are such ticks)."""
    rng = np.random.default_rng(1)
    lv, lb = _synthetic_levels(rng, 80, sep=2.5)
    arb = StackedArbiter().fit(lv[:40], lb[:40], ("signal", "noise"), np.ones(4, bool), np.arange(40) % 4)
    p = np.concatenate([arb.posterior_rows(x) for x in lv[40:]])
    y = np.concatenate(lb[40:])
    conf, pred = p.max(axis=1), p.argmax(axis=1)
    hi = conf >= 0.9
    assert hi.sum() > 100
    assert (pred[hi] == y[hi]).mean() >= 0.9
    # and overall the mean confidence is close to the accuracy (no over-confidence)
    assert conf.mean() - (pred == y).mean() < 0.05


def test_equal_evidence_for_a_limb_and_its_diagonal_partner_is_never_a_confident_limb():
    theta = np.zeros(5)
    theta[0], theta[1], theta[4] = 2.0, 1.0, -1.0
    arb = _arbiter(theta, names=("a",))
    p = arb.posterior(np.array([[3.0, 0.0, 0.0, 3.0]]))  # LF and RB (codes 0, 3) the same
    assert p[1] == pytest.approx(p[4])
    assert p[1] < arb.config.name_above


# ------------------------------------------------------------------------------------- the Diagnoser's tick loop
class _Scripted(EvidenceSource):
    """A source whose level is a script of (time from, limb code, level) - for the decision rules alone."""

    name = "scripted"

    @dataclasses.dataclass(frozen=True)
    class config_class:
        pass

    def __init__(self, script):
        super().__init__()
        self.script, self.fitted_ = script, True

    def start(self, channels, rate_hz):
        return {"k": 0, "dt": 1.0 / rate_hz}

    def step(self, state, values, present, codes, gate, z):
        t = state["k"] * state["dt"]
        state["k"] += 1
        out = np.zeros(4)
        for t0, code, level in self.script:
            if t >= t0:
                out[:] = 0.0
                out[list(np.atleast_1d(code))] = level
        return out


def _scripted(diag, script, **cfg):
    d = Diagnoser.from_dict(diag.detector, diag.to_dict())
    theta = np.zeros(5)
    theta[0], theta[4] = 1.0, -2.0
    d.arbiter_ = _arbiter(theta, names=("scripted",), **cfg)
    d.sources_ = [_Scripted(script)]
    return d


def _moving(f: TrialFeatures) -> TrialFeatures:
    return f


def test_a_limb_and_its_partner_with_equal_evidence_give_unknown_not_a_limb(fitted):
    det, diag, (tr, va, te) = fitted
    f = next(x for x in te if x.condition.is_intact)
    d = _scripted(diag, [(0.0, (0, 3), 8.0)])  # LF and RB equally, strongly
    a = d.diagnose_trial(f)
    assert a.verdict is Verdict.UNKNOWN
    d1 = _scripted(diag, [(0.0, 0, 8.0)])  # LF alone
    assert d1.diagnose_trial(f).verdict is Verdict.LF


def test_a_lock_is_released_when_later_evidence_contradicts_it(fitted):
    det, diag, (tr, va, te) = fitted
    f = next(x for x in te if x.condition.is_intact)
    script = [(0.0, 0, 8.0), (6.0, 2, 8.0)]  # LF for 6 s, then RF
    released = _scripted(diag, script, release_s=1.0).diagnose_trial(f)
    held = _scripted(diag, script, release_s=1e6).diagnose_trial(f)
    assert held.verdict is Verdict.LF  # locked in at the start and never contradicted long enough
    assert held.alarm_time_ms is not None and held.alarm_time_ms <= f.grid.t0_ms + 1000.0 * f.grid.time_s[-1]
    assert released.verdict is Verdict.RF
    assert released.confidence > 0.9


def test_batch_and_stream_give_the_same_verdicts_and_the_json_round_trip_keeps_them(fitted):
    det, diag, (tr, va, te) = fitted
    assert diag.arbiter_ is not None
    back = Diagnoser.from_dict(det, __import__("json").loads(__import__("json").dumps(diag.to_dict())))
    assert type(back).__name__ == "EvidenceDiagnoser" and back.arbiter_ is not None
    for f in te[:3]:
        a = diag.diagnose_trial(f)
        b = back.diagnose_trial(f)
        assert a.verdict is b.verdict and a.confidence == pytest.approx(b.confidence)
        back.set_stream_layout(f.grid.channels, f.grid.motion, f.grid.rate_hz)
        out = [back.update_one(t) for t in f.grid.ticks()]
        np.testing.assert_allclose([o.confidence for o in out], a.trace.confidence, atol=1e-9)
        assert out[-1].verdict is a.verdict


def test_train_reports_which_sources_carry_weight(fitted):
    det, diag, _ = fitted
    rep = diag.fit_report_["arbiter"]
    # every configured source is weighed, but the robot window, left out (and said so) on these few trials
    assert "per feature" in rep["robot_window_source_off"]
    assert rep["kind"] == "evidence" and set(rep["weights"]) == set(CFG.evidence_sources) - {"robot_window"}
    assert "learned" in diag.carrying_weight() or "window" in diag.carrying_weight()
    # sources that cannot be fitted on these logs (no joint or current-ceiling channels) carry nothing
    for n, ok in rep["fitted"].items():
        if not ok:
            assert rep["weights"][n]["norm"] == 0.0


# ------------------------------------------------------------------------------------------- rate invariance
def _resampled(rate_hz: float) -> Run:
    """The same motion at ``rate_hz``: a pronk whose limb LF's amplitude halves at 6 s."""
    import helpers

    from limbwatch.detect.features import trial_features

    trial, moving = helpers.synthetic_trial(stand_s=1.0, pronk_s=10.0, rate_hz=rate_hz, seed=0)
    g = trial.grid(rate_hz)
    t = g.time_s - g.time_s[0]
    li = [lb.code for lb in g.limbs].index(0)
    g.values[t >= 7.0, li, 0] = 0.2 + 0.5 * (g.values[t >= 7.0, li, 0] - 0.2)
    gate = moving[:g.n_ticks].copy()
    f = TrialFeatures("rate", g, gate, np.zeros(g.n_ticks, bool), Condition.N)
    return Run(f, np.full((g.n_ticks, 4), np.nan), gate, np.full((g.n_ticks, 4), np.nan)), t, trial_features


@pytest.mark.parametrize("rate_hz", [100.0, 200.0, 500.0])
def test_the_window_source_and_the_alarm_follow_seconds_not_ticks(rate_hz):
    ref_run, ref_t, _ = _resampled(60.0)
    run, t, _ = _resampled(rate_hz)

    def fit_on_first_part(r, tt):
        f = r.features
        cut = tt < 6.0
        g = dataclasses.replace(f.grid, values=f.grid.values[cut], present=f.grid.present[cut],
                                time_s=f.grid.time_s[cut])
        ff = TrialFeatures("fit", g, f.motion[cut], f.damaged[cut], Condition.N)
        return WindowSource(WindowConfig(min_samples=5)).fit([Run(ff, r.scores[cut], r.gate[cut], r.z[cut])])

    src_ref, src = fit_on_first_part(ref_run, ref_t), fit_on_first_part(run, t)
    lv_ref, lv = src_ref.levels(ref_run), src.levels(run)
    for at in (4.0, 7.5, 8.5, 10.0):
        a = lv_ref[np.searchsorted(ref_t, at), 0]
        b = lv[np.searchsorted(t, at), 0]
        assert abs(a - b) < 0.6, (at, a, b)
    # the window (1 s) has taken the change in at the same second whatever the rate
    after_ref, after = ref_t >= 6.5, t >= 6.5
    top = 0.5 * lv_ref[after_ref, 0].max()
    cross_ref = ref_t[after_ref][np.argmax(lv_ref[after_ref, 0] > top)]
    cross = t[after][np.argmax(lv[after, 0] > top)]
    assert top > 0.5 and 7.0 <= cross_ref <= 8.0 and abs(cross - cross_ref) < 0.1, (top, cross_ref, cross)
    # the sequential test integrates nat-seconds: the same llr for the same seconds gives the same statistic
    from limbwatch.diagnose.arbiter import cusum_peak

    assert cusum_peak(np.full(int(2 * rate_hz), 1.0), 1 / rate_hz, 0.0) == pytest.approx(
        cusum_peak(np.full(120, 1.0), 1 / 60, 0.0), rel=1e-9)


# ------------------------------------------------------------------- folds, naming and the compiled decision
def test_small_calibration_sets_leave_one_trial_out_and_large_ones_fold_stratified():
    from limbwatch.diagnose.evidence_diagnoser import calibration_folds

    classes = [0] * 4 + [1, 1, 1, 2, 2, 3, 3, 3, 4, 4]
    np.testing.assert_array_equal(calibration_folds(classes, 4, 30), np.arange(14))  # one trial per fold
    big = [0] * 16 + [1] * 18 + [2] * 18 + [3] * 18 + [4] * 18
    f = calibration_folds(big, 4, 30, seed=5)
    assert sorted(set(f.tolist())) == [0, 1, 2, 3]
    for c in range(5):  # every fold holds a class's trials in equal shares (at most one apart)
        counts = np.bincount(f[np.asarray(big) == c], minlength=4)
        assert counts.max() - counts.min() <= 1, (c, counts)
    assert np.bincount(f).max() - np.bincount(f).min() <= 1
    np.testing.assert_array_equal(f, calibration_folds(big, 4, 30, seed=5))  # seeded


def test_a_limb_is_named_by_its_share_of_the_fault_posterior():
    from limbwatch.diagnose.arbiter import named_limb

    # an alarm with N still at 0.5: LF holds 0.3 of the 0.5 fault mass (60 %) -> named
    assert named_limb(np.array([0.5, 0.3, 0.1, 0.05, 0.05]), 0.5) == 0
    # LF and LB share the fault mass: neither is named
    assert named_limb(np.array([0.2, 0.35, 0.35, 0.05, 0.05]), 0.5) == -1
    # RB holds 0.45 of 0.9 (exactly a half) -> named; spread over four limbs -> not
    assert named_limb(np.array([0.1, 0.15, 0.15, 0.15, 0.45]), 0.5) == 3
    assert named_limb(np.array([0.1, 0.25, 0.2, 0.2, 0.25]), 0.5) == -1


def test_the_compiled_decision_confirms_locks_and_releases_by_gated_seconds():
    """A posterior scripted through the arbiter's weights: LF for 0.5 s, then RF; hand-counted ticks."""
    from limbwatch.diagnose.arbiter import ST_ALARMED, ST_L, ST_LOCKED, arbiter_tick, decision_state

    theta = np.zeros(5)
    theta[0] = 1.0  # logit_j = level_j
    arb = _arbiter(theta, names=("a",), confirm_s=0.2, release_s=0.3)
    M, bias, active, temp = arb.compiled()
    st, p, dt = decision_state(), np.zeros(5), 0.1
    c = arb.config
    h = 0.5

    def tick(level, gate=True):
        arbiter_tick(np.asarray([level], float), M, bias, active, temp, p, st, gate, dt, arb.k_,
                     c.llr_clip_nats, h, c.name_above, c.confirm_s, c.release_s)

    lf = [8.0, 0.0, 0.0, 0.0]
    tick(lf)  # llr = log(e^8 + 3) - 0 ~ 8.0: L = 0.8 > h -> alarmed, LF named for 0.1 s
    assert st[ST_L] == pytest.approx(0.1 * np.log(np.exp(8.0) + 3.0), rel=1e-12)
    assert st[ST_ALARMED] == 1.0 and st[ST_LOCKED] == -1.0
    tick(lf, gate=False)  # off the gate nothing moves
    assert st[ST_LOCKED] == -1.0
    tick(lf)  # 0.2 s named: locked
    assert st[ST_LOCKED] == 0.0
    rf = [0.0, 0.0, 8.0, 0.0]
    tick(rf)
    tick(rf)
    assert st[ST_LOCKED] == 0.0  # 0.2 s of contrary evidence: held
    tick(lf)  # the lock's own limb again: the contrary count starts over
    tick(rf)
    tick(rf)
    assert st[ST_LOCKED] == 0.0
    tick(rf)  # 0.3 s in a row: released
    assert st[ST_LOCKED] == -1.0
    tick(rf)
    tick(rf)  # RF named for 0.2 s: locked
    assert st[ST_LOCKED] == 2.0
    np.testing.assert_allclose(p, arb.posterior(np.asarray([rf], float)), rtol=1e-12)


def test_a_source_without_weight_is_not_run_and_changes_nothing(fitted):
    det, diag, (tr, va, te) = fitted
    names = list(diag.arbiter_.names_)
    zero = [i for i in range(len(names)) if not np.any(diag.arbiter_.theta_[4 * i:4 * i + 4])]
    assert zero  # the loss signature is never told a gait on logs: no weight
    calls = []
    src = diag.sources_[zero[0]]
    orig = type(src).step

    def spy(self, *a, **k):
        calls.append(1)
        return orig(self, *a, **k)

    f = next(x for x in te if not x.condition.is_intact)
    before = diag.diagnose_trial(f)
    type(src).step = spy
    try:
        after = diag.diagnose_trial(f)
    finally:
        type(src).step = orig
    assert not calls
    assert after.verdict is before.verdict and after.confidence == before.confidence


def test_the_diagnosers_confidence_is_calibrated_on_held_out_trials(fitted):
    """Over the held-out trials' gated ticks: of the verdicts naming a limb (or N) at confidence >= 0.9, at least
    90 % are right, and the named limbs are right at least as often as their mean confidence says, less 10 %."""
    det, diag, (tr, va, te) = fitted
    conf, right = [], []
    for f in te:
        a = diag.diagnose_trial(f)
        t = a.trace
        limb = 0 if f.condition.is_intact else 1 + f.condition.limb.code
        truth = np.where(f.damaged, limb, 0)
        codes = np.asarray([_trace_class(int(v)) for v in t.verdict])
        sel = t.gate & (codes >= 0)
        conf.append(t.confidence[sel])
        right.append(codes[sel] == truth[sel])
    conf, right = np.concatenate(conf), np.concatenate(right)
    hi = conf >= 0.9
    assert hi.sum() > 50
    assert right[hi].mean() >= 0.9
    assert right.mean() >= conf.mean() - 0.1


def _trace_class(code: int) -> int:
    """A trace's verdict code as a class (0 N, 1 + limb code), -1 for ``unknown``."""
    from limbwatch.diagnose.trace import TRACE_VERDICTS

    v = TRACE_VERDICTS[code]
    if v is Verdict.N:
        return 0
    return -1 if v.limb is None else 1 + v.limb.code


def test_the_alarm_level_is_read_from_the_levels_it_is_given():
    """``h`` = margin x the largest intact statistic of ``h_levels`` when given (the coarser folds' levels after
    leave-one-trial-out), of the out-of-fold ``levels`` otherwise."""
    rng = np.random.default_rng(2)
    lv, lb = _synthetic_levels(rng, 20, sep=2.0)
    intact = [lab == 0 for lab in lb]
    dts = [0.01] * 20
    base = StackedArbiter().fit(lv, lb, ("signal", "noise"), np.ones(4, bool), np.arange(20), dts, intact)
    louder = [x.copy() for x in lv]
    for x, it in zip(louder, intact):
        x[it, 0, 0] += 3.0  # the intact trials look like LF under the coarser folds
    h = StackedArbiter().fit(lv, lb, ("signal", "noise"), np.ones(4, bool), np.arange(20), dts, intact,
                             h_levels=louder)
    np.testing.assert_allclose(h.theta_, base.theta_)  # the weights do not read h_levels
    assert h.h_ > 2.0 * base.h_
    from limbwatch.diagnose.arbiter import cusum_peak

    peak = max(cusum_peak(h.llr(h.posterior_rows(x[it])), 0.01, h.k_) for x, it in zip(louder, intact) if it.any())
    assert h.h_ == pytest.approx(max(h.config.h_min_nat_s, h.config.h_margin * peak), rel=1e-9)


def test_a_rearmed_alarm_restarts_the_arbiters_test(fitted):
    """False alarms per hour re-arm the test after each alarm (``alarm_ticks``): the arbiter's statistic must start
    again from 0, else every tick after the first alarm counts as another one."""
    det, diag, (tr, va, te) = fitted
    assert diag.arbiter_ is not None
    for f in [x for x in te + va if not x.condition.is_intact]:
        s, g = diag.trial_scores(f)
        alarms = diag.alarm_ticks(f, s, g)
        if not alarms:
            continue
        a, again = diag._run(f, s, g, rearm=True)
        assert again == alarms
        assert all(a.trace.statistic[k] == 0.0 for k in alarms)  # restarted at each alarm
        gated_after = int(g[alarms[0]:].sum())
        assert len(alarms) <= gated_after // 2  # not one alarm per gated tick once the first is raised
        break
    else:
        pytest.fail("no fault trial alarmed")


def test_centred_levels_ignore_a_rise_on_every_limb_and_still_name_one_limb():
    """``centre``: evidence that rises on all four limbs alike (motion no calibration trial had) leaves the
    posterior where it was; without it the same rise reads as a fault. The compiled tick's matrix gives the
    design's numbers, and one limb's shift is still named."""
    rng = np.random.default_rng(7)
    lv, lb = _synthetic_levels(rng, 40)
    fold = np.arange(40) % 4
    plain = StackedArbiter().fit(lv, lb, ("signal", "noise"), np.ones(4, bool), fold)
    centred = StackedArbiter(ArbiterConfig(centre=True)).fit(lv, lb, ("signal", "noise"), np.ones(4, bool), fold)
    quiet = np.zeros((1, 2, 4))
    loud = quiet + np.array([3.0, 0.0])[None, :, None]  # every limb's signal up by 3 (about 3 sd)
    p_q, p_l = centred.posterior_rows(quiet), centred.posterior_rows(loud)
    np.testing.assert_allclose(p_l, p_q, atol=1e-12)
    assert plain.posterior_rows(loud)[0, 0] < 0.5 * plain.posterior_rows(quiet)[0, 0]  # the plain one alarms
    one = quiet.copy()
    one[0, 0, 2] = 3.0  # RF alone
    p = centred.posterior_rows(one)[0]
    assert int(np.argmax(p)) == 1 + 2 and p[3] > 0.5
    out = np.zeros(5)
    for x in (quiet, loud, one, rng.normal(0, 1, (1, 2, 4))):
        np.testing.assert_allclose(centred.posterior_fast(x[0], out), centred.posterior_rows(x)[0], atol=1e-12)


def test_the_tests_reference_is_chosen_on_the_calibration_faults_delays():
    """Intact motion with a sustained moderate rise (faster than the rest, say) drives a CUSUM with no reference
    far up, so ``h`` follows it and faults wait; the arbiter tries each ``k`` of ``llr_k_grid`` with ``h``
    recalibrated for it and keeps the one with the fewest missed faults, then the smallest delays (the rules'
    test's own choice): here a ``k`` > 0, a lower ``h`` and faults detected sooner than with ``k`` fixed at 0."""
    rng = np.random.default_rng(5)
    lv, lb = _synthetic_levels(rng, 40, sep=3.0)
    for i, (x, lab) in enumerate(zip(lv, lb)):
        if lab[0] > 0:  # a mid-run fault: intact for the first half
            j = lab[0] - 1
            x[:100, 0, j] -= 3.0
            x[:100, 0, j ^ 3] -= 1.5
            lab[:100] = 0
        elif i % 10 == 0:  # a sustained moderate rise on every limb over a whole intact trial
            x[:, 0] += 0.8
    intact = [lab == 0 for lab in lb]
    dts = [0.01] * len(lv)
    fold = np.arange(len(lv)) % 4
    fixed = StackedArbiter(ArbiterConfig(llr_k_nats=0.0)).fit(lv, lb, ("signal", "noise"), np.ones(4, bool), fold,
                                                                dts, intact)
    chosen = StackedArbiter().fit(lv, lb, ("signal", "noise"), np.ones(4, bool), fold, dts, intact)
    assert fixed.k_ == 0.0 and [g["k_nats"] for g in fixed.k_grid_] == [0.0]
    assert [g["k_nats"] for g in chosen.k_grid_] == list(chosen.config.llr_k_grid)
    g0 = chosen.k_grid_[0]
    assert g0["h_nat_s"] == pytest.approx(fixed.h_, rel=1e-9)  # the same test at k = 0
    best = next(g for g in chosen.k_grid_ if g["k_nats"] == chosen.k_)
    assert chosen.k_ > 0.0 and chosen.h_ < fixed.h_
    assert (best["missed"], best["p95_delay_s"]) <= (g0["missed"], g0["p95_delay_s"])
    assert best["median_delay_s"] < g0["median_delay_s"]
    key = lambda g: (g["missed"], g["p95_delay_s"], g["median_delay_s"])  # noqa: E731
    assert key(best) == min(key(g) for g in chosen.k_grid_)
    # the reference travels with the arbiter
    again = StackedArbiter.from_json(json.loads(json.dumps(chosen.to_json())))
    assert again.k_ == chosen.k_ and again.h_ == chosen.h_


def test_train_says_what_sets_the_alarm_level_and_warns_when_no_fault_is_caught(fitted):
    """The fit report names the intact calibration trial whose statistic sets ``h`` for the chosen ``k``, and
    ``train``'s log says it (and warns when no calibration fault is detected at that level)."""
    from limbwatch.workflow.training import FittedPair, log_calibration

    det, diag, (tr, va, te) = fitted
    arb = diag.fit_report_["arbiter"]
    names = {f.name for f in tr + va}
    chosen = [g for g in arb["k_grid"] if g["k_nats"] == arb["k_nats"]]
    assert len(chosen) == 1 and chosen[0]["h_set_by"] in names
    assert chosen[0]["h_nat_s"] == pytest.approx(diag.arbiter_.h_)
    lines = []
    log_calibration(FittedPair(det, diag, 0.0, 0.0), 1.0, lines.append)
    assert any(f"set by the intact motion of {chosen[0]['h_set_by']}" in ln for ln in lines)
    assert any("warning" in ln for ln in lines) == (chosen[0]["missed"] == chosen[0]["faults"])
    import copy

    blind = copy.copy(diag)
    blind.fit_report_ = copy.deepcopy(diag.fit_report_)
    for g in blind.fit_report_["arbiter"]["k_grid"]:
        g["missed"] = g["faults"]
    lines = []
    log_calibration(FittedPair(det, blind, 0.0, 0.0), 1.0, lines.append)
    assert any("warning" in ln and chosen[0]["h_set_by"] in ln for ln in lines)


def test_a_told_tripod_is_the_verdict_and_stays_locked_when_the_controller_then_stands(fitted):
    """Hard evidence first: told a tripod without RF, the verdict is RF at the told confidence and the weighed
    sources stand still; the controller then standing (told no tripod) does not undo it (only evidence against it
    over ``arbiter_release_s`` would; here half a second follows). A fresh stream forgets it."""
    from limbwatch.diagnose.sources.gait import GaitSource
    from limbwatch.verdict import Gait

    det, diag, (tr, va, te) = fitted
    f = next(x for x in te if x.condition.is_intact)
    told = GaitSource().config.told_confidence
    diag.set_stream_layout(f.grid.channels, f.grid.motion, f.grid.rate_hz)
    diag.reset()
    ticks = list(f.grid.ticks())
    diag.set_gait(Gait.PRONK)
    before = [diag.update_one(t).verdict for t in ticks[:60]]
    assert set(before) <= {Verdict.N}
    diag.set_gait(Gait.TRIPOD_NO_RF)
    levels = diag.stream_state.arb.levels.copy()
    during = [diag.update_one(t) for t in ticks[60:120]]
    assert {a.verdict for a in during} == {Verdict.RF} and all(a.confidence == told for a in during)
    np.testing.assert_array_equal(diag.stream_state.arb.levels, levels)  # the sources stood still
    diag.set_gait(Gait.STAND)
    after = [diag.update_one(t) for t in ticks[120:150]]
    assert {a.verdict for a in after} == {Verdict.RF} and all(a.confidence == told for a in after)
    diag.reset()
    assert diag.update_one(ticks[0]).verdict is Verdict.N
