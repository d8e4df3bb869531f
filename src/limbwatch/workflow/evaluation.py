"""Evaluate and compare trained models: the steps behind ``limbwatch evaluate / report``.

Splits are by trial (:func:`limbwatch.splits.split_trials`) with the seed stored in the
bundle (by :meth:`limbwatch.workflow.Model.train`), so ``evaluate`` recomputes the very
test split the model was trained beside.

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

import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from limbwatch.dataset import Dataset, TrialInfo, load_dataset
from limbwatch.detect.base import Detector
from limbwatch.detect.bundle import Bundle, load_bundle
from limbwatch.detect.evaluate import evaluate_detector
from limbwatch.detect.features import TrialFeatures, data_fingerprint, dataset_features
from limbwatch.diagnose.evaluate import diagnosis_report, format_diagnosis
from limbwatch.errors import LimbwatchError, InputError
from limbwatch.splits import split_trials
from limbwatch.workflow.defaults import UNCALIBRATED_NOTE
from limbwatch.workflow.model import read_diagnoser
from limbwatch.workflow.training import file_hashes
from limbwatch.workflow.training import labeled_trials as _labeled

SPLIT_DESCRIPTIONS = {
    "test": "the by-trial test split under the model's split seed",
    "all": "every labelled trial of the dataset",
}


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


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


def diagnosis_section(detector: Detector, test_features: Sequence[TrialFeatures],
                      folder: Path | None = None, *, uncalibrated: bool = False) -> tuple[dict, str]:
    """The diagnosis of ``test_features`` (:func:`limbwatch.diagnose.evaluate.diagnosis_report`: trial
    accuracy, confusion matrix, false alarms per hour, detection delay; and its text table), by the
    Diagnoser saved in the model ``folder`` (``diagnoser.json``, calibrated by ``train``; a bundle without
    one is a ModelError), or by the uncalibrated defaults with ``uncalibrated=True`` (or no folder); the
    report's ``calibrated`` says which."""
    diagnoser = read_diagnoser(folder, detector, uncalibrated=uncalibrated) if folder is not None else None
    report = diagnosis_report(detector, list(test_features), diagnoser=diagnoser)
    report["calibrated"] = folder is not None and not uncalibrated
    text = format_diagnosis(report)
    if not report["calibrated"]:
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
                    log: Callable[[str], None] = _log, uncalibrated: bool = False,
                    on_error: Callable[[Path, Exception], None] | None = None) -> list[Evaluation]:
    """Evaluate each bundle on its selection of DATA; with the diagnosis section when available.

    ``on_error``: a model that cannot be loaded or evaluated is passed to it and skipped (the others are
    still evaluated); without it, the error is raised."""
    data = Path(data)
    ds = load_dataset(data)
    labeled = _labeled(ds, data)
    hashes = file_hashes(labeled)
    memo: dict[TrialInfo, TrialFeatures] = {}
    out: list[Evaluation] = []
    taken: set[str] = set()
    for mp in model_paths:
        try:
            bundle = load_bundle(mp)
            sel = select_trials(bundle, ds, split, hashes)
        except LimbwatchError as exc:
            if on_error is None:
                raise
            on_error(Path(mp), exc)
            continue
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
        res["diagnosis"], text = diagnosis_section(det, feats, bundle.path, uncalibrated=uncalibrated)
        out.append(Evaluation(model_label(Path(mp), taken), bundle, res, feats, pooled, text))
    return out


def _epochs(bundle: Bundle) -> dict | None:
    """Epochs run per limb (``"all"`` for the models that train one network on every limb: dense16, conv1d)."""
    hist = bundle.detector.training_history()
    return {getattr(lb, "name", str(lb)): len(h.get("train", [])) for lb, h in hist.items()} if hist else None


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
