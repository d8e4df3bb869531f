"""Detection, side by side: limbwatch's default model, the study's method and the peers (issue 7).

One simulated dataset (the ``paper`` preset, seed 0; ``--small``: ``quick``), one
by-trial split (seed 0), identical features for every method. Per method: per-sample
TNR/TPR per limb at its threshold (the study's measure), window-level ROC-AUC and
PR-AUC, trial-level 5-way accuracy, false alarms per hour of intact pronking, median
and p95 detection delay on mid-run trials, fit time and scoring throughput. The
study's published figures stand in their own row.

The dataset is simulated once into ``bench-data/`` (or ``$LIMBWATCH_BENCH_DATA``)
and reused by later runs.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import numpy as np

from limbwatch.dataset import load_dataset
from limbwatch.detect.evaluate import evaluate_detector
from limbwatch.detect.features import dataset_features
from limbwatch.detect.metrics import STUDY_FIGURES
from limbwatch.detect.registry import get_detector_class
from limbwatch.limbs import DISPLAY_ORDER
from limbwatch.splits import split_trials

try:
    from benchmarks.common import Section, pin_one_core
    from benchmarks.peers import peer_specs
except ImportError:  # run as a script
    from common import Section, pin_one_core
    from peers import peer_specs

ROOT = Path(__file__).resolve().parent.parent
SEED = 0


def bench_dataset(small: bool) -> Path:
    """The benchmark's dataset folder, simulated on first use."""
    preset = "quick" if small else "paper"
    env = os.environ.get("LIMBWATCH_BENCH_DATA" + ("_SMALL" if small else ""))
    # The simulator's lost-leg pose is in the name: data simulated before a change of the
    # default (touchdown until 2026-12-14, then stow) is not silently reused.
    from limbwatch.sim import GaitParams

    pose = GaitParams().lost_leg.value
    path = Path(env) if env else ROOT / "bench-data" / f"{preset}-seed{SEED}-{pose}"
    if not (path / "manifest.csv").exists():
        from limbwatch.sim import simulate_dataset

        print(f"  simulating the {preset} preset into {path} (once)", flush=True)
        simulate_dataset(path, preset=preset, seed=SEED, jobs=os.cpu_count() or 1, clean=False, progress=True)
    return path


def _pct(v) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{100 * v:.2f}"


def _num(v, f="{:.3f}") -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f.format(v)


def _candidates(small: bool) -> list[tuple[str, object, str]]:
    """(label, factory, note) for limbwatch's models, then the peers."""
    out = []
    try:
        from limbwatch.workflow.defaults import DEFAULT_MODEL
    except ImportError:
        DEFAULT_MODEL = "paper"
    names = [DEFAULT_MODEL] + (["paper"] if DEFAULT_MODEL != "paper" else [])
    for name in names:
        cls = get_detector_class(name)
        label = f"limbwatch {name}" + (" (default)" if name == DEFAULT_MODEL else " (the study's method)")
        out.append((label, (lambda c=cls: c()), ""))
    for spec in peer_specs(SEED, small):
        out.append((spec.label, spec.make, spec.note))
    return out


def _diagnosis(det, train, val, test) -> tuple[dict, float]:
    """The diagnosis report on ``test`` by a Diagnoser calibrated as ``limbwatch train`` does."""
    from limbwatch.diagnose import Diagnoser
    from limbwatch.diagnose.evaluate import diagnosis_report

    t = time.perf_counter()
    diagnoser = Diagnoser(det).fit(train, val=val)
    return diagnosis_report(det, test, diagnoser=diagnoser), time.perf_counter() - t


def _get(d: dict, *path, default=None):
    for k in path:
        if not isinstance(d, dict) or k not in d:
            return default
        d = d[k]
    return d


def run(small: bool = False) -> list[Section]:
    data = bench_dataset(small)  # simulated on all cores the first time, then pinned like the other benchmarks
    pin_one_core()
    ds = load_dataset(data)
    split = split_trials(ds.labeled(), seed=SEED)
    t0 = time.perf_counter()
    train = dataset_features(ds, split.part("train"))
    val = dataset_features(ds, split.part("val"))
    test = dataset_features(ds, split.part("test"))
    load_s = time.perf_counter() - t0
    n_test_samples = sum(int(f.limb_mask(lb).sum()) for f in test for lb in DISPLAY_ORDER)

    sec = Section("Detection: limbwatch, the study and the peers (same features, same by-trial split)")
    sec.notes.append(
        f"Dataset: `{data.name}` ({len(ds)} trials; train {len(train)}, val {len(val)}, test {len(test)} "
        f"trials by trial, stratified, seed {SEED}; {n_test_samples:,} test samples over the four limbs; "
        f"features loaded in {load_s:.1f} s). Every method gets its threshold by the same rule "
        "(mean + x * std of its training scores, x the largest that catches 99.5 % of the limb's "
        "validation faults). TNR = intact test samples flagged intact, TPR = that limb's damaged test "
        "samples flagged anomalous. Trial accuracy, false alarms per hour and delays come from the "
        "same Diagnoser on every method's scores. Every method runs on one core (one BLAS, Arrow and "
        "torch thread).")
    sec.notes.append("Peer settings (each as its authors recommend for these data; `benchmarks/peers.py` says "
                     "why for each departure from the library's defaults): "
                     + "; ".join(f"**{s.label}**: {s.note}" for s in peer_specs(SEED, small)) + ".")
    per_sample_rows, diag_rows = [], []
    study_row = ["the study (real Minitaur, published)"]
    for lb in DISPLAY_ORDER:
        f = STUDY_FIGURES.get(lb)
        study_row += [f"{f['tnr']:.2f}" if f else "-", f"{f['tpr']:.2f}" if f else "-"]
    per_sample_rows.append(study_row + ["-", "-", "-", "-"])
    for label, make, note in _candidates(small):
        print(f"  {label} ...", flush=True)
        det = make()
        t = time.perf_counter()
        det.fit(train, val)
        fit_s = time.perf_counter() - t
        t = time.perf_counter()
        pooled = det.pooled_scores(test)
        score_s = time.perf_counter() - t
        ev = evaluate_detector(det, test, pooled=pooled)
        row = [label + (f" ({note})" if note else "")]
        aucs = []
        for lb in DISPLAY_ORDER:
            r = ev["per_limb"].get(lb.name, {})
            row += [_pct(r.get("tnr")), _pct(r.get("tpr"))]
            if r.get("roc_auc") is not None:
                aucs.append(r["roc_auc"])
        row += [_num(float(np.mean(aucs)) if aucs else None), f"{fit_s:.1f}",
                f"{n_test_samples / score_s:,.0f}" if score_s > 0 else "-", ""]
        per_sample_rows.append(row)
        dg, calib_s = _diagnosis(det, train, val, test)
        wa = [v for k, v in (dg.get("window_auc") or {}).items() if k != "any" and v is not None]
        diag_rows.append([
            label,
            _num(_get(dg, "window_auc", "any")), _num(float(np.mean(wa)) if wa else None),
            f"{_get(dg, 'trial', 'correct')}/{_get(dg, 'trial', 'n')}", _pct(_get(dg, "trial", "accuracy")),
            f"{_get(dg, 'false_alarms', 'count')} in {_num(_get(dg, 'false_alarms', 'intact_motion_hours'), '{:.2f}')} h",
            _num(_get(dg, "delay", "median_samples"), "{:.0f}"), _num(_get(dg, "delay", "p95_samples"), "{:.0f}"),
            f"{_get(dg, 'delay', 'detected')}/{_get(dg, 'delay', 'n_midrun')}",
            f"{calib_s:.1f}",
        ])
        sec.add(f"{label}: fit", fit_s, "s")
        sec.add(f"{label}: scoring", n_test_samples / score_s if score_s > 0 else float("nan"), "samples/s")
    header = ["method"] + [f"{lb.name} {m}" for lb in DISPLAY_ORDER for m in ("TNR %", "TPR %")]
    header += ["mean sample ROC-AUC", "fit s", "scoring samples/s", ""]
    sec.table("Per sample, per limb, at each method's threshold (the study's measure):", header[:-1],
              [r[:-1] for r in per_sample_rows])
    sec.table("Diagnosis over time, every method's scores through the same Diagnoser calibrated on its "
              "validation and training trials (window-level ROC-AUC, trial-level 5-way accuracy, false alarms "
              "on intact motion, detection delay on mid-run fault trials in 60 Hz samples):",
              ["method", "window ROC-AUC (any limb)", "window ROC-AUC (mean per limb)", "trials right",
               "trial accuracy %", "false alarms (intact motion)", "delay median", "delay p95", "faults detected",
               "Diagnoser calibration s"], diag_rows)
    return [sec]


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--small", action="store_true")
    run(ap.parse_args().small)
