"""The peers a user would pick instead of limbwatch, as detectors on limbwatch's features.

Real installs of PyOD and river (the ``bench`` extra), not re-implementations: each
peer is a scikit-learn ``Pipeline`` (limbwatch's ``MinMaxScaler``, then the estimator) in
:class:`~limbwatch.detect.perlimb.PerLimbDetector`, the wrapper that turns any outlier
estimator into a limb detector, so that it sees exactly the samples limbwatch's models see
(per limb, in motion, the limb's channels scaled to [0, 1] on the intact training samples),
and gets its threshold by the same ``mean + x * std`` rule on the same splits. What is left
here: the peers' settings, the restarts of the PyOD AutoEncoder, and a scikit-learn face for
river's streaming HalfSpaceTrees.

Peers are benchmark-only: they are not registered and cannot be saved in a bundle.
Training sets are subsampled (``max_train_samples``, seeded) where a peer's fit
scales worse than linearly (OCSVM, LOF) or its scoring grows with the training set
(ECOD); the cap is printed with the results.

Each peer runs at its authors' recommended settings for data like these (PyOD's
defaults unless a setting below says otherwise, and why): :func:`peer_specs` holds
them, with the reason for each departure, and the benchmark prints them
(``BENCHMARKS.md``). The PyOD AutoEncoder gets the study model's shape and budget, so
that it is a fair peer of limbwatch's ``paper`` model: hidden ``[8, 4, 2]`` (PyOD
mirrors the encoder, so 4 -> 8 -> 4 -> 2 -> 4 -> 8 -> 4: a 2-unit bottleneck narrower
than the 4 inputs), 30 epochs, batch 512, and 8 restarts as ours does them (8 seeds
trained about 300 steps each, the lowest mean training reconstruction error goes on
to the 30 epochs).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from sklearn.base import BaseEstimator, clone
from sklearn.pipeline import make_pipeline

from limbwatch.detect.estimator import MinMaxScaler
from limbwatch.detect.perlimb import PerLimbDetector


@dataclass(frozen=True)
class PeerConfig:
    estimator: str = "IForest"
    params: tuple = ()  # (name, value) pairs passed to the estimator
    max_train_samples: int = 50_000
    seed: int = 0
    restarts: int = 1  # candidate seeds seed, seed+1, ...: each trained restart_steps, the best goes on
    restart_steps: int = 300  # as limbwatch's PaperConfig.init_steps


def _make_pyod(name: str, params: dict, seed: int):
    if name == "AutoEncoder":
        from pyod.models.auto_encoder import AutoEncoder as cls
        return cls(random_state=seed, verbose=0, **params)
    if name == "IForest":
        from pyod.models.iforest import IForest as cls
        return cls(random_state=seed, **params)
    if name == "OCSVM":
        from pyod.models.ocsvm import OCSVM as cls
        return cls(**params)
    if name == "LOF":
        from pyod.models.lof import LOF as cls
        return cls(novelty=True, **params)
    if name == "ECOD":
        from pyod.models.ecod import ECOD as cls
        return cls(**params)
    if name == "PCA":
        from pyod.models.pca import PCA as cls
        return cls(random_state=seed, **params)
    raise ValueError(f"unknown PyOD peer {name!r}")


class BestOfRestarts(BaseEstimator):
    """Restarts as limbwatch's paper model does them: each candidate seed ``random_state + k`` trains
    for about ``restart_steps`` Adam steps (whole epochs), the one with the lowest mean training
    reconstruction error goes on to the full epochs. PyOD rebuilds the network on fit(), so the
    winner is retrained from its own seed: the same initialisation and, seeded, the same first epochs."""

    def __init__(self, estimator=None, restarts: int = 8, restart_steps: int = 300):
        self.estimator = estimator
        self.restarts = restarts
        self.restart_steps = restart_steps

    def fit(self, X, y=None) -> BestOfRestarts:
        seed = int(self.estimator.random_state)
        steps_per_epoch = max(1, X.shape[0] // int(self.estimator.batch_size))
        short = max(1, -(-self.restart_steps // steps_per_epoch))
        losses = []
        for k in range(self.restarts):
            est = clone(self.estimator).set_params(random_state=seed + k, epoch_num=short).fit(X)
            losses.append(float(np.mean(est.decision_function(X))))
        self.seed_ = seed + int(np.argmin(losses))
        self.estimator_ = clone(self.estimator).set_params(random_state=self.seed_).fit(X)
        return self

    def decision_function(self, X) -> np.ndarray:
        return self.estimator_.decision_function(X)


class RiverHST(BaseEstimator):
    """river's HalfSpaceTrees, a streaming detector, with a scikit-learn face: ``fit`` is
    ``learn_one`` on the training samples in time order, ``decision_function`` is ``score_one`` per
    sample (higher = more anomalous; scoring does not learn, so the test is fair). Inputs in [0, 1]."""

    def __init__(self, n_trees: int = 10, height: int = 8, window_size: int = 250, seed: int = 0):
        self.n_trees = n_trees
        self.height = height
        self.window_size = window_size
        self.seed = seed

    def fit(self, X, y=None) -> RiverHST:
        from river.anomaly import HalfSpaceTrees

        self.hst_ = HalfSpaceTrees(seed=self.seed, limits={k: (0.0, 1.0) for k in range(X.shape[1])},
                                   n_trees=self.n_trees, height=self.height, window_size=self.window_size)
        for row in X:
            self.hst_.learn_one(dict(enumerate(row.tolist())))
        return self

    def decision_function(self, X) -> np.ndarray:
        return np.array([self.hst_.score_one(dict(enumerate(row.tolist()))) for row in X], dtype=np.float64)


def peer_estimator(cfg: PeerConfig):
    """The peer's estimator (unfitted), before the scaler."""
    params = dict(cfg.params)
    if cfg.estimator == "HalfSpaceTrees":
        return RiverHST(seed=cfg.seed, **params)
    est = _make_pyod(cfg.estimator, params, cfg.seed)
    if cfg.restarts > 1:
        return BestOfRestarts(est, cfg.restarts, cfg.restart_steps)
    return est


def peer_detector(label: str, cfg: PeerConfig) -> PerLimbDetector:
    """The peer as a limb detector: scaler + estimator per limb, scores read as ``decision_function``
    (higher = more outlying, PyOD's and river's convention), at most ``max_train_samples`` per limb."""
    det = PerLimbDetector(make_pipeline(MinMaxScaler(dtype="float64"), peer_estimator(cfg)),
                          score_with="decision_function", max_train_samples=cfg.max_train_samples,
                          random_state=cfg.seed)
    det.name = label
    return det


@dataclass(frozen=True)
class PeerSpec:
    label: str
    make: object  # () -> Detector
    note: str = ""
    kwargs: dict = field(default_factory=dict)

def peer_specs(seed: int, small: bool) -> list[PeerSpec]:
    """The peers of the benchmark, with the settings they run at."""
    cap_fast = 20_000 if small else 60_000
    cap_slow = 3_000 if small else 8_000
    # The study model's shape and budget (limbwatch.detect.autoencoder.PaperConfig: hidden (8, 4, 2), 30 epochs,
    # batch <= 512, 8 initialisations); PyOD's defaults for the rest (Adam lr 1e-3, weight decay 1e-5,
    # batch norm, dropout 0.2, standardised inputs). contamination only sets PyOD's own threshold, unused here.
    ae_params = (("hidden_neuron_list", [8, 4, 2]), ("epoch_num", 30), ("batch_size", 512))
    specs = [
        ("pyod.AutoEncoder", PeerConfig("AutoEncoder", ae_params, cap_fast, seed, restarts=8),
         "hidden [8, 4, 2] (4-8-4-2-4-8-4, bottleneck 2 < 4 inputs), 30 epochs, batch 512, 8 restarts of "
         "300 steps (the best goes on), as the study model; PyOD defaults otherwise (lr 1e-3, batch norm, "
         "dropout 0.2)"),
        ("pyod.IForest", PeerConfig("IForest", (("n_estimators", 100),), cap_fast, seed),
         "100 trees (PyOD default)"),
        ("pyod.OCSVM", PeerConfig("OCSVM", (("nu", 0.05),), cap_slow, seed),
         "rbf (PyOD default); nu 0.05 instead of 0.5: nu bounds the share of training outliers, and the "
         "training samples are all intact"),
        ("pyod.LOF", PeerConfig("LOF", (("n_neighbors", 20),), cap_slow, seed),
         "20 neighbours (PyOD default)"),
        ("pyod.ECOD", PeerConfig("ECOD", (), cap_fast, seed), "PyOD defaults"),
        ("pyod.PCA", PeerConfig("PCA", (), cap_fast, seed),
         "weighted projection distance (PyOD defaults)"),
        ("river.HalfSpaceTrees",
         PeerConfig("HalfSpaceTrees", (("n_trees", 10), ("height", 8), ("window_size", 250)),
                    5_000 if small else 20_000, seed), "10 trees, height 8, window 250 (river defaults), streaming"),
    ]
    return [PeerSpec(label, (lambda label=label, cfg=cfg: peer_detector(label, cfg)),
                     note="; ".join(x for x in (note, f"train cap {cfg.max_train_samples}/limb") if x))
            for label, cfg, note in specs]
