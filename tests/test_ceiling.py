"""The current ceiling (issue 13, the weak motor): a motor whose current is cut off below its mirror's.

The plateau share and the mirror ratio against a hand computation; the levels' round trip; then on the
Minitaur's physics (a small set of the pronk with weak motors, 24 s of gait so that the test's 10 s of
motion and 10 s of confirmation are in, simulator seeds 0 for the levels and 1 judged): every weak motor of
the judged seed named by its limb, no intact trial reaching a level; the Diagnoser's state saved and loaded;
and a motor gone weak mid-run named only when its intact past is forgotten.
"""

from __future__ import annotations

import numpy as np
import pytest

from limbwatch.dataset import load_dataset
from limbwatch.diagnose.ceiling import (CeilingLevels, CeilingTest, ceiling_run, ceiling_step, ceiling_trial_inputs,
                                      current_channels)
from limbwatch.limbs import FaultKind, Limb
from limbwatch.sim.dataset import FaultPreset, simulate_dataset

#: Eight intact trials and each limb's weak motor once, whole-trial, 24 s of gait (10 s of motion before the first
#: evaluation, then 10 s of confirmation).
WEAK = FaultPreset("weak-test", intact=8, per_limb_kind=1, midrun_per_kind=0, gait_s=(24.0, 24.0),
                   stand_s=(0.8, 0.8), kinds=(FaultKind.WEAK,))
#: The levels' seed needs only its intact trials: the same first eight trials of the plan (a fault preset lists
#: its intact trials first), without the four weak ones nothing read.
WEAK_LEVELS = FaultPreset("weak-test", intact=8, per_limb_kind=0, midrun_per_kind=0, gait_s=(24.0, 24.0),
                          stand_s=(0.8, 0.8), kinds=(FaultKind.WEAK,))


def _sine(T: int, amp: float, rate: float = 60.0) -> np.ndarray:
    return np.abs(amp * np.sin(2 * np.pi * 2.0 * np.arange(T) / rate))


def test_plateau_and_mirror_ratio_against_a_hand_computation():
    T, bin_a = 600, 0.1
    cur = np.zeros((T, 4, 1))
    for lb in Limb:
        cur[:, lb.code, 0] = _sine(T, 20.0)
    cur[:, Limb.LB.code, 0] = np.minimum(cur[:, Limb.LB.code, 0], 8.0)  # LB's motor clipped at 8 A
    hist = np.zeros((4, 1, 801))
    top = np.zeros((4, 1), dtype=np.int64)
    n, m = np.zeros(4), np.zeros(4)
    P, R, E = np.zeros((4, 1)), np.zeros((4, 1)), np.zeros(4)
    judged = np.ones(4, dtype=np.bool_)
    lv = np.ones(1)
    cap = np.full(1, 1e9)  # no driver limit in the way
    done = False
    for t in range(T):
        done = ceiling_step(cur[t], np.ones(4, np.bool_), hist, top, n, m, True, judged, bin_a, 5, 20, 600.0, 600,
                            1.0, cap, lv, lv, P, R, E)
    assert done == Limb.LB.code and n[0] == T  # evaluated: the limb with the largest statistic over 1
    for lb in Limb:
        x = cur[:, lb.code, 0]
        p995 = np.sort(x)[::-1][int(np.ceil(0.005 * T)) - 1]
        b = int(p995 / bin_a)
        share = np.mean((x >= (b - 5) * bin_a) & (x < (b + 1) * bin_a))
        assert P[lb.code, 0] == pytest.approx(share)
        mir = cur[:, lb.code ^ 2, 0]
        q = lambda v: (int(np.sort(v)[::-1][int(np.ceil(0.01 * T)) - 1] / bin_a) + 0.5) * bin_a  # noqa: E731
        assert R[lb.code, 0] == pytest.approx(q(mir) / q(x))
    assert np.nanargmax(E) == Limb.LB.code and P[Limb.LB.code, 0] > 5 * P[Limb.LF.code, 0]
    assert R[Limb.LB.code, 0] == pytest.approx(20.0 / 8.0, rel=0.02)
    # off the gate nothing is added
    assert ceiling_step(cur[0], np.ones(4, np.bool_), hist, top, n, m, False, judged, bin_a, 5, 20, 600.0, 600,
                        1.0, cap, lv, lv, P, R, E) == -2 and n[0] == T
    # a plateau at or above the cap (the driver's own limit, which intact motors reach) is no evidence: under a
    # 15 A cap LB's 8 A plateau counts, the other limbs' peaks at 20 A count 0
    hist2, top2, n2, m2 = np.zeros((4, 1, 801)), np.zeros((4, 1), dtype=np.int64), np.zeros(4), np.zeros(4)
    for t in range(T):
        ceiling_step(cur[t], np.ones(4, np.bool_), hist2, top2, n2, m2, True, judged, bin_a, 5, 20, 600.0, 600, 1.0,
                     np.full(1, 15.0), lv, lv, P, R, E)
    assert P[Limb.LB.code, 0] > 0.1 and P[Limb.LF.code, 0] == 0.0


def test_levels_round_trip_and_refuse_damage():
    rng = np.random.default_rng(0)
    rows = []
    for _ in range(2):
        T = 900
        cur = np.stack([_sine(T, 20.0 + rng.normal(0, 0.5)) + rng.normal(0, 0.2, T) for _ in range(4)], axis=1)[:, :, None]
        rows.append((np.abs(cur), np.ones((T, 4), bool), np.ones(T, bool), np.ones(T, bool), 60.0))
    ct = CeilingTest(min_motion_s=5.0).fit(rows, np.ones(4, bool), ["current_A"])
    lv = ct.levels_
    assert lv is not None and lv.level_p[0] == pytest.approx(ct.margin * lv.peak_p[0]) and lv.level_r[0] > 1.0
    back = CeilingTest.from_state(ct.to_state())
    assert back.levels_ == lv
    bad = ct.to_state()
    bad["levels"]["level_r"] = [0.0]
    with pytest.raises(ValueError):
        CeilingTest.from_state(bad)
    assert CeilingTest().fit(rows, np.ones(4, bool), []).levels_ is None  # no current channel


def _inputs(folder):
    ds = load_dataset(folder)
    out = []
    for info in ds.labeled():
        g = ds.load(info).grid()
        names = [c.name for c in g.channels]
        cur, pres = ceiling_trial_inputs(g.values, g.present, g.limbs, names, current_channels(names))
        from limbwatch.motion import in_motion

        out.append((info, cur, pres, in_motion(g), g.rate_hz))
    return out


@pytest.fixture(scope="module")
def weak_sets(tmp_path_factory):
    base = tmp_path_factory.mktemp("weak")
    return (_inputs(simulate_dataset(base / "s0", preset=WEAK_LEVELS, seed=0, jobs=2)),
            _inputs(simulate_dataset(base / "s1", preset=WEAK, seed=1, jobs=2)))


def test_every_weak_minitaur_motor_of_another_seed_is_named_and_no_intact_trial_fires(weak_sets):
    fit_on, judged = weak_sets
    intact = [(c, p, m, np.ones(len(m), bool), r) for info, c, p, m, r in fit_on if info.condition.is_intact]
    ct = CeilingTest().fit(intact, np.ones(4, bool), ["current_alpha_A", "current_beta_A"])
    assert ct.levels_ is not None
    named = {}
    for info, cur, pres, moving, _ in judged:
        st = ct.state()
        first = None
        for t in range(cur.shape[0]):
            st.cur[:], st.pres[:] = cur[t], pres[t]
            lb = ct.step(st, np.ones(4, bool), bool(moving[t]))
            first = lb if first is None else first
        named[info.name] = (info.condition, first)
    for cond, first in named.values():
        if cond.is_intact:
            assert first is None, named
        else:
            assert first is cond.limb, named


def test_the_diagnoser_saves_and_loads_it(a1_rules_model):
    from limbwatch.diagnose.diagnoser import Diagnoser
    from limbwatch.errors import ModelError
    from limbwatch.workflow.model import Model

    d = Model.load(a1_rules_model).diagnoser
    # the test's A1 trials are 2.5 s of gait, short of the ceiling's 10 s: it has no levels there; fitted here
    assert d.ceiling_ is None and d.fit_report_["ceiling"] is None
    chans = ("hip_current_A", "thigh_current_A", "calf_current_A")
    rng = np.random.default_rng(3)
    T = 800
    cur = np.abs(rng.normal(10.0, 3.0, (T, 4, 3)))
    d.ceiling_ = CeilingTest(min_motion_s=1.0).fit([(cur, np.ones((T, 4), bool), np.ones(T, bool), np.ones(T, bool),
                                                     500.0)], np.ones(4, bool), chans)
    assert d.ceiling_.levels_.channels == chans
    state = d.to_dict()
    assert Diagnoser.from_dict(d.detector, state).ceiling_.levels_ == d.ceiling_.levels_
    state["state"].pop("ceiling")
    assert Diagnoser.from_dict(d.detector, state).ceiling_ is None  # an older folder
    bad = d.to_dict()
    bad["state"]["ceiling"]["levels"]["rate_hz"] = -1
    with pytest.raises(ModelError, match="current ceiling"):
        Diagnoser.from_dict(d.detector, bad)


def test_it_fires_after_confirm_evaluations_in_a_row_and_the_kind_then_holds_weak():
    from limbwatch.diagnose.rules.ceiling import with_ceiling as _with_ceiling
    from limbwatch.diagnose.stream_state import StreamState

    T = 1200
    cur = np.zeros((T, 4, 1))
    for lb in Limb:
        cur[:, lb.code, 0] = _sine(T, 20.0)
    cur[:, Limb.RF.code, 0] = np.minimum(cur[:, Limb.RF.code, 0], 8.0)
    ct = CeilingTest(min_motion_s=2.0, every_s=0.5, confirm=3)
    ct.levels_ = CeilingLevels(channels=("current_A",), cap_a=(1e9,), level_p=(0.2,), level_r=(1.5,), peak_p=(0.1,),
                               peak_r=(1.2,), rate_hz=60.0)
    ct._set()
    st = ct.state()
    fired = None
    for t in range(T):
        st.cur[:], st.pres[:] = cur[t], True
        lb = ct.step(st, np.ones(4, bool), True)
        if lb is not None:
            fired = (t, lb)
            break
    # the first evaluation at 2 s (tick 119), then every 30 ticks: the third in a row fires
    assert fired == (119 + 2 * 30, Limb.RF)
    # the kind: weak joined in when the ceiling locked the named limb in, and only then
    from limbwatch.diagnose.config import DiagnoserConfig
    from limbwatch.diagnose.gate import MotionGate
    from limbwatch.trial import MINITAUR_MOTION
    from limbwatch.verdict import Verdict

    ss = StreamState(DiagnoserConfig(), MotionGate(DiagnoserConfig(), 60.0, MINITAUR_MOTION))
    ss.ceil = st
    st.fired = Limb.RF
    kinds = (FaultKind.LOST, FaultKind.LOCKED, FaultKind.WEAK)
    assert _with_ceiling((FaultKind.LOST,), ss, Verdict.RF, kinds) == (FaultKind.LOST,)  # not locked by it
    st.locked = True
    assert _with_ceiling((FaultKind.LOST,), ss, Verdict.RF, kinds) == (FaultKind.LOST, FaultKind.WEAK)
    assert _with_ceiling((FaultKind.LOST,), ss, Verdict.LF, kinds) == (FaultKind.LOST,)  # another limb
    assert _with_ceiling((FaultKind.LOST,), ss, Verdict.RF, (FaultKind.LOST,)) == (FaultKind.LOST,)


def test_batch_and_stream_agree_with_the_ceiling_on(a1_rules_model, train_f, judged_f):
    """The A1 test trials are too short for the default 10 s: the ceiling is fitted here with 1 s on the training
    seed's intact trials, then a judged weak trial runs through the Diagnoser in batch and tick by tick."""
    from limbwatch.diagnose.rules._runs import before_fault as _before_fault
    from limbwatch.diagnose.kind import trial_kind
    from limbwatch.diagnose.trace import VERDICT_CODE
    from limbwatch.workflow.model import Model

    d = Model.load(a1_rules_model).diagnoser
    chans = ("hip_current_A", "thigh_current_A", "calf_current_A")
    rows = []
    for f in train_f:
        if f.condition.is_intact:
            g = f.grid
            cur, pres = ceiling_trial_inputs(g.values, g.present, g.limbs, [c.name for c in g.channels], chans)
            rows.append((cur, pres, d.gate_of(f), _before_fault(f), g.rate_hz))
    d.ceiling_ = CeilingTest(min_motion_s=1.0, every_s=0.1, confirm=2).fit(rows, d.normaliser_.active_, chans)
    assert d.ceiling_ is not None and d.ceiling_.levels_ is not None
    d.reset()
    fired = 0
    for f in [f for f in judged_f if trial_kind(f) is FaultKind.WEAK]:
        batch = d.diagnose_trial(f).trace.verdict
        d.set_stream_layout(f.grid.channels, f.grid.motion, f.grid.rate_hz)
        stream = np.array([VERDICT_CODE[d.update_one(t).verdict] for t in f.grid.ticks()])
        assert np.array_equal(batch, stream), f.name
        fired += d.stream_state.ceil.fired is not None
    assert fired >= 1  # the comparison saw the ceiling fire
    d.reset()


def _noisy_sines(rng, T: int, rate: float = 60.0) -> np.ndarray:
    """(T, 4, 1) |current| of four legs in a gait at 2 Hz, each with its own amplitude near 20 A and noise."""
    t = np.arange(T) / rate
    return np.stack([np.abs((20.0 + rng.normal(0, 0.5)) * np.sin(2 * np.pi * 2.0 * t + rng.uniform(0, 6.3))
                            + rng.normal(0, 0.3, T)) for _ in range(4)], axis=1)[:, :, None]


def test_a_motor_gone_weak_mid_run_is_named_only_when_the_past_is_forgotten():
    """RF's motor is clipped at 8 A from 20 s of a 60 s gait. Counted since the stream began, its 20 s of intact
    peaks keep its top where the others' is: never named. Forgotten at a 3 s half-life, it is named once its
    intact past weighs under its top percent (about six half-lives) and the confirmation (10 s) has passed,
    within 35 s of the onset; and the compiled trial loop agrees with the stream's step tick for tick."""
    rng = np.random.default_rng(7)
    T, onset = 3600, 1200
    fit_rows = [(c, np.ones((T, 4), bool), np.ones(T, bool), np.ones(T, bool), 60.0)
                for c in (_noisy_sines(rng, T) for _ in range(6))]
    judged = _noisy_sines(rng, T)
    judged[onset:, Limb.RF.code, 0] = np.minimum(judged[onset:, Limb.RF.code, 0], 8.0)
    fresh_intact = [_noisy_sines(rng, T) for _ in range(4)]
    first = {}
    for hl in (None, 3.0):
        ct = CeilingTest(half_life_s=hl).fit(fit_rows, np.ones(4, bool), ["current_A"])
        assert ct.levels_ is not None
        st, fired = ct.state(), None
        for t in range(T):
            st.cur[:], st.pres[:] = judged[t], True
            lb = ct.step(st, np.ones(4, bool), True)
            if lb is not None and fired is None:
                fired = (t, lb)
        first[hl] = fired
        lv = ct.levels_
        _, _, ft, fl = ceiling_run(judged, np.ones((T, 4), bool), np.ones(T, bool), np.ones(4, bool), *ct._args(60.0),
                                   np.asarray(lv.cap_a), np.asarray(lv.level_p), np.asarray(lv.level_r), ct.confirm,
                                   ct.n_bins)
        assert (ft, fl) == ((-1, -1) if fired is None else (fired[0], fired[1].code))
        # and no fresh intact trial (drawn after the judged one: never fitted on) fires
        for c in fresh_intact:
            assert ceiling_run(c, np.ones((T, 4), bool), np.ones(T, bool), np.ones(4, bool), *ct._args(60.0),
                               np.asarray(lv.cap_a), np.asarray(lv.level_p), np.asarray(lv.level_r), ct.confirm,
                               ct.n_bins)[2] == -1
    assert first[None] is None
    assert first[3.0] is not None and first[3.0][1] is Limb.RF and onset + 900 < first[3.0][0] < onset + 2100


def test_an_older_folder_without_a_half_life_counts_since_the_start():
    ct = CeilingTest(half_life_s=3.0)
    state = ct.to_state()
    assert state["half_life_s"] == 3.0 and CeilingTest.from_state(state).half_life_s == 3.0
    state.pop("half_life_s")
    assert CeilingTest.from_state(state).half_life_s is None
    with pytest.raises(ValueError):
        CeilingTest(half_life_s=0.0)


@pytest.mark.parametrize("over_learned", [True, False])
def test_the_ceiling_replaces_only_a_limb_the_learned_isolation_locked(a1_rules_model, over_learned):
    """The learned isolation's run of ticks locks a limb in; the ceiling naming another limb replaces it (the
    per-sample detectors name a weak A1 knee's diagonal partner), unless ``over_learned`` is off. A limb locked in
    by rules 8-9 or the controller (``lock_in``) stays, and so does the same limb."""
    from types import SimpleNamespace

    from limbwatch.diagnose.gate import MotionGate
    from limbwatch.diagnose.stream_state import StreamState
    from limbwatch.trial import MINITAUR_MOTION
    from limbwatch.verdict import Verdict
    from limbwatch.workflow.model import Model

    d = Model.load(a1_rules_model).diagnoser
    d.ceiling_ = CeilingTest(over_learned=over_learned)
    fire = lambda limb: d._fire(SimpleNamespace(fired=None), limb, unless_locked=True,  # noqa: E731
                                over_learned=d.ceiling_.over_learned)

    def learned_lock(limb):
        d._state = StreamState(d.config, MotionGate(d.config, 60.0, MINITAUR_MOTION))
        post = np.zeros(4)
        post[limb.code] = 1.0
        for _ in range(d.config.ticks(60.0).confirm):
            d._state.lock.step(post, True, True, True)
        assert d._state.lock.locked is Verdict.of(limb) and not d._state.lock.by_rule
        return d._state.lock

    lock = learned_lock(Limb.LF)
    assert fire(Limb.RB) is over_learned
    assert lock.locked is (Verdict.RB if over_learned else Verdict.LF)
    assert lock.by_rule is over_learned
    lock = learned_lock(Limb.LF)
    assert not fire(Limb.LF) and lock.locked is Verdict.LF  # the same limb: nothing changes
    lock = learned_lock(Limb.LF)
    lock.lock_in(Verdict.LB, 1.0)  # a rule, or the controller's tripod
    assert lock.by_rule and not fire(Limb.RB) and lock.locked is Verdict.LB
    lock.release()
    assert lock.locked is None and not lock.by_rule


def test_an_older_folder_without_the_policy_yields_to_every_lock():
    state = CeilingTest().to_state()
    assert state["over_learned"] is True and CeilingTest.from_state(state).over_learned
    state.pop("over_learned")
    assert CeilingTest.from_state(state).over_learned is False
