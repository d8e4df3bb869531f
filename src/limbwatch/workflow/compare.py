"""The comparison of issue 5: every candidate model on the same by-trial split, side by side.

Rows: the study's four per-limb autoencoders each alone (``paper[LF]`` ...: the
Diagnoser restricted to that limb's evidence, so its verdict is N or that limb),
their combination by the Diagnoser (``paper``: the study's ensemble question), and
``dense16``, ``conv1d``, ``pca``, ``iforest``. Each model is fitted on the training
trials (thresholds on validation), its Diagnoser calibrated on validation + training
(:meth:`limbwatch.workflow.Model.fit_features`, the code path of ``train`` too),
and everything measured on the test trials (:func:`limbwatch.diagnose.evaluate.diagnosis_report`).

The best model (for ``--model``'s default) is the full model with, in order: the most
right trial verdicts, the fewest false alarms, the smallest p95 detection delay, the
highest smallest per-sample verdict TPR.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from limbwatch.dataset import load_dataset
from limbwatch.detect.features import dataset_features
from limbwatch.diagnose.diagnoser import Diagnoser, DiagnoserConfig
from limbwatch.diagnose.evaluate import diagnosis_report
from limbwatch.errors import InputError
from limbwatch.limbs import DISPLAY_ORDER
from limbwatch.splits import split_trials
from limbwatch.workflow.defaults import CANDIDATES
from limbwatch.workflow.model import Model



def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def rank_key(r: dict) -> tuple:
    t = r["trial"]
    fa = r["false_alarms"]["count"]
    p95 = r["delay"]["p95_samples"]
    tprs = [v for v in r["per_sample_diagnosed"]["tpr"].values() if v is not None]
    return (-(t["correct"] or 0), fa, p95 if p95 is not None else 1e9, -(min(tprs) if tprs else 0.0))


def compare_models(data: str | Path, *, models: Sequence[str] = CANDIDATES, seed: int = 0, quick: bool = False,
                   save_dir: str | Path | None = None, log: Callable[[str], None] = _log) -> dict:
    """Train every model in ``models`` on DATA's by-trial split (``seed``) and measure each on its test part."""
    data = Path(data)
    ds = load_dataset(data)
    labeled = ds.labeled()
    if not labeled:
        raise InputError("no labelled trial: the comparison needs conditions (manifest.csv or folders)", path=data)
    sp = split_trials(labeled, seed=seed)
    t0 = time.perf_counter()
    tr, va, te = (dataset_features(ds, sp.part(p)) for p in ("train", "val", "test"))
    log(f"compare: {len(tr)} training, {len(va)} validation, {len(te)} test trials (seed {seed}); "
        f"loaded in {time.perf_counter() - t0:.1f} s")
    rows = []
    from limbwatch.progress import bar

    for name in bar(list(models), desc="comparing", unit="model"):
        m = Model.fit_features(tr, va, model=name, seed=seed, quick=quick, where=data)
        det, diag, fit_s = m.detector, m.diagnoser, m.timing["fit_s"]
        log(f"compare: {name}: fitted in {fit_s:.1f} s; diagnoser h {diag.h_:.1f}, isolation {diag.isolation_}")
        if save_dir is not None:
            m.data = {"root": str(data.resolve()), "split_seed": int(seed), "note": "written by limbwatch compare"}
            m.save(Path(save_dir) / name)
        if name == "paper":
            for lb in DISPLAY_ORDER:
                alone = Diagnoser(det, DiagnoserConfig(use_limbs=(lb.name,))).fit(tr, val=va)
                rows.append(diagnosis_report(det, te, diagnoser=alone, fit_time_s=fit_s, name=f"paper[{lb.name}]"))
        rows.append(diagnosis_report(det, te, diagnoser=diag, fit_time_s=fit_s, name=name))
        log(f"compare: {name}: evaluated")
    full = [r for r in rows if "[" not in r["model"]]
    best = min(full, key=rank_key)["model"] if full else None
    return {"data": str(data), "seed": seed, "quick": quick,
            "split": {"train": len(tr), "val": len(va), "test": len(te),
                      "test_by_condition": rows[0]["trials_by_condition"] if rows else {}},
            "rows": rows, "best": best, "rank_rule": "most right trial verdicts, fewest false alarms, "
                                                     "smallest p95 delay, highest smallest verdict TPR"}


def _p(v, w=6) -> str:
    return f"{'-':>{w}s}" if v is None else f"{100 * v:{w}.2f}"


def _n(v, fmt, w) -> str:
    return f"{'-':>{w}s}" if v is None else f"{fmt.format(v):>{w}s}"


def format_comparison(res: dict) -> str:
    rows = res["rows"]
    L = [f"comparison on {res['data']} (seed {res['seed']}): test split {res['split']['test']} trials "
         f"({', '.join(f'{k} {v}' for k, v in res['split'].get('test_by_condition', {}).items())})",
         "",
         "per sample, the study's measure (detector thresholds): TNR % / TPR % per limb"]
    w = max(12, *(len(r["model"]) + 1 for r in rows))
    L.append("model".ljust(w) + "".join(f"{lb.name:>17s}" for lb in DISPLAY_ORDER) + "   win-AUC(any)")
    for r in rows:
        cells = []
        for lb in DISPLAY_ORDER:
            v = r["per_sample"]["per_limb"].get(lb.name)
            cells.append(f"{'-':>17s}" if v is None else f"{_p(v['tnr'])} / {_p(v['tpr'])}".rjust(17))
        L.append(r["model"].ljust(w) + "".join(cells) + f"   {_n(r['window_auc'].get('any'), '{:.4f}', 12)}")
    L.append("")
    L.append("per sample, by the Diagnoser's verdict: TNR % (verdict N) and TPR % (verdict names the limb)")
    L.append("model".ljust(w) + f"{'TNR':>8s}" + "".join(f"{lb.name:>8s}" for lb in DISPLAY_ORDER))
    for r in rows:
        d = r["per_sample_diagnosed"]
        L.append(r["model"].ljust(w) + f"{_p(d['tnr'], 8)}" + "".join(_p(d["tpr"][lb.name], 8) for lb in DISPLAY_ORDER))
    L.append("")
    L.append("model".ljust(w) + f"{'trials':>9s}{'acc %':>8s}{'FA':>4s}{'FA/h':>7s}{'delay med':>10s}{'p95':>6s}"
             f"{'max':>5s}{'missed':>7s}{'fit s':>8s}{'us/tick':>9s}")
    for r in rows:
        t, fa, dl, tm = r["trial"], r["false_alarms"], r["delay"], r["timing"]
        L.append(r["model"].ljust(w) + f"{t['correct']:>4d}/{t['n']:<4d}{_p(t['accuracy'], 8)}{fa['count']:>4d}"
                 f"{_n(fa['per_hour'], '{:.2f}', 7)}{_n(dl['median_samples'], '{:.0f}', 10)}"
                 f"{_n(dl['p95_samples'], '{:.1f}', 6)}{_n(dl['max_samples'], '{:.0f}', 5)}{len(dl['missed']):>7d}"
                 f"{_n(tm['fit_s'], '{:.1f}', 8)}{_n(tm['score_us_per_tick'], '{:.1f}', 9)}")
    L.append("")
    for r in rows:
        if "[" in r["model"]:
            continue
        t = r["trial"]
        L.append(f"confusion {r['model']} (rows true, columns verdict): " + "  ".join(
            f"{row}:" + ",".join(str(t["confusion"][row][c]) for c in t["columns"]) for row in t["rows"]))
    L.append(f"columns: {', '.join(rows[0]['trial']['columns'])}" if rows else "")
    L.append(f"best: {res['best']} (by {res['rank_rule']})")
    return "\n".join(L)


__all__ = ["CANDIDATES", "compare_models", "format_comparison", "rank_key"]
