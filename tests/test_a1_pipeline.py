"""The pipeline on the second robot: simulate A1 JointState CSVs, inspect, train the default model, diagnose."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from limbwatch.cli import main
from limbwatch.sim.a1.dataset import A1Preset, simulate_a1_dataset
from limbwatch.limbs import FaultKind

#: Small enough for a test: 4 intact, and each limb locked, weak and lost once (16 short trials).
MINI = A1Preset("mini", intact=4, per_limb_kind=1, midrun_per_kind=0, gait_s=(2.5, 2.5), stand_s=(0.6, 0.6),
                kinds=(FaultKind.LOCKED, FaultKind.WEAK, FaultKind.LOST))


@pytest.fixture(scope="module")
def a1_data(tmp_path_factory) -> Path:
    return simulate_a1_dataset(tmp_path_factory.mktemp("a1") / "mini", preset=MINI, seed=0, jobs=2)


def test_manifest_has_the_fault_kind_and_the_condition_stays_the_limb(a1_data):
    rows = list(csv.DictReader((a1_data / "manifest.csv").open()))
    assert len(rows) == 16
    kinds = {(r["condition"], r["fault"]) for r in rows}
    assert ("N", "") in kinds
    for limb in ("LF", "RF", "LB", "RB"):
        assert {(limb, "locked"), (limb, "weak"), (limb, "lost")} <= kinds
    assert all(r["fault_joint"] in ("hip", "thigh", "calf") for r in rows if r["fault"] in ("locked", "weak"))
    assert all(r["file"].endswith(".csv") and r["robot"] == "a1" for r in rows)


def test_inspect_reads_the_csv_at_500_hz_and_sees_the_gait(a1_data, capsys):
    assert main(["inspect", "--json", str(a1_data / "N" / "trial_000.csv")]) == 0
    (row,) = json.loads(capsys.readouterr().out)
    assert row["rate_hz"] == pytest.approx(500.0, rel=0.01)
    # 2.5 s of trot between 0.6 s of standing: the motion rule (on joint velocities) finds it
    assert 1.8 < row["in_motion_s"] < 3.2


def test_train_and_diagnose_the_default_model_on_a1_logs(a1_data, tmp_path, capsys):
    model = tmp_path / "model"
    assert main(["train", str(a1_data), "--out", str(model), "--seed", "0"]) == 0
    bundle = json.loads((model / "bundle.json").read_text())
    channels = bundle["state"]["channels"]
    assert len(channels) == 12 and channels[0] == "hip_q_rad" and channels[-1] == "calf_current_A"
    test = [t["file"] for t in bundle["data"]["parts"]["test"]]
    assert test
    capsys.readouterr()
    assert main(["diagnose", "--json", str(model), *[str(a1_data / f) for f in test]]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out) == len(test)
    for r in out:
        assert r["verdict"] in ("N", "LF", "RF", "LB", "RB", "unknown")
        assert set(r["per_limb"]) == {"LF", "RF", "LB", "RB"}
        # the Diagnoser's motion gate (joint velocities) let the gait through: the limbs were scored
        assert all(v["score"] is not None for v in r["per_limb"].values())
