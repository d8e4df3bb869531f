"""``limbwatch train / evaluate / report / export``: the study's detector as a tool."""

from __future__ import annotations

import argparse
from pathlib import Path

from limbwatch.errors import InputError
from limbwatch.workflow.cli.common import add_json, exit_code, set_result
from limbwatch.limbs import DISPLAY_ORDER
from limbwatch.workflow.defaults import DEFAULT_INTACT_ONLY_MODEL, DEFAULT_MODEL  # chosen by the comparisons (docs/)


def _models_and_data(paths: list[str], parser_name: str) -> tuple[list[str], str]:
    if len(paths) < 2:
        raise InputError(f"{parser_name}: give at least one MODEL folder and then DATA")
    return paths[:-1], paths[-1]


def _evaluate(args: argparse.Namespace, parser_name: str) -> tuple[list, list]:
    """(evaluations, failed models): every MODEL is tried; one that fails is reported on standard error and
    skipped; when every one fails, the first error is raised (its own exit code)."""
    from limbwatch.workflow.cli.common import input_error
    from limbwatch.workflow.evaluation import evaluate_models

    models, data = _models_and_data(args.paths, parser_name)
    failed: list = []

    def on_error(path, exc):
        failed.append((path, exc))
        if len(models) > 1:
            input_error(path, exc)

    evals = evaluate_models(models, data, split=args.split, uncalibrated=args.uncalibrated,
                            on_error=on_error)
    if not evals and failed:
        raise failed[0][1]
    return evals, failed


def register(sub: argparse._SubParsersAction) -> None:
    from limbwatch.detect.registry import available

    p = sub.add_parser(
        "train", help="train a detector (the four limb models and their thresholds) on a dataset",
        description="Split DATA by trial (60:20:20, stratified, seeded), fit the detector on the intact samples "
        "of the training trials, choose each limb's threshold mean + x*std on the validation trials, and write "
        "the model folder (bundle.json + weights.safetensors). Without fault trials, x follows from the intact "
        "validation errors alone (a target false-alarm rate).")
    p.add_argument("data", metavar="DATA", help="dataset folder (manifest.csv or condition folders)")
    p.add_argument("--out", required=True, metavar="MODEL", help="model folder to write")
    p.add_argument("--seed", type=int, default=0, help="seed of the split and of training (default 0)")
    p.add_argument("--model", default=None, choices=(*available(), "auto"),
                   help=f"detector to train (default {DEFAULT_MODEL}, chosen by `limbwatch compare`; with "
                        f"--intact-only or a folder of intact trials only: {DEFAULT_INTACT_ONLY_MODEL}, chosen by "
                        "the leave-one-gait-out table, docs/generalisation.md; "
                        "paper = the study's per-limb autoencoders; auto = the best candidate out of fold on "
                        "DATA's training and validation trials, grouped by policy when there are several)")
    p.add_argument("--epochs", type=int, default=None, metavar="E", help="training epochs (model default if unset)")
    p.add_argument("--intact-only", action="store_true",
                   help="use no fault label: fit on intact trials, calibrate the alarm on held-out intact trials "
                        "(automatic when DATA's trials are all intact)")
    p.add_argument("--intact-alarm", choices=("robot_window", "cusum_z"), default=None,
                   help="intact-only: the alarm (default: DiagnoserConfig's, robot_window): robot_window (the whole "
                        "robot's 1 s window distance over its largest intact value; the limb at twice the "
                        "runner-up's, else unknown) or cusum_z (a per-limb CUSUM, h set by --false-alarms-per-hour)")
    p.add_argument("--false-alarms-per-hour", type=float, default=1.0, metavar="R",
                   help="intact-only with --intact-alarm cusum_z: the false-alarm target per hour of intact motion "
                        "(default 1)")
    p.add_argument("--arbiter", choices=("rules", "evidence"), default=None,
                   help="the Diagnoser's arbiter: evidence (the default: every source weighed out of fold into "
                        "one calibrated posterior; docs/diagnosis.md) or rules (the rules in order, the default "
                        "before 2026-12-24)")
    add_json(p, "the model written: its folder, name and each limb's threshold")
    p.set_defaults(func=_run_train)

    p = sub.add_parser(
        "evaluate", help="the study's table per limb (ours beside the published figures), ROC/PR-AUC, cross table",
        description="Score MODEL(s) on the by-trial test split of DATA (the split seed is stored in the model) and "
        "print per limb: TNR (intact samples flagged intact), TPR (that limb's damaged samples flagged anomalous) "
        "with the study's figures beside, ROC-AUC, PR-AUC, threshold and x; then the cross table (model of limb i "
        "x condition in effect), and the diagnosis (trial verdicts, false alarms per hour, delays; when DATA's "
        "manifest has a fault column, the limb x kind confusion, per kind the flagged and named-right shares and "
        "mid-run delays, and the kind stage told the true limb). Several MODELs: each table, then a side-by-side "
        "comparison (a MODEL that cannot be loaded is reported on standard error and gives exit code 2; the "
        "others are still evaluated). Evaluating a "
        "different dataset that holds the model's training trials is refused (see docs/detector.md).")
    p.add_argument("paths", nargs="+", metavar="MODEL [MODEL ...] DATA", help="model folders, then the dataset")
    add_json(p, "the results (keys per_limb.LF.tnr ...)")
    p.add_argument("--split", choices=("test", "all"), default="test",
                   help="test: the model's held-out test trials (default); all: every labelled trial")
    p.add_argument("--uncalibrated", action="store_true",
                   help="judge with the uncalibrated default Diagnoser instead of the model's diagnoser.json (for a bundle without one; said in the output)")
    p.set_defaults(func=_run_evaluate)

    p = sub.add_parser(
        "report", help="the study's figures for every limb (PNG) and one self-contained report.html",
        description="Write, per model and limb: actual vs reconstructed signals for an intact and a damaged test "
        "trial (full and zoomed; models that reconstruct their input), histograms of the model's score (intact, "
        "damaged, both with the threshold; the axis says what the score is), train and validation loss per "
        "epoch, the threshold trade-off curve; with the diagnosis, the timeline of a few test trials per "
        "condition (signals, evidence, alarm statistic, verdict); and DIR/report.html with the tables and every "
        "figure inline.")
    p.add_argument("paths", nargs="+", metavar="MODEL [MODEL ...] DATA", help="model folders, then the dataset")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--split", choices=("test", "all"), default="test", help="as for evaluate (default test)")
    p.add_argument("--uncalibrated", action="store_true",
                   help="judge with the uncalibrated default Diagnoser instead of the model's diagnoser.json (for a bundle without one; said in the output)")
    add_json(p, "the report's files")
    p.set_defaults(func=_run_report)

    p = sub.add_parser(
        "export", help="export a model for the robot's computer (needs limbwatch[onnx]): its detector as ONNX, "
        "or the detector and its Diagnoser as one folder a robot runs without the training stack",
        description="--onnx: write MODEL's detector as one ONNX graph: input x (N, limbs, channels) raw float32 "
        "samples, outputs score (N, limbs) and flag (N, limbs) (score above the limb's threshold), and for the "
        "default model score64 (limbwatch's float64 score); the scaler is inside. --robot: write the folder a "
        "robot runs (detector.onnx, the Diagnoser's diagnoser.json, robot.json listing both with their sha256): "
        "limbwatch.diagnose.onboard.load_export(OUT) gives the verdicts of `limbwatch diagnose`, tick by tick or "
        "over a log, with NumPy, Numba and onnxruntime only (no scikit-learn, PyOD, SciPy or torch; "
        "docs/robot-export.md). Every export is scored with onnxruntime on samples and compared with "
        "limbwatch's own scores before it is kept.")
    p.add_argument("model", metavar="MODEL", help="model folder")
    p.add_argument("--onnx", nargs="?", const="", default=None, metavar="OUT",
                   help="write ONNX (default MODEL/model.onnx)")
    p.add_argument("--robot", nargs="?", const="", default=None, metavar="OUT",
                   help="write the robot's folder: the detector's graph and the calibrated Diagnoser "
                   "(default MODEL/robot; the default model iforest only)")
    add_json(p, "the files written and the largest score difference")
    p.set_defaults(func=_run_export, log_options=False)


def _run_train(args: argparse.Namespace) -> int:
    from limbwatch.workflow.model import train_model

    if args.epochs is not None and args.epochs < 1:
        raise InputError("--epochs must be >= 1")
    if not args.false_alarms_per_hour > 0:
        raise InputError("--false-alarms-per-hour must be > 0")
    model = args.model
    intact_only = True if args.intact_only else None
    if model is None:
        if intact_only is None:
            from limbwatch.dataset import load_dataset

            labeled = load_dataset(args.data).labeled()
            intact_only = True if labeled and all(i.condition.is_intact for i in labeled) else None
        model = DEFAULT_INTACT_ONLY_MODEL if intact_only else DEFAULT_MODEL
    if model == "auto":
        from limbwatch.workflow.protocol import auto_model

        model, intact_only = auto_model(args.data, seed=args.seed, intact_only=intact_only,
                                        false_alarms_per_hour=args.false_alarms_per_hour)
    diagnoser = None
    choices = {k: v for k in ("arbiter", "intact_alarm") if (v := getattr(args, k, None)) is not None}
    if choices:
        from limbwatch.diagnose.config import DiagnoserConfig

        diagnoser = DiagnoserConfig(**choices)
    bundle = train_model(args.data, args.out, model=model, seed=args.seed, epochs=args.epochs,
                         intact_only=intact_only, false_alarms_per_hour=args.false_alarms_per_hour,
                         diagnoser=diagnoser)
    det = bundle.detector
    hist = det.training_history()
    print(f"model {det.name!r} written to {bundle.path}")
    print("limb  threshold      x  rule                      epochs")
    for lb in (lb for lb in DISPLAY_ORDER if lb in det.thresholds_):
        c = det.thresholds_[lb]
        ep = len(hist.get(lb, {}).get("train", [])) if hist else "-"
        print(f"{lb.name:4s}  {c.threshold:9.3g}  {c.x:5.2f}  {c.rule:24s}  {ep}")
    set_result(args, {"model": str(bundle.path), "name": det.name, "per_limb": {
        lb.name: {"threshold": det.thresholds_[lb].threshold, "x": det.thresholds_[lb].x,
                  "rule": det.thresholds_[lb].rule} for lb in DISPLAY_ORDER if lb in det.thresholds_}})
    return 0


def _run_evaluate(args: argparse.Namespace) -> int:
    from limbwatch.detect.evaluate import render_table
    from limbwatch.workflow.evaluation import comparison_json, comparison_table

    evals, failed = _evaluate(args, "evaluate")
    for k, e in enumerate(evals):
        if len(evals) > 1:
            print(f"== {e.label} ({e.result['model_path']})")
        print(render_table(e.result))
        if e.diagnosis_text:
            print()
            print("diagnosis")
            print(e.diagnosis_text)
        if k < len(evals) - 1:
            print()
    if len(evals) > 1:
        print()
        print(comparison_table(evals))
    if len(evals) == 1 and not failed:
        set_result(args, evals[0].result)
    else:
        doc = {"models": {e.label: e.result for e in evals}, "comparison": comparison_json(evals)}
        if failed:
            doc["errors"] = {str(p): str(e) for p, e in failed}
        set_result(args, doc)
    return exit_code(len(failed))


def _run_report(args: argparse.Namespace) -> int:
    from limbwatch.workflow.report import write_report

    evals, failed = _evaluate(args, "report")
    html = write_report(evals, args.out)
    print(f"report: {html}")
    set_result(args, {"report": str(html), "files": sorted(str(p) for p in Path(args.out).rglob("*") if p.is_file()),
                      "errors": {str(p): str(e) for p, e in failed}})
    return exit_code(len(failed))


def _run_export(args: argparse.Namespace) -> int:
    from limbwatch.detect.bundle import load_bundle
    from limbwatch.detect.export import export_onnx

    if args.onnx is None and args.robot is None:
        raise InputError("export: choose a format (--onnx, --robot)")
    result: dict = {}
    if args.robot is not None:
        from limbwatch.diagnose.onboard import MANIFEST, write_export
        from limbwatch.workflow.model import Model

        model = Model.load(Path(args.model))
        out = Path(args.robot) if args.robot else Path(args.model) / "robot"
        if out.resolve() == Path(args.model).resolve():
            raise InputError(f"--robot {out}: is the model folder itself; give another folder")
        man = write_export(model.detector, model.diagnoser, out)
        err = man["max_abs_score_difference"]
        print(f"robot: {out} ({', '.join(man['files'])}, {MANIFEST}; max |onnxruntime - limbwatch| score "
              f"difference {err:.2e})")
        result.update({"robot": str(out), "robot_files": sorted([*man["files"], MANIFEST]),
                       "max_abs_score_difference": float(err)})
        detector = model.detector
    if args.onnx is not None:
        detector = load_bundle(args.model).detector if args.robot is None else detector
        out = Path(args.onnx) if args.onnx else Path(args.model) / "model.onnx"
        err = export_onnx(detector, out)
        print(f"onnx: {out} (max |onnxruntime - limbwatch| score difference {err:.2e})")
        result.update({"onnx": str(out), "max_abs_score_difference": max(float(err), result.get(
            "max_abs_score_difference", 0.0))})
    set_result(args, result)
    return 0
