"""``limbwatch compare DATA`` (every candidate on one split) and ``compare --holdout policy`` (leave one gait out)."""

from __future__ import annotations

import argparse

from limbwatch.errors import InputError
from limbwatch.workflow.cli.common import add_json, set_result
from limbwatch.workflow.defaults import AUTO_CANDIDATES, CANDIDATES


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "compare", help="train every candidate model on one by-trial split and compare their diagnosis",
        description="Split DATA by trial (60:20:20, stratified, seeded), fit each model on the training trials "
        "(thresholds and the Diagnoser's calibration on validation), and print side by side on the test "
        "trials: per-sample TNR/TPR per limb (the study's measure and by verdict), window ROC-AUC, trial "
        "verdict accuracy and confusion matrix, false alarms per hour, detection delay, fit and scoring time. "
        "The paper's per-limb models appear each alone and combined (the study's ensemble question).")
    p.add_argument("data", metavar="DATA", help="dataset folder (manifest.csv or condition folders)")
    p.add_argument("--models", default=None,
                   help=f"comma-separated model names (default {','.join(CANDIDATES)}; with --holdout the "
                        "candidates of the model choice, default those of train --model auto)")
    p.add_argument("--holdout", metavar="COLUMN", default=None,
                   help="leave one group out by this manifest column (policy: the gait): per held-out group, "
                        "the model is chosen without it, then measured labelled, unlabeled and zero-shot "
                        "(docs/generalisation.md)")
    p.add_argument("--protocols", default="labelled,unlabeled,zero-shot",
                   help="with --holdout: which protocols (default labelled,unlabeled,zero-shot)")
    p.add_argument("--false-alarms-per-hour", type=float, default=1.0, metavar="R",
                   help="with --holdout: the unlabeled alarm's false-alarm target per hour (default 1)")
    p.add_argument("--folds", type=int, default=3, metavar="K",
                   help="with --holdout: folds of trials within each other gait for the model choice (default 3)")
    add_json(p, "the full results")
    p.add_argument("--seed", type=int, default=0, help="seed of the split and of training (default 0)")
    p.add_argument("--quick", action="store_true", help="small, fast model configs (smoke runs)")
    p.add_argument("--save", metavar="DIR", help="also write each model's bundle (+ diagnoser.json) to DIR/NAME")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from limbwatch.detect.registry import available

    if args.holdout:
        from limbwatch.workflow.protocol import format_holdout, holdout_compare

        models = AUTO_CANDIDATES if args.models is None else [m.strip() for m in args.models.split(",") if m.strip()]
        bad = [m for m in models if m not in available()]
        if bad or not models:
            raise InputError(f"unknown model(s) {bad}; available: {', '.join(available())}")
        if not args.false_alarms_per_hour > 0:
            raise InputError("--false-alarms-per-hour must be > 0")
        if args.folds < 2:
            raise InputError("--folds must be >= 2")
        res = holdout_compare(args.data, by=args.holdout, candidates=models, seed=args.seed, quick=args.quick,
                              false_alarms_per_hour=args.false_alarms_per_hour, folds=args.folds,
                              protocols=[p.strip() for p in args.protocols.split(",") if p.strip()])
        print(format_holdout(res))
        set_result(args, res)
        return 0
    models = [m.strip() for m in (args.models or ",".join(CANDIDATES)).split(",") if m.strip()]
    bad = [m for m in models if m not in available()]
    if bad or not models:
        raise InputError(f"unknown model(s) {bad}; available: {', '.join(available())}")
    from limbwatch.workflow.compare import compare_models, format_comparison

    res = compare_models(args.data, models=models, seed=args.seed, quick=args.quick, save_dir=args.save)
    print(format_comparison(res))
    set_result(args, res)
    return 0
