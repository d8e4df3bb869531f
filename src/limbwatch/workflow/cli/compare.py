"""``limbwatch compare DATA`` (every candidate on one split) and ``compare --holdout policy`` (leave one gait out)."""

from __future__ import annotations

import argparse
from pathlib import Path

from limbwatch.errors import InputError
from limbwatch.fsutil import atomic_write_text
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
    p.add_argument("--diagnoser-option", action="append", default=[], metavar="KEY=VALUE",
                   help="with --holdout: set a DiagnoserConfig field by name for every fit (repeatable; e.g. "
                        "ceiling=false, spans_s=0.1,0.5, llr_k=none); an unknown key is an error")
    p.add_argument("--reference", action="store_true",
                   help="with --holdout: add the reference row on the same splits (1 s window mean and std of "
                        "every channel: a Ledoit-Wolf Mahalanobis distance unlabeled, a random forest labelled)")
    p.add_argument("--intact-hours", metavar="HOURS", default=None,
                   help="with --holdout on a robot pool: a pool of intact trials per robot (same folder names), "
                        "never used by any choice or fit, judged by every fitted model for false alarms per hour")
    p.add_argument("--hours-to-calibration", type=float, default=0.0, metavar="SHARE",
                   help="with --intact-hours and --holdout robot: give this share of the held-out robot's intact "
                        "hour (by trial, seeded) to its labelled and unlabeled fits, as the hour of intact logs a "
                        "user brings, and judge false alarms on the rest only (default 0: the hour fits nothing)")
    p.add_argument("--robots", default=None, metavar="R1,R2",
                   help="with --holdout on a robot pool: only these robots' folders")
    p.add_argument("--choice", choices=("auto", "defaults"), default="auto",
                   help="with --holdout: auto (the model of each mode chosen out of fold among --models without the "
                        "held-out group; default) or defaults (no choice: today's defaults, iforest labelled and "
                        "winstats unlabeled, judged by the same protocol)")
    p.add_argument("--held-out", default=None, metavar="G1,G2",
                   help="with --holdout: hold out only these groups (the others still serve the choices; a run "
                        "split in parts, e.g. on two machines, gives the rows of the whole run)")
    p.add_argument("--markdown", metavar="OUT", default=None,
                   help="with --holdout: also write the table by kind (and the choices) as Markdown")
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
        from limbwatch.diagnose.config import diagnoser_config_with
        from limbwatch.workflow.protocol import defaults_chooser, pool_table

        diag = diagnoser_config_with(args.diagnoser_option) if args.diagnoser_option else None
        robots = [r.strip() for r in args.robots.split(",") if r.strip()] if args.robots else None
        res = holdout_compare(args.data, by=args.holdout, candidates=models, seed=args.seed, quick=args.quick,
                              false_alarms_per_hour=args.false_alarms_per_hour, folds=args.folds,
                              protocols=[p.strip() for p in args.protocols.split(",") if p.strip()],
                              diagnoser=diag, reference=args.reference, intact_hours=args.intact_hours,
                              robots=robots, chooser=defaults_chooser if args.choice == "defaults" else None,
                              held_out=[g.strip() for g in args.held_out.split(",") if g.strip()] if args.held_out
                              else None, hours_to_calibration=args.hours_to_calibration)
        print(format_holdout(res))
        if res["pool"] or args.reference:
            print()
            print(pool_table(res))
        if args.markdown:
            atomic_write_text(Path(args.markdown), pool_table(res) + "\n")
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
