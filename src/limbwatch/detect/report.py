"""The study's figures for every limb, and one self-contained ``report.html``.

Per model and limb (test split):

* ``recon_intact_<L>.png`` / ``recon_damaged_<L>.png``: actual (blue) vs reconstructed
  (red) scaled signals of one intact trial and one trial with ``L`` lost; (a) the whole
  trial's samples, (b) a zoomed window of about two seconds (as the study's figures);
* ``hist_intact_<L>.png`` / ``hist_damaged_<L>.png``: reconstruction loss histograms;
* ``hist_threshold_<L>.png``: both with the threshold drawn;
* ``loss_epochs_<L>.png``: train and validation loss per epoch;
* ``tradeoff_<L>.png``: validation TNR and TPR against x, with the chosen x.

The plotting functions are pure (arrays in, PNG bytes out). Loss axes are logarithmic:
the errors span orders of magnitude.
"""

from __future__ import annotations

import base64
import html
import io
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from limbwatch.detect.features import STATE_INDEX, TrialFeatures
from limbwatch.detect.metrics import STUDY_FIGURES
from limbwatch.fsutil import atomic_write_bytes, atomic_write_text
from limbwatch.limbs import CONDITIONS, DISPLAY_ORDER, Condition, Limb

BLUE, RED = "#1f77b4", "#d62728"
ZOOM_S = 2.0


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight", metadata={"Software": None})
    _plt().close(fig)
    return buf.getvalue()


def plot_reconstruction(actual: np.ndarray, recon: np.ndarray, channels: Sequence[str], title: str,
                        rate_hz: float = 60.0) -> bytes:
    """(a) all samples, (b) a zoomed window: actual (blue) vs reconstructed (red), per channel."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(12, 3.6), gridspec_kw={"width_ratios": [2, 1]})
    n = actual.shape[0]
    zoom = min(n, max(2, int(ZOOM_S * rate_hz)))
    start = max(0, n // 2 - zoom // 2)
    styles = ["-", "--", "-.", ":"]
    for ax, sl, sub in ((axes[0], slice(0, n), "(a) all samples"), (axes[1], slice(start, start + zoom),
                                                                       f"(b) {zoom} samples")):
        idx = np.arange(n)[sl]
        for c in range(actual.shape[1]):
            ls = styles[c % len(styles)]
            ax.plot(idx, actual[sl, c], color=BLUE, ls=ls, lw=0.8, label=f"actual {channels[c]}")
            ax.plot(idx, recon[sl, c], color=RED, ls=ls, lw=0.8, label=f"reconstructed {channels[c]}")
        ax.set_xlabel("sample (in motion)")
        ax.set_ylabel("scaled value")
        ax.set_title(sub, fontsize=9)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=7, bbox_to_anchor=(0.5, -0.12))
    fig.suptitle(title, fontsize=10)
    return _png(fig)


def _log_bins(*arrays: np.ndarray, n: int = 60) -> np.ndarray:
    vals = np.concatenate([a[np.isfinite(a) & (a > 0)] for a in arrays if a.size] or [np.ones(1)])
    if vals.size == 0:
        vals = np.ones(1)
    lo, hi = np.quantile(vals, 0.0005), vals.max()
    lo = max(lo, hi * 1e-8, 1e-12)
    if hi <= lo:
        hi = lo * 10
    return np.geomspace(lo, hi, n)


def plot_histogram(groups: Sequence[tuple[np.ndarray, str, str]], title: str,
                   threshold: float | None = None) -> bytes:
    """Histograms of reconstruction losses (log x), each group ``(scores, label, colour)``; optional threshold."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    bins = _log_bins(*(g[0] for g in groups))
    for scores, label, colour in groups:
        s = np.clip(scores[np.isfinite(scores)], bins[0], bins[-1])
        ax.hist(s, bins=bins, color=colour, alpha=0.55, label=f"{label} (n={s.size})")
    if threshold is not None:
        ax.axvline(threshold, color="k", ls="--", lw=1.2, label=f"threshold {threshold:.3g}")
    ax.set_xscale("log")
    ax.set_xlabel("reconstruction loss (MSE, scaled units)")
    ax.set_ylabel("samples")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    return _png(fig)


def plot_loss_epochs(train: Sequence[float], val: Sequence[float], title: str) -> bytes:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    ax.plot(np.arange(1, len(train) + 1), train, "o-", ms=3, color=BLUE, label="training loss")
    if len(val):
        ax.plot(np.arange(1, len(val) + 1), val, "o-", ms=3, color=RED, label="validation loss")
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("MSE")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    return _png(fig)


def plot_tradeoff(xs: Sequence[float], tnr: Sequence, tpr: Sequence, chosen_x: float, title: str) -> bytes:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    f = np.array([np.nan if v is None else v for v in tnr], float)
    t = np.array([np.nan if v is None else v for v in tpr], float)
    ax.plot(xs, 100 * f, color=BLUE, label="intact flagged intact (TNR)")
    if np.isfinite(t).any():
        ax.plot(xs, 100 * t, color=RED, label="damaged flagged anomalous (TPR)")
    ax.axvline(chosen_x, color="k", ls="--", lw=1, label=f"chosen x = {chosen_x:.2f}")
    ax.set_xlabel("x (threshold = mean + x * std of training losses)")
    ax.set_ylabel("% of validation samples")
    ax.set_ylim(-2, 102)
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    return _png(fig)


def plot_confusion(rows: Sequence[str], columns: Sequence[str], matrix: np.ndarray, title: str) -> bytes:
    plt = _plt()
    m = np.asarray(matrix, dtype=float)
    fig, ax = plt.subplots(figsize=(1.2 + 0.8 * m.shape[1], 1.0 + 0.6 * m.shape[0]))
    ax.imshow(m, cmap="Blues")
    ax.set_xticks(range(m.shape[1]), list(columns)[:m.shape[1]])
    ax.set_yticks(range(m.shape[0]), list(rows)[:m.shape[0]])
    ax.set_xlabel("verdict")
    ax.set_ylabel("true condition")
    top = m.max() if m.size and m.max() > 0 else 1
    for i in range(m.shape[0]):
        for j in range(m.shape[1]):
            ax.text(j, i, f"{m[i, j]:g}", ha="center", va="center", color="white" if m[i, j] > top / 2 else "black")
    ax.set_title(title, fontsize=10)
    return _png(fig)


def _nested(cm: dict, rows: Sequence[str] | None = None, cols: Sequence[str] | None = None):
    rows = [str(r) for r in (rows or list(cm))]
    if cols is None:
        cols = []
        for r in cm.values():
            cols += [k for k in r if k not in cols]
    cols = [str(c) for c in cols]
    return rows, cols, np.array([[float(cm.get(r, {}).get(c, 0)) for c in cols] for r in rows])


def confusion_from_report(report: dict) -> tuple[list[str], list[str], np.ndarray] | None:
    """(row labels, column labels, counts) of the diagnosis report's trial confusion matrix, or None.

    Accepted: ``report["trial"] = {"confusion": {true: {verdict: n}}, "rows": [...], "columns": [...]}``,
    ``report["confusion_matrix"] = {"labels": [...], "matrix": [[...]]}`` or ``{true: {verdict: n}}``.
    """
    if not isinstance(report, dict):
        return None
    try:
        trial = report.get("trial")
        if isinstance(trial, dict) and isinstance(trial.get("confusion"), dict):
            return _nested(trial["confusion"], trial.get("rows"), trial.get("columns"))
        cm = report.get("confusion_matrix")
        if isinstance(cm, dict) and "matrix" in cm:
            labels = [str(v) for v in cm["labels"]]
            return labels, labels, np.asarray(cm["matrix"], dtype=float)
        if isinstance(cm, dict) and cm and all(isinstance(v, dict) for v in cm.values()):
            return _nested(cm)
    except (TypeError, ValueError, KeyError, AttributeError):
        return None
    return None


# ------------------------------------------------------------------------------------------ figures
def _pick_trial(features: Sequence[TrialFeatures], limb: Limb, damaged: bool) -> TrialFeatures | None:
    """The trial with the most samples of ``limb`` that is intact (or has ``limb`` lost from the start)."""
    want = STATE_INDEX[Condition.of(limb)] if damaged else STATE_INDEX[Condition.N]
    best, best_n = None, 0
    for f in features:
        m = f.limb_mask(limb)
        if damaged and not (f.condition is Condition.of(limb)):
            continue
        if not damaged and not (f.condition is Condition.N):
            continue
        n = int((f.state[m] == want).sum())
        if n > best_n:
            best, best_n = f, n
    return best


def limb_figures(ev, limb: Limb) -> dict[str, tuple[str, bytes]]:
    """{file name: (caption, PNG)} for one limb of one evaluation."""
    det = ev.bundle.detector
    out: dict[str, tuple[str, bytes]] = {}
    if limb not in det.thresholds_:
        return out
    L = limb.name
    choice = det.thresholds_[limb]
    if getattr(det, "reconstructs", False) and hasattr(det, "reconstruct_trial"):
        for damaged, tag in ((False, "intact"), (True, "damaged")):
            f = _pick_trial(ev.features, limb, damaged)
            if f is None:
                continue
            ticks, xs, rec = det.reconstruct_trial(f, limb)
            keep = f.state[ticks] == (STATE_INDEX[Condition.of(limb)] if damaged else 0)
            if keep.sum() < 2:
                continue
            what = "intact robot" if not damaged else f"{L} limb missing"
            cap = f"Actual (blue) vs reconstructed (red) input, {L} model, {what}: trial {f.name}"
            out[f"recon_{tag}_{L}.png"] = (cap, plot_reconstruction(xs[keep], rec[keep], det.channels_, cap,
                                                                    f.grid.rate_hz))
    scores, state = ev.pooled[limb]
    intact = scores[state == STATE_INDEX[Condition.N]]
    damaged = scores[state == STATE_INDEX[Condition.of(limb)]]
    cap = f"Reconstruction loss, {L} model, intact samples (test)"
    out[f"hist_intact_{L}.png"] = (cap, plot_histogram([(intact, "intact", BLUE)], cap))
    if damaged.size:
        cap = f"Reconstruction loss, {L} model, {L} limb missing (test)"
        out[f"hist_damaged_{L}.png"] = (cap, plot_histogram([(damaged, f"{L} missing", RED)], cap))
    cap = f"Reconstruction loss, {L} model, intact and {L} missing, with the threshold (x = {choice.x:.2f})"
    groups = [(intact, "intact", BLUE)] + ([(damaged, f"{L} missing", RED)] if damaged.size else [])
    out[f"hist_threshold_{L}.png"] = (cap, plot_histogram(groups, cap, choice.threshold))
    hist = det.training_history().get(limb)
    if hist and hist.get("train"):
        cap = f"Training and validation loss vs epoch, {L} model"
        out[f"loss_epochs_{L}.png"] = (cap, plot_loss_epochs(hist["train"], hist.get("val", []), cap))
    if choice.curve_x:
        cap = f"Threshold trade-off on the validation split, {L} model (rule: {choice.rule})"
        out[f"tradeoff_{L}.png"] = (cap, plot_tradeoff(choice.curve_x, choice.curve_tnr, choice.curve_tpr,
                                                       choice.x, cap))
    return out


# ------------------------------------------------------------------------------------------ HTML
CSS = """body{font-family:sans-serif;max-width:1250px;margin:1em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:.6em 0}td,th{border:1px solid #bbb;padding:3px 8px;text-align:right}
th{background:#eee}td.l,th.l{text-align:left}figure{display:inline-block;margin:.4em;vertical-align:top}
figcaption{font-size:.8em;max-width:640px}img{max-width:100%;border:1px solid #ddd}pre{background:#f6f6f6;
padding:.5em;overflow-x:auto}"""


def _pct(v) -> str:
    return "–" if v is None else f"{100 * v:.2f}"


def _num(v, fmt="{:.3f}") -> str:
    return "–" if v is None else fmt.format(v)


def _table(head: Sequence[str], rows: Sequence[Sequence[str]], cls: str = "") -> str:
    h = "".join(f"<th{' class=l' if i == 0 else ''}>{html.escape(c)}</th>" for i, c in enumerate(head))
    body = "".join("<tr>" + "".join(f"<td{' class=l' if i == 0 else ''}>{html.escape(str(c))}</td>"
                                    for i, c in enumerate(r)) + "</tr>" for r in rows)
    return f"<table class='{cls}'><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>"


def study_table_html(res: dict) -> str:
    rows = []
    for name, r in res["per_limb"].items():
        rows.append([name, _pct(r["tnr"]), _pct(r["study_tnr"]), _pct(r["tpr"]), _pct(r["study_tpr"]),
                     _num(r["roc_auc"]), _num(r["pr_auc"]), f"{r['threshold']:.4g}", f"{r['x']:.2f}",
                     r["x_rule"] + ("" if r["x_target_reached"] else " (target not reached)"),
                     r["n_intact"], r["n_damaged"]])
    return _table(["limb", "TNR %", "study TNR %", "TPR %", "study TPR %", "ROC-AUC", "PR-AUC", "threshold", "x",
                   "rule for x", "intact samples", "damaged samples"], rows, "study")


def training_table_html(ev) -> str:
    """Per limb: what training did (from the bundle), and the threshold rule."""
    det = ev.bundle.detector
    meta = ev.bundle.meta.get("state", {}).get("model", {})
    data = ev.bundle.data
    rows = []
    for lb in DISPLAY_ORDER:
        m = meta.get(lb.name) if isinstance(meta, dict) else None
        if not isinstance(m, dict) or "train_loss" not in m:
            continue
        tl, vl = m.get("train_loss") or [None], m.get("val_loss") or [None]
        rows.append([lb.name, m.get("n_train", "–"), m.get("n_val", "–"), m.get("epochs_run", "–"),
                     (m.get("best_epoch", -1) + 1) if "best_epoch" in m else "–", m.get("batch_size", "–"),
                     _num(tl[-1], "{:.3g}"), _num(vl[-1], "{:.3g}"), m.get("seed", "–")])
    rule = det.threshold_rule
    head = (f"<h3>Training</h3><p>Model {html.escape(det.name)}; split seed {data.get('split_seed', '–')}; fit "
            f"{data.get('fit_seconds', '–')} s; threshold rule: largest x with at least "
            f"{100 * rule.target_recall:g} % of the limb's validation faults flagged, else (no fault labels) the "
            f"smallest x with at most {100 * rule.target_false_alarm_rate:g} % of intact validation samples "
            f"flagged (docs/detector.md).</p>")
    if not rows:
        return head
    return head + _table(["limb", "training samples", "validation samples", "epochs run", "best epoch",
                          "batch size", "last train loss", "last val loss", "seed"], rows, "training")


def cross_table_html(res: dict) -> str:
    rows = [[name] + [_pct(row[c.value]) for c in CONDITIONS] for name, row in res["cross_table"].items()]
    return _table(["model of limb"] + [f"{c.value} in effect" for c in CONDITIONS], rows, "cross")


def _img(b: bytes, caption: str) -> str:
    data = base64.b64encode(b).decode("ascii")
    return (f"<figure><img alt='{html.escape(caption)}' src='data:image/png;base64,{data}'>"
            f"<figcaption>{html.escape(caption)}</figcaption></figure>")


def write_report(evals: Sequence, out: str | Path) -> Path:
    """Write every figure (PNG, DIR/<model label>/) and DIR/report.html (self-contained). Returns the HTML path."""
    from limbwatch.detect.pipeline import comparison_json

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
