"""``limbwatch diagnose MODEL FILE...``: the verdict of each gait log."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from limbwatch.errors import LimbwatchError
from limbwatch.limbs import DISPLAY_ORDER
from limbwatch.workflow.cli.common import add_json, exit_code, input_error, set_result
from limbwatch.workflow.defaults import UNCALIBRATED_NOTE


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "diagnose", help="name the lost limb (or N, or unknown) of each gait log, with the recovery gait",
        description="Score each FILE with MODEL (a folder written by `limbwatch train` or `limbwatch compare "
        "--save`) and judge it with the Diagnoser (its diagnoser.json in the folder, checked against the "
        "hash bundle.json lists; --uncalibrated for the uncalibrated defaults): the verdict at the end of the trial (N, LF, RF, LB, RB or unknown), its confidence, "
        "the first controller time the verdict left N, per limb the mean score and the share of samples "
        "flagged, the fault's kind when a limb is named (lost, lower, locked, weak; kinds the model cannot "
        "tell apart joined by |, e.g. lost|lower) and the gait to switch to (it follows the kind: a weak "
        "motor's leg is spared, spare_LF; any other kind takes the tripod without the limb). When the file's "
        "label is known (its manifest.csv, or a folder named N, LF, ...), the line says whether the verdict is "
        "right, and marks a file the model was trained or validated on. A FILE that cannot be read is reported "
        "on standard error and gives exit code 2; the others are still judged.")
    p.add_argument("model", metavar="MODEL", help="model folder (bundle.json + weights.safetensors)")
    p.add_argument("files", nargs="+", metavar="FILE",
                   help="gait log files (a bag, a joint CSV, a text log) or folders of them (a fleet's bags)")
    add_json(p, "one object per file (a file that cannot be read: an object with its error)")
    p.add_argument("--plot", metavar="OUT", type=Path,
                   help="draw each trial's timeline (limb signals, each limb's evidence, the alarm statistic "
                   "against its threshold, the verdict over time, the fault time when the file's manifest.csv "
                   "gives one) as PNG: with one FILE, OUT ending in .png is that image; otherwise OUT is a "
                   "folder (created) that gets one <file name>.png per FILE")
    p.add_argument("--diagnostics-mcap", metavar="OUT", default=None,
                   help="also write diagnostic_msgs/msg/DiagnosticArray messages on /diagnostics into the MCAP "
                   "file OUT (one status for the robot and one per limb, every second of log time and at each "
                   "verdict change; opens in Foxglove)")
    p.add_argument("--uncalibrated", action="store_true",
                   help="judge with the uncalibrated default Diagnoser instead of the model's diagnoser.json (for a bundle without one; said in the output)")
    add_fleet_options(p)
    p.set_defaults(func=_run_diagnose)


def add_fleet_options(p: argparse.ArgumentParser) -> None:
    """``--executor``, ``--jsonl``, ``--ray-cpus``, ``--no-cache``, ``--progress`` (issue 29: a fleet of logs)."""
    g = p.add_argument_group("fleets of logs (docs/fleet.md)")
    g.add_argument("--executor", choices=("local", "ray"), default="local",
                   help="local: one log after the other in this process (default); ray: a Ray Data pipeline "
                   "(read, grid, score, verdict) on the Ray cluster RAY_ADDRESS names, else on a local one")
    g.add_argument("--jsonl", metavar="OUT", default=None,
                   help="append one JSON object per log to OUT as it is judged; a rerun skips the logs OUT holds "
                   "a result for (resumable; errors are retried)")
    g.add_argument("--ray-cpus", type=int, default=None, metavar="N",
                   help="with --executor ray and no RAY_ADDRESS: the local Ray cluster's CPUs (default: all)")
    g.add_argument("--no-cache", action="store_true", help="read every log, do not use the Parquet cache")
    g.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="a progress bar on stderr (default: when stderr is a terminal)")


def _num(v: float) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


def info_for_file(path: Path):
    """A lone file's label: the row of a ``manifest.csv`` in its folder or the one above (a dataset with
    condition sub-folders), else the condition its folder's name stands for, else unlabelled."""
    from limbwatch.dataset import MANIFEST, TrialInfo, condition_of_folder, read_manifest

    resolved = path.resolve()
    for folder in (resolved.parent, resolved.parent.parent):
        manifest = folder / MANIFEST
        if not manifest.is_file():
            continue
        try:
            for info in read_manifest(manifest):
                if info.path == resolved:
                    return info
        except LimbwatchError:  # a broken manifest only costs the label
            pass
    return TrialInfo(path=resolved, condition=condition_of_folder(resolved.parent.name))


def diagnose_file(diagnoser, path: Path, plot: Path | None = None, diagnostics=None) -> dict:
    """The ``--json`` object of one file; with ``plot``, its timeline is written there (PNG, atomic); with
    ``diagnostics``, its DiagnosticArray messages go there."""
    from limbwatch.detect.features import trial_features
    from limbwatch.readers import read_any

    trial = read_any(path)
    features = trial_features(trial, info_for_file(path) if plot is not None else None,
                              name=path.name if plot is not None else str(path))
    if plot is None:
        a = diagnoser.diagnose_trial(features)
    else:
        from limbwatch.diagnose.timeline import plot_timeline, trial_timeline
        from limbwatch.fsutil import atomic_write_bytes

        a, data = trial_timeline(diagnoser, features)
        try:
            atomic_write_bytes(plot, plot_timeline(data))
        except OSError as exc:
            raise LimbwatchError(f"{plot}: cannot write the timeline ({exc.strerror or exc})") from None
    if diagnostics is not None:
        from limbwatch.diagnostics import write_trial_diagnostics

        write_trial_diagnostics(diagnostics, diagnoser, features, a, hardware_id=str(path),
                                limb_names=trial.limb_names)
    out = assessment_row(diagnoser, str(path), a)
    if plot is not None:
        out["plot"] = str(plot)
    return out


def assessment_row(diagnoser, file: str, a) -> dict:
    """The ``--json`` object of one file's :class:`~limbwatch.diagnose.TrialAssessment`."""
    from limbwatch.diagnose.diagnoser import is_calibrated

    per_limb = {}
    for lb in DISPLAY_ORDER:
        ev = a.per_limb.get(lb)
        per_limb[lb.name] = {"score": None if ev is None else _num(ev.score),
                             "flagged_share": None if ev is None else _num(ev.flagged_share)}
    return {"file": file, "verdict": a.verdict.value, "fault": a.fault_text,
            "confidence": round(float(a.confidence), 4),
            "calibrated": is_calibrated(diagnoser),
            "alarm_time_ms": _num(a.alarm_time_ms) if a.alarm_time_ms is not None else None,
            "per_limb": per_limb, "recovery_gait": a.recovery_gait.value}


def plot_paths(files: list[str], out: Path) -> list[Path]:
    """Where ``--plot OUT`` puts each file's timeline (see ``--help``); a usage error (exit 2) when it cannot."""
    from limbwatch.errors import InputError

    if out.suffix.lower() == ".png":
        if len(files) != 1:
            raise InputError(f"--plot {out}: a .png path takes one FILE ({len(files)} given); give a folder "
                             f"for several")
        if out.is_dir():
            raise InputError(f"--plot {out}: is a folder")
        return [out]
    if out.exists() and not out.is_dir():
        raise InputError(f"--plot {out}: exists and is not a folder (a single FILE's image must end in .png)")
    names: dict[str, int] = {}
    paths = []
    for f in files:
        stem = Path(f).stem or "trial"
        k = names.get(stem, 0)
        names[stem] = k + 1
        paths.append(out / (f"{stem}.png" if k == 0 else f"{stem}-{k + 1}.png"))
    return paths


def _run_fleet(args: argparse.Namespace) -> int:
    """``--executor ray`` or ``--jsonl OUT``: the fleet runner (:mod:`limbwatch.workflow.fleet`)."""
    from limbwatch.errors import InputError
    from limbwatch.readers import _defaults
    from limbwatch.workflow.fleet import expand_inputs, run_fleet

    if args.plot is not None or getattr(args, "diagnostics_mcap", None):
        raise InputError("--plot and --diagnostics-mcap take FILEs judged locally, not --executor ray or --jsonl")
    if not Path(args.model).exists():
        from limbwatch.errors import ModelError

        raise ModelError(f"{args.model}: no such model folder")
    files = expand_inputs(args.files)
    if args.uncalibrated:
        print(UNCALIBRATED_NOTE, file=sys.stderr, flush=True)
    out, skipped = run_fleet(files, args.model, executor=args.executor, jsonl=args.jsonl,
                             uncalibrated=args.uncalibrated, cache=not args.no_cache, num_cpus=args.ray_cpus,
                             progress=args.progress, profile=_defaults["profile"], topic=_defaults["topic"])
    if skipped:
        print(f"limbwatch diagnose: {skipped} log(s) already judged in {args.jsonl}: skipped", file=sys.stderr)
    errors = [r for r in out if "error" in r]
    for r in errors:
        input_error(r["file"], r["error"])
    return report_rows(out, args, len(errors))


def _run_diagnose(args: argparse.Namespace) -> int:
    from limbwatch.workflow.model import Model

    if args.executor != "local" or args.jsonl is not None:
        return _run_fleet(args)
    from limbwatch.workflow.fleet import expand_inputs

    args.files = [str(f) for f in expand_inputs(args.files)]

    plots = plot_paths(args.files, args.plot) if args.plot is not None else [None] * len(args.files)
    diagnoser = Model.load(Path(args.model), uncalibrated=args.uncalibrated).diagnoser
    if args.uncalibrated:
        print(UNCALIBRATED_NOTE, file=sys.stderr, flush=True)
    if args.plot is not None and args.plot.suffix.lower() != ".png":
        try:
            args.plot.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise LimbwatchError(f"--plot {args.plot}: cannot create the folder ({exc.strerror or exc})") from None
    out, failed = [], 0
    diag_out = None
    if getattr(args, "diagnostics_mcap", None):
        from limbwatch.diagnostics import DiagnosticsMcap

        diag_out = DiagnosticsMcap(args.diagnostics_mcap)
    from limbwatch.progress import bar

    seen = _seen_in_training(Path(args.model))
    try:
        for f, plot in bar(list(zip(args.files, plots, strict=True)), desc="diagnosing"):
            try:
                r = diagnose_file(diagnoser, Path(f), plot, diag_out)
            except LimbwatchError as exc:  # one bad file does not stop the others
                failed += 1
                input_error(f, exc)
                out.append({"file": str(f), "error": str(exc)})
                continue
            _add_truth(r, Path(f), seen)
            out.append(r)
    except BaseException:
        if diag_out is not None:
            diag_out.abort()
        raise
    if diag_out is not None:
        diag_out.close()
    return report_rows(out, args, failed, legend=legend_for(diagnoser))


def legend_for(diagnoser) -> str:
    """The legend of a ``diagnose`` line for this Diagnoser (a model without fault labels says what its confidence
    is: a share, not a probability)."""
    return INTACT_LEGEND if getattr(diagnoser, "intact_", None) is not None else LEGEND


def report_rows(out: list[dict], args: argparse.Namespace, failed: int, legend: str | None = None) -> int:
    """The results: ``--json`` (:func:`set_result`), a line per file that was judged, the right/wrong summary
    of the labelled ones and the legend; the exit code of ``failed`` inputs."""
    set_result(args, out)
    if args.uncalibrated:
        print(UNCALIBRATED_NOTE)
    good = [r for r in out if "error" not in r]
    for r in good:
        print(describe(r))
        if "plot" in r:
            print(f"  timeline: {r['plot']}")
    if good:
        judged = [r for r in good if r.get("right") is not None]
        if judged:
            wrong = [r for r in judged if not r["right"]]
            unseen = [r for r in judged if not r.get("seen_in_training")]
            line = f"{len(judged) - len(wrong)} of {len(judged)} labelled file(s) right"
            if len(unseen) != len(judged):
                uw = sum(1 for r in unseen if not r["right"])
                line += (f"; on the {len(unseen)} the model was not trained or validated on: "
                         f"{len(unseen) - uw} right")
            print(line + (f"; WRONG: {', '.join(Path(r['file']).name for r in wrong)}" if wrong else ""))
        print(legend or LEGEND)
    return exit_code(failed)


#: What the numbers of a ``diagnose`` line mean (printed once under them).
LEGEND = ("confidence: for N, 1.00 = no sign of a fault, 0.50 = the evidence at the alarm's threshold (or no "
          "motion to judge); for a limb, the probability the Diagnoser gives that limb. flagged: each limb's share "
          "of samples above its detector threshold (intact logs flag some; the verdict weighs them over time).")
#: The legend for a model trained without fault labels (the robot window's alarm, docs/diagnosis.md).
INTACT_LEGEND = ("confidence (a model trained on intact logs only): for N, 0.50 = the whole robot's window at its alarm "
                 "level, higher the further below it; for a limb, its share of the four limbs' window ratios, "
                 "not a probability (no fault label calibrates one); unknown = an alarm whose limb cannot be told. "
                 "flagged: each limb's share of samples above its detector threshold (the verdict does not read it).")


def gait_meaning(gait: str) -> str:
    """What a recovery gait asks of the robot, in words."""
    if gait.startswith("tripod_no_"):
        return f"switch to {gait} (the tripedal gait without {gait[-2:]})"
    if gait.startswith("spare_"):
        return f"switch to {gait} (the gait with less load on {gait[-2:]})"
    if gait == "stand":
        return "stop and stand (stand): no limb stands out"
    return f"keep the normal gait ({gait})"


def describe(r: dict) -> str:
    """One ``diagnose`` line: the verdict, what to do, the confidence, the alarm, the flags, right or wrong."""
    alarm = "-" if r["alarm_time_ms"] is None else f"{r['alarm_time_ms']:.0f} ms"
    limbs = "  ".join(f"{k} {v['flagged_share'] * 100:4.1f}%" if v["flagged_share"] is not None
                      else f"{k}    -" for k, v in r["per_limb"].items())
    named = r["verdict"] if r["fault"] is None else f"{r['verdict']} {r['fault']}"
    truth = ""
    if r.get("right") is not None:
        truth = f"  [truth {r['expected']}: {'right' if r['right'] else 'WRONG'}" + \
            ("; trained on" if r.get("seen_in_training") else "") + "]"
    return (f"{r['file']}: {named} \u2014 {gait_meaning(r['recovery_gait'])}; confidence {r['confidence']:.2f}; "
            f"alarm {alarm}; flagged {limbs}{truth}")


def _seen_in_training(model: Path) -> set[str]:
    """The sha256 of the files the model was trained or validated on (``bundle.json``)."""
    try:
        from limbwatch.detect.bundle import read_bundle_json

        parts = read_bundle_json(model).get("data", {}).get("parts", {})
    except LimbwatchError:
        return set()
    return {p["sha256"] for part in ("train", "val") for p in parts.get(part, []) if p.get("sha256")}


def _add_truth(r: dict, path: Path, seen: set[str]) -> None:
    """``expected`` (the label, when the file's manifest or folder gives one), ``right`` and
    ``seen_in_training`` on a ``diagnose`` result."""
    info = info_for_file(path)
    if info.condition is None:
        return
    r["expected"] = info.condition.value
    r["right"] = r["verdict"] == info.condition.value
    if seen:
        from limbwatch.detect.features import file_sha256

        r["seen_in_training"] = file_sha256(path) in seen
