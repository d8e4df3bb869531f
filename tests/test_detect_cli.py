"""End to end through the command line: train, evaluate (--json), report (opened in headless Chromium), export."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from limbwatch.cli import main

EPOCHS = "6"

#: The study's result sentence, verbatim (shared/reference/000_2380b6709bdc1c90.txt): the figures the
#: evaluation prints beside ours are checked against this text, not against the code's own constant.
STUDY_SENTENCE = ("The results state for the individual models (LF and RF respectively) that $84.39$\\% and "
                  "$82.48$\\% of non-damaged samples are flagged as non-damaged while $99.89$\\% and $96.86$\\% "
                  "of damaged samples are flagged as anomalous.")


def study_figures() -> dict[str, dict[str, float]]:
    tnr_lf, tnr_rf, tpr_lf, tpr_rf = (float(x) for x in re.findall(r"\$([0-9.]+)\$", STUDY_SENTENCE))
    return {"LF": {"tnr": tnr_lf, "tpr": tpr_lf}, "RF": {"tnr": tnr_rf, "tpr": tpr_rf}}


#: A ROC curve through an operating point (TNR, TPR) has an area of at least TPR x TNR (the rectangle under
#: the point; any curve is non-decreasing). The weaker of the study's two operating points (RF: TNR 82.48 %,
#: TPR 96.86 %) gives the floor: 0.799.
STUDY_AUC_FLOOR = min(f["tpr"] * f["tnr"] / 1e4 for f in study_figures().values())


@pytest.fixture(scope="module")
def dataset(quick_dataset) -> Path:
    """The simulator's quick preset (conftest, session-scoped)."""
    return quick_dataset


@pytest.fixture(scope="module")
def trained(dataset, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("detect_cli") / "model"
    assert main(["train", str(dataset), "--out", str(out), "--seed", "0", "--model", "paper",
                 "--epochs", EPOCHS]) == 0
    return out


@pytest.fixture(scope="module")
def evaluation(trained, dataset, tmp_path_factory) -> dict:
    js = tmp_path_factory.mktemp("detect_eval") / "ev.json"
    assert main(["evaluate", str(trained), str(dataset), "--json", str(js)]) == 0
    return json.loads(js.read_text())


@pytest.mark.parametrize("cmd", ["train", "evaluate", "report", "export"])
def test_help(cmd, capsys):
    with pytest.raises(SystemExit) as exc:
        main([cmd, "--help"])
    assert exc.value.code == 0
    assert "usage: limbwatch " + cmd in capsys.readouterr().out


def test_evaluate_json_has_the_table_for_every_limb(evaluation):
    per = evaluation["per_limb"]
    assert set(per) == {"LF", "RF", "LB", "RB"}
    for limb, r in per.items():
        assert {"tnr", "tpr", "roc_auc", "pr_auc", "threshold", "x"} <= set(r)
        assert 0.0 <= r["tnr"] <= 1.0 and 0.0 <= r["tpr"] <= 1.0
        assert r["n_intact"] > 0 and r["n_damaged"] > 0
    for limb, fig in study_figures().items():
        assert per[limb]["study_tnr"] == pytest.approx(fig["tnr"] / 100)
        assert per[limb]["study_tpr"] == pytest.approx(fig["tpr"] / 100)
    assert per["LB"]["study_tnr"] is None and per["RB"]["study_tpr"] is None  # the study has no back-limb figure
    assert set(evaluation["cross_table"]) == set(per)
    assert evaluation["split"]["name"] == "test" and evaluation["split"]["same_dataset_as_training"]


STUDY_FILE = Path("shared") / "reference" / "000_2380b6709bdc1c90.txt"


def study_reference() -> Path | None:
    """The study's text: ``shared/`` beside the clone (CI keeps a copy there; a worktree may sit deeper, so
    every ancestor of the repository root is looked in), or None."""
    root = Path(__file__).resolve().parents[1]
    return next((d / STUDY_FILE for d in (root, *root.parents) if (d / STUDY_FILE).is_file()), None)


def test_study_reference_holds_the_quoted_sentence():
    assert STUDY_AUC_FLOOR == pytest.approx(0.9686 * 0.8248)
    ref = study_reference()
    if ref is None:
        # CI has shared/ beside the clone: there a missing study is a failure, not a skip
        assert not os.environ.get("CI"), f"CI is set and {STUDY_FILE} is in no ancestor of the repository"
        pytest.skip(f"{STUDY_FILE} is not beside this clone")
    assert STUDY_SENTENCE in ref.read_text(encoding="utf-8"), ref


def test_roc_auc_on_every_limbs_own_fault_clears_the_studys_operating_point(evaluation):
    """The study's measure on the study's kind of data: per sample, the model of a limb on the held-out test
    trials (by trial) of its own limb's loss against intact ones, above the area any ROC curve through the
    study's weaker operating point must have (``STUDY_AUC_FLOOR``).

    These are the simulator's whole-trial losses, which run the tripedal recovery gait, as the study's
    damaged data did (a damaged Minitaur "in two different tripod configurations"): the score also sees
    the tripod's pose. Detection *before* any switch, under the quadrupedal gait, is tested on held-out
    mid-run losses in ``test_detection_before_switch.py``."""
    assert evaluation["split"]["name"] == "test" and evaluation["split"]["n_seen_in_training"] == 0
    for limb, r in evaluation["per_limb"].items():
        assert r["roc_auc"] > STUDY_AUC_FLOOR, f"{limb}: ROC-AUC {r['roc_auc']:.3f}"


def test_evaluate_prints_the_study_table_and_compares_models(trained, dataset, default_model, tmp_path, capsys):
    second = tmp_path / "second"
    shutil.copytree(default_model, second)  # the shared default model (conftest), not a third training of it
    capsys.readouterr()
    js = tmp_path / "both.json"
    assert main(["evaluate", str(trained), str(second), str(dataset), "--json", str(js)]) == 0
    out = capsys.readouterr().out
    assert "(84.39)" in out and "(96.86)" in out and "cross table" in out and "comparison" in out
    doc = json.loads(js.read_text())
    assert set(doc["models"]) == {trained.name, "second"}
    assert set(doc["comparison"]["second"]) == {"LF", "RF", "LB", "RB"}


def test_evaluate_has_a_diagnosis_section(evaluation, trained, dataset, capsys):
    import limbwatch.diagnose.evaluate  # noqa: F401  (part of the package: a missing module is a failure)

    assert isinstance(evaluation["diagnosis"], dict) and evaluation["diagnosis"]
    assert main(["evaluate", str(trained), str(dataset)]) == 0
    assert "\ndiagnosis\n" in capsys.readouterr().out


def test_bad_model_folder_exits_3(dataset, tmp_path, capsys):
    (tmp_path / "bundle.json").write_text("{not json")
    assert main(["evaluate", str(tmp_path), str(dataset)]) == 3
    assert "bundle.json" in capsys.readouterr().err


def test_export_onnx(trained, tmp_path, capsys):
    import onnxruntime  # noqa: F401 - a declared dependency: CI fails, never skips, without it
    out = tmp_path / "m.onnx"
    assert main(["export", str(trained), "--onnx", str(out)]) == 0
    assert out.stat().st_size > 0 and "max |onnxruntime - limbwatch|" in capsys.readouterr().out


# ------------------------------------------------------------------------------ report + browser
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--hide-scrollbars"]
CHECK_SCRIPT = """<script>window.addEventListener('load', function () {
  var r = [];
  document.querySelectorAll('img').forEach(function (i) { r.push([i.complete, i.naturalWidth, i.naturalHeight]); });
  var d = document.createElement('pre'); d.id = 'lw-img-check'; d.textContent = JSON.stringify(r);
  document.body.appendChild(d);
});</script>"""


def _chromium() -> str:
    exe = shutil.which("chromium") or ("/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None)
    if exe is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is not installed: CI must install it (.ci/apt-packages.txt)")
        pytest.skip("chromium is not installed (outside CI: skipped; install Debian's chromium to run it)")
    return exe


@pytest.fixture(scope="module")
def report_dir(trained, dataset, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("detect_report") / "report"
    assert main(["report", str(trained), str(dataset), "--out", str(out)]) == 0
    return out


def test_report_renders_in_chromium(trained, report_dir, tmp_path, artifacts_dir):
    out = report_dir
    html = out / "report.html"
    pngs = sorted((out / trained.name).glob("*.png"))
    for kind in ("recon_intact", "recon_damaged", "hist_intact", "hist_damaged", "hist_threshold", "loss_epochs"):
        for limb in ("LF", "RF", "LB", "RB"):
            assert (out / trained.name / f"{kind}_{limb}.png").is_file(), f"{kind}_{limb}.png"
    assert (out / trained.name / "diagnosis_confusion.png").is_file()
    timelines = sorted((out / trained.name).glob("timeline_*.png"))
    assert len(timelines) >= 5, "a timeline for at least one trial of each condition"
    text = html.read_text()
    assert "src='http" not in text and 'src="http' not in text  # self-contained
    exe = _chromium()
    probe = tmp_path / "probe.html"
    probe.write_text(text.replace("</body>", CHECK_SCRIPT + "</body>"))
    profile = tmp_path / "chromium-profile"
    run = subprocess.run([exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "--virtual-time-budget=10000",
                          "--dump-dom", probe.as_uri()], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    dom = run.stdout
    m = re.search(r'<pre id="lw-img-check">([^<]*)</pre>', dom)
    assert m, "the check script did not run: " + dom[:500]
    images = json.loads(m.group(1))
    assert len(images) == len(pngs) >= 24
    assert all(complete and w > 0 and h > 0 for complete, w, h in images), images
    for cls in ("study", "cross"):
        assert f'<table class="{cls}">' in dom
    assert dom.count("<tr>") >= 2 * 5
    shot = artifacts_dir / "detect_report.png"
    subprocess.run([exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "--window-size=1280,2400",
                    f"--screenshot={shot}", html.as_uri()], capture_output=True, timeout=120, check=True)
    assert shot.stat().st_size > 10_000


def test_timeline_screenshot_in_chromium_is_not_blank(trained, report_dir, tmp_path, artifacts_dir):
    """A timeline from the report, shown by headless Chromium: the screenshot holds a picture (many
    colours, the four limb colours), not a blank or broken page."""
    import numpy as np
    from PIL import Image

    folder = report_dir / trained.name
    html = (report_dir / "report.html").read_text()
    assert "<h3>Timelines</h3>" in html
    timelines = sorted(folder.glob("timeline_*.png"))
    assert timelines
    page = tmp_path / "timeline.html"
    page.write_text("<!doctype html><html><body style='margin:0;background:#fff'>"
                    f"<img src='{timelines[-1].as_uri()}' style='display:block'></body></html>")
    exe = _chromium()
    shot = artifacts_dir / "timeline.png"
    shot.unlink(missing_ok=True)
    with Image.open(timelines[-1]) as im:
        w, h = im.size
    run = subprocess.run([exe, *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / 'profile'}", "--allow-file-access-from-files",
                          f"--window-size={w},{h}", "--virtual-time-budget=5000", f"--screenshot={shot}",
                          page.as_uri()], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0 and shot.is_file(), run.stderr[-2000:]
    img = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    assert img.std() > 20, "the screenshot is (nearly) one colour"
    colours = len(np.unique(img.reshape(-1, 3), axis=0))
    assert colours > 200, f"only {colours} distinct colours"
    # the limb colours of the timeline are on screen (LF blue, RF orange, LB green, RB purple)
    for rgb in ((0x1f, 0x77, 0xb4), (0xff, 0x7f, 0x0e), (0x2c, 0xa0, 0x2c), (0x94, 0x67, 0xbd)):
        assert (np.abs(img - rgb).sum(axis=2) < 40).sum() > 200, f"limb colour {rgb} missing"


@pytest.mark.parametrize("model", ["dense16", "conv1d"])
def test_evaluate_a_model_that_trains_one_network_for_every_limb(model, tmp_path, capsys):
    """dense16 and conv1d keep one training history for all limbs (key ``all``); evaluate crashed on it."""
    from limbwatch.detect._synthetic import write_synthetic_dataset
    from limbwatch.limbs import Condition

    data = write_synthetic_dataset(tmp_path / "data", seed=3, duration_s=8.0, trials_per_condition={
        Condition.N: 4, Condition.LF: 1, Condition.RF: 1, Condition.LB: 1, Condition.RB: 1})
    assert main(["train", str(data), "--model", model, "--epochs", "2", "--out", str(tmp_path / "m")]) == 0
    js = tmp_path / "eval.json"
    assert main(["evaluate", str(tmp_path / "m"), str(data), "--json", str(js)]) == 0
    epochs = json.loads(js.read_text())["training"]["epochs"]
    assert epochs == {"all": 2}
