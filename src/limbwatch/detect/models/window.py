"""Detectors that see time: the window transformer (:mod:`limbwatch.detect.windows`) + a per-limb scorer.

``window-maha``, ``window-pca``, ``window-iforest``: per limb, the trailing-window
feature vector (statistics of every channel, load share, phase relations to the
other limbs) is scored against the intact training windows of that limb by

* ``maha``: the squared Mahalanobis distance (features standardised, covariance shrunk by
  ``shrinkage`` towards the identity), divided by the number of features;
* ``pca``: the mean squared residual of the standardised features off the principal
  subspace keeping ``variance_kept`` of the variance;
* ``iforest``: PyOD's IsolationForest (scikit-learn's), scored in NumPy like ``iforest``.

The scorer is a small class with ``fit(x) / score(x) / state() / load(meta, arrays)``;
:data:`SCORERS` maps its name to it, and :func:`window_detector_class` makes a
registered detector of any transformer + scorer pair. Causal; the stream scorer gives
the batch numbers (``tests/test_window.py``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from limbwatch.detect.base import Detector
from limbwatch.detect.features import TrialFeatures
from limbwatch.detect.models._common import N_IDX, get_array, subsample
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

    def __post_init__(self) -> None:
        self.features  # validates
        if not 0 <= self.shrinkage <= 1 or not 0 < self.variance_kept <= 1:
            raise ValueError("need 0 <= shrinkage <= 1 and 0 < variance_kept <= 1")

    @property
    def features(self) -> WindowFeatureConfig:
        return WindowFeatureConfig(self.window_ticks, tuple(self.stats), self.load_share, self.phase,
                                   self.min_share, self.max_hold_ticks)


def _z(x: np.ndarray, mean: np.ndarray, scale: np.ndarray, clip: float) -> np.ndarray:
    """Standardised features, clipped to +-``clip``: a feature nearly constant on intact windows (a
    correlation of two legs in lockstep) cannot outweigh all the others by orders of magnitude."""
    z = (x - mean) * scale
    return np.clip(z, -clip, clip) if clip > 0 else z


def _standardiser(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mu = x.mean(axis=0)
    sd = x.std(axis=0)
    return mu, np.where(sd > 1e-9, 1.0 / np.where(sd > 1e-9, sd, 1.0), 1.0)


class _StandardisedScorer:
    """What the Mahalanobis and PCA scorers share: standardised, clipped features, and their mean/scale state."""

    def __init__(self, cfg: WindowConfig, seed: int = 0):
        self.cfg = cfg

    def _fit_z(self, x: np.ndarray) -> np.ndarray:
        self.mean, self.scale = _standardiser(x)
        return self._z(x)

    def _z(self, x: np.ndarray) -> np.ndarray:
        return _z(x, self.mean, self.scale, self.cfg.feature_clip)

    def _load_standardiser(self, arrays: Mapping, d: int) -> None:
        self.mean = get_array(arrays, "mean", (d,), np.float64)
        self.scale = get_array(arrays, "scale", (d,), np.float64)


class MahalanobisScorer(_StandardisedScorer):
    name = "maha"
    score_name = "window-feature distance"
    score_unit = "squared Mahalanobis distance per feature"

    def fit(self, x: np.ndarray) -> MahalanobisScorer:
        z = self._fit_z(x)
        cov = np.atleast_2d(np.cov(z, rowvar=False))
        cov = (1 - self.cfg.shrinkage) * cov + self.cfg.shrinkage * np.eye(cov.shape[0])
        self.prec = np.linalg.inv(cov)
        return self

    def score(self, x: np.ndarray) -> np.ndarray:
        z = self._z(x)
        return np.einsum("ij,jk,ik->i", z, self.prec, z) / z.shape[1]

    def state(self) -> tuple[dict, dict]:
        return {}, {"mean": self.mean, "scale": self.scale, "precision": self.prec}

    def load(self, meta: Mapping, arrays: Mapping, d: int) -> MahalanobisScorer:
        self._load_standardiser(arrays, d)
        self.prec = get_array(arrays, "precision", (d, d), np.float64)
        return self


class PCAScorer(_StandardisedScorer):
    name = "pca"
    score_name = "window-feature PCA residual"
    score_unit = "mean squared residual of the standardised features"

    def fit(self, x: np.ndarray) -> PCAScorer:
        z = self._fit_z(x)
        _, s, vt = np.linalg.svd(z, full_matrices=False)
        var = s ** 2
        frac = np.cumsum(var) / var.sum() if var.sum() > 0 else np.ones_like(var)
        k = int(min(np.searchsorted(frac, self.cfg.variance_kept - 1e-12) + 1, max(vt.shape[0] - 1, 1)))
        comps = vt[:k]
        signs = np.sign(comps[np.arange(k), np.argmax(np.abs(comps), axis=1)])
        self.components = comps * signs[:, None]
        return self

    def score(self, x: np.ndarray) -> np.ndarray:
        z = self._z(x)
        r = z - (z @ self.components.T) @ self.components
        return (r * r).mean(axis=1)

    def state(self) -> tuple[dict, dict]:
        return {"n_components": int(self.components.shape[0])}, {
            "mean": self.mean, "scale": self.scale, "components": self.components}

    def load(self, meta: Mapping, arrays: Mapping, d: int) -> PCAScorer:
        try:
            k = int(meta["n_components"])
        except (KeyError, TypeError, ValueError):
            raise ModelError("bundle.json: window-pca: n_components missing") from None
        self._load_standardiser(arrays, d)
        self.components = get_array(arrays, "components", (k, d), np.float64)
        return self


class IForestScorer:
    name = "iforest"
    score_name = "window-feature isolation score"
    score_unit = "2^(-mean path length / c), 0 to 1"
    _PARTS = (("feature", np.int32), ("threshold", np.float64), ("left", np.int32), ("right", np.int32),
              ("leaf_adj", np.float64))

    def __init__(self, cfg: WindowConfig, seed: int = 0):
        self.cfg = cfg
        self.seed = seed

    def fit(self, x: np.ndarray) -> IForestScorer:
        from pyod.models.iforest import IForest

        from limbwatch.detect.models.baselines import _Forest

        clf = IForest(n_estimators=self.cfg.n_estimators, max_samples=min(self.cfg.max_samples, len(x)),
                      random_state=self.seed, n_jobs=1).fit(x)
        self.forest = _Forest.from_sklearn(clf.detector_)
        return self

    def score(self, x: np.ndarray) -> np.ndarray:
        return self.forest.score(x)

    def state(self) -> tuple[dict, dict]:
        fo = self.forest
        return ({"max_samples": fo.max_samples, "shape": list(fo.feature.shape)},
                {k: getattr(fo, k) for k, _ in self._PARTS})

    def load(self, meta: Mapping, arrays: Mapping, d: int) -> IForestScorer:
        from limbwatch.detect.models.baselines import _Forest

        try:
            shape = tuple(int(v) for v in meta["shape"])
            ms = int(meta["max_samples"])
        except (KeyError, TypeError, ValueError):
            raise ModelError("bundle.json: window-iforest: the forest's metadata is missing") from None
        p = {k: get_array(arrays, k, shape, dt) for k, dt in self._PARTS}
        if p["feature"].max() >= d or max(p["left"].max(), p["right"].max()) >= shape[1] \
                or min(p["left"].min(), p["right"].min()) < 0:
            raise ModelError("weights: window-iforest: the trees index outside their arrays")
        self.forest = _Forest(p["feature"], p["threshold"], p["left"], p["right"], p["leaf_adj"], ms)
        return self


SCORERS: dict[str, type] = {"maha": MahalanobisScorer, "pca": PCAScorer, "iforest": IForestScorer}


class WindowDetector(Detector):
    """Per limb: a scorer on that limb's trailing-window features, fitted on its intact training windows."""

    name = "window"
    config_class = WindowConfig
    scorer: str = "maha"

    @classmethod
    def quick_config(cls, seed: int = 0) -> WindowConfig:
        return WindowConfig(n_estimators=50, max_train_windows=10_000, seed=seed)

    def _n_feat(self) -> int:
        return n_features(self.config.features, self.channels_, len(self.limbs_))

    def _fit(self, train: list[TrialFeatures], val: list[TrialFeatures]) -> None:
        cfg = self.config
        fc = cfg.features
        xs: dict = {lb: [] for lb in self.limbs_}
        for f in train:
            X = window_features(f, fc, self.channels_, self.limbs_)
            intact = f.state == N_IDX
            for j, lb in enumerate(self.limbs_):
                m = f.limb_mask(lb) & intact & np.isfinite(X[:, j]).all(axis=1)
                xs[lb].append(X[m, j])
        self.scorers_ = {}
        for lb in self.limbs_:
            x = np.concatenate(xs[lb]) if xs[lb] else np.zeros((0, self._n_feat()))
            if len(x) < max(10, x.shape[1] + 2):
                raise ValueError(f"{self.name}: too few intact training windows of {lb.name} ({len(x)}); "
                                 f"the windows are {cfg.window_ticks} ticks long")
            x = x[subsample(len(x), cfg.max_train_windows, cfg.seed)]
            seed = derive_seed(cfg.seed, lb.code)
            self.scorers_[lb] = SCORERS[self.scorer](cfg, seed).fit(x)

    def score_trial(self, features: TrialFeatures) -> np.ndarray:
        f = features
        out = np.full((f.grid.n_ticks, len(ARRAY_ORDER)), np.nan)
        if not all(lb in f.grid.limbs for lb in self.limbs_):
            return out  # the cross-limb relations need every limb the model knows
        X = window_features(f, self.config.features, self.channels_, self.limbs_)
        for j, lb in enumerate(self.limbs_):
            m = f.limb_mask(lb) & np.isfinite(X[:, j]).all(axis=1)
            if m.any():
                out[m, lb.code] = self.scorers_[lb].score(X[m, j])
        return out

    def stream_scorer(self) -> _WindowDetStream:
        return _WindowDetStream(self)

    def _state(self) -> tuple[dict, dict[str, np.ndarray]]:
        meta, arrays = {"scorer": self.scorer}, {}
        for lb, sc in self.scorers_.items():
            m, a = sc.state()
            meta[lb.name] = m
            arrays.update({f"{lb.name}.{k}": v for k, v in a.items()})
        return meta, arrays

    def _load_state(self, meta: Mapping, arrays: Mapping[str, np.ndarray]) -> None:
        if meta.get("scorer") != self.scorer:
            raise ModelError(f"bundle.json: {self.name}: scorer {meta.get('scorer')!r}, expected {self.scorer!r}")
        d = self._n_feat()
        self.scorers_ = {}
        for lb in self.limbs_:
            sub = {k.split(".", 1)[1]: v for k, v in arrays.items() if k.startswith(lb.name + ".")}
            self.scorers_[lb] = SCORERS[self.scorer](self.config).load(meta.get(lb.name, {}), sub, d)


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
                out[lb.code] = self.det.scorers_[lb].score(X[j:j + 1])[0]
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

__all__ = ["SCORERS", "WindowConfig", "WindowDetector", "WindowIForestDetector", "WindowMahaDetector",
           "WindowPCADetector", "window_detector_class"]
