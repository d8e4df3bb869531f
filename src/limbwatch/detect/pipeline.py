"""Train, evaluate, compare: the steps behind ``limbwatch train / evaluate / report``.

Splits are by trial (:func:`limbwatch.splits.split_trials`) with the seed stored in the
bundle, so ``evaluate`` recomputes the very test split the model was trained beside.

**Which data a model may be evaluated on** (the rule is stated in ``docs/detector.md``):

* The bundle keeps the content hash of every training and validation file and the
  *fingerprint* of the training data (sha256 over the training files' hashes and the
  split seed).
* ``--split test`` (default): the test split of DATA under the bundle's seed. On the
  training dataset (same fingerprint) this is exactly the held-out test set.
* ``--split all``: every labelled trial of DATA.
* A trial the model was trained or validated on (same content hash) is **refused**
  (:class:`~limbwatch.errors.InputError`) when DATA is a *different* dataset: its
  split would not hold those trials out, and the scores would be optimistic without
  saying so. On the training dataset itself ``--split all`` is allowed with a warning
  (you asked for all trials, and you are told which share was seen in training).
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from limbwatch.dataset import Dataset, TrialInfo, load_dataset
from limbwatch.detect.base import Detector
from limbwatch.detect.bundle import Bundle, load_bundle, save_bundle
from limbwatch.detect.evaluate import evaluate_detector
from limbwatch.detect.features import TrialFeatures, data_fingerprint, dataset_features, file_sha256
from limbwatch.detect.registry import get_detector_class
from limbwatch.detect.threshold import ThresholdRule
from limbwatch.errors import InputError
from limbwatch.limbs import CONDITIONS
from limbwatch.splits import split_trials

SPLIT_DESCRIPTIONS = {
    "test": "the by-trial test split under the model's split seed",
    "all": "every labelled trial of the dataset",
}


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _rel(info: TrialInfo, root: Path) -> str:
    try:
        return str(Path(info.path).resolve().relative_to(root.resolve()))
    except ValueError:
        return str(info.path)


def file_hashes(infos: Sequence[TrialInfo]) -> dict[TrialInfo, str]:
    return {info: file_sha256(info.path) for info in infos}


def _labeled(ds: Dataset, where: Path) -> list[TrialInfo]:
    labeled = ds.labeled()
    if not labeled:
        raise InputError("no labelled trial (a manifest.csv or folders named after the conditions N, LF, RF, "
                         "LB, RB): training needs to know the intact trials", path=where)
    return labeled


def _check_readable(ds: Dataset, infos: Sequence[TrialInfo], where: Path) -> None:
    """Every labelled trial must read and align (not only the ones the split puts in training):
    a bad file is named before any fitting, whichever part of the split it would fall in."""
    problems = []
    for info in infos:
        try:
            ds.load(info).grid()
        except InputError as exc:
            problems.append(str(exc))
    if problems:
        raise InputError(f"{len(problems)} of {len(infos)} trial file(s) cannot be used (fix or remove them): "
                         + "; ".join(problems), path=where)


def train_model(data: str | Path, out: str | Path, *, model: str = "paper", seed: int = 0,
                epochs: int | None = None, config_overrides: dict | None = None,
                threshold_rule: ThresholdRule | None = None, log: Callable[[str], None] = _log,
                intact_only: bool | None = None, false_alarms_per_hour: float = 1.0) -> Bundle:
    """Split DATA by trial, fit the detector on the training part, set thresholds on validation, save.

    ``intact_only`` (None: when DATA's labelled trials are all intact): no fault label is used. The
    detector is fitted on the intact trials of the training part, and the Diagnoser's alarm is
    calibrated on the intact trials of the validation part to ``false_alarms_per_hour``
    (:mod:`limbwatch.diagnose.unlabeled`); fault trials, if any, are left out of both.
    """
    data = Path(data)
    ds = load_dataset(data)
    labeled = _labeled(ds, data)
    _check_readable(ds, labeled, data)
    split = split_trials(labeled, seed=seed)
    if intact_only is None:
        intact_only = all(i.condition.is_intact for i in labeled)
    if intact_only:
        import dataclasses as _dc

        def _intact(part):
            return tuple(i for i in part if i.condition.is_intact)

        split = _dc.replace(split, train=_intact(split.train), val=_intact(split.val))
        if not split.val:
            raise InputError("--intact-only needs intact trials in the validation split too (at least 3 "
                             "intact trials in DATA): the alarm is calibrated on intact trials the detector "
                             "did not see", path=data)
    if not any(i.condition is not None and i.condition.is_intact for i in split.train):
        raise InputError("no intact trial in the training split: the detector learns from intact trials",
                         path=data)
    cls = get_detector_class(model)
    cfg = cls.config_class()
    overrides = dict(config_overrides or {})
    names = {f.name for f in dataclasses.fields(cfg)}
    if "seed" in names:
        overrides.setdefault("seed", seed)
    if epochs is not None:
        if "epochs" not in names:
            raise InputError(f"model {model!r} has no epochs setting")
        overrides["epochs"] = int(epochs)
    try:
        cfg = dataclasses.replace(cfg, **overrides)
    except (TypeError, ValueError) as exc:
        raise InputError(f"bad settings for model {model!r}: {exc}") from None
    hashes = file_hashes(labeled)
    t0 = time.perf_counter()
    train_f = dataset_features(ds, split.train)
    val_f = dataset_features(ds, split.val)
    t_load = time.perf_counter() - t0
    log(f"train: {len(split.train)} training, {len(split.val)} validation, {len(split.test)} test trials "
        f"(seed {seed}); loaded in {t_load:.1f} s")
    det = cls(cfg, threshold_rule)
    t0 = time.perf_counter()
    try:
        det.fit(train_f, val_f)
    except ValueError as exc:
        raise InputError(f"cannot train {model!r}: {exc}", path=data) from None
    t_fit = time.perf_counter() - t0
    parts = {name: [{"file": _rel(i, ds.root), "sha256": hashes[i], "condition": i.condition.value,
                     "fault_time_ms": i.fault_time_ms} for i in split.part(name)]
             for name in ("train", "val", "test")}
    meta = {
        "root": str(data.resolve()),
        "fingerprint": data_fingerprint([hashes[i] for i in split.train], seed),
        "split_seed": int(seed),
        "split_ratios": list(split.ratios),
        "split_mode": split.mode,
        "parts": parts,
        "trials": {c.value: sum(1 for i in labeled if i.condition is c) for c in CONDITIONS},
        "fit_seconds": round(t_fit, 3),
        "intact_only": bool(intact_only),
    }
    if intact_only:
        meta["false_alarms_per_hour_target"] = float(false_alarms_per_hour)
    save_bundle(det, out, data=meta)
    log(f"train: fitted {model!r} in {t_fit:.1f} s; model written to {out}")
    if intact_only:
        from limbwatch.diagnose.unlabeled import IntactCalibration, calibrate_intact

        t0 = time.perf_counter()
        diag = calibrate_intact(det, val_f, calibration=IntactCalibration(false_alarms_per_hour))
        diag.save(out)
        r = diag.fit_report_
        log(f"train: intact-only: alarm h {r['h']:.1f} for {false_alarms_per_hour:g} false alarm(s) per hour, "
            f"from {r['calibration_trials']} held-out intact trials ({60 * r['calibration_intact_motion_hours']:.1f} "
            f"min of motion, {r['n_blocks']} blocks; largest intact statistic {r['intact_peak']:.1f}); "
            f"calibrated in {time.perf_counter() - t0:.1f} s")
        return load_bundle(out)
    # The Diagnoser (evidence over time -> verdict) is calibrated on the same split and saved
    # beside the weights, so `diagnose` and `monitor` on this folder judge as `evaluate` does.
    from limbwatch.diagnose.diagnoser import attach_diagnoser

    t0 = time.perf_counter()
    attach_diagnoser(out, det, val_f, train_f)
    log(f"train: calibrated the Diagnoser in {time.perf_counter() - t0:.1f} s")
    return load_bundle(out)


@dataclass
class EvalSelection:
    """The trials to evaluate one bundle on, and how they were chosen."""

    infos: list[TrialInfo]
    split: str
    same_dataset: bool
    seen: list[TrialInfo] = field(default_factory=list)  # trials the model was trained or validated on
    warnings: list[str] = field(default_factory=list)

    def describe(self) -> dict:
        return {"name": self.split, "description": SPLIT_DESCRIPTIONS[self.split],
                "same_dataset_as_training": self.same_dataset, "n_seen_in_training": len(self.seen),
                "warnings": list(self.warnings)}


def select_trials(bundle: Bundle, ds: Dataset, split: str = "test",
                  hashes: dict[TrialInfo, str] | None = None) -> EvalSelection:
    """Pick DATA's trials for ``bundle`` by the rule in the module docstring."""
    if split not in SPLIT_DESCRIPTIONS:
        raise InputError(f"unknown split {split!r}; choose test or all")
    labeled = _labeled(ds, ds.root)
    hashes = hashes if hashes is not None else file_hashes(labeled)
    info = bundle.data
    seed = int(info.get("split_seed", 0))
    ratios = tuple(info.get("split_ratios", (0.6, 0.2, 0.2)))
    sp = split_trials(labeled, seed=seed, ratios=ratios)
    same = bool(info.get("fingerprint")) and data_fingerprint([hashes[i] for i in sp.train], seed) == info[
        "fingerprint"]
    used = {p["sha256"] for part in ("train", "val") for p in info.get("parts", {}).get(part, [])}
    infos = list(sp.test) if split == "test" else list(labeled)
    seen = [i for i in infos if hashes[i] in used]
    sel = EvalSelection(infos=infos, split=split, same_dataset=same, seen=seen)
    if seen and not (same and split == "all"):
        where = "a different dataset" if not same else "the training dataset"
        raise InputError(
            f"{len(seen)} of the {len(infos)} trials to evaluate were used to train or validate the model "
            f"{bundle.path} (e.g. {seen[0].path}); this is {where}, so its split does not hold them out and "
            f"the scores would be optimistic. Evaluate on the training dataset ({info.get('root', '?')}) "
            f"or on data without those trials.", path=ds.root)
    if seen:
        sel.warnings.append(f"--split all includes {len(seen)} trials the model was trained or validated on: "
                            f"the scores are optimistic")
    if not infos:
        raise InputError(f"no trial to evaluate in the {split} split", path=ds.root)
    return sel


# ---------------------------------------------------------------------------------------------
# Diagnosis hook (issue 5). THE ONE PLACE where evaluate and report call the diagnosis
# engineer's module. Contract: ``limbwatch.diagnose.evaluate.diagnosis_report(detector,
# test_features) -> dict`` (JSON-able: trial accuracy, confusion matrix, false alarms per
# hour, detection delay) and ``format_diagnosis(report) -> str`` (a text table). The report
# draws the trial confusion matrix (see ``report.confusion_from_report`` for the shapes it
# reads). Absent module -> no diagnosis section.
# ---------------------------------------------------------------------------------------------
def diagnosis_section(detector: Detector, test_features: Sequence[TrialFeatures],
                      folder: Path | None = None, *, uncalibrated: bool = False) -> tuple[dict, str] | None:
    """The diagnosis of ``test_features``, by the Diagnoser saved in the model ``folder``
    (``diagnoser.json``, calibrated by ``train``; a bundle without one is a ModelError), or by the
    uncalibrated defaults with ``uncalibrated=True`` (or no folder); the report's ``calibrated`` says which."""
    try:
        from limbwatch.diagnose.diagnoser import load_diagnoser
        from limbwatch.diagnose.evaluate import diagnosis_report, format_diagnosis
    except ModuleNotFoundError as exc:
        if exc.name is not None and "limbwatch.diagnose.evaluate".startswith(exc.name):
            return None
        raise
    diagnoser = load_diagnoser(folder, detector, uncalibrated=uncalibrated) if folder is not None else None
    report = diagnosis_report(detector, list(test_features), diagnoser=diagnoser)
    report["calibrated"] = folder is not None and not uncalibrated
    text = format_diagnosis(report)
    if not report["calibrated"]:
        from limbwatch.diagnose.cli import UNCALIBRATED_NOTE

        text = UNCALIBRATED_NOTE + "\n" + text
    return report, text


@dataclass
class Evaluation:
    """One bundle evaluated: the JSON-able result, the trials' features and the pooled scores."""

    label: str
    bundle: Bundle
    result: dict
    features: list[TrialFeatures]
    pooled: dict
    diagnosis_text: str | None = None


def model_label(path: Path, taken: set[str]) -> str:
    base = Path(path).resolve().name or "model"
    label, k = base, 2
    while label in taken:
        label, k = f"{base}-{k}", k + 1
    taken.add(label)
    return label


def evaluate_models(model_paths: Sequence[str | Path], data: str | Path, *, split: str = "test",
                    log: Callable[[str], None] = _log, uncalibrated: bool = False) -> list[Evaluation]:
    """Evaluate each bundle on its selection of DATA; with the diagnosis section when available."""
    data = Path(data)
    ds = load_dataset(data)
    labeled = _labeled(ds, data)
    hashes = file_hashes(labeled)
    memo: dict[TrialInfo, TrialFeatures] = {}
    out: list[Evaluation] = []
    taken: set[str] = set()
    for mp in model_paths:
        bundle = load_bundle(mp)
        sel = select_trials(bundle, ds, split, hashes)
        for w in sel.warnings:
            log(f"evaluate: warning: {w}")
        missing = [i for i in sel.infos if i not in memo]
        for i, f in zip(missing, dataset_features(ds, missing), strict=True):
            memo[i] = f
        feats = [memo[i] for i in sel.infos]
        det = bundle.detector
        pooled = det.pooled_scores(feats)
        res = evaluate_detector(det, feats, pooled=pooled)
        res["split"] = sel.describe()
        res["model_path"] = str(Path(mp))
        res["data"] = str(data)
        res["training"] = {"epochs": _epochs(bundle), "split_seed": bundle.data.get("split_seed"),
                           "fingerprint": bundle.data.get("fingerprint")}
        diag = diagnosis_section(det, feats, bundle.path, uncalibrated=uncalibrated)
        text = None
        if diag is not None:
            res["diagnosis"], text = diag
        out.append(Evaluation(model_label(Path(mp), taken), bundle, res, feats, pooled, text))
    return out


def _epochs(bundle: Bundle) -> dict | None:
    hist = bundle.detector.training_history()
    return {lb.name: len(h.get("train", [])) for lb, h in hist.items()} if hist else None


def comparison_table(evals: Sequence[Evaluation]) -> str:
    """Several models side by side: TNR / TPR / ROC-AUC per limb."""
    limbs = [lb for lb in ("LF", "RF", "LB", "RB") if any(lb in e.result["per_limb"] for e in evals)]
    w = max(12, *(len(e.label) + 1 for e in evals))
    lines = ["comparison (test split of each model; TNR % / TPR % / ROC-AUC per limb)",
             "model".ljust(w) + "".join(f"{lb:>24s}" for lb in limbs)]
    for e in evals:
        cells = []
        for lb in limbs:
            r = e.result["per_limb"].get(lb)
            if r is None:
                cells.append(f"{'-':>24s}")
                continue
            cells.append(f"{_p(r['tnr'])} /{_p(r['tpr'])} / {_a(r['roc_auc'])}".rjust(24))
        lines.append(e.label.ljust(w) + "".join(cells))
    return "\n".join(lines)


def comparison_json(evals: Sequence[Evaluation]) -> dict:
    return {e.label: {lb: {k: r[k] for k in ("tnr", "tpr", "roc_auc", "pr_auc")}
                      for lb, r in e.result["per_limb"].items()} for e in evals}


def _p(v: float | None) -> str:
    return "   -" if v is None else f"{100 * v:6.2f}"


def _a(v: float | None) -> str:
    return "  -  " if v is None else f"{v:.3f}"
