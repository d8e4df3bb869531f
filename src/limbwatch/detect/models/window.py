"""Detectors that see time: the window transformer (:mod:`limbwatch.detect.windows`) + a per-limb scorer.

``window-maha``, ``window-pca``, ``window-iforest``: per limb, the trailing-window
feature vector (statistics of every channel, load share, phase relations to the
other limbs) is scored against the intact training windows of that limb by

* ``maha``: the squared Mahalanobis distance (features standardised, covariance shrunk by
  ``shrinkage`` towards the identity), divided by the number of features;
* ``pca``: the mean squared residual of the standardised features off the principal
  subspace keeping ``variance_kept`` of the variance;
* ``iforest``: PyOD's IsolationForest (scikit-learn's), scored in NumPy like ``iforest``.

The scorer is a scikit-learn outlier estimator (:mod:`limbwatch.detect.estimator`) with
``state() / load(meta, arrays, d)`` for the bundle;
:data:`SCORERS` maps its name to it, and :func:`window_detector_class` makes a
registered detector of any transformer + scorer pair. Causal; the stream scorer gives
the batch numbers (``tests/test_window.py``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from limbwatch.detect.estimator import OutlierScorer, principal_components, standardiser
from limbwatch.detect.features import TrialFeatures
from limbwatch.detect.models._common import get_array
from limbwatch.detect.models.baselines import IsolationForestScorer
from limbwatch.detect.perlimb import LimbDetector
from limbwatch.detect.threshold import ThresholdRule
from limbwatch.detect.windows import WindowFeatureConfig, WindowStream, n_features, window_features
from limbwatch.errors import ModelError
from limbwatch.limbs import ARRAY_ORDER
from limbwatch.seeding import derive_seed


@dataclass(frozen=True)
class WindowConfig:
    """Transformer settings (see :class:`~limbwatch.detect.windows.WindowFeatureConfig`) and scorer settings."""

    window_ticks: int = 60
    stats: tuple[str, ...] = ("mean", "std", "range")
    load_share: bool = True
    phase: bool = True
    min_share: float = 0.8
    max_hold_ticks: int = 3
    shrinkage: float = 0.05  # maha
    feature_clip: float = 10.0  # maha, pca: standardised features clipped to +-this (0: off)
    variance_kept: float = 0.95  # pca
    n_estimators: int = 100  # iforest
    max_samples: int = 256  # iforest
    max_train_windows: int = 50_000
    seed: int = 0
    contrast: bool = False  # statistics relative to the other limbs' (windows.py)

    def __post_init__(self) -> None:
        self.features  # validates
        if not 0 <= self.shrinkage <= 1 or not 0 < self.variance_kept <= 1:
            raise ValueError("need 0 <= shrinkage <= 1 and 0 < variance_kept <= 1")

    @property
    def features(self) -> WindowFeatureConfig:
        return WindowFeatureConfig(self.window_ticks, tuple(self.stats), self.load_share, self.phase,
                                   self.min_share, self.max_hold_ticks, self.contrast)


class MahalanobisScorer(OutlierScorer):
    """Squared Mahalanobis distance per feature of standardised (clipped) features to the training
    ones, covariance shrunk by ``shrinkage`` towards the identity. A scikit-learn outlier estimator.

    ``feature_clip``: standardised features clipped to +-this (0: off), so that a feature nearly
    constant on intact windows (a correlation of two legs in lockstep) cannot outweigh all the
    others by orders of magnitude; ``min_std``: a feature with a smaller spread is not scaled.
    """

    name = "maha"
    score_name = "window-feature distance"
    score_unit = "squared Mahalanobis distance per feature"

    def __init__(self, shrinkage: float = 0.05, feature_clip: float = 10.0, min_std: float = 1e-9,
                 contamination: float | None = 0.1):
        self.shrinkage = shrinkage
        self.feature_clip = feature_clip
        self.min_std = min_std
        self.contamination = contamination

    @classmethod
    def from_config(cls, cfg: WindowConfig, seed: int = 0) -> MahalanobisScorer:
        return cls(shrinkage=cfg.shrinkage, feature_clip=cfg.feature_clip, contamination=None)

    def _z(self, x: np.ndarray) -> np.ndarray:
        z = (x - self.mean_) * self.scale_
        return np.clip(z, -self.feature_clip, self.feature_clip) if self.feature_clip > 0 else z

    def _fit(self, X: np.ndarray) -> None:
        self.mean_, self.scale_ = standardiser(X, self.min_std)
        z = self._z(X)
        cov = np.atleast_2d(np.cov(z, rowvar=False))
        cov = (1 - self.shrinkage) * cov + self.shrinkage * np.eye(cov.shape[0])
        self.precision_ = np.linalg.inv(cov)

    def _anomaly(self, x: np.ndarray) -> np.ndarray:
        z = self._z(x)
        return np.einsum("ij,jk,ik->i", z, self.precision_, z) / z.shape[1]

    def state(self) -> tuple[dict, dict]:
        return {}, {"mean": self.mean_, "scale": self.scale_, "precision": self.precision_}

    def load(self, meta: Mapping, arrays: Mapping, d: int) -> MahalanobisScorer:
        self.mean_ = get_array(arrays, "mean", (d,), np.float64)
        self.scale_ = get_array(arrays, "scale", (d,), np.float64)
        self.precision_ = get_array(arrays, "precision", (d, d), np.float64)
        self.n_features_in_ = int(d)
        return self


class PCAScorer(OutlierScorer):
    """Mean squared residual of standardised (clipped) features off the principal subspace keeping
    ``variance_kept`` of the variance (at most all components but one). A scikit-learn outlier estimator."""

    name = "pca"
    score_name = "window-feature PCA residual"
    score_unit = "mean squared residual of the standardised features"

    def __init__(self, variance_kept: float = 0.95, feature_clip: float = 10.0, min_std: float = 1e-9,
                 contamination: float | None = 0.1):
        self.variance_kept = variance_kept
        self.feature_clip = feature_clip
        self.min_std = min_std
        self.contamination = contamination

    @classmethod
    def from_config(cls, cfg: WindowConfig, seed: int = 0) -> PCAScorer:
        return cls(variance_kept=cfg.variance_kept, feature_clip=cfg.feature_clip, contamination=None)

    _z = MahalanobisScorer._z

    def _fit(self, X: np.ndarray) -> None:
        self.mean_, self.scale_ = standardiser(X, self.min_std)
        z = self._z(X)
        # at most all components but one: the residual off the subspace must not vanish
        self.components_, _ = principal_components(z, self.variance_kept, max(min(z.shape) - 1, 1))

    def _anomaly(self, x: np.ndarray) -> np.ndarray:
        z = self._z(x)
        r = z - (z @ self.components_.T) @ self.components_
        return (r * r).mean(axis=1)

    def state(self) -> tuple[dict, dict]:
        return {"n_components": int(self.components_.shape[0])}, {
            "mean": self.mean_, "scale": self.scale_, "components": self.components_}

    def load(self, meta: Mapping, arrays: Mapping, d: int) -> PCAScorer:
        try:
            k = int(meta["n_components"])
        except (KeyError, TypeError, ValueError):
            raise ModelError("bundle.json: window-pca: n_components missing") from None
        self.mean_ = get_array(arrays, "mean", (d,), np.float64)
        self.scale_ = get_array(arrays, "scale", (d,), np.float64)
        self.components_ = get_array(arrays, "components", (k, d), np.float64)
        self.n_features_in_ = int(d)
        return self


class IForestScorer(IsolationForestScorer):
    """:class:`~limbwatch.detect.models.baselines.IsolationForestScorer` on window features."""

    score_name = "window-feature isolation score"

    @classmethod
    def from_config(cls, cfg: WindowConfig, seed: int = 0) -> IForestScorer:
        return cls(n_estimators=cfg.n_estimators, max_samples=cfg.max_samples, random_state=seed,
                   contamination=None)

    def load(self, meta: Mapping, arrays: Mapping, d: int, where: str = "window-iforest") -> IForestScorer:
        return super().load(meta, arrays, d, where)


SCORERS: dict[str, type] = {"maha": MahalanobisScorer, "pca": PCAScorer, "iforest": IForestScorer}


class _WindowInputs:
    """A trial's window features (T, L, F), computed once for all its limbs."""

    def __init__(self, X: np.ndarray):
        self.X = X


class WindowDetector(LimbDetector):
    """Per limb: a scorer on that limb's trailing-window features, fitted on its intact training windows."""

    name = "window"
    config_class = WindowConfig
    scorer: str = "maha"

    def __init__(self, config: WindowConfig | None = None, threshold_rule: ThresholdRule | None = None):
        super().__init__(config, threshold_rule)

    @classmethod
    def quick_config(cls, seed: int = 0) -> WindowConfig:
        return WindowConfig(n_estimators=50, max_train_windows=10_000, seed=seed)

    def _n_feat(self) -> int:
        return n_features(self.config.features, self.channels_, len(self.limbs_))

    def _trial_inputs(self, f: TrialFeatures, training: bool) -> _WindowInputs | None:
        if not training and not all(lb in f.grid.limbs for lb in self.limbs_):
            return None  # the cross-limb relations need every limb the model knows
        return _WindowInputs(window_features(f, self.config.features, self.channels_, self.limbs_))

    def _limb_samples(self, f: TrialFeatures, limb, inputs: _WindowInputs):
        j = self.limbs_.index(limb)
        m = f.limb_mask(limb) & np.isfinite(inputs.X[:, j]).all(axis=1)
        return m, (inputs.X[m, j] if m.any() else None)

    def _check_samples(self, limb, x):
        n = 0 if x is None else len(x)
        if n < max(10, self._n_feat() + 2):
            raise ValueError(f"{self.name}: too few intact training windows of {limb.name} ({n}); "
                             f"the windows are {self.config.window_ticks} ticks long")
        return x

    def _max_train_samples(self) -> tuple[int, int]:
        return self.config.max_train_windows, self.config.seed

    def _limb_estimator(self, limb):
        return SCORERS[self.scorer].from_config(self.config, derive_seed(self.config.seed, limb.code))

    @property
    def scorers_(self) -> dict:
        return self.estimators_

    def stream_scorer(self) -> _WindowDetStream:
        return _WindowDetStream(self)

    def _state(self) -> tuple[dict, dict[str, np.ndarray]]:
        meta, arrays = {"scorer": self.scorer}, {}
        for lb, sc in self.estimators_.items():
            m, a = sc.state()
            meta[lb.name] = m
            arrays.update({f"{lb.name}.{k}": v for k, v in a.items()})
        return meta, arrays

    def _load_state(self, meta: Mapping, arrays: Mapping[str, np.ndarray]) -> None:
        if meta.get("scorer") != self.scorer:
            raise ModelError(f"bundle.json: {self.name}: scorer {meta.get('scorer')!r}, expected {self.scorer!r}")
        d = self._n_feat()
        self.estimators_ = {}
        for lb in self.limbs_:
            sub = {k.split(".", 1)[1]: v for k, v in arrays.items() if k.startswith(lb.name + ".")}
            self.estimators_[lb] = SCORERS[self.scorer].from_config(self.config).load(meta.get(lb.name, {}), sub, d)


class _WindowDetStream:
    """Tick-by-tick scoring of a :class:`WindowDetector`: the same numbers as ``score_trial``."""

    def __init__(self, det: WindowDetector):
        self.det = det
        self.cols = [lb.code for lb in det.limbs_]
        self.win = WindowStream(det.config.features, det.channels_, len(det.limbs_))

    def reset(self) -> None:
        self.win.reset()

    def score(self, values: np.ndarray, present: np.ndarray, gate: bool) -> np.ndarray:
        out = np.full(len(ARRAY_ORDER), np.nan)
        X = self.win.push(values[self.cols], present[self.cols])
        if not gate:
            return out
        for j, lb in enumerate(self.det.limbs_):
            if present[lb.code] and np.isfinite(X[j]).all():
                out[lb.code] = self.det.estimators_[lb]._anomaly(X[j:j + 1])[0]
        return out


def window_detector_class(scorer: str) -> type:
    """A :class:`WindowDetector` subclass named ``window-<scorer>``."""
    if scorer not in SCORERS:
        raise ValueError(f"unknown scorer {scorer!r}; available: {', '.join(SCORERS)}")
    sc = SCORERS[scorer]
    return type(f"Window{scorer.capitalize()}Detector", (WindowDetector,),
                {"name": f"window-{scorer}", "scorer": scorer, "__module__": __name__,
                 "score_name": sc.score_name, "score_unit": sc.score_unit})


WindowMahaDetector = window_detector_class("maha")
WindowPCADetector = window_detector_class("pca")
WindowIForestDetector = window_detector_class("iforest")


@dataclass(frozen=True)
class ContrastWindowConfig(WindowConfig):
    """:class:`WindowConfig` with the statistics taken relative to the other limbs' by default."""

    contrast: bool = True


class WindowContrastDetector(WindowMahaDetector):
    """``window-contrast``: ``window-maha`` on contrast features: each limb's window statistics against
    the four limbs' average in the same window (what the whole robot does cancels: each robot of the
    zoo has its own mass, slope, speed and motor strength), plus load share and phase relations."""

    name = "window-contrast"
    config_class = ContrastWindowConfig

    @classmethod
    def quick_config(cls, seed: int = 0) -> ContrastWindowConfig:
        return ContrastWindowConfig(n_estimators=50, max_train_windows=10_000, seed=seed)

__all__ = ["SCORERS", "ContrastWindowConfig", "WindowConfig", "WindowContrastDetector", "WindowDetector", "WindowIForestDetector", "WindowMahaDetector",
           "WindowPCADetector", "window_detector_class"]
