"""Exit codes through the real command line (a subprocess each), and determinism across ``--jobs``.

README: 0 ok, 1 error, 2 bad input or usage, 3 model, 4 simulation. Each code is
checked on the command a user would type, with the message naming the problem.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from limbwatch.cli import main


def limbwatch(*args: str, stdin: str | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "limbwatch.cli", *args], capture_output=True, text=True,
                          input=stdin, timeout=300)


@pytest.fixture(scope="module")
def log_file(tmp_path_factory) -> Path:
    from limbwatch.detect._synthetic import synthetic_trial
    from limbwatch.limbs import Condition
    from limbwatch.logs import write_log

    path = tmp_path_factory.mktemp("exit") / "trial.txt"
    write_log(synthetic_trial(Condition.N, seed=1, duration_s=6.0), path)
    return path


def test_exit_2_bad_input_and_usage(tmp_path, log_file):
    r = limbwatch("train", str(tmp_path / "no-such-data"), "--out", str(tmp_path / "m"))
    assert r.returncode == 2 and "no-such-data" in r.stderr, r.stderr
    r = limbwatch("diagnose", "--no-such-option", str(tmp_path), str(log_file))
    assert r.returncode == 2 and "unrecognized arguments" in r.stderr


def test_exit_3_model(tmp_path, log_file, default_model):
    (tmp_path / "bundle.json").write_text("{not json")
    r = limbwatch("diagnose", str(tmp_path), str(log_file))
    assert r.returncode == 3 and "bundle.json: not valid JSON" in r.stderr, r.stderr
    r = limbwatch("monitor", str(tmp_path / "nowhere"), "-", stdin="")
    assert r.returncode == 3 and "no such model folder" in r.stderr, r.stderr
    # a model folder whose diagnoser.json was altered after training
    import shutil

    bad = tmp_path / "tampered"
    shutil.copytree(default_model, bad)
    d = json.loads((bad / "diagnoser.json").read_text())
    d["state"]["h"] *= 1000
    (bad / "diagnoser.json").write_text(json.dumps(d, indent=1, sort_keys=True) + "\n")
    for cmd in (["diagnose", str(bad), str(log_file)], ["monitor", str(bad), "-"]):
        r = limbwatch(*cmd, stdin="")
        assert r.returncode == 3 and "diagnoser.json: sha256 mismatch" in r.stderr, (cmd, r.stderr)


def test_exit_4_simulation(tmp_path):
    r = limbwatch("simulate", "--preset", "tiny", "--out", str(tmp_path / "d"), "--jobs", "0")
    assert r.returncode == 4 and "--jobs must be at least 1" in r.stderr, r.stderr
    assert not (tmp_path / "d").exists()


def test_compare_is_deterministic(tmp_path):
    """``compare`` has no ``--jobs`` (it runs in one process, one BLAS/torch thread per model fit); what can
    vary is run to run: the same data and seed give the same results (timings aside) and the same saved
    weights and Diagnoser, byte for byte."""
    from limbwatch.detect._synthetic import write_synthetic_dataset
    from limbwatch.limbs import Condition

    data = write_synthetic_dataset(tmp_path / "data", seed=2, duration_s=8.0, midrun_per_fault=1,
                                   trials_per_condition={Condition.N: 4, Condition.LF: 2, Condition.RF: 2,
                                                         Condition.LB: 2, Condition.RB: 2})
    runs = []
    for k in (1, 2):
        js, save = tmp_path / f"c{k}.json", tmp_path / f"save{k}"
        assert main(["compare", str(data), "--quick", "--models", "pca,iforest", "--json", str(js),
                     "--save", str(save)]) == 0
        runs.append((_without_timings(json.loads(js.read_text())), save))
    assert runs[0][0] == runs[1][0]
    for name in ("pca", "iforest"):
        for f in ("weights.safetensors", "diagnoser.json"):
            assert (runs[0][1] / name / f).read_bytes() == (runs[1][1] / name / f).read_bytes(), (name, f)


def _without_timings(obj):
    """The result without its wall-clock ``timing`` blocks (fit seconds, microseconds per tick)."""
    if isinstance(obj, dict):
        return {k: _without_timings(v) for k, v in obj.items() if k != "timing"}
    if isinstance(obj, list):
        return [_without_timings(v) for v in obj]
    return obj


def test_closed_loop_gives_the_same_results_with_1_and_2_jobs(default_model, tmp_path):
    """``limbwatch simulate --closed-loop MODEL --preset quick`` with ``--jobs 1`` and ``--jobs 2``: the same
    results, event for event (two lost limbs, one trial each, the switch mode only, to keep it short)."""
    out = {}
    for jobs in ("1", "2"):
        js = tmp_path / f"cl{jobs}.json"
        assert main(["simulate", "--closed-loop", str(default_model), "--preset", "quick", "--seed", "1",
                     "--jobs", jobs, "--limbs", "LF,RB", "--per-limb", "1", "--modes", "switch",
                     "--closed-loop-json", str(js)]) == 0
        out[jobs] = json.loads(js.read_text())
    assert len(out["1"]) == 2 and {r["limb"] for r in out["1"]} == {"LF", "RB"}
    assert out["1"] == out["2"]  # no wall-clock figure in these results: all of it must match
