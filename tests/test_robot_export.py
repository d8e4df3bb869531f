"""``limbwatch export MODEL --robot OUT``: the default model's detector as ONNX and its Diagnoser, run by
``limbwatch.diagnose.onboard`` in a process where scikit-learn, PyOD, torch and SciPy cannot be imported, give
``limbwatch diagnose``'s verdicts on the model's held-out test trials, and a stream's verdicts tick for tick."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from limbwatch.cli import main

SRC = Path(__file__).resolve().parent.parent / "src"

#: Run in a fresh interpreter: a finder first on ``sys.meta_path`` makes importing the training stack fail, then
#: the exported folder judges each file and streams the first one; one JSON document on stdout.
_ROBOT = r"""
import importlib.abc, json, sys

BLOCKED = ("sklearn", "pyod", "torch", "scipy")


class _Blocked(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"{name} is blocked: the robot's runtime must not import it")
        return None


sys.meta_path.insert(0, _Blocked())

import numpy as np
from limbwatch.diagnose.onboard import load_export
from limbwatch.readers import read_any

args = json.loads(sys.argv[1])
model = load_export(args["export"])
rows = []
for path in args["files"]:
    a = model.diagnose(path)
    rows.append({"file": path, "verdict": a.verdict.value, "fault": a.fault_text, "confidence": a.confidence,
                 "alarm_time_ms": a.alarm_time_ms, "recovery_gait": a.recovery_gait.value,
                 "score": {lb.name: e.score for lb, e in a.per_limb.items()},
                 "trace": a.trace.verdict.tolist()})
trial = read_any(args["files"][0])
d = model.stream(trial.channels, trial.motion, 60.0)
stream = [d.update_one(tk).verdict.value for tk in trial.grid().ticks()]
print(json.dumps({"rows": rows, "stream": stream,
                  "loaded": sorted(m for m in BLOCKED if m in sys.modules)}))
"""


def _test_files(model: Path) -> list[str]:
    from limbwatch.detect.bundle import read_bundle_json

    data = read_bundle_json(model)["data"]
    return [f"{data['root']}/{p['file']}" for p in data["parts"]["test"]]


@pytest.fixture(scope="module")
def robot(default_model: Path, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("robot") / "robot"
    assert main(["export", str(default_model), "--robot", str(out)]) == 0
    return out


def test_the_exported_folder_gives_diagnoses_verdicts_without_the_training_stack(default_model, robot, capsys):
    import onnxruntime  # noqa: F401 - a declared dependency (limbwatch[onnx]): CI fails, never skips, without it

    from limbwatch.detect.features import trial_features
    from limbwatch.readers import read_any
    from limbwatch.workflow.model import Model

    files = _test_files(default_model)
    assert len(files) >= 4
    capsys.readouterr()
    assert main(["diagnose", str(default_model), *files, "--json"]) == 0
    want = {r["file"]: r for r in json.loads(capsys.readouterr().out)}
    assert {r["verdict"] for r in want.values()} - {"N"}, "the test split judges no fault: nothing compared"

    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, "-c", _ROBOT, json.dumps({"export": str(robot), "files": files})],
                          capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = json.loads(proc.stdout)
    assert got["loaded"] == []
    model = Model.load(default_model)
    for r in got["rows"]:
        w = want[r["file"]]
        assert (r["verdict"], r["fault"], r["recovery_gait"]) == (w["verdict"], w["fault"], w["recovery_gait"])
        assert r["alarm_time_ms"] == w["alarm_time_ms"]
        assert r["confidence"] == pytest.approx(w["confidence"], abs=1e-4)  # diagnose rounds it to 4 places
        for lb, s in r["score"].items():
            ws = w["per_limb"][lb]["score"]
            assert (ws is None and (s is None or s != s)) or s == pytest.approx(ws, rel=1e-12), (r["file"], lb)
        ref = model.diagnoser.diagnose_trial(trial_features(read_any(r["file"]), None, name=r["file"]))
        assert r["trace"] == ref.trace.verdict.tolist(), r["file"]  # every tick's verdict, not only the last
    # the stream: the package's own monitor path over the same ticks
    trial = read_any(files[0])
    d = model.diagnoser
    d.set_stream_layout(trial.channels, trial.motion, 60.0)
    d.reset()
    assert got["stream"] == [d.update_one(tk).verdict.value for tk in trial.grid().ticks()]


def test_the_graph_scores_as_the_detector_to_the_last_bit_or_one(default_model, robot):
    from limbwatch.detect.bundle import load_bundle
    from limbwatch.detect.features import trial_features
    from limbwatch.diagnose.onboard import load_export
    from limbwatch.readers import read_any

    det = load_bundle(default_model).detector
    onnx = load_export(robot).detector
    f = trial_features(read_any(_test_files(default_model)[0]))
    ref, got = det.score_trial(f), onnx.score_trial(f)
    assert np.array_equal(np.isnan(ref), np.isnan(got)) and np.isfinite(ref).sum() > 100
    m = np.isfinite(ref)
    np.testing.assert_allclose(got[m], ref[m], rtol=4e-16, atol=0)  # Pow against exp2: at most one ulp
    # and tick by tick: the stream scorer of either on the same (gated) rows
    sd, so = det.stream_scorer(), onnx.stream_scorer()
    idx = [f.grid.channel_index(c) for c in det.channels_]
    codes = [lb.code for lb in f.grid.limbs]
    for k in range(0, f.grid.n_ticks, 7):
        vals = np.full((4, len(idx)), np.nan)
        pres = np.zeros(4, bool)
        vals[codes] = f.grid.values[k][:, idx]
        pres[codes] = f.grid.present[k]
        a, b = sd.score(vals, pres, True), so.score(vals, pres, True)
        np.testing.assert_allclose(b, a, rtol=4e-16, atol=0)
        assert np.isnan(so.score(vals, pres, False)).all()


def test_an_altered_or_foreign_file_is_refused_by_name(robot, tmp_path):
    import shutil

    from limbwatch.diagnose.onboard import load_export
    from limbwatch.errors import ModelError

    bad = tmp_path / "robot"
    shutil.copytree(robot, bad)
    d = json.loads((bad / "diagnoser.json").read_text())
    d["state"]["h"] = d["state"]["h"] * 2
    (bad / "diagnoser.json").write_text(json.dumps(d))
    with pytest.raises(ModelError, match="diagnoser.json"):
        load_export(bad)
    (bad / "robot.json").write_text("{")
    with pytest.raises(ModelError, match="robot.json.*not valid JSON"):
        load_export(bad)
    with pytest.raises(ModelError, match="robot.json"):
        load_export(tmp_path)
