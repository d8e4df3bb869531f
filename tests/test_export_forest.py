"""``limbwatch export MODEL --onnx`` on the default model (per-limb isolation forests): the ONNX graph, run by
onnxruntime, gives limbwatch's own scores and flags on the model's held-out test trials."""

from __future__ import annotations

import json

import numpy as np

from limbwatch.cli import main


def test_default_model_exports_to_onnx_and_scores_the_test_trials_as_limbwatch(tiny_model, tmp_path, capsys):
    import onnxruntime  # noqa: F401 - a declared dependency (limbwatch[onnx]): CI fails, never skips, without it

    from limbwatch.detect.bundle import load_bundle, read_bundle_json
    from limbwatch.detect.export import onnx_scores
    from limbwatch.detect.features import channel_indices, trial_features
    from limbwatch.readers import read_any

    out = tmp_path / "iforest.onnx"
    assert main(["export", str(tiny_model), "--onnx", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["onnx"] == str(out) and doc["max_abs_score_difference"] < 1e-5
    det = load_bundle(tiny_model).detector
    assert det.name == "iforest"

    meta = read_bundle_json(tiny_model)
    root = meta["data"]["root"]
    test = [f"{root}/{p['file']}" for p in meta["data"]["parts"]["test"]]
    assert test
    raw = out.read_bytes()
    compared = 0
    for path in test:
        f = trial_features(read_any(path))
        ref = det.score_trial(f)  # (T, 4) in ARRAY_ORDER, NaN where a limb has no sample
        idx = channel_indices(f.grid, det.channels_)
        limbs = [f.grid.limb_index(lb) for lb in det.limbs_]
        x = f.grid.values[:, limbs][:, :, idx]
        ok = np.isfinite(x).all(axis=(1, 2))
        score, flag = onnx_scores(raw, x[ok])
        for j, lb in enumerate(det.limbs_):
            want = ref[ok, lb.code]
            have = score[:, j]
            m = np.isfinite(want)
            assert m.sum() > 100, (path, lb)
            np.testing.assert_allclose(have[m], want[m], rtol=0, atol=2e-6)
            thr = det.thresholds_[lb].threshold
            clear = np.abs(want[m] - thr) > 1e-5  # float32 rounding can only matter at the threshold itself
            assert (flag[:, j][m][clear] == (want[m][clear] > thr)).all()
            compared += int(m.sum())
    assert compared > 1000
