"""``dense16``: one autoencoder over all sixteen channels (four limbs x four signals) at one tick.

Input: the channels of every limb at tick ``t`` (a missing record held from that
limb's previous one for at most ``max_hold_ticks``), MinMax-scaled on the intact
training samples. MLP 16 -> 32 -> 16 -> 6 -> 16 -> 32 -> 16 (ReLU inside, linear
output), MSE, Adam, early stopping on the intact validation samples.

The score of limb ``L`` at ``t`` is the mean squared reconstruction error of
``L``'s four channels: the model sees how the four legs move together, and a limb
whose signals no longer fit the other three stands out.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from limbwatch.detect.base import Detector
from limbwatch.detect.estimator import MinMaxScaler, OutlierScorer
from limbwatch.detect.features import TrialFeatures
from limbwatch.detect.models._common import (
    JointTickStream,
    dense_forward,
    get_array,
    intact_motion_ticks,
    joint_inputs,
    joint_score_trial,
    subsample,
)
from limbwatch.detect.nn import seeded_module, train_module
from limbwatch.detect.threshold import ThresholdRule


@dataclass(frozen=True)
class Dense16Config:
    hidden_sizes: tuple[int, ...] = (32, 16, 6)
    epochs: int = 40
    batch_size: int = 512
    learning_rate: float = 2e-3
    early_stopping_patience_epochs: int = 5
    max_train_samples: int = 200_000
    max_hold_ticks: int = 3
    seed: int = 0
    torch_threads: int = 1

    def __post_init__(self) -> None:
        if not self.hidden_sizes or any(h < 1 for h in self.hidden_sizes):
            raise ValueError("hidden_sizes must be positive")
        if self.epochs < 1 or self.batch_size < 1 or self.learning_rate <= 0:
            raise ValueError("epochs and batch_size must be >= 1 and learning_rate > 0")

    def layer_sizes(self, d: int) -> list[int]:
        return _mirror(d, self.hidden_sizes)


def _mirror(d: int, hidden: tuple[int, ...]) -> list[int]:
    h = list(hidden)
    return [d, *h, *h[-2::-1], d]


class DenseAutoencoder(OutlierScorer):
    """An MLP autoencoder (ReLU inside, linear output) on MinMax-scaled features, trained with Adam
    and early stopping (:func:`limbwatch.detect.nn.train_module`). A scikit-learn outlier estimator:
    ``fit(X, X_val=None)`` (at most ``max_train_samples`` / ``max_val_samples``, seeded),
    ``reconstruction_errors(X)`` (n, D) squared errors, ``anomaly_score`` their mean."""

    def __init__(self, hidden_sizes: tuple[int, ...] = (32, 16, 6), epochs: int = 40, batch_size: int = 512,
                 learning_rate: float = 2e-3, early_stopping_patience_epochs: int = 5,
                 max_train_samples: int = 200_000, max_val_samples: int = 50_000, seed: int = 0,
                 torch_threads: int = 1, contamination: float | None = 0.1):
        self.hidden_sizes = hidden_sizes
        self.epochs = epochs
        self.batch_size = batch_size
        self.learning_rate = learning_rate
        self.early_stopping_patience_epochs = early_stopping_patience_epochs
        self.max_train_samples = max_train_samples
        self.max_val_samples = max_val_samples
        self.seed = seed
        self.torch_threads = torch_threads
        self.contamination = contamination

    def _fit(self, X: np.ndarray, X_val: np.ndarray | None = None) -> None:
        from torch import nn

        self.scaler_ = MinMaxScaler().fit(X)
        xt = self.scaler_(X[subsample(len(X), self.max_train_samples, self.seed)])
        xv = None if X_val is None or len(X_val) == 0 else self.scaler_(
            np.asarray(X_val)[subsample(len(X_val), self.max_val_samples, self.seed + 7)])
        sizes = _mirror(xt.shape[1], tuple(self.hidden_sizes))

        def factory():
            layers = []
            for k in range(len(sizes) - 1):
                layers.append(nn.Linear(sizes[k], sizes[k + 1]))
                if k < len(sizes) - 2:
                    layers.append(nn.ReLU())
            return nn.Sequential(*layers)

        module = seeded_module(factory, self.seed)
        res = train_module(module, xt, xv, epochs=self.epochs, batch_size=self.batch_size,
                           learning_rate=self.learning_rate, patience=self.early_stopping_patience_epochs,
                           seed=self.seed, threads=self.torch_threads)
        linear_ids = [i for i, m in enumerate(module) if isinstance(m, nn.Linear)]
        st = res["state"]
        self.layers_ = [(st[f"{i}.weight"].astype(np.float32), st[f"{i}.bias"].astype(np.float32))
                        for i in linear_ids]
        self.train_loss_, self.val_loss_ = res["train_loss"], res["val_loss"]
        self.best_epoch_ = int(res["best_epoch"])

    def reconstruction_errors(self, x: np.ndarray) -> np.ndarray:
        """(n, D) float32 squared reconstruction errors of raw samples (no validation)."""
        xs = self.scaler_(x)
        r = dense_forward(self.layers_, xs)
        return (r - xs) ** 2

    def _anomaly(self, x: np.ndarray) -> np.ndarray:
        return self.reconstruction_errors(x).mean(axis=1, dtype=np.float32).astype(np.float64)


class Dense16Detector(Detector):
    """One MLP autoencoder over all limbs' channels (:class:`DenseAutoencoder`); per-limb reconstruction error."""

    name = "dense16"
    config_class = Dense16Config
    reconstructs = False
    score_name = "reconstruction loss"
    score_unit = "MSE of the limb's MinMax-scaled channels, one model over 16"
    per_limb_models = False

    def __init__(self, config: Dense16Config | None = None, threshold_rule: ThresholdRule | None = None):
        super().__init__(config, threshold_rule)

    @classmethod
    def quick_config(cls, seed: int = 0) -> Dense16Config:
        return Dense16Config(epochs=15, max_train_samples=20_000, seed=seed)

    def _estimator(self) -> DenseAutoencoder:
        cfg = self.config
        return DenseAutoencoder(cfg.hidden_sizes, cfg.epochs, cfg.batch_size, cfg.learning_rate,
                                cfg.early_stopping_patience_epochs, cfg.max_train_samples, 50_000, cfg.seed,
                                cfg.torch_threads, contamination=None)

    # ------------------------------------------------------------------ fit
    def _collect(self, feats: list[TrialFeatures]) -> np.ndarray:
        xs = []
        for f in feats:
            x, ok, _ = joint_inputs(f, self.limbs_, self.channels_, self.config.max_hold_ticks)
            m = ok & intact_motion_ticks(f)
            xs.append(x[m])
        d = len(self.limbs_) * len(self.channels_)
        return np.concatenate(xs) if xs else np.zeros((0, d))

    def _fit(self, train: list[TrialFeatures], val: list[TrialFeatures]) -> None:
        xt = self._collect(train)
        if len(xt) < 2:
            raise ValueError("dense16 needs at least 2 intact training ticks with every limb present")
        xv = self._collect(val) if val else None
        self.estimator_ = self._estimator().fit(xt, X_val=xv)

    # ------------------------------------------------------------------ score
    def _limb_errors(self, x: np.ndarray) -> np.ndarray:
        """(n, L) per-limb mean squared error of raw joint inputs ``x`` (n, L*C)."""
        d = self.estimator_.reconstruction_errors(x)
        C = len(self.channels_)
        return d.reshape(len(x), len(self.limbs_), C).mean(axis=2, dtype=np.float32).astype(np.float64)

    def score_trial(self, features: TrialFeatures) -> np.ndarray:
        return joint_score_trial(self, features)

    def stream_scorer(self) -> JointTickStream:
        return JointTickStream(self)

    def training_history(self) -> dict:
        e = self.estimator_
        return {"all": {"train": list(e.train_loss_), "val": list(e.val_loss_)}}

    # ------------------------------------------------------------------ state
    def _state(self) -> tuple[dict, dict[str, np.ndarray]]:
        e = self.estimator_
        arrays = {"scaler.lo": e.scaler_.lo, "scaler.hi": e.scaler_.hi}
        for k, (w, b) in enumerate(e.layers_):
            arrays[f"layer{k}.weight"] = w
            arrays[f"layer{k}.bias"] = b
        meta = {"train_loss": e.train_loss_, "val_loss": e.val_loss_, "best_epoch": e.best_epoch_}
        return meta, arrays

    def _load_state(self, meta: Mapping, arrays: Mapping[str, np.ndarray]) -> None:
        d = len(self.limbs_) * len(self.channels_)
        sizes = self.config.layer_sizes(d)
        e = self._estimator()
        e.scaler_ = MinMaxScaler()._set(get_array(arrays, "scaler.lo", (d,), np.float64),
                                        get_array(arrays, "scaler.hi", (d,), np.float64))
        e.layers_ = [(get_array(arrays, f"layer{k}.weight", (sizes[k + 1], sizes[k])),
                      get_array(arrays, f"layer{k}.bias", (sizes[k + 1],))) for k in range(len(sizes) - 1)]
        e.train_loss_ = [float(v) for v in meta.get("train_loss", [])]
        e.val_loss_ = [float(v) for v in meta.get("val_loss", [])]
        e.best_epoch_ = int(meta.get("best_epoch", -1))
        e.n_features_in_ = d
        self.estimator_ = e
