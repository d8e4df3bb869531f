"""Baselines on the same features: ``pca`` (linear reconstruction) and ``iforest`` (PyOD's IsolationForest).

``pca``: one PCA over all limbs' channels at a tick (standardised on the intact
training samples; the fewest components explaining ``variance_kept`` of the
variance); the score of limb ``L`` is the mean squared reconstruction error of its
standardised channels (published benchmarks find this often matches deep detectors).

``iforest``: per limb, PyOD's ``IForest`` (scikit-learn's IsolationForest) on that
limb's channels, fitted on its intact training samples (like the study's per-limb
models). The trees are stored as arrays (no pickle) and walked by limbwatch's compiled
kernels (:mod:`limbwatch.detect.models._forest_kernels`, batch and per tick; the NumPy
walk it replaced stays as ``score_numpy``): the score is
``2 ** (-mean path length / c(max_samples))``, scikit-learn's ``-score_samples`` to
rounding; higher = more anomalous.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from limbwatch.detect.base import Detector
from limbwatch.detect.estimator import OutlierScorer, principal_components, standardiser
from limbwatch.detect.features import TrialFeatures
from limbwatch.detect.models._common import (
    JointTickStream,
    get_array,
    intact_motion_ticks,
    joint_inputs,
    joint_score_trial,
    subsample,
)
from limbwatch.detect.perlimb import LimbDetector, PerLimbStream
from limbwatch.detect.threshold import ThresholdRule
from limbwatch.errors import ModelError
from limbwatch.limbs import ARRAY_ORDER
from limbwatch.seeding import derive_seed


# ---------------------------------------------------------------------------------------------- PCA
@dataclass(frozen=True)
class PCAConfig:
    variance_kept: float = 0.95
    max_components: int = 12
    max_train_samples: int = 200_000
    max_hold_ticks: int = 3
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0 < self.variance_kept <= 1 or self.max_components < 1:
            raise ValueError("need 0 < variance_kept <= 1 and max_components >= 1")


class PCAReconstruction(OutlierScorer):
    """PCA reconstruction error of standardised features: the fewest components explaining
    ``variance_kept`` of the variance (at most ``max_components``). A scikit-learn outlier estimator;
    ``reconstruction_errors(X)`` gives the squared error of every feature, ``anomaly_score`` their mean."""

    def __init__(self, variance_kept: float = 0.95, max_components: int = 12, min_std: float = 1e-12,
                 contamination: float | None = 0.1):
        self.variance_kept = variance_kept
        self.max_components = max_components
        self.min_std = min_std
        self.contamination = contamination

    def _fit(self, X: np.ndarray) -> None:
        self.mean_, self.scale_ = standardiser(X, self.min_std)
        z = (X - self.mean_) * self.scale_
        self.components_, s = principal_components(z, self.variance_kept, self.max_components)
        k = len(self.components_)
        var = s**2 / max(len(z) - 1, 1)
        self.explained_variance_ratio_ = (var / var.sum())[:k] if var.sum() > 0 else np.zeros(k)

    def reconstruction_errors(self, x: np.ndarray) -> np.ndarray:
        """(n, D) squared reconstruction error of each standardised feature (no validation)."""
        z = (x - self.mean_) * self.scale_
        r = (z @ self.components_.T) @ self.components_
        return (r - z) ** 2

    def _anomaly(self, x: np.ndarray) -> np.ndarray:
        return self.reconstruction_errors(x).mean(axis=1)


class PCADetector(Detector):
    """PCA reconstruction over all limbs' channels (:class:`PCAReconstruction`); per-limb reconstruction error."""

    name = "pca"
    config_class = PCAConfig
    score_name = "PCA reconstruction error"
    score_unit = "MSE of the limb's standardised channels"
    per_limb_models = False

    def __init__(self, config: PCAConfig | None = None, threshold_rule: ThresholdRule | None = None):
        super().__init__(config, threshold_rule)

    def _fit(self, train: list[TrialFeatures], val: list[TrialFeatures]) -> None:
        cfg = self.config
        xs = []
        for f in train:
            x, ok, _ = joint_inputs(f, self.limbs_, self.channels_, cfg.max_hold_ticks)
            xs.append(x[ok & intact_motion_ticks(f)])
        x = np.concatenate(xs) if xs else np.zeros((0, 1))
        if len(x) < 3:
            raise ValueError("pca needs intact training ticks with every limb present")
        x = x[subsample(len(x), cfg.max_train_samples, cfg.seed)]
        self.estimator_ = PCAReconstruction(cfg.variance_kept, cfg.max_components, contamination=None).fit(x)

    def _limb_errors(self, x: np.ndarray) -> np.ndarray:
        d = self.estimator_.reconstruction_errors(x)
        return d.reshape(len(x), len(self.limbs_), len(self.channels_)).mean(axis=2)

    def score_trial(self, features: TrialFeatures) -> np.ndarray:
        return joint_score_trial(self, features)

    def stream_scorer(self) -> JointTickStream:
        return JointTickStream(self)

    def _state(self) -> tuple[dict, dict[str, np.ndarray]]:
        e = self.estimator_
        return ({"n_components": int(e.components_.shape[0]),
                 "explained_variance_ratio": [float(v) for v in e.explained_variance_ratio_]},
                {"mean": e.mean_, "scale": e.scale_, "components": e.components_})

    def _load_state(self, meta: Mapping, arrays: Mapping[str, np.ndarray]) -> None:
        d = len(self.limbs_) * len(self.channels_)
        try:
            k = int(meta["n_components"])
        except (KeyError, TypeError, ValueError):
            raise ModelError("bundle.json: pca: n_components missing") from None
        e = PCAReconstruction(self.config.variance_kept, self.config.max_components, contamination=None)
        e.mean_ = get_array(arrays, "mean", (d,), np.float64)
        e.scale_ = get_array(arrays, "scale", (d,), np.float64)
        e.components_ = get_array(arrays, "components", (k, d), np.float64)
        e.explained_variance_ratio_ = np.asarray(meta.get("explained_variance_ratio", [0.0] * k), float)
        e.n_features_in_ = d
        self.estimator_ = e


@dataclass(frozen=True)
class IForestConfig:
    n_estimators: int = 100
    max_samples: int = 256
    max_train_samples: int = 100_000
    seed: int = 0


def _c(n: np.ndarray) -> np.ndarray:
    """Average path length of an unsuccessful BST search among ``n`` points (scikit-learn's)."""
    n = np.asarray(n, dtype=np.float64)
    out = np.zeros_like(n)
    out[n == 2] = 1.0
    big = n > 2
    out[big] = 2.0 * (np.log(n[big] - 1.0) + np.euler_gamma) - 2.0 * (n[big] - 1.0) / n[big]
    return out


class _Forest:
    """Isolation trees as padded arrays (n_trees, n_nodes); leaves have feature -1."""

    def __init__(self, feature, threshold, left, right, leaf_adj, max_samples):
        self.feature = np.ascontiguousarray(feature, dtype=np.int32)
        self.threshold = np.ascontiguousarray(threshold, dtype=np.float64)
        self.left = np.ascontiguousarray(left, dtype=np.int32)
        self.right = np.ascontiguousarray(right, dtype=np.int32)
        self.leaf_adj = np.ascontiguousarray(leaf_adj, dtype=np.float64)
        self.max_samples = int(max_samples)
        self.denom = float(_c(np.array([self.max_samples]))[0])
        self.depth_cap = int(feature.shape[1])
        from limbwatch.detect.models._forest_kernels import MAX_FEATURES, MAX_LEVEL_DEPTH, MAX_NODES, tree_depth

        # the compiled scorers' walks (derived, not stored): level order up to MAX_LEVEL_DEPTH (the
        # default forests), else the branch-free node walk
        if self.feature.shape[1] > MAX_NODES or int(self.feature.max(initial=-1)) >= MAX_FEATURES:
            raise ModelError(f"iforest: trees of {self.feature.shape[1]} nodes over features up to "
                             f"{int(self.feature.max(initial=-1))}: more than the packed walk holds")
        self.max_depth = int(tree_depth(self.feature, self.left, self.right))
        self.levels_ = self.levels(self.max_depth) if self.max_depth <= MAX_LEVEL_DEPTH else None
        self._walk: tuple | None = None

    def levels(self, depth: int) -> tuple:
        """(th, ft, lv, depth): the level-order rows of the trees as complete trees of ``depth`` (at least
        :attr:`max_depth`; :func:`~limbwatch.detect.models._forest_kernels.prepare_levels`)."""
        from limbwatch.detect.models._forest_kernels import prepare_levels

        if depth < self.max_depth:
            raise ValueError(f"trees of depth {self.max_depth} do not fit in {depth} levels")
        return prepare_levels(self.feature, self.threshold, self.left, self.right, self.leaf_adj, depth)

    @property
    def walk_(self) -> tuple:
        """(rec, leaf_value, max_depth): the branch-free node walk (trees deeper than the level-order limit)."""
        if self._walk is None:
            from limbwatch.detect.models._forest_kernels import prepare

            self._walk = prepare(self.feature, self.threshold, self.left, self.right, self.leaf_adj)
        return self._walk

    @classmethod
    def from_sklearn(cls, iso) -> _Forest:
        trees = iso.estimators_
        feats = iso.estimators_features_
        n_nodes = max(t.tree_.node_count for t in trees)
        nt = len(trees)
        feature = np.full((nt, n_nodes), -1, np.int32)
        threshold = np.zeros((nt, n_nodes), np.float64)
        left = np.zeros((nt, n_nodes), np.int32)
        right = np.zeros((nt, n_nodes), np.int32)
        leaf_adj = np.zeros((nt, n_nodes), np.float64)
        for i, (t, fmap) in enumerate(zip(trees, feats, strict=True)):
            tr = t.tree_
            m = tr.node_count
            leaf = tr.children_left == -1
            feature[i, :m] = np.where(leaf, -1, np.asarray(fmap)[np.maximum(tr.feature, 0)])
            threshold[i, :m] = tr.threshold
            left[i, :m] = np.where(leaf, 0, tr.children_left)
            right[i, :m] = np.where(leaf, 0, tr.children_right)
            leaf_adj[i, :m] = np.where(leaf, _c(tr.n_node_samples), 0.0)
        return cls(feature, threshold, left, right, leaf_adj, iso.max_samples_)

    def score(self, x: np.ndarray) -> np.ndarray:
        """(n,) ``2 ** (-E[h(x)] / c(max_samples))`` for samples ``x`` (n, F): the compiled walk
        (:func:`~limbwatch.detect.models._forest_kernels.level_forest_scores`, or
        :func:`~limbwatch.detect.models._forest_kernels.forest_scores` for deep trees), one sample
        down one tree at a time; the same scores as :meth:`score_numpy`."""
        from limbwatch.detect.models._forest_kernels import forest_scores, level_forest_scores

        x = np.ascontiguousarray(x, dtype=np.float32)  # scikit-learn's trees compare float32 inputs
        if x.ndim != 2:
            raise ValueError(f"expected samples (n, F), got shape {x.shape}")
        out = np.empty(x.shape[0])
        if x.shape[0]:
            if self.levels_ is not None:
                level_forest_scores(x, *self.levels_, self.denom, out)
            else:
                forest_scores(x, *self.walk_, self.denom, out)
        return out

    def score_numpy(self, x: np.ndarray) -> np.ndarray:
        """The NumPy walk (all samples down all trees level by level): the reference :meth:`score`
        is tested and benchmarked against."""
        x = np.asarray(x, dtype=np.float32)  # scikit-learn's trees compare float32 inputs
        n = x.shape[0]
        nt = self.feature.shape[0]
        node = np.zeros((nt, n), np.int32)
        depth = np.zeros((nt, n), np.float64)
        rows = np.arange(nt)[:, None]
        cols = np.broadcast_to(np.arange(n)[None, :], (nt, n))
        for _ in range(self.depth_cap):
            f = self.feature[rows, node]
            inner = f >= 0
            if not inner.any():
                break
            xv = x[cols, np.maximum(f, 0)]
            go_left = xv <= self.threshold[rows, node]
            nxt = np.where(go_left, self.left[rows, node], self.right[rows, node])
            node = np.where(inner, nxt, node)
            depth += inner
        depth += self.leaf_adj[rows, node]
        return 2.0 ** (-depth.mean(axis=0) / self.denom)


class IsolationForestScorer(OutlierScorer):
    """PyOD's ``IForest`` (scikit-learn's IsolationForest) fitted, its trees kept as arrays
    (:class:`_Forest`, no pickle) and walked by the compiled kernels. A scikit-learn outlier
    estimator; ``anomaly_score`` is ``2 ** (-mean path length / c(max_samples))``."""

    name = "iforest"
    score_name = "isolation score"
    score_unit = "2^(-mean path length / c), 0 to 1"
    _PARTS = (("feature", np.int32), ("threshold", np.float64), ("left", np.int32), ("right", np.int32),
              ("leaf_adj", np.float64))

    def __init__(self, n_estimators: int = 100, max_samples: int = 256, random_state: int | None = 0,
                 contamination: float | None = 0.1):
        self.n_estimators = n_estimators
        self.max_samples = max_samples
        self.random_state = random_state
        self.contamination = contamination

    def _fit(self, X: np.ndarray) -> None:
        from pyod.models.iforest import IForest

        clf = IForest(n_estimators=self.n_estimators, max_samples=min(self.max_samples, len(X)),
                      random_state=self.random_state, n_jobs=1).fit(X)
        self.forest_ = _Forest.from_sklearn(clf.detector_)

    def _anomaly(self, x: np.ndarray) -> np.ndarray:
        return self.forest_.score(x)

    def state(self) -> tuple[dict, dict]:
        fo = self.forest_
        return ({"max_samples": fo.max_samples, "shape": list(fo.feature.shape)},
                {k: getattr(fo, k) for k, _ in self._PARTS})

    def load(self, meta: Mapping, arrays: Mapping, d: int, where: str = "iforest") -> IsolationForestScorer:
        try:
            shape = tuple(int(v) for v in meta["shape"])
            ms = int(meta["max_samples"])
        except (KeyError, TypeError, ValueError):
            raise ModelError(f"bundle.json: {where}: the forest's metadata is missing") from None
        p = {k: get_array(arrays, k, shape, dt) for k, dt in self._PARTS}
        if p["feature"].max() >= d or max(p["left"].max(), p["right"].max()) >= shape[1] \
                or min(p["left"].min(), p["right"].min()) < 0:
            raise ModelError(f"weights: {where}: the trees index outside their arrays")
        self.forest_ = _Forest(p["feature"], p["threshold"], p["left"], p["right"], p["leaf_adj"], ms)
        self.n_features_in_ = int(d)
        return self


class IForestDetector(LimbDetector):
    """Per-limb isolation forests (:class:`IsolationForestScorer`), scored by the compiled walk."""

    name = "iforest"
    config_class = IForestConfig
    score_name = "isolation score"
    score_unit = "2^(-mean path length / c), 0 to 1"

    def __init__(self, config: IForestConfig | None = None, threshold_rule: ThresholdRule | None = None):
        super().__init__(config, threshold_rule)

    @classmethod
    def quick_config(cls, seed: int = 0) -> IForestConfig:
        return IForestConfig(n_estimators=50, max_train_samples=20_000, seed=seed)

    def _limb_estimator(self, limb) -> IsolationForestScorer:
        cfg = self.config
        return IsolationForestScorer(cfg.n_estimators, cfg.max_samples, derive_seed(cfg.seed, limb.code),
                                     contamination=None)

    def _max_train_samples(self) -> tuple[int, int]:
        return self.config.max_train_samples, self.config.seed

    @property
    def forests_(self) -> dict:
        return {lb: est.forest_ for lb, est in self.estimators_.items()}

    def stream_scorer(self) -> _ForestStream:
        return _ForestStream(self.forests_)

    def _state(self) -> tuple[dict, dict[str, np.ndarray]]:
        meta, arrays = {}, {}
        for lb, est in self.estimators_.items():
            m, a = est.state()
            meta[lb.name] = m
            arrays.update({f"{lb.name}.{k}": v for k, v in a.items()})
        return meta, arrays

    def _load_state(self, meta: Mapping, arrays: Mapping[str, np.ndarray]) -> None:
        self.estimators_ = {}
        for lb in self.limbs_:
            sub = {k.split(".", 1)[1]: v for k, v in arrays.items() if k.startswith(lb.name + ".")}
            self.estimators_[lb] = IsolationForestScorer(contamination=None).load(
                meta.get(lb.name, {}), sub, len(self.channels_), where=f"iforest: {lb.name}")


class _ForestStream:
    """Per-tick scoring of :class:`IForestDetector`: the four limbs' forests traversed in one pass."""

    def __init__(self, forests: Mapping, walk: str = "auto"):
        """``walk``: ``auto`` (level order when every forest fits in it, else the node walk) or ``node`` (the
        node walk always: the state before issue 14's tail fix, for the benchmark)."""
        if walk not in ("auto", "node"):
            raise ValueError(f"walk must be 'auto' or 'node', not {walk!r}")
        self.codes = [lb.code for lb in forests]
        fs = list(forests.values())
        n_nodes = max(f.feature.shape[1] for f in fs)

        def stack(name, fill):
            return np.concatenate([np.pad(getattr(f, name), ((0, 0), (0, n_nodes - f.feature.shape[1])),
                                          constant_values=fill) for f in fs])
        self.feature = stack("feature", -1)
        self.threshold = stack("threshold", 0.0)
        self.left = stack("left", 0)
        self.right = stack("right", 0)
        self.leaf_adj = stack("leaf_adj", 0.0)
        self.owner = np.concatenate([np.full(f.feature.shape[0], i) for i, f in enumerate(fs)])
        self.n_trees = np.array([f.feature.shape[0] for f in fs])
        self.denom = np.array([f.denom for f in fs])
        self.rows = np.arange(self.feature.shape[0])

        from limbwatch.detect.models._forest_kernels import MAX_LEVEL_DEPTH, level_stacked_scores, stacked_scores

        depth = max(f.max_depth for f in fs)
        if depth <= MAX_LEVEL_DEPTH and walk == "auto":
            # the level-order walk (issue 14): the forests' rows stacked, each as complete trees of the
            # deepest forest's depth (a shallower forest's leaves fill the levels below them)
            rows = [f.levels_ if f.levels_[3] == depth else f.levels(depth) for f in fs]
            ft_dtype = np.result_type(*(r[1].dtype for r in rows))
            self._walk = (np.ascontiguousarray(np.concatenate([r[0] for r in rows])),
                          np.ascontiguousarray(np.concatenate([r[1] for r in rows]).astype(ft_dtype)),
                          np.ascontiguousarray(np.concatenate([r[2] for r in rows])), depth)
            self._kernel = level_stacked_scores
        else:
            # the node walk: the forests' packed records stacked (padded to the widest; a padding
            # node is never reached)
            walks = [f.walk_ for f in fs]

            def stack_walk(k):
                parts = []
                for w in walks:
                    a = w[k]
                    pad = [(0, 0), (0, n_nodes - a.shape[1])] + [(0, 0)] * (a.ndim - 2)
                    parts.append(np.pad(a, pad))
                return np.ascontiguousarray(np.concatenate(parts))
            self._walk = (stack_walk(0), stack_walk(1), max(w[2] for w in walks))
            self._kernel = stacked_scores
        self._codes = np.asarray(self.codes, dtype=np.int64)
        self._tree_start = np.concatenate([[0], np.cumsum(self.n_trees)[:-1]]).astype(np.int64)
        self._n_trees = self.n_trees.astype(np.int64)
        self._denom = np.asarray(self.denom, dtype=np.float64)
        self._nan = np.full(len(ARRAY_ORDER), np.nan)

    def reset(self) -> None:
        pass

    def score(self, values: np.ndarray, present: np.ndarray, gate: bool) -> np.ndarray:
        """(4,) scores of the present limbs of one tick (NaN elsewhere, and all NaN when not ``gate``)."""
        if not gate:
            return self._nan.copy()
        out = np.empty(len(ARRAY_ORDER))
        self._kernel(np.asarray(values, dtype=np.float64), np.asarray(present, dtype=np.bool_), self._codes,
                     self._tree_start, self._n_trees, *self._walk, self._denom, out)
        return out

    def score_numpy(self, values: np.ndarray, present: np.ndarray, gate: bool) -> np.ndarray:
        """The NumPy walk (all trees level by level): the reference :meth:`score` is tested against."""
        out = np.full(len(ARRAY_ORDER), np.nan)
        if not gate or not present[self.codes].any():
            return out
        x = np.asarray(values[self.codes], dtype=np.float32)  # (k, C)
        x = np.where(np.isfinite(x), x, 0.0).astype(np.float32)
        node = np.zeros(self.feature.shape[0], np.int64)
        depth = np.zeros(self.feature.shape[0])
        xr = x[self.owner]  # (rows, C)
        for _ in range(self.feature.shape[1]):
            f = self.feature[self.rows, node]
            inner = f >= 0
            if not inner.any():
                break
            xv = xr[self.rows, np.maximum(f, 0)]
            nxt = np.where(xv <= self.threshold[self.rows, node], self.left[self.rows, node],
                           self.right[self.rows, node])
            node = np.where(inner, nxt, node)
            depth += inner
        depth += self.leaf_adj[self.rows, node]
        mean = np.bincount(self.owner, weights=depth, minlength=len(self.codes)) / self.n_trees
        sc = 2.0 ** (-mean / self.denom)
        for i, c in enumerate(self.codes):
            if present[c]:
                out[c] = sc[i]
        return out


#: the public name is :class:`limbwatch.detect.perlimb.PerLimbStream` (this alias stays for diagnose/)
