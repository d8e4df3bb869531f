"""What a user sees (issue 15): model-aware report figures, readable log ticks, the timeline of a diagnosed
trial (pure plot, from a Diagnoser, in the report and from ``limbwatch diagnose --plot``)."""

from __future__ import annotations

import io
import json
from itertools import combinations
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from PIL import Image

from limbwatch.cli import main
from limbwatch.detect import registry, report
from limbwatch.diagnose.timeline import TimelineData, pick_timeline_trials, plot_timeline, trial_timeline
from limbwatch.limbs import Condition


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    """A small synthetic dataset with mid-run faults; its split's features; an iforest model folder."""
    from limbwatch.dataset import load_dataset
    from limbwatch.detect._synthetic import write_synthetic_dataset
    from limbwatch.detect.features import dataset_features
    from limbwatch.workflow.model import train_model
    from limbwatch.splits import split_trials

    base = tmp_path_factory.mktemp("timeline")
    root = write_synthetic_dataset(base / "data", seed=7,
                                   trials_per_condition={Condition.N: 6, Condition.LF: 3, Condition.RF: 3,
                                                         Condition.LB: 3, Condition.RB: 3},
                                   midrun_per_fault=3, duration_s=10.0)  # 3: one mid-run per limb in the test part
    model = base / "iforest"
    train_model(root, model, model="iforest", seed=0, log=lambda m: None)
    ds = load_dataset(root)
    sp = split_trials(ds.labeled(), seed=0)
    return SimpleNamespace(root=root, model=model, ds=ds,
                           test=dataset_features(ds, sp.test), val=dataset_features(ds, sp.val))


def _png(b: bytes) -> Image.Image:
    assert b[:8] == b"\x89PNG\r\n\x1a\n"
    return Image.open(io.BytesIO(b)).convert("RGB")


def _distinct_colours(img: Image.Image) -> int:
    return len(img.getcolors(maxcolors=1 << 20) or [])


# ------------------------------------------------------------------------------------------ log ticks
@pytest.mark.parametrize("lo,hi", [(0.35, 0.7), (0.02, 0.09), (0.5, 0.52), (0.5001, 0.5002), (1.0, 1.3),
                                   (2e-5, 9e-5), (3e-3, 0.2)])
def test_log_ticks_on_a_narrow_range_are_a_few_distinct_round_values_inside_it(lo, hi):
    ticks = report.log_ticks(lo, hi)
    assert ticks is not None and 2 <= len(ticks) <= 5, ticks
    assert all(lo <= t <= hi for t in ticks) and ticks == sorted(ticks)
    labels = report.tick_labels(ticks)
    assert len(set(labels)) == len(labels), labels


def test_log_ticks_leave_wide_ranges_to_one_tick_per_decade():
    assert report.log_ticks(1e-6, 1e-2) is None
    assert report.log_ticks(0.0, 1.0) is None and report.log_ticks(2.0, 1.0) is None


def _label_boxes(fig, ax):
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    labels = [t for t in ax.xaxis.get_majorticklabels() + ax.xaxis.get_minorticklabels()
              if t.get_visible() and t.get_text().strip()]
    lo, hi = ax.get_xlim()
    labels = [t for t in labels if lo <= t.get_position()[0] <= hi]
    return [t.get_window_extent(r) for t in labels], [t.get_text() for t in labels]


@pytest.mark.parametrize("data", [
    np.random.default_rng(0).uniform(0.36, 0.69, 3000),  # an isolation forest's scores on a lost limb
    np.random.default_rng(1).lognormal(np.log(0.04), 0.25, 3000),  # a reconstruction loss, narrow
    np.random.default_rng(3).lognormal(np.log(1e-3), 0.5, 3000),  # 1.5 decades: matplotlib labelled 8 minor ticks
    np.random.default_rng(4).lognormal(np.log(1e-3), 0.05, 3000),  # a tenth of a decade
    np.random.default_rng(2).lognormal(np.log(1e-4), 2.0, 3000),  # wide: decades
])
def test_histogram_tick_labels_do_not_overlap(data):
    fig = report.histogram_figure([(data, "LF missing", report.RED)], "t", threshold=float(np.median(data)),
                                  xlabel="score")
    try:
        boxes, texts = _label_boxes(fig, fig.axes[0])
        assert len(boxes) >= 2, texts
        for (i, a), (j, b) in combinations(enumerate(boxes), 2):
            assert not a.overlaps(b), f"tick labels {texts[i]!r} and {texts[j]!r} overlap"
    finally:
        report._plt().close(fig)


# ------------------------------------------------------------------------------------------ model-aware
def test_every_detector_says_what_its_score_is():
    names = {}
    for name in registry.available():
        cls = registry.get_detector_class(name)
        names[name] = cls.score_label()
        assert cls.score_name and cls.score_name != "anomaly score", f"{name} does not say what it scores"
        if cls.reconstructs:
            assert hasattr(cls, "reconstruct_trial"), name
    assert "reconstruction" not in names["iforest"] and "isolation" in names["iforest"]
    assert "reconstruction" in names["paper"] and "Mahalanobis" in names["winstats"]


def test_iforest_figures_speak_of_its_score_and_draw_no_reconstruction(synth, monkeypatch):
    from limbwatch.detect.bundle import load_bundle
    from limbwatch.limbs import Limb

    det = load_bundle(synth.model).detector
    ev = SimpleNamespace(bundle=SimpleNamespace(detector=det), features=synth.test,
                         pooled=det.pooled_scores(synth.test))
    xlabels = []
    real = report.plot_histogram
    monkeypatch.setattr(report, "plot_histogram",
                        lambda *a, **k: (xlabels.append(k.get("xlabel")), real(*a, **k))[1])
    figs = report.limb_figures(ev, Limb.LF)
    assert {"hist_intact_LF.png", "hist_damaged_LF.png", "hist_threshold_LF.png"} <= set(figs)
    assert not any(k.startswith("recon_") for k in figs)
    for cap, png in figs.values():
        assert "econstruction" not in cap, cap
        _png(png)
    assert all(c.startswith("Isolation score") for k, (c, _) in figs.items() if k.startswith("hist_"))
    assert xlabels and all(x == det.score_label() and "isolation" in x for x in xlabels), xlabels


# ------------------------------------------------------------------------------------------ timeline
def _toy_timeline(T=600, fault=300):
    t = np.arange(T) / 60.0
    ext = 0.17 + 0.03 * np.sin(2 * np.pi * 2.5 * t)[:, None] * np.ones(4)
    cur = 5 * np.cos(2 * np.pi * 2.5 * t)[:, None] * np.ones(4)
    ev = np.zeros((T, 4))
    ev[fault:, 2] = 3.0
    stat = np.where(np.arange(T) >= fault + 6, 4.0, 0.1)
    verdict = np.where(np.arange(T) >= fault + 6, "LB", "N")
    return TimelineData(time_s=t, extension_m=ext, current_alpha_a=cur, current_beta_a=-cur, evidence=ev,
                        statistic=stat, verdict=verdict, gate=np.arange(T) > 30, fault_time_s=t[fault],
                        alarm_time_s=t[fault + 6], title="toy")


def test_plot_timeline_is_a_png_with_every_panel_drawn():
    img = _png(plot_timeline(_toy_timeline()))
    w, h = img.size
    assert w >= 900 and h >= 700, img.size
    assert _distinct_colours(img) > 50
    px = np.asarray(img)
    # the verdict band: the LB colour is drawn (the limb colour of LB, green)
    assert (np.abs(px.astype(int) - [0x2c, 0xa0, 0x2c]).sum(axis=2) < 30).sum() > 1000


def test_plot_timeline_rejects_arrays_of_the_wrong_shape():
    d = _toy_timeline()
    bad = TimelineData(**{**d.__dict__, "evidence": d.evidence[:, :3]})
    with pytest.raises(ValueError, match="evidence"):
        plot_timeline(bad)


def test_trial_timeline_of_a_midrun_fault(synth):
    from limbwatch.workflow.model import read_diagnoser

    diag = read_diagnoser(synth.model)
    midrun = [f for f in synth.test if f.info.is_midrun]  # the test part: no fit or calibration saw them
    assert {f.condition.value for f in midrun} == {"LF", "RF", "LB", "RB"}
    for f in midrun:
        _check_midrun_timeline(diag, f)


def _check_midrun_timeline(diag, f):
    a, d = trial_timeline(diag, f)
    g = f.grid
    assert d.fault_time_s == pytest.approx((f.info.fault_time_ms - g.t0_ms) / 1000.0)
    assert d.time_s.shape == (g.n_ticks,) and d.limbs == ("LF", "RF", "LB", "RB")
    lost = d.limbs.index(f.condition.value)
    j = g.limb_index(f.condition.limb)
    np.testing.assert_array_equal(d.extension_m[:, lost], g.values[:, j, g.channel_index("position_m")])
    assert d.verdict[-1] == a.verdict.value == f.condition.value
    assert d.alarm_time_s is not None and d.alarm_time_s >= d.fault_time_s
    k = int(np.searchsorted(d.time_s, d.alarm_time_s - 1e-9))  # the alarm's tick (its time and the axis's: 1 ulp)
    assert d.verdict[k - 1] == "N" and d.verdict[k] != "N" and d.statistic[k] > 1.0 >= d.statistic[:k].max()
    assert f.condition.value in a.verdict.value and "lost at" in d.title


def test_pick_timeline_trials_takes_a_few_per_condition_midrun_first(synth):
    feats = synth.test + synth.val
    picked = pick_timeline_trials(feats, per_condition=2)
    by = {}
    for f in picked:
        by.setdefault(f.condition.value, []).append(f)
    assert set(by) == {f.condition.value for f in feats}
    assert all(len(v) <= 2 for v in by.values())
    for cond, fs in by.items():
        if any(f.info.is_midrun for f in feats if f.condition.value == cond):
            assert fs[0].info.is_midrun


# ------------------------------------------------------------------------------------------ CLI + report
def test_diagnose_plot_one_file(synth, tmp_path, capsys):
    f = next(i.path for i in synth.ds.labeled() if i.is_midrun)
    out = tmp_path / "t.png"
    capsys.readouterr()
    assert main(["diagnose", str(synth.model), str(f), "--plot", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc[0]["plot"] == str(out)
    img = _png(out.read_bytes())
    assert _distinct_colours(img) > 50
    assert not list(tmp_path.glob(".*tmp*")), "atomic write left a temporary file"


def test_diagnose_plot_several_files_into_a_folder(synth, tmp_path, capsys):
    files = [str(i.path) for i in synth.ds.labeled()[:3]]
    out = tmp_path / "plots"
    assert main(["diagnose", str(synth.model), *files, "--plot", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(Path(f).stem + ".png" for f in files)
    assert capsys.readouterr().out.count("timeline: ") == 3


def test_diagnose_plot_png_with_several_files_is_a_usage_error(synth, tmp_path, capsys):
    files = [str(i.path) for i in synth.ds.labeled()[:2]]
    assert main(["diagnose", str(synth.model), *files, "--plot", str(tmp_path / "x.png")]) == 2
    assert "takes one FILE" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


def test_report_of_iforest_has_timelines_and_no_reconstruction(synth, tmp_path):
    from limbwatch.workflow.evaluation import evaluate_models
    from limbwatch.workflow.report import write_report

    evals = evaluate_models([synth.model], synth.root, log=lambda m: None)
    html = write_report(evals, tmp_path / "rep", timelines_per_condition=1).read_text()
    folder = tmp_path / "rep" / synth.model.name
    timelines = sorted(folder.glob("timeline_*.png"))
    conds = {f.condition.value for f in evals[0].features}
    assert len(timelines) == len(conds)
    assert "<h3>Timelines</h3>" in html and html.count("src='data:image/png") == len(list(folder.glob("*.png")))
    assert not list(folder.glob("recon_*.png"))
    assert "Isolation score" in html and "econstruction loss" not in html


def test_a_lone_file_takes_its_fault_time_from_the_manifest_of_its_dataset(tmp_path):
    """Condition sub-folders (the simulator's layout): the manifest is one folder up."""
    from limbwatch.dataset import write_manifest
    from limbwatch.detect._synthetic import synthetic_trial
    from limbwatch.workflow.cli.diagnose import info_for_file
    from limbwatch.logs import write_log

    (tmp_path / "LF").mkdir()
    write_log(synthetic_trial(Condition.LF, seed=1, duration_s=4.0, fault_time_s=2.0), tmp_path / "LF" / "a.txt")
    write_log(synthetic_trial(Condition.LF, seed=2, duration_s=4.0), tmp_path / "LF" / "b.txt")
    write_manifest(tmp_path / "manifest.csv", [{"file": "LF/a.txt", "condition": "LF", "fault_time_ms": 3000.0}])
    a = info_for_file(tmp_path / "LF" / "a.txt")
    assert a.condition is Condition.LF and a.fault_time_ms == 3000.0
    b = info_for_file(tmp_path / "LF" / "b.txt")  # not in the manifest: labelled by its folder, no fault time
    assert b.condition is Condition.LF and b.fault_time_ms is None


def test_plot_paths_one_png_or_a_folder_with_one_image_per_file(tmp_path):
    from limbwatch.workflow.cli.diagnose import plot_paths
    from limbwatch.errors import InputError

    assert plot_paths(["a/x.txt"], tmp_path / "t.png") == [tmp_path / "t.png"]
    assert plot_paths(["a/x.txt", "b/x.txt", "c/y.log"], tmp_path / "d") == [
        tmp_path / "d" / "x.png", tmp_path / "d" / "x-2.png", tmp_path / "d" / "y.png"]
    with pytest.raises(InputError, match="takes one FILE"):
        plot_paths(["x.txt", "y.txt"], tmp_path / "t.png")
    (tmp_path / "f").write_text("")
    with pytest.raises(InputError, match="not a folder"):
        plot_paths(["x.txt", "y.txt"], tmp_path / "f")
