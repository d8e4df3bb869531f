"""The peers a user would pick instead of limbwatch, as detectors on limbwatch's features.

Real installs of PyOD and river (the ``bench`` extra), not re-implementations: each
peer is wrapped in the :class:`~limbwatch.detect.base.Detector` interface so that it
sees exactly the samples limbwatch's models see (per limb, in motion, the limb's
channels scaled to [0, 1] by a MinMaxScaler fitted on the intact training samples),
and gets its threshold by the same ``mean + x * std`` rule on the same splits.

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

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from limbwatch.detect.base import Detector
from limbwatch.detect.features import TrialFeatures, channel_indices, pool_limb
from limbwatch.errors import ModelError
from limbwatch.limbs import ARRAY_ORDER, Limb


@dataclass(frozen=True)
class PeerConfig:
    estimator: str = "IForest"
    params: tuple = ()  # (name, value) pairs passed to the estimator
    max_train_samples: int = 50_000
    seed: int = 0
    restarts: int = 1  # candidate seeds seed, seed+1, ...: each trained restart_steps, the best goes on
    restart_steps: int = 300  # as limbwatch's PaperConfig.init_steps


def _make_pyod(name: str, params: Mapping, seed: int):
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


class _PerLimbPeer(Detector):
    """Shared: per-limb scaler + one estimator per limb; subclasses fit/score the estimator."""

    config_class = PeerConfig

    def _fit(self, train: list[TrialFeatures], val: list[TrialFeatures]) -> None:
        rng = np.random.default_rng(self.config.seed)
        self.lo_: dict[Limb, np.ndarray] = {}
        self.span_: dict[Limb, np.ndarray] = {}
        self.models_: dict[Limb, object] = {}
        self.n_train_: dict[Limb, int] = {}
        for limb in self.limbs_:
            pool = pool_limb(train, limb, self.channels_)
            x = pool.values[pool.intact]
            if x.shape[0] > self.config.max_train_samples:
                x = x[np.sort(rng.choice(x.shape[0], self.config.max_train_samples, replace=False))]
            lo, hi = x.min(axis=0), x.max(axis=0)
            span = np.where(hi > lo, hi - lo, 1.0)
            self.lo_[limb], self.span_[limb] = lo, span
            self.n_train_[limb] = int(x.shape[0])
            self.models_[limb] = self._fit_one((x - lo) / span, limb)

    def score_trial(self, features: TrialFeatures) -> np.ndarray:
        out = np.full((features.grid.n_ticks, len(ARRAY_ORDER)), np.nan)
        idx = channel_indices(features.grid, self.channels_, where=features.name)
        for limb in self.limbs_:
            m = features.limb_mask(limb)
            if not m.any():
                continue
            x = features.grid.values[m, features.grid.limb_index(limb)][:, idx]
            x = (x - self.lo_[limb]) / self.span_[limb]
            out[m, limb.code] = self._score_one_limb(self.models_[limb], x)
        return out

    def _state(self):
        raise ModelError(f"{self.name} is a benchmark peer; it cannot be saved in a bundle")

    def _load_state(self, meta, arrays):
        raise ModelError(f"{self.name} is a benchmark peer; it cannot be loaded from a bundle")


class PyODPeer(_PerLimbPeer):
    """One PyOD estimator per limb; the score is its ``decision_function`` (higher = more outlying)."""

    def __init__(self, config: PeerConfig | None = None, threshold_rule=None):
        super().__init__(config, threshold_rule)
        self.name = f"pyod.{self.config.estimator}"

    def _fit_one(self, x: np.ndarray, limb: Limb):
        params = dict(self.config.params)
        seed = self.config.seed
        if self.config.restarts > 1:
            # Restarts as limbwatch's paper model does them: each candidate initialisation trains for about
            # restart_steps Adam steps (whole epochs), the one with the lowest mean training reconstruction
            # error goes on to the full epochs. PyOD rebuilds the network on fit(), so the winner is
            # retrained from its own seed: the same initialisation and, seeded, the same first epochs.
            steps_per_epoch = max(1, x.shape[0] // int(params.get("batch_size", 32)))
            short = dict(params, epoch_num=max(1, -(-self.config.restart_steps // steps_per_epoch)))
            losses = []
            for k in range(self.config.restarts):
                est = _make_pyod(self.config.estimator, short, seed + k)
                est.fit(x)
                losses.append(float(np.mean(est.decision_function(x))))
            seed = seed + int(np.argmin(losses))
        est = _make_pyod(self.config.estimator, params, seed)
        est.fit(x)
        return est

    def _score_one_limb(self, est, x: np.ndarray) -> np.ndarray:
        return np.asarray(est.decision_function(x), dtype=np.float64)


class RiverHSTPeer(_PerLimbPeer):
    """river's HalfSpaceTrees, a streaming detector: ``learn_one`` on the training samples in
    time order, then ``score_one`` per sample (scoring does not learn, so the test is fair)."""

    name = "river.HalfSpaceTrees"

    def _fit_one(self, x: np.ndarray, limb: Limb):
        from river.anomaly import HalfSpaceTrees

        p = dict(self.config.params)
        hst = HalfSpaceTrees(seed=self.config.seed, limits={k: (0.0, 1.0) for k in range(x.shape[1])}, **p)
        for row in x:
            hst.learn_one(dict(enumerate(row.tolist())))
        return hst

    def _score_one_limb(self, hst, x: np.ndarray) -> np.ndarray:
        return np.array([hst.score_one(dict(enumerate(row.tolist()))) for row in x], dtype=np.float64)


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
        ("pyod.AutoEncoder", PyODPeer, PeerConfig("AutoEncoder", ae_params, cap_fast, seed, restarts=8),
         "hidden [8, 4, 2] (4-8-4-2-4-8-4, bottleneck 2 < 4 inputs), 30 epochs, batch 512, 8 restarts of "
         "300 steps (the best goes on), as the study model; PyOD defaults otherwise (lr 1e-3, batch norm, "
         "dropout 0.2)"),
        ("pyod.IForest", PyODPeer, PeerConfig("IForest", (("n_estimators", 100),), cap_fast, seed),
         "100 trees (PyOD default)"),
        ("pyod.OCSVM", PyODPeer, PeerConfig("OCSVM", (("nu", 0.05),), cap_slow, seed),
         "rbf (PyOD default); nu 0.05 instead of 0.5: nu bounds the share of training outliers, and the "
         "training samples are all intact"),
        ("pyod.LOF", PyODPeer, PeerConfig("LOF", (("n_neighbors", 20),), cap_slow, seed),
         "20 neighbours (PyOD default)"),
        ("pyod.ECOD", PyODPeer, PeerConfig("ECOD", (), cap_fast, seed), "PyOD defaults"),
        ("pyod.PCA", PyODPeer, PeerConfig("PCA", (), cap_fast, seed),
         "weighted projection distance (PyOD defaults)"),
        ("river.HalfSpaceTrees", RiverHSTPeer,
         PeerConfig("HalfSpaceTrees", (("n_trees", 10), ("height", 8), ("window_size", 250)),
                    5_000 if small else 20_000, seed), "10 trees, height 8, window 250 (river defaults), streaming"),
    ]
    return [PeerSpec(label, (lambda c=cls, cfg=cfg: c(cfg)),
                     note="; ".join(x for x in (note, f"train cap {cfg.max_train_samples}/limb") if x))
            for label, cls, cfg, note in specs]
