"""The study's figures for every limb, and the parts of ``report.html`` (put together by
:func:`limbwatch.workflow.report.write_report`).

Per model and limb (test split):

* ``recon_intact_<L>.png`` / ``recon_damaged_<L>.png`` (models that reconstruct): actual (blue) vs reconstructed
  (red) scaled signals of one intact trial and one trial with ``L`` lost; (a) the whole
  trial's samples, (b) a zoomed window of about two seconds (as the study's figures);
* ``hist_intact_<L>.png`` / ``hist_damaged_<L>.png``: histograms of the detector's score (its
  ``score_name``: a reconstruction loss for an autoencoder, an isolation score for ``iforest``, ...);
* ``hist_threshold_<L>.png``: both with the threshold drawn;
* ``loss_epochs_<L>.png``: train and validation loss per epoch (``loss_epochs.png`` for one model over all limbs);
* ``tradeoff_<L>.png``: validation TNR and TPR against x, with the chosen x;
* ``timeline_<trial>.png``: with the diagnosis, a few test trials per condition, each on one
  time axis (limb signals, evidence, alarm statistic, verdict; :mod:`limbwatch.diagnose.timeline`).

The plotting functions are pure (arrays in, PNG bytes out). Score axes are logarithmic:
the scores span orders of magnitude; on a narrow range the ticks are a few round values
(:func:`log_ticks`), so their labels do not overlap.
"""

from __future__ import annotations

import base64
import html
import io
import math
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from limbwatch.detect.features import STATE_INDEX, TrialFeatures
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


def log_ticks(lo: float, hi: float, max_ticks: int = 5) -> list[float] | None:
    """Readable major ticks for a log axis spanning ``[lo, hi]``, or None to keep one tick per decade.

    Over less than about two decades matplotlib labels the minor ticks too (``2x10^-1``,
    ``3x10^-1``, ...), and on a narrow range those labels run into each other. This picks
    at most ``max_ticks`` round values inside the range: 1, 2, 5 x 10^k when that gives at
    least three, else round linear steps (1, 2, 2.5 or 5 x 10^k apart).
    """
    if not (np.isfinite(lo) and np.isfinite(hi)) or lo <= 0 or hi <= lo:
        return None
    if math.log10(hi / lo) >= 2.0:
        return None
    from matplotlib.ticker import MaxNLocator

    e0, e1 = math.floor(math.log10(lo)) - 1, math.ceil(math.log10(hi)) + 1

    def logs(mantissas):
        cand = sorted({float(f"{m * 10.0 ** e:.6g}") for e in range(e0, e1 + 1) for m in mantissas})
        return [v for v in cand if lo <= v <= hi]

    def linear():
        lin: list[float] = []
        for nb in range(3, max_ticks + 1):
            lin = [float(f"{v:.10g}") for v in MaxNLocator(nbins=nb, steps=[1, 2, 2.5, 5, 10]).tick_values(lo, hi)
                   if lo <= v <= hi]
            if len(lin) >= 3:
                break
        return lin

    cand = logs((1, 2, 5))
    if len(cand) < 3:  # under about a decade the axis is nearly linear: round linear steps
        cand = linear()
    if len(cand) < 2:
        cand = next((c for c in (logs((1, 2, 3, 5)), logs((1, 1.5, 2, 3, 4, 5, 6, 7, 8, 9))) if len(c) >= 2), cand)
    if len(cand) <= max_ticks:
        return cand
    # evenly in log space: the candidate nearest each of max_ticks targets
    logs = np.log10(cand)
    targets = np.linspace(logs[0], logs[-1], max_ticks)
    picked = sorted({int(np.argmin(np.abs(logs - t))) for t in targets})
    return [cand[i] for i in picked]


def tick_labels(ticks: Sequence[float]) -> list[str]:
    """Labels of ``ticks``: plain numbers when all lie between 0.001 and 10^4, else all ``m×10^e``; as few
    digits as keep them distinct."""
    plain = all(v == 0 or 1e-3 <= abs(v) < 1e4 for v in ticks)
    out: list[str] = []
    for digits in range(2, 9):
        out = []
        for v in ticks:
            if plain:
                out.append(f"{v:.{digits}g}")
                continue
            m, e = f"{v:.{digits - 1}e}".split("e")
            m = m.rstrip("0").rstrip(".")
            out.append(f"{m}\u00d710$^{{{int(e)}}}$" if m != "1" else f"10$^{{{int(e)}}}$")
        if len(set(out)) == len(out):
            return out
    return out


def readable_log_axis(axis) -> None:
    """Give a log-scaled matplotlib axis (``ax.xaxis``/``ax.yaxis``) a few round, labelled ticks
    (:func:`log_ticks`) and no minor labels. Call :func:`drop_overlapping_labels` once the figure is laid out."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, LogLocator, NullFormatter

    lo, hi = sorted(axis.get_view_interval())
    ticks = log_ticks(lo, hi)
    if ticks is None:
        axis.set_major_locator(LogLocator(base=10, numticks=8))
    else:
        labels = dict(zip(ticks, tick_labels(ticks), strict=True))
        axis.set_major_locator(FixedLocator(ticks))
        axis.set_major_formatter(FuncFormatter(lambda v, _pos: labels.get(v, f"{v:.3g}")))
    axis.set_minor_formatter(NullFormatter())


def drop_overlapping_labels(fig, axis) -> None:
    """Blank every other major tick label of ``axis`` until no two labels overlap (drawn at the figure's size)."""
    from matplotlib.ticker import FixedFormatter, FixedLocator

    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    ticks = [float(v) for v in axis.get_majorticklocs()]
    texts = [t.get_text() for t in axis.get_majorticklabels()]
    if len(texts) != len(ticks):
        return
    keep = [i for i, s in enumerate(texts) if s.strip()]
    step = 1
    while len(keep) > 1:
        shown = keep[::step]
        boxes = [axis.get_majorticklabels()[i].get_window_extent(renderer) for i in shown]
        if not any(a.overlaps(b) for a, b in zip(boxes, boxes[1:])):
            break
        step *= 2
    if step == 1:
        return
    shown = set(keep[::step])
    axis.set_major_locator(FixedLocator(ticks))
    axis.set_major_formatter(FixedFormatter([s if i in shown else "" for i, s in enumerate(texts)]))


def histogram_figure(groups: Sequence[tuple[np.ndarray, str, str]], title: str, threshold: float | None = None,
                     xlabel: str = "score"):
    """The matplotlib figure of :func:`plot_histogram` (for tests that inspect it)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    bins = _log_bins(*(g[0] for g in groups))
    for scores, label, colour in groups:
        s = np.clip(scores[np.isfinite(scores)], bins[0], bins[-1])
        ax.hist(s, bins=bins, color=colour, alpha=0.55, label=f"{label} (n={s.size})")
    if threshold is not None:
        ax.axvline(threshold, color="k", ls="--", lw=1.2, label=f"threshold {threshold:.3g}")
    ax.set_xscale("log")
    readable_log_axis(ax.xaxis)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("samples")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    drop_overlapping_labels(fig, ax.xaxis)
    return fig


def plot_histogram(groups: Sequence[tuple[np.ndarray, str, str]], title: str,
                   threshold: float | None = None, xlabel: str = "score") -> bytes:
    """Histograms of scores (log x), each group ``(scores, label, colour)``; optional threshold.

    ``xlabel`` says what the score is (the detector's :meth:`~limbwatch.detect.base.Detector.score_label`).
    """
    return _png(histogram_figure(groups, title, threshold, xlabel))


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


def plot_tradeoff(xs: Sequence[float], tnr: Sequence, tpr: Sequence, chosen_x: float, title: str,
                  score_name: str = "score") -> bytes:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    f = np.array([np.nan if v is None else v for v in tnr], float)
    t = np.array([np.nan if v is None else v for v in tpr], float)
    ax.plot(xs, 100 * f, color=BLUE, label="intact flagged intact (TNR)")
    if np.isfinite(t).any():
        ax.plot(xs, 100 * t, color=RED, label="damaged flagged anomalous (TPR)")
    ax.axvline(chosen_x, color="k", ls="--", lw=1, label=f"chosen x = {chosen_x:.2f}")
    ax.set_xlabel(f"x (threshold = mean + x * std of the training samples' {score_name})")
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


def _whose(det, L: str) -> str:
    """``LF model`` for the study's per-limb models, ``LF of the <name> model`` for one model over all limbs."""
    return f"{L} model" if getattr(det, "per_limb_models", True) else f"{L} of the {det.name} model"


def limb_figures(ev, limb: Limb) -> dict[str, tuple[str, bytes]]:
    """{file name: (caption, PNG)} for one limb of one evaluation.

    The axis labels and captions say what the detector's score is (``score_name``,
    ``score_unit``); the actual-vs-reconstructed figures only exist for a model that
    reconstructs its input (``reconstructs`` and ``reconstruct_trial``).
    """
    det = ev.bundle.detector
    out: dict[str, tuple[str, bytes]] = {}
    if limb not in det.thresholds_:
        return out
    L = limb.name
    who = _whose(det, L)
    name = getattr(det, "score_name", "anomaly score")
    Name = name[:1].upper() + name[1:]
    xlabel = det.score_label() if hasattr(det, "score_label") else name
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
            cap = f"Actual (blue) vs reconstructed (red) input, {who}, {what}: trial {f.name}"
            out[f"recon_{tag}_{L}.png"] = (cap, plot_reconstruction(xs[keep], rec[keep], det.channels_, cap,
                                                                    f.grid.rate_hz))
    scores, state = ev.pooled[limb]
    intact = scores[state == STATE_INDEX[Condition.N]]
    damaged = scores[state == STATE_INDEX[Condition.of(limb)]]
    cap = f"{Name}, {who}, intact samples (test)"
    out[f"hist_intact_{L}.png"] = (cap, plot_histogram([(intact, "intact", BLUE)], cap, xlabel=xlabel))
    if damaged.size:
        cap = f"{Name}, {who}, {L} limb missing (test)"
        out[f"hist_damaged_{L}.png"] = (cap, plot_histogram([(damaged, f"{L} missing", RED)], cap, xlabel=xlabel))
    cap = f"{Name}, {who}, intact and {L} missing, with the threshold (x = {choice.x:.2f})"
    groups = [(intact, "intact", BLUE)] + ([(damaged, f"{L} missing", RED)] if damaged.size else [])
    out[f"hist_threshold_{L}.png"] = (cap, plot_histogram(groups, cap, choice.threshold, xlabel=xlabel))
    hist = det.training_history().get(limb)
    if hist and hist.get("train"):
        cap = f"Training and validation loss vs epoch, {who}"
        out[f"loss_epochs_{L}.png"] = (cap, plot_loss_epochs(hist["train"], hist.get("val", []), cap))
    if choice.curve_x:
        cap = f"Threshold trade-off on the validation split, {who} (rule: {choice.rule})"
        out[f"tradeoff_{L}.png"] = (cap, plot_tradeoff(choice.curve_x, choice.curve_tnr, choice.curve_tpr,
                                                       choice.x, cap, score_name=name))
    return out


def model_figures(ev) -> dict[str, tuple[str, bytes]]:
    """{file name: (caption, PNG)} of the figures of a whole model (not of one limb): the training loss of a
    model over all limbs."""
    det = ev.bundle.detector
    out: dict[str, tuple[str, bytes]] = {}
    hist = det.training_history().get("all")
    if hist and hist.get("train"):
        cap = f"Training and validation loss vs epoch, the {det.name} model (all limbs)"
        out["loss_epochs.png"] = (cap, plot_loss_epochs(hist["train"], hist.get("val", []), cap))
    return out


# ------------------------------------------------------------------------------------------ HTML
CSS = """body{font-family:sans-serif;max-width:1250px;margin:1em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:.6em 0}td,th{border:1px solid #bbb;padding:3px 8px;text-align:right}
th{background:#eee}td.l,th.l{text-align:left}figure{display:inline-block;margin:.4em;vertical-align:top}
figcaption{font-size:.8em;max-width:640px}img{max-width:100%;border:1px solid #ddd}pre{background:#f6f6f6;
padding:.5em;overflow-x:auto}figure.wide{display:block;max-width:1100px}figure.wide img{width:100%}
figure.wide figcaption{max-width:none}"""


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


def _img(b: bytes, caption: str, cls: str = "") -> str:
    data = base64.b64encode(b).decode("ascii")
    return (f"<figure{f' class={cls}' if cls else ''}><img alt='{html.escape(caption)}' src='data:image/png;base64,{data}'>"
            f"<figcaption>{html.escape(caption)}</figcaption></figure>")


def _file_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", Path(name).stem if name.endswith(".txt") else name).strip("_") or "trial"
