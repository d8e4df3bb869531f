"""The loss signature and the gait-aware Diagnoser (issue 14).

The signature's terms against a hand computation; its levels, fitted per gait, saved and loaded;
then the default model trained on the `quick` data, on mid-run losses of another simulator seed
(`midrun_heldout`, the quadrupedal pronk kept after the loss): told the pronk, the Diagnoser names
the lost limb sooner than without the signature; not told a gait, it is what it was before;
batch and stream agree tick by tick; and told a tripod, it locks the stump in and the four-legged
evidence stands still.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from limbwatch.diagnose.signature import SignatureTest, gait_key, signature_terms, trial_inputs
from limbwatch.errors import ModelError
from limbwatch.limbs import Condition, Limb
from limbwatch.verdict import Gait, Verdict


def test_terms_against_a_hand_computation():
    W = 3
    ring = np.zeros((W, 4))
    x = np.array([0.30, 0.20, 0.21, 0.19])  # LF extended beyond the others
    cur2 = np.array([2.0, 20.0, 30.0, 40.0]) ** 2  # LF unloaded
    pres = np.ones(4, dtype=np.bool_)
    judged = np.ones(4, dtype=np.bool_)
    A, B = np.zeros(4), np.zeros(4)
    pos = 0
    for _ in range(W):  # the same tick W times: the RMS over the window is the tick's own current
        pos, ok = signature_terms(x, cur2, pres, ring, pos, judged, 10.0, A, B)
    assert ok
    r = np.sqrt(cur2)
    for j in range(4):
        others = np.delete(np.arange(4), j)
        m = np.median(r[others])
        assert A[j] == pytest.approx((m - r[j]) / (m + 10.0))
        assert B[j] == pytest.approx(x[j] - np.median(x[others]))
    assert np.argmax(A) == 0 and np.argmax(B) == 0
    # a tripod's stump is neither judged nor compared with: LF out, the medians over two legs
    judged[0] = False
    signature_terms(x, cur2, pres, ring, pos, judged, 10.0, A, B)
    assert np.isnan(A[0]) and B[1] == pytest.approx(0.20 - np.median([0.21, 0.19]))
    # a judged limb without a record: no terms this tick
    pres[2] = False
    _, ok = signature_terms(x, cur2, pres, ring, pos, judged, 10.0, A, B)
    assert not ok


def _synthetic(seed: int, T: int = 1500, lost: Limb | None = None, at: int = 1000):
    rng = np.random.default_rng(seed)
    x = 0.2 + 0.005 * rng.standard_normal((T, 4))
    cur = 20.0 + 3.0 * rng.standard_normal((T, 4))
    if lost is not None:
        x[at:, lost.code] = 0.31
        cur[at:, lost.code] = 1.0
    return x, cur ** 2, np.ones((T, 4), dtype=bool)


def test_levels_per_gait_the_alarm_and_a_round_trip():
    rows = []
    for s in range(4):  # intact trials: the quadrupedal levels
        x, c2, p = _synthetic(s)
        rows.append((x, c2, p, np.ones(len(x), dtype=bool), np.ones(len(x), dtype=bool), None))
    x, c2, p = _synthetic(9, lost=Limb.RB, at=0)  # a whole-trial RB loss: the tripod without RB's levels
    rows.append((x, c2, p, np.ones(len(x), dtype=bool), np.zeros(len(x), dtype=bool), Condition.RB))
    t = SignatureTest().fit(rows)
    assert set(t.levels_) == {"pronk", "tripod_no_RB"}
    lv = t.levels_["pronk"]
    assert lv.h == pytest.approx(max(t.margin * lv.peak, t.h_min)) and lv.a > 0 and lv.b > 0
    # a loss at tick 1000 of an unseen trial: the CUSUM of the lost limb crosses h soon after, no other limb
    x, c2, p = _synthetic(20, lost=Limb.LB, at=1000)
    st = t.state()
    st.gait = gait_key(Gait.PRONK)
    fired = [(k, t.step(st, x[k], c2[k], p[k], np.ones(4, dtype=bool), True)) for k in range(len(x))]
    first = next(k for k, lb in fired if lb is not None)
    assert 1000 <= first <= 1005 and fired[first][1] is Limb.LB
    # not told a gait (or standing, or sparing a leg): no test
    assert gait_key(None) is None and gait_key(Gait.STAND) is None and gait_key(Gait.SPARE_LF) is None
    st2 = t.state()
    assert all(t.step(st2, x[k], c2[k], p[k], np.ones(4, dtype=bool), True) is None for k in range(len(x)))
    # saved and loaded: the same levels; a damaged state is refused
    t2 = SignatureTest.from_state(t.to_state())
    assert t2.levels_ == t.levels_ and t2.k == t.k
    bad = t.to_state()
    bad["levels"]["pronk"]["h"] = -1.0
    with pytest.raises(ValueError):
        SignatureTest.from_state(bad)
    bad = t.to_state()
    bad["levels"]["sideways"] = bad["levels"]["pronk"]
    with pytest.raises(ValueError):
        SignatureTest.from_state(bad)


@pytest.fixture(scope="module")
def model(rules_model: Path):
    """The default model with the rules' arbiter: these are the tests of rule 8 (the evidence arbiter weighs the
    signature as a source: tests/test_evidence_arbiter.py, tests/test_batch_stream_monitor.py)."""
    from limbwatch.workflow.model import Model

    return Model.load(rules_model)


@pytest.fixture(scope="module")
def midrun(model, midrun_heldout: Path):
    """(features, fault tick) of the held-out mid-run losses."""
    from limbwatch.dataset import load_dataset
    from limbwatch.detect.features import dataset_features

    ds = load_dataset(midrun_heldout)
    out = []
    for feats in dataset_features(ds, ds.labeled()):
        fk = int(np.flatnonzero(feats.damaged)[0])
        out.append((feats, fk))
    assert len(out) == 8
    return out


def _first_alarm(trace, fk: int) -> int | None:
    k = np.flatnonzero(trace.verdict[fk:] != 0)
    return int(k[0]) if k.size else None


def test_told_the_pronk_the_lost_limb_is_named_sooner(model, midrun):
    d = model.diagnoser
    assert d.signature_ is not None and "pronk" in d.signature_.levels_
    faster, with_sig, without = 0, [], []
    for f, fk in midrun:
        a0 = d.diagnose_trial(f)
        a1 = d.diagnose_trial(f, gait=Gait.PRONK)
        assert (a0.trace.verdict[:fk] == 0).all() and (a1.trace.verdict[:fk] == 0).all()  # no alarm before
        assert a1.verdict.limb is f.condition.limb, f.name  # the lost limb named
        d0, d1 = _first_alarm(a0.trace, fk), _first_alarm(a1.trace, fk)
        assert d1 is not None
        with_sig.append(d1)
        without.append(d0 if d0 is not None else 10 ** 6)
        faster += d1 < without[-1]
    assert faster >= 6 and np.median(with_sig) < np.median(without)
    print("delays in samples, told the pronk:", with_sig, "not told:", without)


def test_not_told_a_gait_it_judges_as_without_the_signature(model, midrun):
    d = model.diagnoser
    from limbwatch.diagnose.diagnoser import Diagnoser

    plain = Diagnoser.from_dict(d.detector, d.to_dict())
    plain.signature_ = None
    plain.reset()
    for f, _ in midrun[:3]:
        a, b = d.diagnose_trial(f), plain.diagnose_trial(f)
        assert np.array_equal(a.trace.verdict, b.trace.verdict) and np.allclose(a.trace.statistic, b.trace.statistic)


def test_batch_and_stream_agree_told_the_pronk(model, midrun):
    d = model.diagnoser
    f, _ = midrun[0]
    batch = d.diagnose_trial(f, gait=Gait.PRONK).trace.verdict
    d.set_stream_layout(f.grid.channels, f.grid.motion, f.grid.rate_hz)
    d.reset()
    d.set_gait(Gait.PRONK)
    from limbwatch.diagnose.trace import VERDICT_CODE

    stream = np.array([VERDICT_CODE[d.update_one(t).verdict] for t in f.grid.ticks()])
    assert np.array_equal(batch, stream)
    d.reset()


def test_told_a_tripod_the_stump_is_locked_and_the_quadrupedal_evidence_stands_still(model, midrun):
    d = model.diagnoser
    f, fk = next((f, fk) for f, fk in midrun if f.condition is Condition.RF)
    d.set_stream_layout(f.grid.channels, f.grid.motion, f.grid.rate_hz)
    d.reset()
    d.set_gait(Gait.PRONK)
    ticks = list(f.grid.ticks())
    for t in ticks[:fk + 30]:
        d.update_one(t)
    d.set_gait(Gait.TRIPOD_NO_RF)  # the controller switched: RF folded
    L0, E0 = d.stream_state.L, d.stream_state.E.copy()
    verdicts = {d.update_one(t).verdict for t in ticks[fk + 30:]}
    assert verdicts == {Verdict.RF}
    assert d.stream_state.L == L0 and np.array_equal(d.stream_state.E, E0)
    d.reset()


def test_a_model_folder_without_the_signature_loads(model, tmp_path):
    d = model.diagnoser
    from limbwatch.diagnose.diagnoser import Diagnoser

    state = d.to_dict()
    state["state"].pop("signature")
    old = Diagnoser.from_dict(d.detector, state)
    assert old.signature_ is None
    bad = d.to_dict()
    bad["state"]["signature"]["levels"]["pronk"]["a"] = "x"
    with pytest.raises(ModelError, match="signature"):
        Diagnoser.from_dict(d.detector, bad)


def test_trial_inputs_need_the_channels():
    v = np.zeros((5, 4, 2))
    assert trial_inputs(v, np.ones((5, 4), bool), (Limb.LF, Limb.LB, Limb.RF, Limb.RB), ["a", "b"]) is None
