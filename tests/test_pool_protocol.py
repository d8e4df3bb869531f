"""Issue 28: the leave-one-robot-out protocol on a tiny pool of two synthetic robots, the reference row on a
hand-made case, and ``--diagnoser-option``."""

from __future__ import annotations

import csv
import json
import shutil

import numpy as np
import pytest

from limbwatch.cli import main
from limbwatch.detect._synthetic import write_synthetic_dataset
from limbwatch.detect.features import TrialFeatures
from limbwatch.diagnose.config import DiagnoserConfig, diagnoser_config_with
from limbwatch.errors import InputError
from limbwatch.limbs import Condition, Limb
from limbwatch.trial import LOG_V1_CHANNELS, Grid
from limbwatch.workflow import protocol
from limbwatch.workflow.pool import is_pool, load_pool
from limbwatch.workflow.reference import ForestReference, MahalanobisReference

FAST = DiagnoserConfig(classifier="linear", calibration_folds=2)
CANDIDATES = ("winstats", "window-maha")


def _robot(root, seed):
    return write_synthetic_dataset(root, seed=seed, trials_per_condition={Condition.N: 4, Condition.LF: 2,
                                                                          Condition.RB: 2},
                                   midrun_per_fault=0, duration_s=6.0)


@pytest.fixture(scope="module")
def pools(tmp_path_factory):
    """(clean pool, the same pool with robot beta poisoned): beta's fault trials' labels swapped (LF <-> RB)
    and its fault trials' signals replaced by those of its intact trials."""
    base = tmp_path_factory.mktemp("pool")
    clean = base / "clean"
    _robot(clean / "alpha", 40)
    _robot(clean / "beta", 41)
    write_synthetic_dataset(base / "hours" / "alpha", seed=50, trials_per_condition={Condition.N: 2},
                            duration_s=6.0)  # an "intact hour" of alpha only (none of beta)
    bad = base / "poisoned"
    shutil.copytree(clean, bad)
    man = bad / "beta" / "manifest.csv"
    with open(man, newline="") as f:
        rows = list(csv.DictReader(f))
    intact = [r["file"] for r in rows if r["condition"] == "N"]
    for k, r in enumerate(rows):
        if r["condition"] in ("LF", "RB"):
            shutil.copyfile(bad / "beta" / intact[k % len(intact)], bad / "beta" / r["file"])
            r["condition"] = {"LF": "RB", "RB": "LF"}[r["condition"]]
    with open(man, "w", newline="") as f:
        w = csv.DictWriter(f, list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return clean, bad


def _run(pool, **kw):
    return protocol.holdout_compare(pool, by="robot", candidates=CANDIDATES, quick=True, diagnoser=FAST, folds=2,
                                    protocols=("labelled", "unlabeled", "zero-shot"), reference=True,
                                    intact_hours=pool.parent / "hours", log=lambda m: None, **kw)


@pytest.fixture(scope="module")
def results(pools):
    return _run(pools[0]), _run(pools[1])


def test_a_pool_is_folders_of_robot_datasets(pools):
    clean, _ = pools
    assert is_pool(clean) and not is_pool(clean / "alpha")
    ds = load_pool(clean)
    assert {i.meta["robot"] for i in ds.infos} == {"alpha", "beta"}
    assert {i.meta["controller"] for i in ds.infos} == {"closed"}
    assert all(i.name.startswith(i.meta["robot"] + "/") for i in ds.infos)
    assert len({i.name for i in ds.infos}) == len(ds.infos)


def test_intact_hours_are_judged_by_every_model_of_their_robot(results):
    res, _ = results
    for r in res["rows"]:
        if r["holdout"] == "alpha":  # judged: the hour's 2 intact trials, by limbwatch's model and the reference
            assert r["hour"]["trials"] == 2 and r["reference"]["hour"]["trials"] == 2
            assert r["hour"]["intact_motion_hours"] > 0
            assert r["hour"]["fallen_trials"] == 0 == r["hour"]["false_alarms_in_falls"]  # no `upright` column
        else:  # beta has no intact hour: said, not invented
            assert "hour" not in r and "hour" not in r["reference"]


def test_modes_fit_on_the_trials_they_claim(results):
    res, _ = results
    robot_of = lambda n: n.split("/")[0]  # noqa: E731
    rows = [r for r in res["rows"] if "error" not in r]
    assert {(r["holdout"], r["protocol"]) for r in rows} == {(g, p) for g in ("alpha", "beta")
                                                           for p in protocol.PROTOCOLS}
    for r in rows:
        fitted, tested = {robot_of(n) for n in r["fitted_on"]}, {robot_of(n) for n in r["tested_on"]}
        assert tested == {r["holdout"]}
        assert not set(r["fitted_on"]) & set(r["tested_on"])
        ref = r["reference"]
        assert ref["fitted_on"] == r["fitted_on"] and ref["tested_on"] == r["tested_on"]  # the same splits
        assert len(ref["trials"]) == len(r["trials"]) == len(r["tested_on"])
        if r["protocol"] == "zero-shot":
            assert r["holdout"] not in fitted
        else:
            assert fitted == {r["holdout"]}
    # unlabeled: every fitted trial is intact
    ds = load_pool(res["data"])
    cond = {i.name: i.condition for i in ds.infos}
    for r in rows:
        if r["protocol"] == "unlabeled":
            assert all(cond[n] is Condition.N for n in r["fitted_on"])
        if r["protocol"] == "labelled":  # half of each condition: both fault limbs and intact trials in the fit
            assert {cond[n] for n in r["fitted_on"]} == {Condition.N, Condition.LF, Condition.RB}


def test_no_choice_reads_the_held_out_robot(results):
    clean, bad = results
    # the choices recorded for beta (detector per mode, and every candidate's out-of-fold score) are made on
    # alpha alone: poisoning beta's data leaves them as they were ...
    assert clean["choices"]["beta"] == bad["choices"]["beta"]
    assert clean["choices"]["beta"]["labelled"]["chosen_on"] == ["alpha"]
    # ... while the choices made on beta (for alpha) see the poison, so the comparison could have failed
    assert clean["choices"]["alpha"]["labelled"]["table"] != bad["choices"]["alpha"]["labelled"]["table"]
    # and beta's judged results change
    judged = lambda res: [(r["protocol"], [(t["name"], t["verdict"]) for t in r["trials"]])  # noqa: E731
                          for r in res["rows"] if r["holdout"] == "beta" and "error" not in r]
    assert judged(clean) != judged(bad)
    # the table renders every row, both models
    text = protocol.pool_table(clean)
    assert "(reference)" in text and "(limbwatch)" in text and "| beta |" in text
    json.dumps(clean, default=float)


def _features(name, values, condition, rate=100.0, fault_s=None):
    T = values.shape[0]
    grid = Grid(time_s=np.arange(T) / rate, values=values, present=np.ones(values.shape[:2], bool),
                limbs=tuple(Limb), channels=LOG_V1_CHANNELS, rate_hz=rate, t0_ms=0.0)
    damaged = np.zeros(T, bool)
    if condition is not Condition.N:
        damaged[int((fault_s or 0.0) * rate):] = True
    return TrialFeatures(name=name, grid=grid, motion=np.ones(T, bool), damaged=damaged, condition=condition)


def _gait(seed, seconds, rate=100.0, dead=None, from_s=0.0):
    """Four limbs x four channels of sines with small noise; ``dead``: this limb's channels stop at ``from_s``."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * rate)) / rate
    v = np.stack([np.stack([np.sin(2 * np.pi * 2.0 * t + j + c) for c in range(4)], axis=1) for j in range(4)],
                 axis=1)
    v = v + 0.05 * rng.standard_normal(v.shape)
    if dead is not None:
        v[int(from_s * rate):, list(Limb).index(dead), :] = 0.01 * rng.standard_normal((v.shape[0] - int(from_s * rate), 4))
    return v


def test_reference_row_on_a_hand_made_case():
    fit = [_features(f"n{k}", _gait(k, 30.0), Condition.N) for k in range(2)]
    cal = [_features("c", _gait(5, 60.0), Condition.N)]
    lost = _features("rb", _gait(7, 10.0, dead=Limb.RB, from_s=5.0), Condition.RB, fault_s=5.0)
    maha = MahalanobisReference().fit(fit, cal)
    v = maha.judge(lost)
    assert v["verdict"] == "RB" and v["confidence"] is None
    assert 5000.0 <= v["alarm_time_ms"] <= 6500.0  # the first windows over the dead limb, not before
    assert maha.judge(_features("clean", _gait(8, 10.0), Condition.N))["verdict"] == "N"
    train = fit + [_features("lf", _gait(9, 20.0, dead=Limb.LF), Condition.LF),
                   _features("rb2", _gait(10, 20.0, dead=Limb.RB), Condition.RB)]
    forest = ForestReference().fit(train)
    v = forest.judge(lost)
    assert v["verdict"] == "RB" and v["confidence"] >= 0.5 and 5000.0 <= v["alarm_time_ms"] <= 6500.0
    assert forest.judge(_features("clean", _gait(11, 10.0), Condition.N))["verdict"] == "N"


def test_diagnoser_options_set_fields_by_name():
    c = diagnoser_config_with(["ceiling=false", "spans_s=0.1,0.5,1", "llr_k=none", "h_min=4", "classifier=linear"])
    assert (c.ceiling, c.spans_s, c.llr_k, c.h_min, c.classifier) == (False, (0.1, 0.5, 1.0), None, 4.0, "linear")
    assert c.confirm_s == DiagnoserConfig().confirm_s
    with pytest.raises(InputError, match="no setting 'no_such'"):
        diagnoser_config_with(["no_such=1"])
    with pytest.raises(InputError, match="h_min"):
        diagnoser_config_with(["h_min=abc"])
    with pytest.raises(InputError, match="classifier"):
        diagnoser_config_with(["classifier=forest"])


def test_cli_refuses_an_unknown_diagnoser_option(pools, capsys):
    assert main(["compare", str(pools[0]), "--holdout", "robot", "--diagnoser-option", "nope=1"]) == 2
    assert "nope" in capsys.readouterr().err


def test_a_run_split_by_held_out_gives_the_whole_runs_rows(pools, results):
    part = _run(pools[0], held_out=["beta"])
    whole, _ = results
    assert [r["holdout"] for r in part["rows"]] == ["beta"] * 3
    assert part["rows"] == [r for r in whole["rows"] if r["holdout"] == "beta"]
    assert part["choices"]["beta"] == whole["choices"]["beta"]
    alpha = {**whole, "rows": [r for r in whole["rows"] if r["holdout"] == "alpha"],
             "choices": {"alpha": whole["choices"]["alpha"]}, "held_out": ["alpha"]}
    merged = protocol.merge_results([alpha, part])
    assert merged["rows"] == whole["rows"] and merged["choices"] == whole["choices"]
    with pytest.raises(InputError, match="gamma"):
        _run(pools[0], held_out=["gamma"])


def test_holdout_controller_judges_each_robot_with_the_controller(pools, tmp_path):
    pool = tmp_path / "pool"
    shutil.copytree(pools[0], pool)
    man = pool / "beta" / "manifest.csv"
    with open(man, newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        r["controller"] = "cpg"
    with open(man, "w", newline="") as f:
        w = csv.DictWriter(f, list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    res = protocol.holdout_compare(pool, by="controller", candidates=CANDIDATES, quick=True, diagnoser=FAST,
                                   folds=2, protocols=("unlabeled", "zero-shot"), log=lambda m: None)
    assert [(r["holdout"], r["robot"], r["protocol"]) for r in res["rows"]] == [
        ("closed", "alpha", "unlabeled"), ("closed", "alpha", "zero-shot"),
        ("cpg", "beta", "unlabeled"), ("cpg", "beta", "zero-shot")]
    assert res["choices"]["cpg"]["unlabeled"]["chosen_on"] == ["alpha/closed"]
    zs = res["rows"][3]
    assert {n.split("/")[0] for n in zs["fitted_on"]} == {"alpha"}  # another controller, the same layout


def test_a_share_of_the_intact_hour_calibrates_and_the_rest_is_judged(pools):
    """``hours_to_calibration``: the held-out robot's labelled and unlabeled fits get that share of its intact
    hour (renamed ``ROBOT/hour/...``), zero-shot none; only the rest of the hour is judged, so no hour trial is
    both fitted on and judged."""
    clean, _ = pools
    res = _run(clean, hours_to_calibration=0.5)
    given = res["hour_calibration_trials"]
    assert list(given) == ["alpha"] and len(given["alpha"]) == 1  # round(0.5 x 2) of alpha's hour; beta has none
    for r in res["rows"]:
        if "error" in r:
            continue
        hour_fits = [n for n in r["fitted_on"] if "/hour/" in n]
        if r["holdout"] == "alpha" and r["protocol"] != "zero-shot":
            assert len(hour_fits) == 1 and r["reference"]["fitted_on"] == r["fitted_on"]
            assert r["hour"]["trials"] == 1  # the other trial of the hour
        else:
            assert hour_fits == []
        if r["holdout"] == "alpha":
            assert r["hour"]["trials"] == 1
    with pytest.raises(InputError, match="share"):
        _run(clean, hours_to_calibration=1.0)
    with pytest.raises(InputError, match="held out by robot"):
        protocol.holdout_compare(clean, by="controller", candidates=CANDIDATES, quick=True, diagnoser=FAST,
                                 intact_hours=clean.parent / "hours", hours_to_calibration=0.5, log=lambda m: None)


def test_an_intact_trial_the_robot_fell_in_is_left_out_of_every_fit(tmp_path):
    """``upright`` 0 on an intact trial (the robot fell): no fit or calibration reads it, limbwatch's or the
    reference's; the trial list says so, and ``train``'s log names it."""
    from limbwatch.workflow.training import fell_over, fit_pair, detector_for

    pool = tmp_path / "pool"
    _robot(pool / "alpha", 40)
    _robot(pool / "beta", 41)
    man = pool / "alpha" / "manifest.csv"
    with open(man, newline="") as f:
        rows = list(csv.DictReader(f))
    fell = [r for r in rows if r["condition"] == "N"][:2]
    for r in rows:
        r["upright"] = "0" if r in fell else "1"
    with open(man, "w", newline="") as f:
        w = csv.DictWriter(f, list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    hours = tmp_path / "hours"
    write_synthetic_dataset(hours / "alpha", seed=50, trials_per_condition={Condition.N: 2}, duration_s=6.0)
    hman = hours / "alpha" / "manifest.csv"
    with open(hman, newline="") as f:
        hrows = list(csv.DictReader(f))
    for k, r in enumerate(hrows):
        r["upright"] = "0" if k == 0 else "1"
    with open(hman, "w", newline="") as f:
        w = csv.DictWriter(f, list(hrows[0]))
        w.writeheader()
        w.writerows(hrows)
    res = protocol.holdout_compare(pool, by="robot", candidates=CANDIDATES, quick=True, diagnoser=FAST, folds=2,
                                   protocols=("labelled", "unlabeled"), reference=True, log=lambda m: None,
                                   chooser=protocol.defaults_chooser, intact_hours=hours)
    for r in res["rows"]:  # the hour's fallen trial is judged, and its alarms are counted apart
        if r["holdout"] == "alpha" and "error" not in r:
            assert r["hour"]["trials"] == 2 and r["hour"]["fallen_trials"] == 1
            assert 0 <= r["hour"]["false_alarms_in_falls"] <= r["hour"]["false_alarms"]
    ds = load_pool(pool)
    fallen = {i.name for i in ds.infos if i.meta.get("upright") == "0"}
    assert len(fallen) == 2
    for r in res["rows"]:
        if "error" in r:
            continue
        assert not fallen & set(r["fitted_on"]) and not fallen & set(r["reference"]["fitted_on"])
    feats = dict(zip(ds.infos, protocol.dataset_features(ds, ds.infos)))
    alpha = [f for i, f in feats.items() if i.meta["robot"] == "alpha"]
    assert sum(fell_over(f) for f in alpha) == 2
    pair = fit_pair(detector_for("winstats", quick=True), alpha, alpha, diagnoser=FAST)
    assert pair.fell == tuple(sorted(fallen))
    lines = []
    from limbwatch.workflow.training import log_calibration

    log_calibration(pair, 1.0, lines.append)
    assert any("fell" in ln and sorted(fallen)[0] in ln for ln in lines)
