"""The detector interface every model implements (scikit-learn / PyOD style).

* Settings go to the constructor: a frozen dataclass config (``config_class``) and
  a :class:`~limbwatch.detect.threshold.ThresholdRule`.
* ``fit(train, val)`` takes lists of :class:`~limbwatch.detect.features.TrialFeatures`
  and returns ``self``; learned state ends in ``_``.
* ``score_trial(f)`` returns a ``(T, 4)`` array, limb axis in
  :data:`limbwatch.limbs.ARRAY_ORDER`: the score of each (tick, limb), higher = more
  anomalous, NaN where the model has no sample. A model over windows or over all
  limbs at once fits the same shape.
* ``stream_scorer()`` returns the per-tick scorer
  (:class:`~limbwatch.detect.estimator.StreamScorer`) every detector implements.
* The base class owns the thresholds: per limb, ``mean + x * std`` of the training
  scores, ``x`` by the rule. A subclass implements ``_fit``, ``score_trial`` and
  ``_state`` / ``_load_state`` (JSON-able metadata + named NumPy arrays; no pickle).
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

try:
    from sklearn.base import BaseEstimator
except ImportError:  # the on-robot runtime (limbwatch.diagnose.onboard): NumPy + onnxruntime, no training stack
    class BaseEstimator:  # type: ignore[no-redef]
        """Stands in for scikit-learn's where it is not installed: a detector loads and scores, nothing
        of scikit-learn's (``get_params``, ``clone``) is there; fitting needs scikit-learn."""

from limbwatch.configio import config_from_dict, config_to_dict  # noqa: F401  (re-exported: the one serialiser)

from limbwatch.detect.features import (
    STATE_INDEX,
    TrialFeatures,
    common_channels,
    limbs_with_samples,
)
from limbwatch.detect.threshold import ThresholdChoice, ThresholdRule, choose_threshold
from limbwatch.errors import ModelError
from limbwatch.limbs import ARRAY_ORDER, Condition, Limb

if TYPE_CHECKING:  # the protocol's module is scikit-learn's side: not imported at run time
    from limbwatch.detect.estimator import StreamScorer


class Detector(BaseEstimator, ABC):
    """Base class: per-limb scores, per-limb thresholds, a per-tick scorer.

    A scikit-learn ``BaseEstimator``: its settings (``config``, ``threshold_rule``) are
    constructor parameters, so ``get_params`` / ``set_params`` / :func:`sklearn.base.clone` work.
    """

    name: ClassVar[str] = ""
    config_class: ClassVar[type]
    #: True when the model can reconstruct its input (the report then draws actual vs reconstructed).
    reconstructs: ClassVar[bool] = False
    #: What ``score_trial`` measures (a noun phrase for axis labels and captions) and in what unit.
    score_name: ClassVar[str] = "anomaly score"
    score_unit: ClassVar[str] = "higher = more anomalous"
    #: True when each limb has a model of its own (the study's); False for one model over all limbs.
    per_limb_models: ClassVar[bool] = True

    @classmethod
    def score_label(cls) -> str:
        """The axis label of a score: ``score_name (score_unit)``."""
        return f"{cls.score_name} ({cls.score_unit})" if cls.score_unit else cls.score_name

    def __init__(self, config: Any = None, threshold_rule: ThresholdRule | None = None):
        self.config = config if config is not None else self.config_class()
        self.threshold_rule = threshold_rule if threshold_rule is not None else ThresholdRule()

    @classmethod
    def quick_config(cls, seed: int = 0) -> Any:
        """A small, fast config for tests and smoke runs (subclasses override; default: the default config)."""
        cfg = cls.config_class()
        if "seed" in {f.name for f in dataclasses.fields(cfg)}:
            cfg = dataclasses.replace(cfg, seed=seed)
        return cfg

    # ----------------------------------------------------------------- fitting
    def fit(self, train: Sequence[TrialFeatures], val: Sequence[TrialFeatures] = ()) -> Detector:
        """Fit on the intact samples of ``train``; set each limb's threshold from ``train`` and ``val``."""
        train = list(train)
        val = list(val)
        if not train:
            raise ValueError("no training trials")
        self.channels_ = common_channels(train)
        if not self.channels_:
            raise ValueError("the training trials share no channel")
        self.limbs_ = limbs_with_samples(train)
        if not self.limbs_:
            raise ValueError("no training samples: is the robot ever in motion in the training trials?")
        self._fit(train, val)
        rule = self.threshold_rule if self.threshold_rule is not None else ThresholdRule()
        self.thresholds_: dict[Limb, ThresholdChoice] = {}
        tr = self.pooled_scores(train)
        va = self.pooled_scores(val)
        for limb in self.limbs_:
            s_tr, st_tr = tr[limb]
            s_va, st_va = va[limb]
            self.thresholds_[limb] = choose_threshold(
                s_tr[st_tr == STATE_INDEX[Condition.N]],
                s_va[st_va == STATE_INDEX[Condition.N]],
                s_va[st_va == STATE_INDEX[Condition.of(limb)]],
                rule)
        self._after_thresholds()
        return self

    def _after_thresholds(self) -> None:
        """Called once the thresholds are set (fitted or loaded)."""

    @abstractmethod
    def _fit(self, train: list[TrialFeatures], val: list[TrialFeatures]) -> None:
        """Learn the model (not the thresholds) from the intact samples of ``train``."""

    # ----------------------------------------------------------------- scoring
    @abstractmethod
    def score_trial(self, features: TrialFeatures) -> np.ndarray:
        """``(T, 4)`` scores, NaN where the model has no sample."""

    @abstractmethod
    def stream_scorer(self) -> StreamScorer:
        """The per-tick scorer (:class:`~limbwatch.detect.estimator.StreamScorer`): tick by tick, the
        numbers ``score_trial`` gives for a whole trial."""

    def flag_trial(self, features: TrialFeatures) -> np.ndarray:
        """``(T, 4)`` bool: the score exceeds that limb's threshold (False where unscored)."""
        s = self.score_trial(features)
        thr = np.array([self.thresholds_[lb].threshold if lb in self.thresholds_ else np.inf
                        for lb in ARRAY_ORDER])
        with np.errstate(invalid="ignore"):
            return s > thr[None, :]

    def pooled_scores(self, features: Sequence[TrialFeatures]) -> dict[Limb, tuple[np.ndarray, np.ndarray]]:
        """Per limb: the scores of all its samples over ``features`` and the state of each."""
        acc: dict[Limb, tuple[list, list]] = {lb: ([], []) for lb in ARRAY_ORDER}
        for f in features:
            s = self.score_trial(f)
            state = f.state
            for lb in ARRAY_ORDER:
                col = s[:, lb.code]
                ok = np.isfinite(col) & f.motion
                acc[lb][0].append(col[ok])
                acc[lb][1].append(state[ok])
        return {lb: (np.concatenate(a) if a else np.zeros(0), np.concatenate(b) if b else np.zeros(0, np.int8))
                for lb, (a, b) in acc.items()}

    # ----------------------------------------------------------------- learned state
    @property
    def threshold_(self) -> dict[Limb, float]:
        return {lb: c.threshold for lb, c in self.thresholds_.items()}

    @property
    def x_(self) -> dict[Limb, float]:
        return {lb: c.x for lb, c in self.thresholds_.items()}

    def is_fitted(self) -> bool:
        return hasattr(self, "thresholds_")

    def get_state(self) -> tuple[dict, dict[str, np.ndarray]]:
        """JSON-able metadata and named arrays: everything ``from_state`` needs."""
        meta, arrays = self._state()
        base = {
            "channels": list(self.channels_),
            "limbs": [lb.name for lb in self.limbs_],
            "thresholds": {lb.name: c.to_dict() for lb, c in self.thresholds_.items()},
            "model": meta,
        }
        return base, arrays

    @classmethod
    def from_state(cls, config: Any, rule: ThresholdRule, state: Mapping, arrays: Mapping[str, np.ndarray]) -> Detector:
        det = cls(config, rule)
        try:
            det.channels_ = tuple(str(c) for c in state["channels"])
            det.limbs_ = tuple(Limb[name] for name in state["limbs"])
            det.thresholds_ = {Limb[k]: ThresholdChoice.from_dict(v) for k, v in
                               sorted(state["thresholds"].items(), key=lambda kv: Limb[kv[0]].code)}
            meta = state["model"]
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelError(f"bundle.json: the model state is incomplete or malformed ({exc!r})") from None
        if set(det.thresholds_) != set(det.limbs_):
            raise ModelError("bundle.json: thresholds and limbs disagree")
        det._load_state(meta, arrays)
        det._after_thresholds()
        return det

    @abstractmethod
    def _state(self) -> tuple[dict, dict[str, np.ndarray]]: ...

    @abstractmethod
    def _load_state(self, meta: Mapping, arrays: Mapping[str, np.ndarray]) -> None: ...

    def training_history(self) -> dict[Limb, dict[str, list[float]]]:
        """Per limb, per-epoch losses (``train``, ``val``), when the model has epochs."""
        return {}
