"""``limbwatch report``: every figure of the evaluated models and one self-contained ``report.html``.

The figures and tables are drawn by :mod:`limbwatch.detect.report` (pure: arrays in, PNG
bytes out) and the timelines by :mod:`limbwatch.diagnose.timeline`; this module puts them
together for the evaluations of :func:`limbwatch.workflow.evaluation.evaluate_models`,
judged by the Diagnoser saved with each model.
"""

from __future__ import annotations

import html
from collections.abc import Sequence
from pathlib import Path

from limbwatch.detect.metrics import STUDY_FIGURES
from limbwatch.detect.report import (
    CSS,
    _file_name,
    _img,
    _num,
    _pct,
    _table,
    confusion_from_report,
    cross_table_html,
    limb_figures,
    model_figures,
    plot_confusion,
    study_table_html,
    training_table_html,
)
from limbwatch.diagnose.timeline import pick_timeline_trials, plot_timeline, trial_timeline
from limbwatch.fsutil import atomic_write_bytes, atomic_write_text
from limbwatch.limbs import DISPLAY_ORDER
from limbwatch.workflow.evaluation import comparison_json
from limbwatch.workflow.model import read_diagnoser


def timeline_section(ev, folder: Path, per_condition: int = 2) -> list[str]:
    """HTML parts: the timeline of a few trials per condition (``timeline_<trial>.png`` in ``folder``), judged
    by the Diagnoser saved with the model (``diagnoser.json``; uncalibrated defaults without one)."""
    picked = pick_timeline_trials(ev.features, per_condition)
    if not picked:
        return []
    diagnoser = read_diagnoser(ev.bundle.path, ev.bundle.detector)
    parts = ["<h3>Timelines</h3><p>Per trial, on one time axis: each limb's extension and hip motor currents, "
             "each limb's evidence (the slow EWMA of its normalised log-score, in standard deviations of its "
             "intact scores; grey: ticks that are not evidence), the alarm statistic against its threshold, "
             "and the verdict over time; the dashed red line is the fault time (mid-run faults), the dotted "
             f"black one the first alarm. Up to {per_condition} test trials per condition.</p>"]
    taken: set[str] = set()
    for f in picked:
        a, data = trial_timeline(diagnoser, f)
        label = f.name if f.info is None else f"{Path(f.info.path).parent.name}_{Path(f.info.path).stem}"
        base = name = f"timeline_{_file_name(label)}"
        k = 2
        while name in taken:
            name, k = f"{base}-{k}", k + 1
        taken.add(name)
        png = plot_timeline(data)
        atomic_write_bytes(folder / f"{name}.png", png)
        parts.append(_img(png, data.title, "wide"))
    return parts


def write_report(evals: Sequence, out: str | Path, *, timelines_per_condition: int = 2) -> Path:
    """Write every figure (PNG, DIR/<model label>/) and DIR/report.html (self-contained). Returns the HTML path.

    With the diagnosis, the report shows the timeline of up to ``timelines_per_condition`` test trials per
    condition (:mod:`limbwatch.diagnose.timeline`)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    parts = ["<!doctype html><html><head><meta charset='utf-8'><title>limbwatch detector report</title>",
             f"<style>{CSS}</style></head><body><h1>limbwatch detector report</h1>"]
    if len(evals) > 1:
        comp = comparison_json(evals)
        limbs = [lb.name for lb in DISPLAY_ORDER]
        rows = [[label] + [f"{_pct(r.get(lb, {}).get('tnr'))} / {_pct(r.get(lb, {}).get('tpr'))} / "
                           f"{_num(r.get(lb, {}).get('roc_auc'))}" for lb in limbs] for label, r in comp.items()]
        parts.append("<h2>Comparison</h2><p>TNR % / TPR % / ROC-AUC per limb, each model on its test split.</p>")
        parts.append(_table(["model"] + limbs, rows, "comparison"))
    for ev in evals:
        res = ev.result
        det = ev.bundle.detector
        folder = out / ev.label
        folder.mkdir(parents=True, exist_ok=True)
        split = res.get("split", {})
        parts.append(f"<h2>Model {html.escape(ev.label)} ({html.escape(det.name)})</h2>")
        parts.append(f"<p>Model folder <code>{html.escape(res.get('model_path', ''))}</code>; data "
                     f"<code>{html.escape(res.get('data', ''))}</code>; split: {html.escape(split.get('name', ''))} "
                     f"({html.escape(split.get('description', ''))}), {res['n_trials']} trials ("
                     + ", ".join(f"{k} {v}" for k, v in res["trials"].items()) + "). "
                     + html.escape(res.get("midrun", "")) + ".</p>")
        for w in split.get("warnings", []):
            parts.append(f"<p><b>Warning:</b> {html.escape(w)}</p>")
        parts.append("<h3>The study's table</h3><p>TNR: share of intact samples flagged intact; TPR: share of "
                     "samples with that limb lost flagged anomalous. Study figures: "
                     + "; ".join(f"{lb.name} {v['tnr']}/{v['tpr']}" for lb, v in STUDY_FIGURES.items())
                     + " (LB, RB not published).</p>")
        parts.append(study_table_html(res))
        parts.append(training_table_html(ev))
        parts.append("<h3>Cross table</h3><p>Share of samples flagged anomalous (%): model of limb (rows) scored "
                     "while each condition is in effect (columns).</p>")
        parts.append(cross_table_html(res))
        if "diagnosis" in res:
            parts.append("<h3>Diagnosis</h3>")
            if ev.diagnosis_text:
                parts.append(f"<pre>{html.escape(ev.diagnosis_text)}</pre>")
            cm = confusion_from_report(res["diagnosis"])
            if cm is not None:
                png = plot_confusion(cm[0], cm[1], cm[2], f"Trial confusion matrix, {ev.label}")
                atomic_write_bytes(folder / "diagnosis_confusion.png", png)
                parts.append(_img(png, "Diagnosis: trial confusion matrix (true rows, predicted columns)"))
            parts.extend(timeline_section(ev, folder, timelines_per_condition))
        for name, (cap, png) in model_figures(ev).items():
            atomic_write_bytes(folder / name, png)
            parts.append(_img(png, cap))
        for limb in DISPLAY_ORDER:
            figs = limb_figures(ev, limb)
            if not figs:
                continue
            parts.append(f"<h3>{limb.name} limb</h3>")
            for name, (cap, png) in figs.items():
                atomic_write_bytes(folder / name, png)
                parts.append(_img(png, cap))
    parts.append("</body></html>")
    path = out / "report.html"
    atomic_write_text(path, "\n".join(parts) + "\n")
    return path


__all__ = ["timeline_section", "write_report"]
