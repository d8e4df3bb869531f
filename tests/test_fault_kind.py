"""The fault kind (issue 13): the verdict names the limb and what is wrong with it (lost, lower, locked,
weak, or the set of kinds the model cannot tell apart), and the recovery gait follows the kind.

A1 data: two small simulated sets (every limb x kind once, four intact), simulator seeds 0 (training)
and 1 (judged: trials no model here has seen); the fixtures (``a1_train``, ``a1_judged``, ``train_f``,
``judged_f``, ``a1_model``) are the session's, in conftest.py."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from limbwatch.cli import main
from limbwatch.dataset import load_dataset
from limbwatch.detect.bundle import read_bundle_json
from limbwatch.detect.features import dataset_features
from limbwatch.diagnose.config import DIAGNOSER_JSON
from limbwatch.diagnose.evaluate import diagnosis_report
from limbwatch.diagnose.kind import FaultKindClassifier, fault_text, trial_kind
from limbwatch.diagnose.kind_report import has_kinds
from limbwatch.limbs import FaultKind, Limb
from limbwatch.verdict import Gait, Verdict, recovery_gait
from limbwatch.workflow.model import Model

@pytest.fixture(scope="module")
def stage(train_f) -> FaultKindClassifier:
    return FaultKindClassifier().fit(train_f)


def test_the_stage_learns_every_kind_with_its_out_of_fold_confusion(stage, train_f):
    assert stage.kinds_ == tuple(FaultKind)
    n = {k: sum(1 for f in train_f if trial_kind(f) is k) for k in FaultKind}
    assert n == {k: 4 for k in FaultKind}
    # every fault trial judged once out of fold
    assert stage.oof_confusion_.sum() == 16 and list(stage.oof_confusion_.sum(axis=1)) == [4, 4, 4, 4]
    for k, reported in stage.sets_.items():
        assert k in reported
        j = stage.kinds_.index(k)
        col = stage.oof_confusion_[:, j]
        if not col.sum():
            assert reported == stage.kinds_  # never picked out of fold: nothing says what it means
            continue
        # of the out-of-fold trials judged k, at most max_confusion were of a kind outside the reported set,
        # and every other kind in it was among those picks
        outside = sum(col[i] for i, kk in enumerate(stage.kinds_) if kk not in reported)
        assert outside / col.sum() <= stage.max_confusion
        assert all(col[stage.kinds_.index(kk)] > 0 for kk in reported)


@pytest.mark.parametrize("kind", list(FaultKind), ids=lambda k: k.value)
def test_each_kind_is_named_or_an_honest_set_on_another_seeds_trials(stage, judged_f, kind):
    """Given the faulty limb, the judged seed's trials of each kind: the kind reported, or a set of kinds
    holding it; never one wrong kind."""
    mine = [f for f in judged_f if trial_kind(f) is kind]
    assert len(mine) == 4
    for f in mine:
        got = stage.predict(f, f.condition.limb)
        assert kind in got, f"{f.name}: {kind.value} trial reported as {fault_text(got)}"


def _tail_p(sizes: list[int], hits: int, n_kinds: int = 4) -> float:
    """P(a guesser reporting a uniformly random set of each of these sizes holds the truth >= hits times)."""
    dist = np.zeros(len(sizes) + 1)
    dist[0] = 1.0
    for s in sizes:
        p = s / n_kinds
        dist = np.concatenate([dist[:1] * (1 - p), dist[1:] * (1 - p) + dist[:-1] * p])
    return float(dist[hits:].sum())


def test_the_kinds_reported_beat_guessing_sets_of_the_same_size(stage, judged_f):
    """Over the 16 judged fault trials, the reported sets hold the true kind more often than sets of the same
    sizes drawn at random from the four kinds would, at p < 1 % (so the sets say something: reporting all
    four kinds every time would not pass)."""
    faults = [f for f in judged_f if trial_kind(f) is not None]
    got = [stage.predict(f, f.condition.limb) for f in faults]
    hits = sum(1 for f, g in zip(faults, got, strict=True) if trial_kind(f) in g)
    assert _tail_p([len(g) for g in got], hits) < 0.01, [fault_text(g) for g in got]


def test_tail_p():
    assert _tail_p([4, 4], 2) == pytest.approx(1.0)
    assert _tail_p([1, 1], 2) == pytest.approx(1 / 16)
    assert _tail_p([2, 1], 1) == pytest.approx(1 - 0.5 * 0.75)


def test_fitting_is_deterministic_and_the_state_round_trips(stage, train_f, judged_f):
    again = FaultKindClassifier().fit(train_f)
    assert json.dumps(again.to_state(), sort_keys=True) == json.dumps(stage.to_state(), sort_keys=True)
    back = FaultKindClassifier.from_state(json.loads(json.dumps(stage.to_state())))
    for f in judged_f:
        if f.condition.limb is not None:
            assert back.predict(f, f.condition.limb) == stage.predict(f, f.condition.limb)


def test_one_kind_in_the_data_is_that_kind(train_f, judged_f):
    """Data without a `fault` column (the Minitaur's older data): every fault is lost, nothing is learned."""
    import dataclasses

    bare = [dataclasses.replace(f, info=dataclasses.replace(f.info, meta={})) for f in train_f]
    st = FaultKindClassifier().fit(bare)
    assert st.kinds_ == (FaultKind.LOST,) and st.coef_ is None
    assert all(st.predict(f, Limb.LF) == (FaultKind.LOST,) for f in judged_f)


def test_recovery_gait_follows_the_kind():
    v = Verdict.RB
    assert recovery_gait(v) is Gait.TRIPOD_NO_RB  # old callers: lost
    assert recovery_gait(v, FaultKind.WEAK) is Gait.SPARE_RB
    assert recovery_gait(v, (FaultKind.WEAK,)) is Gait.SPARE_RB
    for k in (FaultKind.LOST, FaultKind.LOWER, FaultKind.LOCKED):
        assert recovery_gait(v, k) is Gait.TRIPOD_NO_RB
    assert recovery_gait(v, (FaultKind.LOWER, FaultKind.WEAK)) is Gait.TRIPOD_NO_RB  # a set: the safer gait
    assert recovery_gait(Verdict.N, FaultKind.WEAK) is Gait.PRONK
    assert recovery_gait(Verdict.UNKNOWN, FaultKind.WEAK) is Gait.STAND
    with pytest.raises(ValueError):
        recovery_gait(v, ())


def test_save_load_gives_the_same_kinds_and_diagnose_json_has_the_fault(a1_model, a1_judged, judged_f, capsys):
    m = Model.load(a1_model)
    assert m.diagnoser.kind_.kinds_ == tuple(FaultKind)
    state = json.loads((a1_model / DIAGNOSER_JSON).read_text())["state"]
    assert state["fault_kind"]["kinds"] == [k.value for k in FaultKind]
    before = [a.fault for a in m.diagnose(judged_f)]
    m2 = Model.load(a1_model)
    assert [a.fault for a in m2.diagnose(judged_f)] == before
    files = [str(f.info.path) for f in judged_f]
    capsys.readouterr()
    assert main(["diagnose", "--json", str(a1_model), *files]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [r["fault"] for r in out] == [fault_text(f) for f in before]
    named = 0
    for r in out:
        v = r["verdict"]
        if v in ("N", "unknown"):
            assert r["fault"] is None
            assert r["recovery_gait"] == ("pronk" if v == "N" else "stand")
            continue
        named += 1
        kinds = r["fault"].split("|")
        assert set(kinds) <= {k.value for k in FaultKind}
        assert r["recovery_gait"] == (f"spare_{v}" if kinds == ["weak"] else f"tripod_no_{v}")
    assert named > 0
    assert main(["diagnose", str(a1_model), files[-1]]) == 0
    text = capsys.readouterr().out
    last = out[-1]
    if last["fault"] is not None:
        assert f": {last['verdict']} {last['fault']} \u2014 switch to {last['recovery_gait']} (" in text


def test_an_old_model_folder_without_the_kind_stage_loads_and_says_lost(a1_model, judged_f, tmp_path):
    import shutil

    from limbwatch.detect.bundle import attach_file

    old = tmp_path / "old"
    shutil.copytree(a1_model, old)
    d = json.loads((old / DIAGNOSER_JSON).read_text())
    del d["state"]["fault_kind"]
    d["state"]["fit_report"].pop("fault_kind", None)
    attach_file(old, DIAGNOSER_JSON, (json.dumps(d, indent=1, sort_keys=True) + "\n").encode())
    m = Model.load(old)
    assert m.diagnoser.kind_.kinds_ == (FaultKind.LOST,)
    got = m.diagnose(judged_f)
    for a in got:
        if a.verdict.limb is not None:
            assert a.fault == (FaultKind.LOST,) and a.fault_text == "lost"
            assert a.recovery_gait is Gait.tripod_without(a.verdict.limb)
        else:
            assert a.fault is None and a.fault_text is None
    # the integrity checks still hold: an edited diagnoser.json is refused
    (old / DIAGNOSER_JSON).write_text((old / DIAGNOSER_JSON).read_text().replace('"lost"', '"weak"', 1) + " ")
    from limbwatch.errors import ModelError

    with pytest.raises(ModelError):
        Model.load(old)


def test_a_damaged_kind_state_is_a_model_error(stage):
    from limbwatch.errors import ModelError

    st = stage.to_state()
    st["sets"] = {"lost": ["lost"]}
    with pytest.raises(ModelError, match="fault-kind"):
        FaultKindClassifier.from_state(st)
    st = stage.to_state()
    st["coef"][0][0] = float("nan")
    with pytest.raises(ModelError, match="fault-kind"):
        FaultKindClassifier.from_state(st)


def test_the_limb_x_kind_confusion_adds_up_and_evaluate_prints_it(a1_model, a1_judged, judged_f, tmp_path,
                                                                  capsys):
    m = Model.load(a1_model)
    rep = diagnosis_report(m.detector, judged_f, diagnoser=m.diagnoser)
    sec = rep["fault_kind"]
    total = sum(sum(row.values()) for row in sec["confusion"].values())
    assert total == len(judged_f) == 20
    for label, row in sec["confusion"].items():
        truth = [f for f in judged_f if (f"{f.condition.value} {trial_kind(f).value}" if trial_kind(f) else "N")
                 == label]
        assert sum(row.values()) == len(truth) == (4 if label == "N" else 1)
    assert sum(v["n"] for v in sec["per_kind"].values()) == 16
    for kind, v in sec["per_kind"].items():
        assert v["n"] == 4 and 0 <= v["limb_and_kind_right"] <= v["limb_right_kind_in_set"] <= v["limb_right"] \
            <= v["flagged"] <= 1
    # the weak trials split by the simulator's ground truth (the manifest's weak_limited_s)
    truth = [float(f.info.meta["weak_limited_s"]) for f in judged_f if trial_kind(f) and trial_kind(f).value == "weak"]
    lim = sec["per_kind"]["weak"]["limited"]
    assert lim["n"] == sum(x > 0 for x in truth) and lim["n"] + lim["never_limited"] == 4
    limited = [t for t in rep["trials"] if t.get("kind") == "weak" and t["weak_limited_s"] > 0]
    assert lim["flagged"] == sum(t["verdict"] != "N" for t in limited) / len(limited)
    capsys.readouterr()
    out = tmp_path / "eval.json"
    assert main(["evaluate", str(a1_model), str(a1_judged), "--split", "all", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "fault kinds (20 trials)" in text and "LF weak" in text
    assert f"weak, by the simulator's ground truth: {lim['n']} limited" in text
    doc = json.loads(out.read_text())
    assert doc["diagnosis"]["fault_kind"]["confusion"] == json.loads(json.dumps(sec["confusion"]))


def test_minitaur_quick_data_has_no_kinds_and_its_model_says_lost(quick_dataset, default_model):
    ds = load_dataset(quick_dataset)
    feats = dataset_features(ds, ds.labeled()[:3])
    assert not has_kinds(feats) or all(f.info.meta.get("fault", "lost") in ("", "lost") for f in feats)
    kind = Model.load(default_model).diagnoser.kind_
    assert kind.kinds_ == (FaultKind.LOST,) and kind.coef_ is None
    assert json.loads((default_model / DIAGNOSER_JSON).read_text())["state"]["fault_kind"]["kinds"] == ["lost"]
    assert read_bundle_json(default_model)  # the bundle still checks


def test_the_stream_carries_the_kind_once_a_limb_is_named(a1_model, judged_f):
    """Diagnoser.update_one: no kind while N; once a limb is named, every kind the model knows until a second
    of ticks is in (not known yet: the tripod), then the kind judged from the ticks since the naming."""
    d = Model.load(a1_model).diagnoser
    seen_named = seen_judged = 0
    for f in judged_f:
        d.set_stream_layout(f.grid.channels, f.grid.motion, f.grid.rate_hz)
        named_at = None
        for k, tk in enumerate(f.grid.ticks()):
            a = d.update_one(tk)
            if a.verdict.limb is None:
                assert a.fault is None
                continue
            named_at = k if named_at is None else named_at
            assert a.fault and set(a.fault) <= set(d.kind_.kinds_)
            first = int(round(f.grid.rate_hz))
            if k - named_at + 1 < first:
                assert a.fault == d.kind_.kinds_ and a.recovery_gait is Gait.tripod_without(a.verdict.limb)
            else:
                seen_judged += 1
            assert a.recovery_gait is recovery_gait(a.verdict, a.fault)
        seen_named += named_at is not None
    assert seen_named > 0 and seen_judged > 0


def test_a_fault_that_is_no_kind_is_a_dataset_error_naming_the_trial(train_f):
    import dataclasses

    from limbwatch.errors import DatasetError

    f = next(f for f in train_f if trial_kind(f) is not None)
    bad = dataclasses.replace(f, info=dataclasses.replace(f.info, meta={**f.info.meta, "fault": "melted"}))
    with pytest.raises(DatasetError, match="melted") as exc:
        FaultKindClassifier().fit([*train_f, bad])
    assert str(f.info.path) in str(exc.value) and f"row {f.info.row}" in str(exc.value)


def test_the_monitor_reports_the_kind_and_its_recovery_gait(a1_model, judged_f):
    """Monitor events: a verdict event carries the fault kind (JSON ``fault``) and the recovery gait that
    follows it; a new judgement of the kind for the same limb is an event of its own (the gait can change),
    and no event repeats the one before it."""
    from limbwatch.stream.clock import ManualClock
    from limbwatch.stream.monitor import Monitor

    m = Model.load(a1_model)
    kinds_seen, events_n = set(), 0
    for f in judged_f:
        d = m.diagnoser
        d.set_stream_layout(f.grid.channels, f.grid.motion, f.grid.rate_hz)
        mon = Monitor(d, clock=ManualClock())
        last = None
        for tk in f.grid.ticks():
            mon.update_one(tk)
            for e in mon.last_events:
                if e.verdict is None:
                    continue
                events_n += 1
                a = mon.assessment_
                j = e.to_json()
                if e.verdict.limb is None:
                    assert j["fault"] is None
                else:
                    assert e.fault == a.fault and j["fault"] == a.fault_text
                    kinds_seen.add(j["fault"])
                assert j["recovery_gait"] == str(recovery_gait(e.verdict, e.fault))
                assert (e.verdict, e.fault) != last
                last = (e.verdict, e.fault)
    assert events_n > 0 and kinds_seen
