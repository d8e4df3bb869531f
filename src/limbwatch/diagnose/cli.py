"""``limbwatch diagnose MODEL FILE...`` and ``limbwatch compare DATA``."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from limbwatch.errors import LimbwatchError
from limbwatch.limbs import DISPLAY_ORDER


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "diagnose", help="name the lost limb (or N, or unknown) of each gait log, with the recovery gait",
        description="Score each FILE with MODEL (a folder written by `limbwatch train` or `limbwatch compare "
        "--save`) and judge it with the Diagnoser (its diagnoser.json in the folder; uncalibrated defaults "
        "without one): the verdict at the end of the trial (N, LF, RF, LB, RB or unknown), its confidence, "
        "the first controller time the verdict left N, per limb the mean score and the share of samples "
        "flagged, and the gait to switch to.")
    p.add_argument("model", metavar="MODEL", help="model folder (bundle.json + weights.safetensors)")
    p.add_argument("files", nargs="+", metavar="FILE", help="gait log files")
    p.add_argument("--json", action="store_true", help="print a JSON array, one object per file")
    p.add_argument("--diagnostics-mcap", metavar="OUT", default=None,
                   help="also write diagnostic_msgs/msg/DiagnosticArray messages on /diagnostics into the MCAP "
                   "file OUT (one status for the robot and one per limb, every second of log time and at each "
                   "verdict change; opens in Foxglove)")
    p.set_defaults(func=_run_diagnose)
    from limbwatch.diagnose import compare

    compare.register(sub)


def _num(v: float) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


def diagnose_file(diagnoser, path: Path, diagnostics=None) -> dict:
    """The ``--json`` object of one file (and its DiagnosticArray messages into ``diagnostics``, if given)."""
    from limbwatch.detect.features import trial_features
    from limbwatch.readers import read_any

    trial = read_any(path)
    features = trial_features(trial, name=str(path))
    a = diagnoser.diagnose_trial(features)
    if diagnostics is not None:
        from limbwatch.diagnostics import write_trial_diagnostics

        write_trial_diagnostics(diagnostics, diagnoser, features, a, hardware_id=str(path),
                                limb_names=trial.limb_names)
    per_limb = {}
    for lb in DISPLAY_ORDER:
        ev = a.per_limb.get(lb)
        per_limb[lb.name] = {"score": None if ev is None else _num(ev.score),
                             "flagged_share": None if ev is None else _num(ev.flagged_share)}
    return {"file": str(path), "verdict": a.verdict.value, "confidence": round(float(a.confidence), 4),
            "alarm_time_ms": _num(a.alarm_time_ms) if a.alarm_time_ms is not None else None,
            "per_limb": per_limb, "recovery_gait": a.recovery_gait.value}


def _run_diagnose(args: argparse.Namespace) -> int:
    from limbwatch.diagnose.diagnoser import load_diagnoser

    diagnoser = load_diagnoser(Path(args.model))
    out, failed = [], 0
    diag_out = None
    if getattr(args, "diagnostics_mcap", None):
        from limbwatch.diagnostics import DiagnosticsMcap

        diag_out = DiagnosticsMcap(args.diagnostics_mcap)
    try:
        for f in args.files:
            try:
                out.append(diagnose_file(diagnoser, Path(f), diag_out))
            except LimbwatchError as exc:  # one bad file does not stop the others
                failed += 1
                out.append({"file": str(f), "error": str(exc)})
    except BaseException:
        if diag_out is not None:
            diag_out.abort()
        raise
    if diag_out is not None:
        diag_out.close()
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        for r in out:
            if "error" in r:
                print(f"{r['file']}: error: {r['error']}")
                continue
            alarm = "-" if r["alarm_time_ms"] is None else f"{r['alarm_time_ms']:.0f} ms"
            limbs = "  ".join(f"{k} {v['flagged_share'] * 100:5.1f}%" if v["flagged_share"] is not None
                              else f"{k}     -" for k, v in r["per_limb"].items())
            print(f"{r['file']}: {r['verdict']} (confidence {r['confidence']:.2f}; alarm {alarm}; "
                  f"gait {r['recovery_gait']})  flagged: {limbs}")
    return 2 if failed else 0
