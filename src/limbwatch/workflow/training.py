"""The one training code path: a detector and its Diagnoser, fitted on trials' features.

:func:`fit_pair` is what every caller that trains goes through: ``limbwatch train``
(:meth:`limbwatch.workflow.Model.train`, on a dataset folder's by-trial split),
``limbwatch compare`` (every candidate on one split) and the generalisation protocol
(:mod:`limbwatch.workflow.protocol`, many fits on parts of the data). The detector is
fitted on the intact samples of ``train`` with its thresholds on ``val``; the Diagnoser
is then either calibrated on ``val`` + ``train`` (labelled) or, ``intact_only``,
calibrated on ``val``'s intact trials to a false-alarm target per hour
(:func:`limbwatch.diagnose.unlabeled.calibrate_intact`).

:func:`split_for_training` is the split ``train`` uses (with the checks that name a bad
file before any fitting), :func:`training_record` what ``bundle.json`` keeps of it.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from limbwatch.dataset import Dataset, TrialInfo
from limbwatch.detect.base import Detector
from limbwatch.detect.features import TrialFeatures, data_fingerprint, file_sha256
from limbwatch.detect.registry import get_detector_class
from limbwatch.detect.threshold import ThresholdRule
from limbwatch.diagnose.diagnoser import Diagnoser, DiagnoserConfig
from limbwatch.errors import InputError
from limbwatch.limbs import CONDITIONS
from limbwatch.splits import Split, split_trials


def _quiet(msg: str) -> None:
    pass


def detector_for(model: str, *, seed: int = 0, quick: bool = False, epochs: int | None = None,
                 config_overrides: dict | None = None, threshold_rule: ThresholdRule | None = None) -> Detector:
    """An unfitted detector of registry name ``model``: its default config (``quick``: the small, fast
    one), with ``seed`` where the config has one, ``epochs`` and ``config_overrides`` applied."""
    cls = get_detector_class(model)
    cfg = cls.quick_config(seed=seed) if quick else cls.config_class()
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
    return cls(cfg, threshold_rule)


@dataclass
class FittedPair:
    """A fitted detector, its fitted Diagnoser, and the seconds each fit took."""

    detector: Detector
    diagnoser: Diagnoser
    fit_s: float
    calibrate_s: float
    fell: tuple[str, ...] = ()  # intact trials left out: the robot fell in them (:func:`fell_over`)


def fell_over(f: TrialFeatures) -> bool:
    """True for an intact trial whose manifest says the robot fell (``upright`` 0: the simulator writes it, a user
    may). A fall is not intact motion: such a trial is left out of every fit and calibration (a detector that
    learned it as normal, or an alarm level set above it, would miss the faults); it is still judged."""
    c = f.condition
    if c is None or not c.is_intact or f.info is None:
        return False
    return str(f.info.meta.get("upright", "")).strip() == "0"


def fit_pair(detector: Detector, train: Sequence[TrialFeatures], val: Sequence[TrialFeatures], *,
             intact_only: bool = False, false_alarms_per_hour: float = 1.0,
             diagnoser: DiagnoserConfig | None = None, where: Path | None = None) -> FittedPair:
    """Fit ``detector`` on ``train`` (thresholds on ``val``), then its Diagnoser (see the module doc).

    A detector that cannot be fitted on these trials raises ValueError, or, with ``where`` (the data's
    folder), an :class:`InputError` naming it. Intact trials the robot fell in are left out (:func:`fell_over`)."""
    fell = tuple(sorted({f.name for f in [*train, *val] if fell_over(f)}))
    train = [f for f in train if not fell_over(f)]
    val = [f for f in val if not fell_over(f)]
    t0 = time.perf_counter()
    try:
        detector.fit(list(train), list(val))
    except ValueError as exc:
        if where is None:
            raise
        raise InputError(f"cannot train {detector.name!r}: {exc}", path=where) from None
    fit_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    if intact_only:
        from limbwatch.diagnose.unlabeled import IntactCalibration, calibrate_intact

        diag = calibrate_intact(detector, list(val), calibration=IntactCalibration(false_alarms_per_hour),
                                config=diagnoser, fit=list(train))
    else:
        diag = Diagnoser(detector, diagnoser).fit(list(train), val=list(val))
    return FittedPair(detector, diag, fit_s, time.perf_counter() - t0, fell)


# ------------------------------------------------------------------------------ a dataset's split
def labeled_trials(ds: Dataset, where: Path) -> list[TrialInfo]:
    labeled = ds.labeled()
    if not labeled:
        raise InputError("no labelled trial (a manifest.csv or folders named after the conditions N, LF, RF, "
                         "LB, RB): training needs to know the intact trials", path=where)
    return labeled


def check_readable(ds: Dataset, infos: Sequence[TrialInfo], where: Path) -> None:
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


def split_for_training(ds: Dataset, where: Path, *, seed: int = 0,
                       intact_only: bool | None = None) -> tuple[list[TrialInfo], Split, bool]:
    """(labelled trials, the by-trial split ``train`` fits on, intact_only resolved).

    ``intact_only`` (None: when the labelled trials are all intact) keeps only the intact trials of the
    training and validation parts; the test part is left as it is (``evaluate`` reports on it)."""
    labeled = labeled_trials(ds, where)
    check_readable(ds, labeled, where)
    split = split_trials(labeled, seed=seed)
    if intact_only is None:
        intact_only = all(i.condition.is_intact for i in labeled)
    if intact_only:
        def _intact(part):
            return tuple(i for i in part if i.condition.is_intact)

        split = dataclasses.replace(split, train=_intact(split.train), val=_intact(split.val))
        if not split.val:
            raise InputError("--intact-only needs intact trials in the validation split too (at least 3 "
                             "intact trials in DATA): the alarm is calibrated on intact trials the detector "
                             "did not see", path=where)
    if not any(i.condition is not None and i.condition.is_intact for i in split.train):
        raise InputError("no intact trial in the training split: the detector learns from intact trials",
                         path=where)
    return labeled, split, bool(intact_only)


def file_hashes(infos: Sequence[TrialInfo]) -> dict[TrialInfo, str]:
    return {info: file_sha256(info.path) for info in infos}


def _rel(info: TrialInfo, root: Path) -> str:
    try:
        return str(Path(info.path).resolve().relative_to(root.resolve()))
    except ValueError:
        return str(info.path)


def training_record(ds: Dataset, data: Path, labeled: Sequence[TrialInfo], split: Split, *, seed: int,
                    fit_s: float, intact_only: bool, false_alarms_per_hour: float,
                    hashes: dict[TrialInfo, str] | None = None) -> dict:
    """``bundle.json``'s ``data``: where the training data came from (each part's files by content hash,
    the fingerprint ``evaluate`` checks a dataset against), the split and the fit time."""
    hashes = hashes if hashes is not None else file_hashes(labeled)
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
        "fit_seconds": round(fit_s, 3),
        "intact_only": bool(intact_only),
    }
    if intact_only:
        meta["false_alarms_per_hour_target"] = float(false_alarms_per_hour)
    return meta


def log_calibration(pair: FittedPair, false_alarms_per_hour: float, log: Callable[[str], None]) -> None:
    """The ``train`` log line of the Diagnoser's calibration."""
    r = pair.diagnoser.fit_report_
    if pair.fell:
        log(f"train: {len(pair.fell)} intact trial(s) left out: the robot fell in them (upright 0): "
            f"{', '.join(pair.fell[:5])}{' ...' if len(pair.fell) > 5 else ''}")
    arb = r.get("arbiter")
    if r.get("intact_only") and arb is not None and arb.get("kind") == "intact":
        lv = arb["levels"]
        log(f"train: intact-only: the whole robot's 1 s window distance, covariances on {arb['fit_windows']} intact "
            f"windows of {arb['fit_trials']} trials, levels (x {arb['margin']:g}) from {arb['level_from']} "
            f"({r['calibration_trials']} trials, {60 * r['calibration_intact_motion_hours']:.1f} min of motion): "
            f"robot {lv[0]:.1f}, limbs {', '.join(f'{v:.1f}' for v in lv[1:])}; a limb is named at "
            f"{arb['separation']:g} x the runner-up's ratio, else unknown. The false alarm target "
            f"({false_alarms_per_hour:g}/h) does not set this level (it is the largest intact distance; the "
            f"target sets the per-limb CUSUM's, intact_alarm=cusum_z); "
            f"calibrated in {pair.calibrate_s:.1f} s")
        n_feat = 8 * len(pair.diagnoser.intact_.channels_)
        if arb["fit_windows"] < 10 * n_feat:
            log(f"train: warning: the whole robot's covariance rests on {arb['fit_windows']} intact 1 s windows "
                f"for {n_feat} features: it does not know the robot's motion yet (false alarms, losses missed). "
                f"Give it more intact motion: an hour covering the robot's speeds and gaits")
    elif r.get("intact_only"):
        log(f"train: intact-only: alarm h {r['h']:.1f} for {false_alarms_per_hour:g} false alarm(s) per hour, "
            f"from {r['calibration_trials']} held-out intact trials ({60 * r['calibration_intact_motion_hours']:.1f} "
            f"min of motion, {r['n_blocks']} blocks; largest intact statistic {r['intact_peak']:.1f}); "
            f"calibrated in {pair.calibrate_s:.1f} s")
    else:
        log(f"train: calibrated the Diagnoser in {pair.calibrate_s:.1f} s")
    if arb is not None and arb.get("kind") == "evidence":
        ws = sorted(arb["weights"].items(), key=lambda kv: -kv[1]["norm"])
        carry = [f"{n} {w['norm']:.2f}" for n, w in ws if w["norm"] >= 0.05]
        none = [n for n, w in ws if w["norm"] < 0.05]
        log(f"train: evidence arbiter: sources carrying weight (nats per std of their evidence): "
            f"{', '.join(carry) or 'none'}; ~0 weight: {', '.join(none) or 'none'}; confidence temperature "
            f"{arb['temperature']:.2f} (out of fold)")
        if arb.get("robot_window_source_off"):
            log(f"train: the robot window left out of the sources: {arb['robot_window_source_off']}; give it more "
                f"intact motion")
        wa = arb.get("window_alarm")
        if wa is not None:
            log("train: the robot window's alarm beside the test: " + (
                f"off: {wa['off']}; give it more intact motion" if "off" in wa else
                f"on: levels from {wa['level_from']}, robot {wa['levels'][0]:.1f}"))
        best = next((g for g in arb.get("k_grid", []) if g["k_nats"] == arb.get("k_nats")), None)
        if best is not None:
            md = best["median_delay_s"]
            log(f"train: evidence arbiter: alarm h {best['h_nat_s']:.1f} nat-s, reference k {best['k_nats']:g} nats "
                f"(chosen out of fold): {best['faults'] - best['missed']}/{best['faults']} calibration faults "
                f"detected, median delay {'-' if md >= 1e9 else f'{md:.2f} s'}; h is set by the intact motion of "
                f"{best['h_set_by']}")
            if best["faults"] and best["missed"] == best["faults"]:
                log(f"train: warning: at the alarm level your intact trials need, no calibration fault is detected: "
                    f"{best['h_set_by']} looks as unusual as a fault (a fall, or motion unlike the faulty trials'); "
                    f"check it, or add faulty trials of that motion")
    elif arb is not None and arb.get("kind") != "intact":
        log(f"train: evidence arbiter off: {arb.get('why')} (the rules' arbiter runs)")


__all__ = ["FittedPair", "check_readable", "detector_for", "file_hashes", "fit_pair", "labeled_trials",
           "split_for_training", "training_record"]
