"""The model folder, owned by one object: :class:`Model` (detector + Diagnoser + robot profile).

A model folder holds three files:

* ``bundle.json``: the detector's name, config, threshold rule and learned state, where its
  training data came from, and the sha256 and size of every other file of the folder;
  its own ``content_sha256`` catches an edited or damaged ``bundle.json``
  (:mod:`limbwatch.detect.bundle` writes and checks the detector's part);
* ``weights.safetensors``: the detector's arrays (no pickle anywhere);
* ``diagnoser.json``: the calibrated Diagnoser (:meth:`Diagnoser.to_dict`), listed by its
  sha256 in ``bundle.json``.

:meth:`Model.load` refuses (a :class:`~limbwatch.errors.ModelError` naming the file) a
folder whose ``bundle.json`` or weights are missing, damaged or edited, a
``diagnoser.json`` that is missing, altered, or not listed (copied in from another model),
and judges with the uncalibrated default Diagnoser only when asked (``uncalibrated=True``,
the CLI's ``--uncalibrated``). :meth:`Model.save` writes each file atomically
(:mod:`limbwatch.fsutil`) and ``bundle.json`` last, so an interrupted save leaves a folder
that is refused on load, never one silently used.

The robot profile (:mod:`limbwatch.profiles`) is the one joint logs are read with in
:meth:`Model.diagnose` (None: the reader's rule, a ``profile.toml`` beside the log or the
shipped profile the joint names fit); it is not stored in the folder.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

from limbwatch.dataset import Dataset, load_dataset
from limbwatch.detect.base import Detector
from limbwatch.detect.bundle import BUNDLE_JSON, Bundle, attach_file, load_bundle, read_bundle_json, \
    read_listed_file, save_bundle
from limbwatch.detect.features import TrialFeatures, dataset_features, features_of
from limbwatch.detect.threshold import ThresholdRule
from limbwatch.diagnose.diagnoser import DIAGNOSER_JSON, Diagnoser, DiagnoserConfig, TrialAssessment, \
    is_calibrated
from limbwatch.errors import ModelError
from limbwatch.trial import Trial
from limbwatch.workflow import training
from limbwatch.workflow.defaults import DEFAULT_INTACT_ONLY_MODEL, DEFAULT_MODEL


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def write_diagnoser(folder: str | Path, diagnoser: Diagnoser) -> Path:
    """Write ``diagnoser.json`` into a model folder (atomic) and list its sha256 in ``bundle.json``."""
    text = json.dumps(diagnoser.to_dict(), indent=1, sort_keys=True) + "\n"
    return attach_file(folder, DIAGNOSER_JSON, text.encode("utf-8"))


def read_diagnoser(folder: str | Path, detector: Detector | None = None, *, uncalibrated: bool = False,
                   meta: dict | None = None) -> Diagnoser:
    """The Diagnoser of a model folder, from its ``diagnoser.json`` (checked against the sha256 that
    ``bundle.json`` lists for it; ``meta``: ``bundle.json`` already read and checked).

    A folder without one, or whose ``diagnoser.json`` is missing, altered or not its own, is a
    :class:`ModelError` naming the file. ``uncalibrated=True`` asks for the uncalibrated defaults instead
    (``fit_report_["calibrated"]`` is False) and ignores the file."""
    folder = Path(folder)
    det = detector if detector is not None else load_bundle(folder).detector
    if uncalibrated:
        return Diagnoser(det).fit()  # no trials: the uncalibrated defaults
    path = folder / DIAGNOSER_JSON
    raw = read_listed_file(folder, DIAGNOSER_JSON, read_bundle_json(folder) if meta is None else meta)
    if raw is None:
        raise ModelError(f"{path}: missing: {folder / BUNDLE_JSON} lists no calibrated Diagnoser for this model; "
                         f"retrain it (`limbwatch train`), or pass --uncalibrated to judge with uncalibrated defaults")
    try:
        d = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelError(f"{path}: not valid JSON ({exc})") from None
    try:
        return Diagnoser.from_dict(det, d, where=str(path))
    except (AttributeError, IndexError, KeyError, OverflowError, TypeError, ValueError) as exc:
        # a part's state of the wrong shape that its own reader did not name (a null where a mapping is kept)
        raise ModelError(f"{path}: the diagnoser state is incomplete or malformed ({exc!r})") from None


class Model:
    """A detector, the Diagnoser that turns its per-limb scores into a verdict, and the robot profile.

    ``Model.train(DATA)`` fits both on a dataset folder's by-trial split; ``save(folder)`` and
    ``Model.load(folder)`` write and read the model folder (see the module doc); ``diagnose(paths)``
    judges whole logs; ``stream(source, clock=...)`` gives the :class:`~limbwatch.stream.Monitor` that
    judges a live source tick by tick. ``data`` is what ``bundle.json`` keeps of the training data.
    """

    def __init__(self, detector: Detector, diagnoser: Diagnoser, *, profile=None, data: dict | None = None,
                 path: Path | None = None):
        if diagnoser.detector is not detector:
            raise ValueError("the Diagnoser judges another detector")
        self.detector = detector
        self.diagnoser = diagnoser
        self.profile = profile
        self.data = dict(data or {})
        self.path = path
        self.timing: dict[str, float] = {}

    def __repr__(self) -> str:
        where = f", path={str(self.path)!r}" if self.path is not None else ""
        return f"Model({self.detector.name!r}, calibrated={self.calibrated}{where})"

    @property
    def calibrated(self) -> bool:
        """False when the Diagnoser is the uncalibrated defaults (``Model.load(..., uncalibrated=True)``)."""
        return is_calibrated(self.diagnoser)

    # ------------------------------------------------------------------ training
    @classmethod
    def fit_features(cls, train: Sequence[TrialFeatures], val: Sequence[TrialFeatures], *,
                     model: str = DEFAULT_MODEL, seed: int = 0, quick: bool = False, epochs: int | None = None,
                     config_overrides: dict | None = None, threshold_rule: ThresholdRule | None = None,
                     intact_only: bool = False, false_alarms_per_hour: float = 1.0,
                     diagnoser: DiagnoserConfig | None = None, where: Path | None = None) -> Model:
        """A model fitted on trials' features (:func:`limbwatch.workflow.training.fit_pair`): the detector
        on ``train`` (thresholds on ``val``), its Diagnoser on ``val`` (+ ``train`` when labelled)."""
        det = training.detector_for(model, seed=seed, quick=quick, epochs=epochs, config_overrides=config_overrides,
                                    threshold_rule=threshold_rule)
        pair = training.fit_pair(det, train, val, intact_only=intact_only, false_alarms_per_hour=false_alarms_per_hour,
                                 diagnoser=diagnoser, where=where)
        out = cls(pair.detector, pair.diagnoser)
        out.timing = {"fit_s": pair.fit_s, "calibrate_s": pair.calibrate_s}
        return out

    @classmethod
    def train(cls, data: str | Path | Dataset, *, model: str | None = None, seed: int = 0,
              intact_only: bool | None = None, epochs: int | None = None, config_overrides: dict | None = None,
              threshold_rule: ThresholdRule | None = None, false_alarms_per_hour: float = 1.0, quick: bool = False,
              profile=None, log: Callable[[str], None] = _log, diagnoser: DiagnoserConfig | None = None) -> Model:
        """Split DATA by trial (``seed``), fit the detector on the training part, its thresholds on validation,
        and the Diagnoser as :meth:`fit_features` does; ``data`` records the split for ``evaluate``.

        ``intact_only`` (None: when DATA's labelled trials are all intact): no fault label is used; the
        alarm is calibrated on the intact validation trials to ``false_alarms_per_hour``
        (:mod:`limbwatch.diagnose.unlabeled`). ``model`` None: :data:`DEFAULT_MODEL`, or
        :data:`DEFAULT_INTACT_ONLY_MODEL` when intact-only. ``diagnoser``: the Diagnoser's settings (None: the
        defaults), saved in ``diagnoser.json``."""
        ds = data if isinstance(data, Dataset) else load_dataset(data)
        where = ds.root if isinstance(data, Dataset) else Path(data)
        labeled, split, intact_only = training.split_for_training(ds, where, seed=seed, intact_only=intact_only)
        if model is None:
            model = DEFAULT_INTACT_ONLY_MODEL if intact_only else DEFAULT_MODEL
        det = training.detector_for(model, seed=seed, quick=quick, epochs=epochs, config_overrides=config_overrides,
                                    threshold_rule=threshold_rule)
        hashes = training.file_hashes(labeled)
        t0 = time.perf_counter()
        train_f = dataset_features(ds, split.train)
        val_f = dataset_features(ds, split.val)
        log(f"train: {len(split.train)} training, {len(split.val)} validation, {len(split.test)} test trials "
            f"(seed {seed}); loaded in {time.perf_counter() - t0:.1f} s")
        pair = training.fit_pair(det, train_f, val_f, intact_only=intact_only,
                                 false_alarms_per_hour=false_alarms_per_hour, where=where, diagnoser=diagnoser)
        log(f"train: fitted {model!r} in {pair.fit_s:.1f} s")
        training.log_calibration(pair, false_alarms_per_hour, log)
        record = training.training_record(ds, where, labeled, split, seed=seed, fit_s=pair.fit_s,
                                          intact_only=intact_only, false_alarms_per_hour=false_alarms_per_hour,
                                          hashes=hashes)
        out = cls(pair.detector, pair.diagnoser, profile=profile, data=record)
        out.timing = {"fit_s": pair.fit_s, "calibrate_s": pair.calibrate_s}
        return out

    # ------------------------------------------------------------------ the folder
    def save(self, folder: str | Path) -> Path:
        """Write the model folder (created; a model folder there is replaced): the weights, ``bundle.json``,
        then ``diagnoser.json`` and ``bundle.json`` listing it, each file atomically."""
        if not self.calibrated:
            raise ModelError(f"{folder}: the Diagnoser is the uncalibrated defaults: not saved as a model "
                             f"(train or load a calibrated one)")
        folder = Path(folder)
        save_bundle(self.detector, folder, data=self.data)
        write_diagnoser(folder, self.diagnoser)
        self.path = folder
        return folder

    @classmethod
    def load(cls, folder: str | Path, *, uncalibrated: bool = False, profile=None) -> Model:
        """The model of ``folder``, every file checked (see the module doc); ``uncalibrated=True``: the
        uncalibrated default Diagnoser instead of ``diagnoser.json`` (for a folder without one)."""
        bundle = load_bundle(folder)
        return cls.from_bundle(bundle, uncalibrated=uncalibrated, profile=profile)

    @classmethod
    def from_bundle(cls, bundle: Bundle, *, uncalibrated: bool = False, profile=None) -> Model:
        diag = read_diagnoser(bundle.path, bundle.detector, uncalibrated=uncalibrated, meta=bundle.meta)
        return cls(bundle.detector, diag, profile=profile, data=bundle.data, path=bundle.path)

    # ------------------------------------------------------------------ judging
    def features_of(self, item: str | Path | Trial | TrialFeatures) -> TrialFeatures:
        """The features of a log file (any format :func:`limbwatch.readers.read_any` reads), a Trial, or as given."""
        return features_of(item, self.profile)

    def diagnose(self, items: Iterable[str | Path | Trial | TrialFeatures] | str | Path | Trial) -> list[TrialAssessment]:
        """The Diagnoser's assessment of each whole trial (log paths, Trials or features): the verdict at its
        end, its confidence, the first alarm time, per-limb evidence and the recovery gait."""
        if isinstance(items, (str, Path, Trial, TrialFeatures)):
            items = [items]
        return [self.diagnoser.diagnose_trial(self.features_of(i)) for i in items]

    @property
    def rate_hz(self) -> float:
        """The nominal tick rate of the model's robot: the profile's (given, or the shipped profile whose channels
        are the detector's), else 60 Hz, the gait log format's nominal rate."""
        from limbwatch.profiles import Profile, load_profile, shipped_profiles

        if self.profile is not None:
            prof = self.profile if isinstance(self.profile, Profile) else load_profile(self.profile)
            return float(prof.rate_hz)
        want = set(getattr(self.detector, "channels_", ()) or ())
        for name in shipped_profiles():
            prof = load_profile(name)
            if want and want <= {c.name for c in prof.channels}:
                return float(prof.rate_hz)
        return 60.0

    def stream(self, source, *, clock=None, rate_hz: float | None = None):
        """The :class:`~limbwatch.stream.Monitor` judging ``source`` tick by tick with this model's Diagnoser
        (the clock passed in; a joint source, bag or MCAP, gets the monitor that reads its layout).
        ``monitor.run(source)`` yields the events."""
        return self._monitor(source, clock=clock, rate_hz=rate_hz)[0]

    def _monitor(self, source, *, clock=None, rate_hz: float | None = None, options=None):
        """(monitor, diagnostics writer or None): :meth:`stream` with the CLI's options
        (``--diagnostics-mcap``)."""
        from types import SimpleNamespace

        from limbwatch.stream.assembler import AssemblerConfig
        from limbwatch.stream.clock import MonotonicClock
        from limbwatch.stream.joints import adapt_monitor
        from limbwatch.stream.monitor import Monitor, MonitorConfig

        clock = clock if clock is not None else MonotonicClock()
        if rate_hz is None:  # the profile's or the data's (a joint source tells its own at its first record)
            rate_hz = self.rate_hz
        monitor = Monitor(self.diagnoser, clock=clock,
                          config=MonitorConfig(assembler=AssemblerConfig(rate_hz=rate_hz)))
        options = options if options is not None else SimpleNamespace(diagnostics_mcap=None)
        return adapt_monitor(monitor, source, self.diagnoser, options)


def train_model(data: str | Path, out: str | Path, *, model: str = "paper", seed: int = 0,
                epochs: int | None = None, config_overrides: dict | None = None,
                threshold_rule: ThresholdRule | None = None, log: Callable[[str], None] = _log,
                intact_only: bool | None = None, false_alarms_per_hour: float = 1.0,
                diagnoser: DiagnoserConfig | None = None) -> Bundle:
    """``Model.train(...).save(out)``, returning the saved folder's :class:`~limbwatch.detect.bundle.Bundle`."""
    m = Model.train(data, model=model, seed=seed, intact_only=intact_only, epochs=epochs,
                    config_overrides=config_overrides, threshold_rule=threshold_rule,
                    false_alarms_per_hour=false_alarms_per_hour, log=log, diagnoser=diagnoser)
    m.save(out)
    log(f"train: model written to {out}")
    return load_bundle(out)


__all__ = ["Model", "read_diagnoser", "train_model"]
