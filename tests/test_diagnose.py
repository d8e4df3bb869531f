"""The Diagnoser (issue 5): verdicts, batch = streaming, unknown on poor data, persistence, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from limbwatch.detect import registry
from limbwatch.detect.features import trial_features
from limbwatch.diagnose import Diagnoser
from limbwatch.workflow.model import read_diagnoser, write_diagnoser
from limbwatch.diagnose.diagnoser import _CODE
from limbwatch.diagnose.evaluate import diagnosis_report, format_diagnosis
from limbwatch.limbs import Condition, Limb
from limbwatch.trial import Trial
from limbwatch.verdict import Gait, StreamScorer, Verdict


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    from helpers import synthetic_split

    root, (tr, va, te) = synthetic_split(tmp_path_factory.mktemp("diag") / "data", seed=5, duration_s=12.0,
                                         trials_per_condition={Condition.N: 8, Condition.LF: 4, Condition.RF: 4,
                                                               Condition.LB: 4, Condition.RB: 4}, midrun_per_fault=3)
    cls = registry.get_detector_class("pca")
    det = cls(cls.quick_config(seed=0)).fit(tr, va)
    return root, tr, va, te, det, Diagnoser(det).fit(tr, val=va)


def _ticks(f):
    return f.grid.ticks()


def test_verdicts_and_alarm_times_on_synthetic_trials(synth):
    *_, te, det, diag = synth
    assert diag.detection_ == "learned"
    assert te, "the split has test trials"
    for f in te:
        a = diag.diagnose_trial(f)
        truth = Verdict.of(f.condition)
        assert a.verdict is truth, f.name
        if truth is Verdict.N:
            assert a.alarm_time_ms is None and a.trace.first_alarm() is None
        elif f.info.is_midrun:
            assert a.alarm_time_ms >= f.info.fault_time_ms  # never before the fault
        assert set(a.per_limb) == set(Limb)
        assert a.recovery_gait is (Gait.PRONK if truth is Verdict.N else Gait.tripod_without(truth.limb))


def test_streaming_equals_batch(synth):
    *_, te, det, diag = synth
    assert isinstance(diag, StreamScorer)
    for f in [x for x in te if x.info.is_midrun][:1] + [x for x in te if x.condition is Condition.N][:1]:
        batch = diag.diagnose_trial(f)
        diag.reset()
        codes = np.array([_CODE[diag.update_one(t).verdict] for t in _ticks(f)])
        np.testing.assert_array_equal(codes, batch.trace.verdict)
        diag.reset()


def test_a_limb_without_records_is_unknown_not_lost(synth):
    *_, te, det, diag = synth
    f = next(x for x in te if x.condition is Condition.N)
    g = f.grid
    present = g.present.copy()
    values = g.values.copy()
    present[:, 1] = False  # LB never reports
    values[:, 1] = np.nan
    trial = Trial.from_arrays(g.t0_ms + 1000.0 * g.time_s, values, present=present)
    a = diag.diagnose_trial(trial_features(trial, f.info))
    assert a.verdict is Verdict.UNKNOWN
    # silent for a while mid-run: unknown meanwhile, never "LB lost"
    present = g.present.copy()
    moving = np.flatnonzero(f.motion)
    present[moving[100]:moving[100] + 120, 1] = False
    trial = Trial.from_arrays(g.t0_ms + 1000.0 * g.time_s, np.where(present[:, :, None], g.values, np.nan),
                              present=present)
    a = diag.diagnose_trial(trial_features(trial, f.info))
    seen = {a.trace.verdict_at(k) for k in range(g.n_ticks)}
    assert Verdict.UNKNOWN in seen and Verdict.LB not in seen


def test_diagnoser_json_round_trip(synth, tmp_path):
    from limbwatch.detect.bundle import save_bundle

    *_, te, det, diag = synth
    save_bundle(det, tmp_path / "m")
    write_diagnoser(tmp_path / "m", diag)
    again = read_diagnoser(tmp_path / "m")
    f = te[0]
    np.testing.assert_array_equal(again.diagnose_trial(f).trace.verdict, diag.diagnose_trial(f).trace.verdict)
    assert again.h_ == diag.h_ and again.classes_ == diag.classes_


@pytest.fixture()
def saved_model(synth, tmp_path):
    """The synthetic pca model and its calibrated Diagnoser written to one bundle folder."""
    from limbwatch.detect.bundle import save_bundle

    *_, det, diag = synth
    folder = save_bundle(det, tmp_path / "m")
    write_diagnoser(folder, diag)
    return folder


def test_diagnoser_json_is_listed_with_its_hash(saved_model):
    import hashlib

    from limbwatch.detect.bundle import read_bundle_json

    listed = read_bundle_json(saved_model)["files"]["diagnoser.json"]
    raw = (saved_model / "diagnoser.json").read_bytes()
    assert listed == {"sha256": hashlib.sha256(raw).hexdigest(), "bytes": len(raw)}


def test_tampered_diagnoser_json_is_a_model_error(saved_model):
    """The issue's attack: h multiplied by 1000 (the model would never alarm) must not load."""
    from limbwatch.errors import ModelError

    path = saved_model / "diagnoser.json"
    d = json.loads(path.read_text())
    d["state"]["h"] *= 1000
    path.write_text(json.dumps(d, indent=1, sort_keys=True) + "\n")
    with pytest.raises(ModelError, match=r"diagnoser\.json.*sha256 mismatch"):
        read_diagnoser(saved_model)


def test_missing_diagnoser_json_is_a_model_error_and_uncalibrated_only_on_request(saved_model, synth):
    from limbwatch.diagnose.diagnoser import is_calibrated
    from limbwatch.errors import ModelError

    (saved_model / "diagnoser.json").unlink()
    with pytest.raises(ModelError, match=r"diagnoser\.json: missing"):
        read_diagnoser(saved_model)
    unc = read_diagnoser(saved_model, uncalibrated=True)
    assert not is_calibrated(unc) and unc.detection_ == "cusum_z"
    assert is_calibrated(synth[-1])


def test_bundle_without_a_diagnoser_is_refused_unless_uncalibrated(synth, tmp_path):
    from limbwatch.detect.bundle import save_bundle
    from limbwatch.errors import ModelError

    folder = save_bundle(synth[-2], tmp_path / "bare")
    with pytest.raises(ModelError, match=r"bare/diagnoser\.json: missing.*--uncalibrated"):
        read_diagnoser(folder)
    assert read_diagnoser(folder, uncalibrated=True).fit_report_ == {"calibrated": False}


def test_foreign_diagnoser_json_is_a_model_error(synth, saved_model, tmp_path):
    """A diagnoser.json copied from another model folder, or dropped into a bundle that lists none."""
    from limbwatch.detect.bundle import save_bundle
    from limbwatch.errors import ModelError

    *_, tr, va, te, det, diag = synth
    other_cls = registry.get_detector_class("pca")
    other = other_cls(other_cls.quick_config(seed=0)).fit(tr[: len(tr) // 2], va)  # another model
    ofolder = save_bundle(other, tmp_path / "other")
    write_diagnoser(ofolder, Diagnoser(other).fit(tr, val=va))
    assert (ofolder / "diagnoser.json").read_bytes() != (saved_model / "diagnoser.json").read_bytes()
    (saved_model / "diagnoser.json").write_bytes((ofolder / "diagnoser.json").read_bytes())
    with pytest.raises(ModelError, match=r"m/diagnoser\.json.*sha256 mismatch"):
        read_diagnoser(saved_model)
    bare = save_bundle(det, tmp_path / "bare")
    (bare / "diagnoser.json").write_bytes((ofolder / "diagnoser.json").read_bytes())
    with pytest.raises(ModelError, match=r"bare/diagnoser\.json: not listed"):
        read_diagnoser(bare)


def test_cli_uncalibrated_is_said_and_otherwise_exit_3(saved_model, synth, capsys):
    from limbwatch.cli import main

    root = synth[0]
    log = str(next(root.glob("LF_*.txt")))
    (saved_model / "diagnoser.json").unlink()
    assert main(["diagnose", str(saved_model), log, "--json"]) == 3
    assert "diagnoser.json: missing" in capsys.readouterr().err
    assert main(["diagnose", str(saved_model), log, "--json", "--uncalibrated"]) == 0
    cap = capsys.readouterr()
    assert json.loads(cap.out)[0]["calibrated"] is False and "--uncalibrated" in cap.err
    assert main(["diagnose", str(saved_model), log, "--uncalibrated"]) == 0
    assert "uncalibrated" in capsys.readouterr().out


def test_report_measures(synth):
    *_, va, te, det, diag = synth
    r = diagnosis_report(det, te, diagnoser=diag)
    assert r["trial"]["accuracy"] == 1.0 and r["false_alarms"]["count"] == 0
    assert r["delay"]["detected"] == r["delay"]["n_midrun"] > 0
    assert 0 <= r["delay"]["median_samples"] <= r["delay"]["p95_samples"]
    assert sum(sum(row.values()) for row in r["trial"]["confusion"].values()) == len(te)
    text = format_diagnosis(r)
    assert "false alarms" in text and "detection delay" in text
    json.dumps(r)


def test_default_model_names_the_held_out_quick_trials(default_model, quick_dataset, midrun_heldout, capsys):
    """`limbwatch diagnose --json` on the trials the default model never saw: the test split of `quick`
    (as ``bundle.json`` records it: one intact trial and one whole-trial loss per limb) and the held-out
    mid-run losses (conftest). Every object has the documented keys; the verdict is right on at least
    9 of the 13 trials (2 below the measured count; a guess among the five verdicts reaches 7 with
    probability < 1 %, the floor this test had); an intact trial never alarms. (The trials the model was
    trained or validated on are not a measure of anything and are not used.)"""
    from limbwatch.cli import main
    from limbwatch.dataset import load_dataset
    from limbwatch.detect.bundle import read_bundle_json

    from test_detection_before_switch import guess_floor

    test_part = read_bundle_json(default_model)["data"]["parts"]["test"]
    truth = {str(quick_dataset / p["file"]): p["condition"] for p in test_part}
    truth.update({str(i.path): i.condition.value for i in load_dataset(midrun_heldout).labeled()})
    assert len(truth) == 13 and {"N", "LF", "RF", "LB", "RB"} <= set(truth.values())
    capsys.readouterr()
    assert main(["diagnose", str(default_model), *truth, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out) == len(truth)
    right = 0
    for r in out:
        assert set(r) == {"file", "verdict", "fault", "confidence", "calibrated", "alarm_time_ms", "per_limb",
                          "recovery_gait", "expected", "right", "seen_in_training"}
        # the label from the file's manifest, and none of these trials was trained or validated on
        assert r["expected"] == truth[r["file"]] and r["right"] == (r["verdict"] == r["expected"])
        assert r["seen_in_training"] is False
        # the Minitaur's `quick` manifest has no fault column: every fault there is lost (issue 13)
        assert r["fault"] == (None if r["verdict"] in ("N", "unknown") else "lost")
        assert r["calibrated"] is True
        assert set(r["per_limb"]) == {"LF", "RF", "LB", "RB"}
        assert all(set(v) == {"score", "flagged_share"} for v in r["per_limb"].values())
        assert (r["alarm_time_ms"] is None) == (r["verdict"] == "N")
        assert r["recovery_gait"] == ("pronk" if r["verdict"] == "N" else
                                      "stand" if r["verdict"] == "unknown" else f"tripod_no_{r['verdict']}")
        if truth[r["file"]] == "N":
            assert r["verdict"] == "N", r
        right += r["verdict"] == truth[r["file"]]
    # measured 11 of 13 (midrun_heldout seed 23, the default model of quick seed 0); the floor is 2 below that,
    # above the guess floor (7 of 13)
    assert right >= max(11 - 2, guess_floor(len(out), p=0.2)), f"{right} of {len(out)} held-out trials named right"

# ------------------------------------------------------------------ refusals of a consistently re-sealed folder
def _reseal(folder, edit) -> None:
    """Apply ``edit`` to ``bundle.json``'s content and write it back with a consistent content hash: what a user
    (or a tool) that rewrites the file properly produces; only the checks past the hash can refuse it."""
    from limbwatch.detect.bundle import BUNDLE_JSON, _seal, read_bundle_json

    meta = read_bundle_json(folder)
    edit(meta)
    (folder / BUNDLE_JSON).write_text(json.dumps(_seal(meta), indent=1, sort_keys=True) + "\n")


def test_a_resealed_bundle_naming_an_unknown_model_is_refused_naming_the_file(saved_model):
    from limbwatch.detect.bundle import load_bundle, read_bundle_json
    from limbwatch.errors import ModelError

    _reseal(saved_model, lambda m: m.update(model="nosuchmodel"))
    read_bundle_json(saved_model)  # the hash is consistent
    with pytest.raises(ModelError, match=r"m/bundle\.json: unknown model 'nosuchmodel'"):
        load_bundle(saved_model)
    with pytest.raises(ModelError, match=r"m/bundle\.json"):
        read_diagnoser(saved_model)


@pytest.mark.parametrize("how", ["drop_row", "transpose", "flatten", "missing", "int32"])
def test_resealed_weights_of_the_wrong_shape_are_refused_naming_the_file(saved_model, how):
    """Every array of the weights file in turn, rewritten with another shape (or dtype, or gone), and listed
    in ``bundle.json`` with its new sha256 and size: a ModelError naming the folder's bundle, never a
    NumPy error or a model that scores garbage."""
    import hashlib

    from safetensors.numpy import load as st_load, save as st_save

    from limbwatch.detect.bundle import WEIGHTS, load_bundle
    from limbwatch.errors import ModelError

    wpath = saved_model / WEIGHTS
    arrays = st_load(wpath.read_bytes())
    assert arrays
    for name in sorted(arrays):
        bad = dict(arrays)
        a = arrays[name]
        if how == "drop_row":
            bad[name] = a[:-1] if len(a) > 1 else np.zeros((0,) + a.shape[1:], a.dtype)
        elif how == "transpose":
            if a.ndim < 2 or a.shape[0] == a.shape[1]:
                continue
            bad[name] = np.ascontiguousarray(a.T)
        elif how == "flatten":
            if a.ndim < 2:
                bad[name] = a.reshape(1, -1)
            else:
                bad[name] = a.reshape(-1)
        elif how == "missing":
            del bad[name]
        else:
            bad[name] = a.astype(np.int32)
        raw = st_save(bad)
        wpath.write_bytes(raw)
        _reseal(saved_model, lambda m: m["files"].update({WEIGHTS: {"sha256": hashlib.sha256(raw).hexdigest(),
                                                                    "bytes": len(raw)}}))
        with pytest.raises(ModelError, match=rf"{saved_model}"):
            load_bundle(saved_model)
    wpath.write_bytes(st_save(arrays))


def test_a_resealed_diagnoser_json_of_another_model_or_version_is_refused_naming_the_file(saved_model):
    from limbwatch.detect.bundle import attach_file
    from limbwatch.errors import ModelError

    path = saved_model / "diagnoser.json"
    good = json.loads(path.read_text())
    for key, value, words in (("model", "iforest", r"made for model 'iforest', the bundle holds 'pca'"),
                              ("format_version", 99, r"format version 99"),
                              ("format", "something-else", r"not a limbwatch diagnoser file")):
        d = dict(good, **{key: value})
        attach_file(saved_model, "diagnoser.json", (json.dumps(d, indent=1, sort_keys=True) + "\n").encode())
        with pytest.raises(ModelError, match=rf"m/diagnoser\.json: {words}"):
            read_diagnoser(saved_model)
    # a state of another shape (the normaliser of a robot with other limbs), consistently listed
    d = json.loads(json.dumps(good))
    st = d["state"]
    bad_key = next(k for k in sorted(st) if isinstance(st[k], list) and st[k])
    st[bad_key] = st[bad_key][:-1]
    attach_file(saved_model, "diagnoser.json", (json.dumps(d, indent=1, sort_keys=True) + "\n").encode())
    with pytest.raises(ModelError, match=r"m/diagnoser\.json"):
        read_diagnoser(saved_model)
