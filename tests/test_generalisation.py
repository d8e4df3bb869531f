"""Issue 11: the leave-one-gait-out protocol, ``train --model auto`` and intact-only training, on small
synthetic sets with two gaits (``limbwatch.detect._synthetic``; seconds, not minutes)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from limbwatch.cli import main
from limbwatch.dataset import load_dataset
from limbwatch.detect._synthetic import write_synthetic_dataset
from limbwatch.detect.features import dataset_features
from limbwatch.workflow import protocol
from limbwatch.diagnose.diagnoser import DiagnoserConfig
from limbwatch.limbs import Condition

FAST = DiagnoserConfig(classifier="linear", calibration_folds=2)


@pytest.fixture(scope="module")
def two_gaits(tmp_path_factory):
    """Two synthetic gaits (pronk, trot): per gait 4 intact, 1 per lost limb, 1 mid-run per limb; 8 s each."""
    return write_synthetic_dataset(tmp_path_factory.mktemp("gaits") / "data", seed=21,
                                   trials_per_condition={Condition.N: 4, Condition.LF: 1, Condition.RF: 1,
                                                         Condition.LB: 1, Condition.RB: 1},
                                   midrun_per_fault=1, duration_s=8.0, gaits=("pronk", "trot"))


def test_holdout_never_fits_on_the_held_out_gait(two_gaits):
    ds = load_dataset(two_gaits)
    gait_of = {i.name: i.meta["policy"] for i in ds.labeled()}
    cond_of = {i.name: i.condition for i in ds.labeled()}
    seen_by_choice = []

    def chooser(feats, candidates, **kw):
        seen_by_choice.append({gait_of[i.name] for i in feats})
        return protocol.choose_model(feats, candidates, **kw)

    res = protocol.holdout_compare(two_gaits, candidates=("winstats",), quick=True, diagnoser=FAST,
                                   chooser=chooser, log=lambda m: None)
    rows = [r for r in res["rows"] if "error" not in r]
    assert {(r["holdout"], r["protocol"]) for r in rows} == {(g, p) for g in ("pronk", "trot")
                                                           for p in protocol.PROTOCOLS}
    # the model choice for gait G saw only the other gait (labelled and unlabeled, per held-out gait)
    assert seen_by_choice == [{"trot"}] * 2 + [{"pronk"}] * 2
    for r in rows:
        fitted = {gait_of[n] for n in r["fitted_on"]}
        tested = {gait_of[n] for n in r["tested_on"]}
        assert tested == {r["holdout"]}
        assert not set(r["fitted_on"]) & set(r["tested_on"])
        if r["protocol"] == "zero-shot":
            assert r["holdout"] not in fitted
        else:
            assert fitted == {r["holdout"]}
        if r["protocol"] == "unlabeled":  # fitted on intact trials only
            assert all(cond_of[n] is Condition.N for n in r["fitted_on"])
        assert r["n_trials"] == len(r["tested_on"])


def test_holdout_is_deterministic_and_cli_writes_json(two_gaits, tmp_path, capsys):
    out = tmp_path / "h.json"
    args = ["compare", str(two_gaits), "--holdout", "policy", "--models", "winstats", "--quick",
            "--protocols", "unlabeled", "--json", str(out)]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "leave one policy out" in text and "unlabeled" in text
    a = json.loads(out.read_text())
    assert main(args) == 0
    b = json.loads(out.read_text())
    assert a == b
    assert {r["holdout"] for r in a["rows"]} == {"pronk", "trot"}


def test_holdout_needs_a_group_column(tmp_path, capsys):
    root = write_synthetic_dataset(tmp_path / "d", seed=1, trials_per_condition={Condition.N: 2, Condition.LF: 1},
                                   duration_s=6.0)
    assert main(["compare", str(root), "--holdout", "policy"]) == 2
    assert "policy" in capsys.readouterr().err


def test_choose_model_ranks_out_of_fold_and_says_why(two_gaits):
    ds = load_dataset(two_gaits)
    infos = [i for i in ds.labeled() if i.meta["policy"] == "pronk"]
    feats = dict(zip(infos, dataset_features(ds, infos), strict=True))
    res = protocol.choose_model(feats, ("iforest", "winstats"), mode="unlabeled", quick=True, log=lambda m: None)
    ok = [r for r in res["table"] if "error" not in r]
    assert {r["model"] for r in ok} == {"iforest", "winstats"}
    # the chosen one has the best key, and every trial was tested exactly once out of fold
    assert res["best"] == min(ok, key=lambda r: tuple(r["key"]))["model"]
    for r in ok:
        assert r["n_trials"] == len(infos)
    text = protocol.format_choice(res)
    assert "chosen: " + res["best"] in text and "out of fold" in text


def test_model_auto_prints_the_choice_made_off_the_test_split(two_gaits, capsys, monkeypatch):
    import limbwatch.workflow.protocol as p

    calls = {}
    real = p.choose_model

    def spy(feats, candidates, **kw):
        calls["names"] = {i.name for i in feats}
        return real(feats, candidates, **kw)

    monkeypatch.setattr(p, "choose_model", spy)
    model, intact_only = p.auto_model(two_gaits, candidates=("iforest", "winstats"), quick=True,
                                      out=lambda s: print(s), log=lambda m: None)
    text = capsys.readouterr().out
    assert model in ("iforest", "winstats") and "chosen: " + model in text and not intact_only
    # the choice never sees the test split that `evaluate` reports on
    from limbwatch.splits import split_trials

    test_names = {i.name for i in split_trials(load_dataset(two_gaits).labeled(), seed=0).test}
    assert calls["names"] and not calls["names"] & test_names


@pytest.fixture(scope="module")
def intact_and_faults(tmp_path_factory):
    """Training folder: 10 intact pronking trials. Test folder (other seed): 6 intact, 2 per lost limb, 1 mid-run each."""
    base = tmp_path_factory.mktemp("intact")
    train = write_synthetic_dataset(base / "train", seed=31, trials_per_condition={Condition.N: 10},
                                    duration_s=10.0)
    test = write_synthetic_dataset(base / "test", seed=32,
                                   trials_per_condition={Condition.N: 6, Condition.LF: 2, Condition.RF: 2,
                                                         Condition.LB: 2, Condition.RB: 2},
                                   midrun_per_fault=1, duration_s=10.0)
    return train, test


def _alarm_outcomes(model_dir, test_root):
    from limbwatch.detect.bundle import load_bundle
    from limbwatch.workflow.model import read_diagnoser

    diag = read_diagnoser(model_dir, load_bundle(model_dir).detector)
    ds = load_dataset(test_root)
    flagged = lost = fa = intact = 0
    for f in dataset_features(ds, ds.labeled()):
        v = diag.diagnose_trial(f).verdict.value
        if f.condition.is_intact:
            intact += 1
            fa += v != "N"
        else:
            lost += 1
            flagged += v != "N"
    return flagged / lost, fa, intact, diag


def test_intact_only_training_flags_held_out_losses(intact_and_faults, tmp_path, capsys):
    """The study's premise: no fault label anywhere in training. Floors: the intact-only default (a window
    model) must flag at
    least 90 % of the unseen lost-limb trials (the issue's detection bar) and more than the per-sample
    default (``iforest``, the issue's baseline: 10/100 on foreign gaits) trained the same way, with at
    most one of the six unseen intact trials alarmed (the issue's window model: 1 in 35)."""
    from limbwatch.workflow.model import train_model

    train, test = intact_and_faults
    share = {}
    from limbwatch.workflow.defaults import DEFAULT_INTACT_ONLY_MODEL

    # the CLI on an intact-only folder: intact-only training and its default model, without being told
    assert main(["train", str(train), "--out", str(tmp_path / "default")]) == 0
    meta = json.loads((tmp_path / "default" / "bundle.json").read_text())
    assert meta["model"] == DEFAULT_INTACT_ONLY_MODEL and meta["data"]["intact_only"] is True
    from limbwatch.diagnose.config import DiagnoserConfig

    # the baseline: the per-sample forest with the per-limb CUSUM of z (the unlabeled path before the robot window)
    train_model(train, tmp_path / "iforest", model="iforest", log=lambda m: None,
                diagnoser=DiagnoserConfig(intact_alarm="cusum_z"))
    for name in ("default", "iforest"):
        share[name], fa, n_intact, diag = _alarm_outcomes(tmp_path / name, test)
        assert diag.fit_report_["intact_only"]
        if name == "default":
            assert diag.fit_report_["arbiter"]["kind"] == "intact"  # the whole robot's window decides
            assert fa <= 1, f"{fa} of {n_intact} unseen intact trials alarmed"
        else:
            assert diag.detection_ == "cusum_z" and diag.fit_report_["false_alarms_per_hour_target"] == 1.0
    assert share["default"] >= 0.9
    assert share["default"] > share["iforest"]


def test_intact_only_threshold_follows_the_false_alarm_target(intact_and_faults):
    from limbwatch.detect.registry import get_detector_class
    from limbwatch.diagnose.config import DiagnoserConfig
    from limbwatch.diagnose.unlabeled import IntactCalibration, calibrate_intact, cusum_max_trace

    train, test = intact_and_faults
    ds = load_dataset(train)
    feats = dataset_features(ds, ds.labeled())
    tds = load_dataset(test)
    unseen = [f for f in dataset_features(tds, tds.labeled()) if f.condition.is_intact]  # seed 32: no fit saw them
    cls = get_detector_class("winstats")
    det = cls(cls.quick_config()).fit(feats[:6], feats[6:])
    hs, peaks = [], []
    for target in (10.0, 1.0, 0.1):
        d = calibrate_intact(det, feats[6:], calibration=IntactCalibration(target),
                             config=DiagnoserConfig(intact_alarm="cusum_z"))  # the target sets its h
        hs.append(d.h_)
        # the rule: never alarms on its own calibration trials
        for f in feats[6:]:
            s, g = cusum_max_trace(d, f)
            assert s[g].max(initial=0.0) < d.h_
        # held out: the six unseen intact trials (1 min of gait) at 1 and 0.1 false alarms per hour alarm none
        # (measured peaks 0.62 and 0.52 of the level; 0.79 at 10/h)
        peak = max(float(cusum_max_trace(d, f)[0][cusum_max_trace(d, f)[1]].max(initial=0.0)) for f in unseen)
        peaks.append(peak / d.h_)
        if target <= 1.0:
            assert peak < d.h_, f"target {target}/h: an unseen intact trial reached {peak / d.h_:.2f} h"
    assert hs[0] <= hs[1] <= hs[2] and hs[0] < hs[2]
    print("unseen intact peak / h per target:", [round(x, 3) for x in peaks])


def test_train_cli_intact_only_flag_ignores_fault_trials(intact_and_faults, tmp_path, capsys):
    _, test = intact_and_faults  # a folder with faults: --intact-only uses its intact trials only
    out = tmp_path / "m"
    assert main(["train", str(test), "--out", str(out), "--model", "winstats", "--intact-only",
                 "--false-alarms-per-hour", "2"]) == 0
    meta = json.loads((out / "bundle.json").read_text())
    data = meta.get("data", meta)
    parts = data["parts"]
    assert data["intact_only"] is True and data["false_alarms_per_hour_target"] == 2.0
    assert all(p["condition"] == "N" for part in ("train", "val") for p in parts[part])
    err = capsys.readouterr().err
    assert "false alarm" in err
    # a few intact trials: the whole robot's covariance rests on too few windows, and train says so
    assert "warning: the whole robot's covariance rests on" in err and "an hour" in err
    assert main(["train", str(test), "--out", str(out), "--false-alarms-per-hour", "0"]) == 2


def test_window_features_see_the_lost_limbs_load_share():
    """Physics: a lost limb carries no load, so its share of the four limbs' current drops (1/4 when intact)."""
    from limbwatch.detect._synthetic import synthetic_trial
    from limbwatch.detect.features import trial_features
    from limbwatch.detect.windows import WindowFeatureConfig, feature_names, window_features
    from limbwatch.limbs import ARRAY_ORDER

    cfg = WindowFeatureConfig()
    chans = ("position_m", "velocity_mps", "current_alpha_A", "current_beta_A")
    names = feature_names(cfg, chans, Condition.LF.limb)
    k = names.index("load_share")
    shares = {}
    for cond in (Condition.N, Condition.LF):
        f = trial_features(synthetic_trial(cond, seed=3, duration_s=10.0))
        X = window_features(f, cfg, chans)
        m = f.motion & np.isfinite(X[:, ARRAY_ORDER.index(Condition.LF.limb), k])
        shares[cond] = float(np.median(X[m, ARRAY_ORDER.index(Condition.LF.limb), k]))
    assert abs(shares[Condition.N] - 0.25) < 0.05
    assert shares[Condition.LF] < shares[Condition.N] - 0.05


def test_contrast_features_cancel_what_the_whole_robot_does_and_keep_the_odd_limb():
    """``contrast``: a change common to all four limbs (a heavier robot draws more current on every
    motor; a slope shifts every leg's extension) leaves the contrast statistics unchanged, while a
    change of one limb alone moves that limb's contrast; batch and stream give the same numbers."""
    from limbwatch.detect._synthetic import synthetic_trial
    from limbwatch.detect.features import trial_features
    from limbwatch.detect.windows import (WindowFeatureConfig, WindowStream, _held_inputs, _held_window_features,
                                          feature_names)
    from limbwatch.limbs import ARRAY_ORDER

    cfg = WindowFeatureConfig(window_ticks=30, contrast=True)
    chans = ("position_m", "velocity_mps", "current_alpha_A", "current_beta_A")
    f = trial_features(synthetic_trial(Condition.N, seed=4, duration_s=6.0))
    vals, avail = _held_inputs(f, ARRAY_ORDER, chans, cfg.max_hold_ticks)
    base = _held_window_features(vals, avail, cfg, chans)
    common = vals.copy()
    common[..., 0] += 0.02  # every leg 2 cm more extended
    common[..., 2:] = 1.3 * common[..., 2:] + 0.1  # every motor 30 % more current and an offset
    moved = _held_window_features(common, avail, cfg, chans)
    n_stats = len(cfg.stats) * len(chans)
    ok = np.isfinite(base).all(axis=(1, 2))
    assert ok.sum() > 100
    np.testing.assert_allclose(moved[ok][..., :n_stats], base[ok][..., :n_stats], atol=1e-6)
    one = vals.copy()
    one[:, 0, 2:] *= 1.3  # only LF's motors
    odd = _held_window_features(one, avail, cfg, chans)
    names = feature_names(cfg, chans, ARRAY_ORDER[0])
    k = names.index("std(current_alpha_A)")
    raw = _held_window_features(vals, avail, WindowFeatureConfig(window_ticks=30), chans)[ok][..., k]  # (n, L)
    expected = np.log(1.3) - np.log((1.3 * raw[:, 0] + raw[:, 1:].sum(axis=1)) / raw.sum(axis=1))
    np.testing.assert_allclose(odd[ok][:, 0, k] - base[ok][:, 0, k], expected, rtol=1e-6, atol=1e-9)
    assert (expected > 0.15).all()  # LF stands out; the others move by the shift of the average only
    ws = WindowStream(cfg, chans)
    streamed = np.stack([ws.push(vals[t], avail[t]) for t in range(len(vals))])
    np.testing.assert_allclose(streamed[ok], base[ok], rtol=1e-9, atol=1e-12)
