"""The paper detector's parts: threshold rule, NumPy vs torch, determinism, bundles and their errors, ONNX."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from limbwatch.dataset import load_dataset, write_manifest
from limbwatch.detect._synthetic import write_synthetic_dataset
from limbwatch.detect.autoencoder import PaperConfig, PaperDetector
from limbwatch.detect.bundle import BUNDLE_JSON, WEIGHTS, load_bundle, save_bundle
from limbwatch.detect.features import STATE_INDEX, dataset_features, file_sha256
from limbwatch.detect.threshold import ThresholdRule, choose_threshold, share_above
from limbwatch.errors import InputError, ModelError
from limbwatch.limbs import ARRAY_ORDER, Condition, Limb
from limbwatch.splits import split_trials
from helpers import synthetic_split

SMALL = {Condition.N: 6, Condition.LF: 2, Condition.RF: 2, Condition.LB: 2, Condition.RB: 2}


# ------------------------------------------------------------------------------ threshold rule
def test_target_recall_picks_the_largest_x_that_catches_enough():
    rng = np.random.default_rng(0)
    train = rng.normal(1.0, 0.1, 5000)
    val_intact = rng.normal(1.0, 0.1, 2000)
    val_fault = rng.normal(1.6, 0.1, 1000)
    rule = ThresholdRule(target_recall=0.95)
    c = choose_threshold(train, val_intact, val_fault, rule)
    assert c.rule == "target_recall" and c.reached
    thr = c.train_mean + c.x * c.train_std
    assert c.threshold == pytest.approx(thr)
    assert share_above(val_fault, np.array([c.threshold]))[0] >= 0.95
    # one grid step further would miss the target
    nxt = c.train_mean + (c.x + rule.x_step) * c.train_std
    assert share_above(val_fault, np.array([nxt]))[0] < 0.95
    assert len(c.curve_x) == len(c.curve_tnr) == len(c.curve_tpr) == rule.x_grid().size


def test_without_fault_labels_x_follows_the_false_alarm_target():
    rng = np.random.default_rng(1)
    train = rng.gamma(2.0, 1.0, 5000)
    val_intact = rng.gamma(2.0, 1.0, 4000)
    rule = ThresholdRule(target_false_alarm_rate=0.02)
    c = choose_threshold(train, val_intact, np.zeros(0), rule)
    assert c.rule == "target_false_alarm_rate" and c.reached and c.n_val_fault == 0
    assert share_above(val_intact, np.array([c.threshold]))[0] <= 0.02
    prev = c.train_mean + (c.x - rule.x_step) * c.train_std
    assert share_above(val_intact, np.array([prev]))[0] > 0.02  # the smallest x within budget
    assert all(v is None for v in c.curve_tpr)


def test_unreachable_recall_falls_back_to_the_best_reachable_minus_slack():
    rng = np.random.default_rng(2)
    train = rng.normal(1.0, 0.1, 5000)
    # 10 % of the faults score low (never flagged at x >= 0): 99 % recall is out of reach, 90 % is the best
    fault = np.r_[rng.normal(0.5, 0.05, 100), rng.normal(2.0, 0.1, 900)]
    rule = ThresholdRule(target_recall=0.99, fallback_slack=0.01)
    c = choose_threshold(train, rng.normal(1.0, 0.1, 2000), fault, rule)
    assert not c.reached
    tpr = np.array(c.curve_tpr)
    assert tpr[c.curve_x.index(c.x)] >= tpr.max() - 0.01
    assert c.x > 5.0  # not the most sensitive end: the low-scoring faults are given up, not chased
    assert c.x == max(x for x, t in zip(c.curve_x, tpr) if t >= tpr.max() - 0.01)


# ------------------------------------------------------------------------------ fitted paper model
@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return synthetic_split(tmp_path_factory.mktemp("unit") / "data", seed=1, trials_per_condition=SMALL,
                           midrun_per_fault=1, duration_s=10.0)


@pytest.fixture(scope="module")
def paper(data):
    _, (train, val, _) = data
    return PaperDetector(PaperDetector.quick_config(seed=2)).fit(train, val)


def test_numpy_matches_torch(paper, data):
    _, (_, _, test) = data
    rng = np.random.default_rng(0)
    for lb, m in paper.models_.items():
        x = np.concatenate([f.limb_values(lb) for f in test])
        span = m.data_max_ - m.data_min_
        x = np.concatenate([x, m.data_min_ - 0.5 * span + rng.random((500, x.shape[1])) * 2 * span])
        np.testing.assert_allclose(m.anomaly_score(x), m.torch_score(x), rtol=0, atol=1e-6)
        xs, rec = m.reconstruct(x)
        assert xs.dtype == np.float32 and rec.shape == x.shape


def test_score_one_matches_batch(paper, data):
    _, (_, _, test) = data
    x = test[0].limb_values(Limb.RB)[:5]
    m = paper.models_[Limb.RB]
    # float32, and the BLAS orders one row and a batch differently: the residual x - x_hat carries ~1e-7 of the
    # scaled input (~1), so a squared-residual score ~1e-4 differs by a few 1e-9 (seen on one CPU: 2.8e-9)
    np.testing.assert_allclose([m.score_one(v) for v in x], m.anomaly_score(x), rtol=1e-5, atol=1e-8)


def test_training_history_and_architecture(paper):
    for lb in ARRAY_ORDER:
        m = paper.models_[lb]
        assert [w.shape for w, _ in m.weights_] == [(8, 4), (4, 8), (2, 4), (4, 2), (8, 4), (4, 8)]
        h = paper.training_history()[lb]
        assert len(h["train"]) == len(h["val"]) == m.epochs_run_ >= 1
        assert 0 <= m.best_epoch_ < m.epochs_run_
        assert all(np.isfinite(h["train"]))


def test_same_seed_same_weights_file(data, tmp_path):
    _, (train, val, _) = data
    cfg = PaperConfig(epochs=3, n_init=2, init_steps=20, seed=9)
    for name in ("a", "b"):
        save_bundle(PaperDetector(cfg).fit(train, val), tmp_path / name)
    assert file_sha256(tmp_path / "a" / WEIGHTS) == file_sha256(tmp_path / "b" / WEIGHTS)
    other = PaperDetector(PaperConfig(epochs=3, n_init=2, init_steps=20, seed=10)).fit(train, val)
    save_bundle(other, tmp_path / "c")
    assert file_sha256(tmp_path / "a" / WEIGHTS) != file_sha256(tmp_path / "c" / WEIGHTS)


def test_training_without_fault_trials(tmp_path):
    from limbwatch.workflow.model import train_model

    root = write_synthetic_dataset(tmp_path / "intact", seed=4, trials_per_condition={Condition.N: 6},
                                   duration_s=10.0)
    bundle = train_model(root, tmp_path / "m", seed=0, epochs=3, log=lambda s: None)
    det = bundle.detector
    assert set(det.thresholds_) == set(ARRAY_ORDER)
    ds = load_dataset(root)
    val = dataset_features(ds, split_trials(ds.labeled(), seed=0).val)
    pooled = det.pooled_scores(val)
    # fresh intact trials (another seed) that neither the fit nor the threshold saw
    fresh_root = write_synthetic_dataset(tmp_path / "fresh", seed=40, trials_per_condition={Condition.N: 4},
                                         duration_s=10.0)
    fds = load_dataset(fresh_root)
    fresh = det.pooled_scores(dataset_features(fds, fds.labeled()))
    target = det.threshold_rule.target_false_alarm_rate
    for lb, c in det.thresholds_.items():
        assert c.rule == "target_false_alarm_rate" and c.n_val_fault == 0
        s, st = pooled[lb]
        # the rule itself: on the validation trials it was set on, at most the target
        assert np.mean(s[st == STATE_INDEX[Condition.N]] > c.threshold) <= target
        # held out: measured 0.061-0.093 per limb (target 0.05; one validation trial sets it); the bound is
        # 3x the target, 0.057 above the worst measured limb
        s, st = fresh[lb]
        assert np.mean(s[st == STATE_INDEX[Condition.N]] > c.threshold) <= 3 * target, lb


# ------------------------------------------------------------------------------ bundle errors
@pytest.fixture
def bundle_dir(paper, tmp_path):
    return save_bundle(paper, tmp_path / "model")


def test_tampered_weights_are_refused(bundle_dir):
    p = bundle_dir / WEIGHTS
    raw = bytearray(p.read_bytes())
    raw[-3] ^= 0x01
    p.write_bytes(bytes(raw))
    with pytest.raises(ModelError, match=r"weights\.safetensors.*sha256 mismatch"):
        load_bundle(bundle_dir)


def test_truncated_weights_are_refused(bundle_dir):
    p = bundle_dir / WEIGHTS
    p.write_bytes(p.read_bytes()[:-10])
    with pytest.raises(ModelError, match=r"weights\.safetensors.*bytes"):
        load_bundle(bundle_dir)


def test_foreign_format_version_is_refused(bundle_dir):
    p = bundle_dir / BUNDLE_JSON
    meta = json.loads(p.read_text())
    meta["format_version"] = 99
    p.write_text(json.dumps(meta))
    with pytest.raises(ModelError, match=r"bundle\.json.*format version 99"):
        load_bundle(bundle_dir)


def test_edited_bundle_json_is_refused(bundle_dir):
    p = bundle_dir / BUNDLE_JSON
    meta = json.loads(p.read_text())
    meta["state"]["thresholds"]["LF"]["threshold"] *= 2
    p.write_text(json.dumps(meta))
    with pytest.raises(ModelError, match=r"bundle\.json.*content hash mismatch"):
        load_bundle(bundle_dir)


def test_malformed_json_is_refused(bundle_dir):
    p = bundle_dir / BUNDLE_JSON
    p.write_text(p.read_text()[:200])
    with pytest.raises(ModelError, match=r"bundle\.json.*not valid JSON"):
        load_bundle(bundle_dir)


@pytest.mark.parametrize("name", [BUNDLE_JSON, WEIGHTS])
def test_missing_file_is_refused(bundle_dir, name):
    (bundle_dir / name).unlink()
    with pytest.raises(ModelError, match=rf"{name.replace('.', '[.]')}.*missing"):
        load_bundle(bundle_dir)


def test_not_a_bundle(tmp_path):
    (tmp_path / BUNDLE_JSON).write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(ModelError, match="not a limbwatch model bundle"):
        load_bundle(tmp_path)
    with pytest.raises(ModelError, match="not a folder"):
        load_bundle(tmp_path / "nope")


def test_bundle_records_what_the_brief_asks(bundle_dir, paper):
    meta = json.loads((bundle_dir / BUNDLE_JSON).read_text())
    assert meta["format_version"] == 2 and meta["model"] == "paper"
    assert meta["config"]["epochs"] == paper.config.epochs and meta["config"]["batch_size"] == paper.config.batch_size
    assert meta["threshold_rule"]["target_recall"] == paper.threshold_rule.target_recall
    assert meta["files"][WEIGHTS]["sha256"] == file_sha256(bundle_dir / WEIGHTS)
    lf = meta["state"]["model"]["LF"]
    assert {"train_loss", "val_loss", "epochs_run", "batch_size", "seed", "scaler_data_min"} <= set(lf)
    assert {"x", "threshold", "curve_x", "curve_tpr"} <= set(meta["state"]["thresholds"]["LF"])
    assert b"pickle" not in (bundle_dir / WEIGHTS).read_bytes()[:200]


def test_refuses_to_overwrite_a_folder_that_is_not_a_bundle(paper, tmp_path):
    (tmp_path / "precious.txt").write_text("x")
    with pytest.raises(InputError, match="not a model bundle"):
        save_bundle(paper, tmp_path)


# ------------------------------------------------------------------------------ ONNX
def test_onnx_matches_numpy(paper, data, tmp_path):
    import onnxruntime  # noqa: F401 - a declared dependency: CI fails, never skips, without it
    from limbwatch.detect.export import export_onnx, onnx_scores

    out = tmp_path / "m.onnx"
    err = export_onnx(paper, out)
    assert out.is_file() and err < 1e-5
    _, (_, _, test) = data
    f = test[0]
    m = np.all([f.limb_mask(lb) for lb in paper.limbs_], axis=0)
    x = np.stack([f.grid.values[m, f.grid.limb_index(lb)] for lb in paper.limbs_], axis=1)
    score, flag = onnx_scores(out.read_bytes(), x)
    ref = paper.score_trial(f)[m][:, [lb.code for lb in paper.limbs_]]
    np.testing.assert_allclose(score, ref, rtol=1e-4, atol=1e-6)
    thr = np.array([paper.thresholds_[lb].threshold for lb in paper.limbs_])
    clear = np.abs(ref - thr) > 1e-5 * np.maximum(1, thr)
    np.testing.assert_array_equal(flag[clear], (ref > thr)[clear])


# ------------------------------------------------------------------------------ which data evaluate accepts
def test_evaluating_training_trials_of_another_dataset_is_refused(data, tmp_path):
    from limbwatch.workflow.evaluation import select_trials
    from limbwatch.workflow.model import train_model

    root, _ = data
    bundle = train_model(root, tmp_path / "m", seed=0, epochs=2, log=lambda s: None)
    same = select_trials(bundle, load_dataset(root), "test")
    assert same.same_dataset and not same.seen and not same.warnings
    names = {p["file"] for p in bundle.data["parts"]["test"]}
    assert {i.path.name for i in same.infos} == names
    every = select_trials(bundle, load_dataset(root), "all")
    assert every.seen and every.warnings
    # another dataset made of the model's training trials: a different split that holds them in its test part
    other = tmp_path / "other"
    other.mkdir()
    rows = []
    for p in bundle.data["parts"]["train"]:
        shutil.copy(root / p["file"], other / p["file"])
        rows.append({"file": p["file"], "condition": p["condition"], "fault_time_ms": p["fault_time_ms"]})
    write_manifest(other / "manifest.csv", rows)
    for split in ("test", "all"):
        with pytest.raises(InputError, match="used to train or validate"):
            select_trials(bundle, load_dataset(other), split)


def test_paper_beats_the_single_channel_baseline_per_limb_on_fresh_synthetic_trials(paper, data, tmp_path):
    """Where a lost limb's own signals change (the synthetic gait), its own model finds it on fresh trials
    (another seed: never seen in fit), better than the best single-channel z-score rule on the same
    samples (``test_detect_contract.single_channel_baseline_auc``: the floor is that baseline, measured
    here, not a number chosen under today's result)."""
    from limbwatch.detect.evaluate import evaluate_detector

    from test_detect_contract import single_channel_baseline_auc

    root = write_synthetic_dataset(tmp_path / "fresh", seed=11, duration_s=10.0,
                                   trials_per_condition={c: 1 for c in SMALL})
    ds = load_dataset(root)
    fresh = dataset_features(ds, ds.labeled())
    ev = evaluate_detector(paper, fresh)
    assert set(ev["per_limb"]) == {"LF", "RF", "LB", "RB"}
    train = data[1][0]
    for limb, r in ev["per_limb"].items():
        floor = single_channel_baseline_auc(train, fresh, Limb[limb])
        assert r["roc_auc"] > floor, f"{limb}: {r['roc_auc']:.3f}, single-channel baseline {floor:.3f}"
