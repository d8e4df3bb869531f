"""limbwatch.Model: one owner of the model folder (train, save, load with every check, diagnose, stream),
and one training code path for ``train``, ``compare`` and the protocol."""

from __future__ import annotations

import json

import numpy as np
import pytest

from limbwatch.detect.bundle import read_bundle_json, save_bundle
from limbwatch.errors import InputError, ModelError
from limbwatch.limbs import Condition
from limbwatch.verdict import Verdict
from limbwatch.workflow import Model


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    from limbwatch.detect._synthetic import write_synthetic_dataset

    return write_synthetic_dataset(tmp_path_factory.mktemp("wf") / "data", seed=5,
                                   trials_per_condition={Condition.N: 8, Condition.LF: 4, Condition.RF: 4,
                                                         Condition.LB: 4, Condition.RB: 4},
                                   duration_s=10.0)


@pytest.fixture(scope="module")
def trained(data, tmp_path_factory):
    model = Model.train(data, model="pca", seed=0, quick=True, log=lambda m: None)
    folder = model.save(tmp_path_factory.mktemp("wf_model") / "m")
    return model, folder


@pytest.fixture()
def folder(trained, tmp_path):
    """A fresh copy of the saved model folder, to damage."""
    import shutil

    return shutil.copytree(trained[1], tmp_path / "m")


def _test_trials(folder, data, condition: str | None = None):
    """The model's held-out test trials (paths), or only those of ``condition``."""
    return [data / p["file"] for p in read_bundle_json(folder)["data"]["parts"]["test"]
            if condition is None or p["condition"] == condition]


def _truth(folder):
    return [Verdict.parse(p["condition"]) for p in read_bundle_json(folder)["data"]["parts"]["test"]]


def test_saved_folder_has_the_three_files_listed_by_hash(trained):
    _, folder = trained
    assert sorted(p.name for p in folder.iterdir()) == ["bundle.json", "diagnoser.json", "weights.safetensors"]
    assert set(read_bundle_json(folder)["files"]) == {"diagnoser.json", "weights.safetensors"}


def test_load_gives_the_same_verdicts_and_the_held_out_limbs(trained, data):
    model, folder = trained
    again = Model.load(folder)
    assert again.calibrated and again.path == folder and again.data == model.data
    paths = _test_trials(folder, data)
    a, b = model.diagnose(paths), again.diagnose(paths)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.trace.verdict, y.trace.verdict)
        assert x.confidence == y.confidence
    truth = _truth(folder)
    right = sum(x.verdict is t for x, t in zip(b, truth, strict=True))
    assert right >= len(paths) - 1, (truth, [x.verdict for x in b])  # held-out trials, synthetic: clear cut


def test_diagnose_takes_paths_trials_and_one_item(trained, data):
    from limbwatch.logs import read_log

    model, folder = trained
    p = _test_trials(folder, data)[0]
    by_path, = model.diagnose(p)
    by_trial, = model.diagnose([read_log(p)])
    assert by_path.verdict is by_trial.verdict and by_path.alarm_time_ms == by_trial.alarm_time_ms


def test_the_cli_judges_as_the_model_does(trained, data, capsys):
    from limbwatch.workflow.cli import main

    model, folder = trained
    paths = _test_trials(folder, data)
    assert main(["diagnose", str(folder), "--json", *map(str, paths)]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["verdict"] for r in rows] == [a.verdict.value for a in model.diagnose(paths)]


def test_stream_gives_a_monitor_that_ends_on_the_batch_verdict(trained, data):
    from limbwatch.stream import IterSource, ManualClock, Monitor

    model, folder = trained
    path = _test_trials(folder, data, "LF")[0]
    with open(path, "rb") as f:
        source = IterSource(f)
        monitor = model.stream(source, clock=ManualClock())
        assert isinstance(monitor, Monitor) and monitor.scorer is model.diagnoser
        verdicts = [e.verdict for e in monitor.run(source) if e.verdict is not None]
    assert verdicts and verdicts[-1] is model.diagnose(path)[0].verdict


@pytest.mark.parametrize("damage, message", [
    ("tamper_diagnoser", r"m/diagnoser\.json: sha256 mismatch"),
    ("delete_diagnoser", r"m/diagnoser\.json: missing"),
    ("tamper_weights", r"m/weights\.safetensors: sha256 mismatch"),
    ("edit_bundle", r"m/bundle\.json: content hash mismatch"),
    ("delete_bundle", r"m/bundle\.json: missing"),
])
def test_load_refuses_a_damaged_folder_naming_the_file(folder, damage, message):
    if damage == "tamper_diagnoser":
        d = json.loads((folder / "diagnoser.json").read_text())
        d["state"]["h"] *= 1000  # a model that never alarms
        (folder / "diagnoser.json").write_text(json.dumps(d, indent=1, sort_keys=True) + "\n")
    elif damage == "delete_diagnoser":
        (folder / "diagnoser.json").unlink()
    elif damage == "tamper_weights":
        raw = bytearray((folder / "weights.safetensors").read_bytes())
        raw[-1] ^= 1
        (folder / "weights.safetensors").write_bytes(bytes(raw))
    elif damage == "edit_bundle":
        meta = json.loads((folder / "bundle.json").read_text())
        meta["data"]["split_seed"] = 1
        (folder / "bundle.json").write_text(json.dumps(meta))
    else:
        (folder / "bundle.json").unlink()
    with pytest.raises(ModelError, match=message):
        Model.load(folder)


def test_a_foreign_diagnoser_is_refused_and_uncalibrated_only_on_request(trained, tmp_path):
    model, folder = trained
    bare = save_bundle(model.detector, tmp_path / "bare")  # a bundle that lists no diagnoser.json
    with pytest.raises(ModelError, match=r"bare/diagnoser\.json: missing.*--uncalibrated"):
        Model.load(bare)
    (bare / "diagnoser.json").write_bytes((folder / "diagnoser.json").read_bytes())  # copied in
    with pytest.raises(ModelError, match=r"bare/diagnoser\.json: not listed"):
        Model.load(bare)
    unc = Model.load(bare, uncalibrated=True)
    assert not unc.calibrated and unc.diagnoser.detection_ == "cusum_z"
    with pytest.raises(ModelError, match="uncalibrated"):
        unc.save(tmp_path / "again")
    assert not (tmp_path / "again").exists()


def test_train_and_compare_share_one_training_path(trained, data, tmp_path):
    """``compare --save`` writes, for the same model and seed, the very weights and Diagnoser ``train`` does."""
    from limbwatch.workflow.compare import compare_models

    _, folder = trained
    compare_models(data, models=("pca",), seed=0, quick=True, save_dir=tmp_path, log=lambda m: None)
    assert (tmp_path / "pca" / "weights.safetensors").read_bytes() == (folder / "weights.safetensors").read_bytes()
    assert (tmp_path / "pca" / "diagnoser.json").read_bytes() == (folder / "diagnoser.json").read_bytes()


def test_fit_features_is_train_on_the_same_split(trained, data):
    from limbwatch.dataset import load_dataset
    from limbwatch.detect.features import dataset_features
    from limbwatch.splits import split_trials

    model, _ = trained
    ds = load_dataset(data)
    sp = split_trials(ds.labeled(), seed=0)
    m = Model.fit_features(dataset_features(ds, sp.train), dataset_features(ds, sp.val), model="pca", seed=0,
                           quick=True)
    assert m.diagnoser.to_dict() == model.diagnoser.to_dict()


def test_intact_only_training_uses_no_fault_trial(data, tmp_path):
    model = Model.train(data, model="pca", seed=0, quick=True, intact_only=True, log=lambda m: None)
    assert model.data["intact_only"] is True and model.diagnoser.fit_report_["intact_only"] is True
    used = [p["condition"] for part in ("train", "val") for p in model.data["parts"][part]]
    assert used and set(used) == {"N"}


def test_bad_settings_name_the_model(data):
    with pytest.raises(InputError, match="model 'pca' has no epochs setting"):
        Model.train(data, model="pca", epochs=3, log=lambda m: None)


def test_python_dash_m_limbwatch_is_the_command():
    import subprocess
    import sys

    from limbwatch import __version__

    for entry in (["-m", "limbwatch"], ["-m", "limbwatch.cli"]):
        out = subprocess.run([sys.executable, *entry, "--version"], capture_output=True, text=True, timeout=120)
        assert out.returncode == 0 and out.stdout.strip() == f"limbwatch {__version__}", (entry, out.stderr)
