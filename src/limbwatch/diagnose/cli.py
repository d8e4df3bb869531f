"""``limbwatch diagnose MODEL FILE...`` and ``limbwatch compare DATA``."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from limbwatch.errors import LimbwatchError
from limbwatch.limbs import DISPLAY_ORDER

#: Said (stdout and stderr) whenever a command runs with ``--uncalibrated``.
UNCALIBRATED_NOTE = ("note: --uncalibrated: the Diagnoser is uncalibrated (default normalisation and CUSUM "
                     "threshold, not the model's diagnoser.json): verdicts are not the calibrated model's")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "diagnose", help="name the lost limb (or N, or unknown) of each gait log, with the recovery gait",
        description="Score each FILE with MODEL (a folder written by `limbwatch train` or `limbwatch compare "
        "--save`) and judge it with the Diagnoser (its diagnoser.json in the folder, checked against the "
        "hash bundle.json lists; --uncalibrated for the uncalibrated defaults): the verdict at the end of the trial (N, LF, RF, LB, RB or unknown), its confidence, "
        "the first controller time the verdict left N, per limb the mean score and the share of samples "
        "flagged, and the gait to switch to.")
    p.add_argument("model", metavar="MODEL", help="model folder (bundle.json + weights.safetensors)")
    p.add_argument("files", nargs="+", metavar="FILE", help="gait log files")
    p.add_argument("--json", action="store_true", help="print a JSON array, one object per file")
    p.add_argument("--uncalibrated", action="store_true",
                   help="judge with the uncalibrated default Diagnoser instead of the model's diagnoser.json (for a bundle without one; said in the output)")
    p.set_defaults(func=_run_diagnose)
    from limbwatch.diagnose import compare

    compare.register(sub)


def _num(v: float) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


def diagnose_file(diagnoser, path: Path) -> dict:
    """The ``--json`` object of one file."""
    from limbwatch.detect.features import trial_features
    from limbwatch.logs import read_log

    trial = read_log(path)
    a = diagnoser.diagnose_trial(trial_features(trial, name=str(path)))
    per_limb = {}
    for lb in DISPLAY_ORDER:
        ev = a.per_limb.get(lb)
        per_limb[lb.name] = {"score": None if ev is None else _num(ev.score),
                             "flagged_share": None if ev is None else _num(ev.flagged_share)}
    from limbwatch.diagnose.diagnoser import is_calibrated

    return {"file": str(path), "verdict": a.verdict.value, "confidence": round(float(a.confidence), 4),
            "calibrated": is_calibrated(diagnoser),
            "alarm_time_ms": _num(a.alarm_time_ms) if a.alarm_time_ms is not None else None,
            "per_limb": per_limb, "recovery_gait": a.recovery_gait.value}


def _run_diagnose(args: argparse.Namespace) -> int:
    from limbwatch.diagnose.diagnoser import load_diagnoser

    diagnoser = load_diagnoser(Path(args.model), uncalibrated=args.uncalibrated)
    if args.uncalibrated:
        print(UNCALIBRATED_NOTE, file=sys.stderr, flush=True)
    out, failed = [], 0
    for f in args.files:
        try:
            out.append(diagnose_file(diagnoser, Path(f)))
        except LimbwatchError as exc:  # one bad file does not stop the others
            failed += 1
            out.append({"file": str(f), "error": str(exc)})
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        if args.uncalibrated:
            print(UNCALIBRATED_NOTE)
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
