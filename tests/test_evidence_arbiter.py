"""The evidence sources' contract, the arbiter on hand-computed cases, calibration on held-out trials, a noise
source's weight, the partner case, lock release and rate invariance (issue 27)."""

from __future__ import annotations

import dataclasses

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
    """On a held-out lost-limb trial the own limb's level of the two learned sources is the largest at the end."""
    det, diag, (tr, va, te) = fitted
    runs = _runs(diag, tr + va)
    for name in ("learned", "window"):
        src = SOURCES[name]().fit(runs)
        assert src.fitted
        right = 0
        faults = [r for r in _runs(diag, te) if not r.features.condition.is_intact]
        for r in faults:
            right += int(np.argmax(src.levels(r)[-1]) == r.features.condition.limb.code)
        assert right >= len(faults) - 1, name


@pytest.mark.parametrize("name", ["learned", "window"])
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
    a.active_, a.h_ = np.ones(4, bool), 0.5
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
    assert rep["kind"] == "evidence" and set(rep["weights"]) == set(CFG.evidence_sources)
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
