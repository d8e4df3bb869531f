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
from limbwatch.detect.features import TrialFeatures
from limbwatch.detect.models._common import (
    JointTickStream,
    joint_score_trial,
    MinMax,
    dense_forward,
    get_array,
    intact_motion_ticks,
    joint_inputs,
    seeded_module,
    subsample,
    train_module,
)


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
        h = list(self.hidden_sizes)
        return [d, *h, *h[-2::-1], d]


class Dense16Detector(Detector):
    """One MLP autoencoder over all limbs' channels; per-limb reconstruction error."""

    name = "dense16"
    config_class = Dense16Config
    reconstructs = False
    score_name = "reconstruction loss"
    score_unit = "MSE of the limb's MinMax-scaled channels, one model over 16"
    per_limb_models = False

    @classmethod
    def quick_config(cls, seed: int = 0) -> Dense16Config:
        return Dense16Config(epochs=15, max_train_samples=20_000, seed=seed)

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
        import torch
        from torch import nn

        cfg = self.config
        xt = self._collect(train)
        if len(xt) < 2:
            raise ValueError("dense16 needs at least 2 intact training ticks with every limb present")
        xv = self._collect(val) if val else None
        self.scaler_ = MinMax.fit(xt)
        xt = self.scaler_(xt[subsample(len(xt), cfg.max_train_samples, cfg.seed)])
        xv = None if xv is None or len(xv) == 0 else self.scaler_(xv[subsample(len(xv), 50_000, cfg.seed + 7)])
        sizes = cfg.layer_sizes(xt.shape[1])

        def factory():
            layers = []
            for k in range(len(sizes) - 1):
                layers.append(nn.Linear(sizes[k], sizes[k + 1]))
                if k < len(sizes) - 2:
                    layers.append(nn.ReLU())
            return nn.Sequential(*layers)

        module = seeded_module(factory, cfg.seed)
        res = train_module(module, xt, xv, epochs=cfg.epochs, batch_size=cfg.batch_size,
                           learning_rate=cfg.learning_rate, patience=cfg.early_stopping_patience_epochs,
                           seed=cfg.seed, threads=cfg.torch_threads)
        linear_ids = [i for i, m in enumerate(module) if isinstance(m, torch.nn.Linear)]
        st = res["state"]
        self.layers_ = [(st[f"{i}.weight"].astype(np.float32), st[f"{i}.bias"].astype(np.float32))
                        for i in linear_ids]
        self.train_loss_, self.val_loss_ = res["train_loss"], res["val_loss"]
        self.best_epoch_ = int(res["best_epoch"])

    # ------------------------------------------------------------------ score
    def _limb_errors(self, x: np.ndarray) -> np.ndarray:
        """(n, L) per-limb mean squared error of raw joint inputs ``x`` (n, L*C)."""
        xs = self.scaler_(x)
        r = dense_forward(self.layers_, xs)
        d = (r - xs) ** 2
        C = len(self.channels_)
        return d.reshape(len(x), len(self.limbs_), C).mean(axis=2, dtype=np.float32).astype(np.float64)

    def score_trial(self, features: TrialFeatures) -> np.ndarray:
        return joint_score_trial(self, features)

    def stream_scorer(self) -> JointTickStream:
        return JointTickStream(self)

    def training_history(self) -> dict:
        return {"all": {"train": list(self.train_loss_), "val": list(self.val_loss_)}}

    # ------------------------------------------------------------------ state
    def _state(self) -> tuple[dict, dict[str, np.ndarray]]:
        arrays = {"scaler.lo": self.scaler_.lo, "scaler.hi": self.scaler_.hi}
        for k, (w, b) in enumerate(self.layers_):
            arrays[f"layer{k}.weight"] = w
            arrays[f"layer{k}.bias"] = b
        meta = {"train_loss": self.train_loss_, "val_loss": self.val_loss_, "best_epoch": self.best_epoch_}
        return meta, arrays

    def _load_state(self, meta: Mapping, arrays: Mapping[str, np.ndarray]) -> None:
        d = len(self.limbs_) * len(self.channels_)
        sizes = self.config.layer_sizes(d)
        self.scaler_ = MinMax(get_array(arrays, "scaler.lo", (d,), np.float64),
                              get_array(arrays, "scaler.hi", (d,), np.float64))
        self.layers_ = [(get_array(arrays, f"layer{k}.weight", (sizes[k + 1], sizes[k])),
                         get_array(arrays, f"layer{k}.bias", (sizes[k + 1],))) for k in range(len(sizes) - 1)]
        self.train_loss_ = [float(v) for v in meta.get("train_loss", [])]
        self.val_loss_ = [float(v) for v in meta.get("val_loss", [])]
        self.best_epoch_ = int(meta.get("best_epoch", -1))
