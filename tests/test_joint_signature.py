"""The joint signature (issue 13): a limb whose knee carries no load, or one of whose joints does not move,
named from its own joints against the other limbs'.

The kernel's evidence against a hand computation and the fitted levels' round trip; then on A1 data (the
session's two small simulated sets of conftest.py, which the fault-kind tests use too: every limb x kind
once, whole-trial, four intact; seeds 0 for training and 1 judged): every lost, lower and locked limb of the judged seed named, where the Diagnoser
without the signature names fewer; batch and stream agree tick by tick; an older model folder loads
without it; and the Minitaur's logs, which have no joint channels, fit none.
"""

from __future__ import annotations

import numpy as np
import pytest

from limbwatch.diagnose.joint_signature import (JOINT_SIGNATURE_CHANNELS, JointSignatureTest, joint_signature_index,
                                                joint_step, joint_trial_inputs)
from limbwatch.diagnose.kind import trial_kind
from limbwatch.errors import ModelError
from limbwatch.limbs import FaultKind, Limb
from limbwatch.workflow.model import Model


def test_evidence_against_a_hand_computation():
    W, Q = 4, len(JOINT_SIGNATURE_CHANNELS)
    rng = np.random.default_rng(0)
    rows = [rng.uniform(0.5, 2.0, (4, Q)) for _ in range(W)]
    for r in rows:
        r[Limb.RB.code, 0] *= 0.02  # RB's knee carries almost nothing
    ring = np.zeros((W, 4, Q))
    S, E = np.zeros(4), np.zeros(4)
    judged = np.ones(4, dtype=np.bool_)
    level = np.array([0.2, 0.1, 0.1, 0.1])
    pos, count = 0, 0
    for k, r in enumerate(rows):
        pos, count, upd = joint_step(r, ring, pos, count, judged, True, np.log(level), 1.0, S, E)
        assert upd == (k == W - 1)  # no evidence before the window is full
    rms = np.sqrt(np.mean(np.stack(rows) ** 2, axis=0))  # (4, Q)
    for j in range(4):
        others = np.delete(np.arange(4), j)
        rel = rms[j] / rms[others].max(axis=0)
        want = float(np.clip(np.max(np.log(level / rel)), -1.0, 1.0))
        assert E[j] == pytest.approx(want)
        assert S[j] == pytest.approx(max(0.0, want))
    assert np.argmax(S) == Limb.RB.code and E[Limb.RB.code] == 1.0  # clipped
    # off the gate the ring moves and the CUSUM stands still
    S0 = S.copy()
    pos, count, upd = joint_step(rows[0], ring, pos, count, judged, False, np.log(level), 1.0, S, E)
    assert not upd and np.array_equal(S, S0)
    # a limb not judged is neither judged nor compared with
    judged[Limb.RB.code] = False
    joint_step(rows[1], ring, pos, count, judged, True, np.log(level), 1.0, S, E)
    assert S[Limb.RB.code] == 0.0 and np.isnan(E[Limb.RB.code])


def test_inputs_need_the_channels_and_hold_missing_records():
    limbs = (Limb.LF, Limb.LB, Limb.RF, Limb.RB)
    assert joint_trial_inputs(np.zeros((3, 4, 2)), np.ones((3, 4), bool), limbs, ["a", "b"]) is None
    names = ["x", *JOINT_SIGNATURE_CHANNELS]
    assert list(joint_signature_index(names)) == [1, 2, 3, 4]
    v = np.arange(3 * 4 * 5, dtype=float).reshape(3, 4, 5)
    pres = np.ones((3, 4), bool)
    pres[1, 0] = False  # LF without a record at tick 1: held from tick 0
    vals, p = joint_trial_inputs(v, pres, limbs, names)
    assert np.array_equal(vals[1, Limb.LF.code], v[0, 0, 1:]) and not p[1, Limb.LF.code]
    assert np.array_equal(vals[2, Limb.RB.code], v[2, 3, 1:])


def test_fit_levels_round_trip_and_refuse_damage():
    rng = np.random.default_rng(1)
    rate = 100.0
    trials = []
    for _ in range(3):
        T = 800
        vals = rng.uniform(0.8, 1.2, (T, 4, 4))
        trials.append((vals, np.ones(T, bool), np.ones(T, bool), rate))
    js = JointSignatureTest(window_s=0.2, hold_s=0.1).fit(trials, np.ones(4, bool))
    lv = js.levels_
    assert lv is not None and lv.rate_hz == rate and all(0 < x < 0.6 for x in lv.level)
    assert lv.h == pytest.approx(max(1.5 * lv.peak, 0.1 * rate))
    back = JointSignatureTest.from_state(js.to_state())
    assert back.levels_ == lv and back.window_s == 0.2
    # a limb whose knee stops carrying load is named, at least hold_s after the window saw it
    T = 300
    vals = rng.uniform(0.8, 1.2, (T, 4, 4))
    vals[100:, Limb.LB.code, 0] = 0.01
    st = back.state()
    fired = next((t for t in range(T) if (st.vals.__setitem__(slice(None), vals[t]) is None and
                                          back.step(st, np.ones(4, bool), True) is Limb.LB)), None)
    assert fired is not None and fired >= 100 + 0.1 * rate
    # too little motion: no levels; damaged states refused
    assert JointSignatureTest().fit([(vals[:50], np.ones(50, bool), np.ones(50, bool), rate)],
                                    np.ones(4, bool)).levels_ is None
    bad = js.to_state()
    bad["levels"]["level"][0] = -1.0
    with pytest.raises(ValueError):
        JointSignatureTest.from_state(bad)
    bad = js.to_state()
    bad["channels"] = ["a"]
    with pytest.raises(ValueError):
        JointSignatureTest.from_state(bad)


def _named(d, feats):
    return {f.name: d.diagnose_trial(f).verdict.limb for f in feats}


def test_every_lost_lower_and_locked_limb_of_another_seed_is_named(a1_rules_model, judged_f):
    d = Model.load(a1_rules_model).diagnoser
    assert d.joint_signature_ is not None
    faults = [f for f in judged_f if trial_kind(f) in (FaultKind.LOST, FaultKind.LOWER, FaultKind.LOCKED)]
    assert len(faults) == 12
    got = _named(d, faults)
    wrong = {n: (f.condition.value, got[n]) for f in faults if got[(n := f.name)] is not f.condition.limb}
    assert not wrong, wrong
    # without it, the per-sample evidence alone names fewer of them
    d.joint_signature_ = None
    d.reset()
    before = _named(d, faults)
    assert sum(before[f.name] is f.condition.limb for f in faults) < len(faults)


def test_intact_trials_of_another_seed_raise_no_joint_signature(a1_rules_model, judged_f):
    d = Model.load(a1_rules_model).diagnoser
    intact = [f for f in judged_f if f.condition.is_intact]
    assert len(intact) == 4
    for f in intact:
        d.set_stream_layout(f.grid.channels, f.grid.motion, f.grid.rate_hz)
        for t in f.grid.ticks():
            d.update_one(t)
        assert d.stream_state.jsig.fired is None, f.name
    d.reset()


def test_batch_and_stream_agree(a1_rules_model, judged_f):
    from limbwatch.diagnose.trace import VERDICT_CODE

    d = Model.load(a1_rules_model).diagnoser
    for f in [f for f in judged_f if trial_kind(f) in (FaultKind.LOCKED, FaultKind.LOWER)][:2]:
        batch = d.diagnose_trial(f).trace.verdict
        d.set_stream_layout(f.grid.channels, f.grid.motion, f.grid.rate_hz)
        stream = np.array([VERDICT_CODE[d.update_one(t).verdict] for t in f.grid.ticks()])
        assert np.array_equal(batch, stream), f.name
        assert d.stream_state.jsig.fired is f.condition.limb
    d.reset()


def test_a_model_folder_without_it_loads_and_a_damaged_one_is_refused(a1_rules_model):
    from limbwatch.diagnose.diagnoser import Diagnoser

    d = Model.load(a1_rules_model).diagnoser
    state = d.to_dict()
    state["state"].pop("joint_signature")
    assert Diagnoser.from_dict(d.detector, state).joint_signature_ is None
    bad = d.to_dict()
    bad["state"]["joint_signature"]["levels"]["h"] = "x"
    with pytest.raises(ModelError, match="joint signature"):
        Diagnoser.from_dict(d.detector, bad)


def test_the_minitaur_logs_fit_none(default_model):
    d = Model.load(default_model).diagnoser
    assert d.joint_signature_ is None and d.fit_report_["joint_signature"] is None
