"""``conv1d``: a causal windowed 1-D convolutional autoencoder over all limbs' channels.

Input at tick ``t``: the window of the last ``window_ticks`` ticks (``t`` included;
default 24 = 0.4 s at 60 Hz, about one hop) of all sixteen channels, each limb's
missing records held for at most ``max_hold_ticks``, MinMax-scaled per channel on
the intact training samples. Encoder: two strided ``Conv1d`` layers (ReLU) then a
dense bottleneck; decoder: dense layers to the whole window. MSE, Adam, early
stopping on intact validation windows.

The score of limb ``L`` at ``t`` is the mean squared reconstruction error of
``L``'s channels over the last ``score_last_ticks`` ticks of the window. Causal:
the score at ``t`` uses samples at or before ``t`` only, so it runs online with a
ring buffer (:meth:`Conv1dDetector.stream_scorer`). Scoring is NumPy (im2col).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from limbwatch.detect.base import Detector
from limbwatch.detect.estimator import MinMaxScaler, OutlierScorer
from limbwatch.detect.features import TrialFeatures
from limbwatch.detect.models._common import (
    TickBuffer,
    dense_forward,
    get_array,
    intact_motion_ticks,
    joint_inputs,
    subsample,
)
from limbwatch.detect.nn import seeded_module, train_module
from limbwatch.detect.threshold import ThresholdRule
from limbwatch.limbs import ARRAY_ORDER


@dataclass(frozen=True)
class Conv1dConfig:
    window_ticks: int = 24
    score_last_ticks: int = 6
    conv_channels: tuple[int, ...] = (32, 32)
    kernel_size: int = 5
    stride: int = 2
    latent_size: int = 16
    decoder_hidden: int = 64
    epochs: int = 25
    batch_size: int = 256
    learning_rate: float = 2e-3
    early_stopping_patience_epochs: int = 4
    max_train_windows: int = 60_000
    max_hold_ticks: int = 3
    seed: int = 0
    torch_threads: int = 1

    def __post_init__(self) -> None:
        if self.window_ticks < 4 or not 1 <= self.score_last_ticks <= self.window_ticks:
            raise ValueError("need window_ticks >= 4 and 1 <= score_last_ticks <= window_ticks")
        if self.kernel_size < 1 or self.stride < 1 or not self.conv_channels:
            raise ValueError("kernel_size, stride and conv_channels must be positive")
        if self.conv_lengths()[-1] < 1:
            raise ValueError("the window is too short for the convolutions")

    def conv_lengths(self) -> list[int]:
        n = [self.window_ticks]
        for _ in self.conv_channels:
            n.append((n[-1] - self.kernel_size) // self.stride + 1)
        return n


def _windows(x: np.ndarray, w: int, ends: np.ndarray) -> np.ndarray:
    """(n, w, D) windows of ``x`` (T, D) ending at the ticks ``ends`` (each >= w - 1)."""
    idx = ends[:, None] - (w - 1) + np.arange(w)[None, :]
    return x[idx]


def _valid_ends(ok: np.ndarray, w: int) -> np.ndarray:
    """(T,) True where the ``w`` ticks ending there are all available."""
    T = ok.size
    if T < w:
        return np.zeros(T, dtype=bool)
    c = np.concatenate([[0], np.cumsum(~ok)])
    out = np.zeros(T, dtype=bool)
    out[w - 1:] = (c[w:] - c[:T - w + 1]) == 0
    return out


class Conv1dAutoencoder(OutlierScorer):
    """A 1-D convolutional autoencoder of windows: two strided ``Conv1d`` layers (ReLU), a dense
    bottleneck, dense layers back to the whole window; MSE, Adam, early stopping
    (:func:`limbwatch.detect.nn.train_module`). A scikit-learn outlier estimator over flattened
    windows: ``X`` (n, window_ticks * D), each row a window of D channels, tick-major, already
    scaled. ``reconstruct_windows(xw (n, W, D))`` is the NumPy forward pass (im2col);
    ``anomaly_score`` the mean squared error over the window."""

    def __init__(self, window_ticks: int = 24, conv_channels: tuple[int, ...] = (32, 32), kernel_size: int = 5,
                 stride: int = 2, latent_size: int = 16, decoder_hidden: int = 64, epochs: int = 25,
                 batch_size: int = 256, learning_rate: float = 2e-3, early_stopping_patience_epochs: int = 4,
                 seed: int = 0, torch_threads: int = 1, contamination: float | None = 0.1):
        self.window_ticks = window_ticks
        self.conv_channels = conv_channels
        self.kernel_size = kernel_size
        self.stride = stride
        self.latent_size = latent_size
        self.decoder_hidden = decoder_hidden
        self.epochs = epochs
        self.batch_size = batch_size
        self.learning_rate = learning_rate
        self.early_stopping_patience_epochs = early_stopping_patience_epochs
        self.seed = seed
        self.torch_threads = torch_threads
        self.contamination = contamination

    def _lengths(self) -> list[int]:
        n = [self.window_ticks]
        for _ in self.conv_channels:
            n.append((n[-1] - self.kernel_size) // self.stride + 1)
        return n

    def _windows(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, dtype=np.float32)
        if X.ndim == 3:
            return X
        W = self.window_ticks
        if X.shape[1] % W or self._lengths()[-1] < 1:
            raise ValueError(f"{X.shape[1]} features are not windows of {W} ticks the convolutions fit in")
        return X.reshape(len(X), W, X.shape[1] // W)

    def _fit(self, X: np.ndarray, X_val: np.ndarray | None = None) -> None:
        import torch
        from torch import nn

        wt = self._windows(X)
        wv = None if X_val is None else self._windows(X_val)
        d, W, lens = wt.shape[2], self.window_ticks, self._lengths()
        conv_channels, k, stride = tuple(self.conv_channels), self.kernel_size, self.stride
        latent, hidden = self.latent_size, self.decoder_hidden

        class Net(nn.Module):
            def __init__(self):
                super().__init__()
                convs, c_in = [], d
                for c in conv_channels:
                    convs.append(nn.Conv1d(c_in, c, k, stride=stride))
                    c_in = c
                self.convs = nn.ModuleList(convs)
                self.enc = nn.Linear(c_in * lens[-1], latent)
                self.dec1 = nn.Linear(latent, hidden)
                self.dec2 = nn.Linear(hidden, d * W)

            def forward(self, x):  # x: (N, W, D)
                h = x.transpose(1, 2)
                for conv in self.convs:
                    h = torch.relu(conv(h))
                h = torch.relu(self.enc(h.flatten(1)))
                h = torch.relu(self.dec1(h))
                return self.dec2(h).view(x.shape[0], d, W).transpose(1, 2)

        module = seeded_module(Net, self.seed)
        res = train_module(module, wt, wv, epochs=self.epochs, batch_size=self.batch_size,
                           learning_rate=self.learning_rate, patience=self.early_stopping_patience_epochs,
                           seed=self.seed, threads=self.torch_threads)
        st = res["state"]
        self.convs_ = [(st[f"convs.{i}.weight"].astype(np.float32), st[f"convs.{i}.bias"].astype(np.float32))
                       for i in range(len(conv_channels))]
        self.dense_ = [(st[f"{n}.weight"].astype(np.float32), st[f"{n}.bias"].astype(np.float32))
                       for n in ("enc", "dec1", "dec2")]
        self.train_loss_, self.val_loss_ = res["train_loss"], res["val_loss"]
        self.best_epoch_ = int(res["best_epoch"])

    def reconstruct_windows(self, xw: np.ndarray) -> np.ndarray:
        """Reconstruction (n, W, D) of scaled windows ``xw`` (n, W, D) float32 (NumPy, im2col)."""
        n, W, D = xw.shape
        h = xw
        k, s = self.kernel_size, self.stride
        for w, b in self.convs_:  # w: (Cout, Cin, k)
            L_in = h.shape[1]
            L_out = (L_in - k) // s + 1
            idx = s * np.arange(L_out)[:, None] + np.arange(k)[None, :]
            patches = h[:, idx, :]  # (n, L_out, k, Cin)
            wm = w.transpose(2, 1, 0).reshape(k * w.shape[1], w.shape[0])
            h = patches.reshape(n, L_out, k * w.shape[1]) @ wm + b
            np.maximum(h, 0, out=h)
        flat = h.transpose(0, 2, 1).reshape(n, -1)  # channel-major, as torch's flatten
        out = dense_forward(self.dense_, flat)
        return out.reshape(n, D, W).transpose(0, 2, 1)

    def _anomaly(self, X: np.ndarray) -> np.ndarray:
        xw = self._windows(X)
        d = (self.reconstruct_windows(xw) - xw) ** 2
        return d.reshape(len(xw), -1).mean(axis=1, dtype=np.float32).astype(np.float64)


class Conv1dDetector(Detector):
    """A causal windowed convolutional autoencoder over all limbs (:class:`Conv1dAutoencoder`);
    per-limb recent reconstruction error."""

    name = "conv1d"
    config_class = Conv1dConfig
    reconstructs = False
    score_name = "window reconstruction loss"
    score_unit = "MSE of the limb's MinMax-scaled channels, latest ticks of the window"
    per_limb_models = False

    def __init__(self, config: Conv1dConfig | None = None, threshold_rule: ThresholdRule | None = None):
        super().__init__(config, threshold_rule)

    @classmethod
    def quick_config(cls, seed: int = 0) -> Conv1dConfig:
        return Conv1dConfig(epochs=5, max_train_windows=8_000, seed=seed)

    def _estimator(self) -> Conv1dAutoencoder:
        cfg = self.config
        return Conv1dAutoencoder(cfg.window_ticks, cfg.conv_channels, cfg.kernel_size, cfg.stride, cfg.latent_size,
                                 cfg.decoder_hidden, cfg.epochs, cfg.batch_size, cfg.learning_rate,
                                 cfg.early_stopping_patience_epochs, cfg.seed, cfg.torch_threads, contamination=None)

    # ------------------------------------------------------------------ fit
    def _collect(self, feats: list[TrialFeatures], k: int, seed: int) -> np.ndarray:
        w = self.config.window_ticks
        per_trial = []
        for f in feats:
            x, ok, _ = joint_inputs(f, self.limbs_, self.channels_, self.config.max_hold_ticks)
            ends = np.flatnonzero(_valid_ends(ok, w) & intact_motion_ticks(f))
            per_trial.append((x, ends))
        n = sum(e.size for _, e in per_trial)
        d = len(self.limbs_) * len(self.channels_)
        if n == 0:
            return np.zeros((0, w, d), np.float32)
        pick = subsample(n, k, seed)
        out, start = [], 0
        for x, ends in per_trial:
            sel = pick[(pick >= start) & (pick < start + ends.size)] - start
            start += ends.size
            if sel.size:
                out.append(self.scaler_(_windows(x, w, ends[sel]).reshape(-1, d)).reshape(-1, w, d))
        return np.concatenate(out)

    def _fit(self, train: list[TrialFeatures], val: list[TrialFeatures]) -> None:
        cfg = self.config
        xs = []
        for f in train:
            x, ok, _ = joint_inputs(f, self.limbs_, self.channels_, cfg.max_hold_ticks)
            xs.append(x[ok & intact_motion_ticks(f)])
        allx = np.concatenate(xs) if xs else np.zeros((0, 1))
        if len(allx) < cfg.window_ticks:
            raise ValueError("conv1d needs intact training ticks with every limb present")
        self.scaler_ = MinMaxScaler().fit(allx)
        wt = self._collect(train, cfg.max_train_windows, cfg.seed)
        wv = self._collect(val, 20_000, cfg.seed + 7) if val else None
        if len(wt) < 2:
            raise ValueError("conv1d needs at least 2 intact training windows")
        flat = wt.shape[1] * wt.shape[2]
        self.estimator_ = self._estimator().fit(wt.reshape(len(wt), flat),
                                                X_val=None if wv is None else wv.reshape(len(wv), flat))

    # ------------------------------------------------------------------ NumPy forward
    def _limb_errors(self, xw: np.ndarray) -> np.ndarray:
        """(n, L) per-limb error over the last ``score_last_ticks`` of scaled windows (n, W, D)."""
        r = self.estimator_.reconstruct_windows(xw)
        q = self.config.score_last_ticks
        d = (r[:, -q:, :] - xw[:, -q:, :]) ** 2
        C = len(self.channels_)
        return d.reshape(len(xw), q, len(self.limbs_), C).mean(axis=(1, 3), dtype=np.float32).astype(np.float64)

    def score_trial(self, features: TrialFeatures) -> np.ndarray:
        f = features
        cfg = self.config
        out = np.full((f.grid.n_ticks, len(ARRAY_ORDER)), np.nan)
        x, ok, sample = joint_inputs(f, self.limbs_, self.channels_, cfg.max_hold_ticks)
        ends = np.flatnonzero(_valid_ends(ok, cfg.window_ticks) & sample.any(axis=1))
        if ends.size == 0:
            return out
        xsc = np.zeros(x.shape, np.float32)
        xsc[ok] = self.scaler_(x[ok])
        for s in range(0, ends.size, 4096):
            e = ends[s:s + 4096]
            err = self._limb_errors(_windows(xsc, cfg.window_ticks, e))
            for j, lb in enumerate(self.limbs_):
                out[e, lb.code] = np.where(sample[e, j], err[:, j], np.nan)
        return out

    def stream_scorer(self) -> _ConvStream:
        return _ConvStream(self)

    def training_history(self) -> dict:
        e = self.estimator_
        return {"all": {"train": list(e.train_loss_), "val": list(e.val_loss_)}}

    # ------------------------------------------------------------------ state
    def _state(self) -> tuple[dict, dict[str, np.ndarray]]:
        e = self.estimator_
        arrays = {"scaler.lo": self.scaler_.lo, "scaler.hi": self.scaler_.hi}
        for i, (w, b) in enumerate(e.convs_):
            arrays[f"conv{i}.weight"], arrays[f"conv{i}.bias"] = w, b
        for n, (w, b) in zip(("enc", "dec1", "dec2"), e.dense_, strict=True):
            arrays[f"{n}.weight"], arrays[f"{n}.bias"] = w, b
        return {"train_loss": e.train_loss_, "val_loss": e.val_loss_, "best_epoch": e.best_epoch_}, arrays

    def _load_state(self, meta: Mapping, arrays: Mapping[str, np.ndarray]) -> None:
        cfg = self.config
        d = len(self.limbs_) * len(self.channels_)
        self.scaler_ = MinMaxScaler()._set(get_array(arrays, "scaler.lo", (d,), np.float64),
                                           get_array(arrays, "scaler.hi", (d,), np.float64))
        e = self._estimator()
        c_in = d
        e.convs_ = []
        for i, c in enumerate(cfg.conv_channels):
            e.convs_.append((get_array(arrays, f"conv{i}.weight", (c, c_in, cfg.kernel_size)),
                             get_array(arrays, f"conv{i}.bias", (c,))))
            c_in = c
        flat = c_in * cfg.conv_lengths()[-1]
        shapes = {"enc": (cfg.latent_size, flat), "dec1": (cfg.decoder_hidden, cfg.latent_size),
                  "dec2": (d * cfg.window_ticks, cfg.decoder_hidden)}
        e.dense_ = [(get_array(arrays, f"{n}.weight", shp), get_array(arrays, f"{n}.bias", (shp[0],)))
                    for n, shp in shapes.items()]
        e.train_loss_ = [float(v) for v in meta.get("train_loss", [])]
        e.val_loss_ = [float(v) for v in meta.get("val_loss", [])]
        e.best_epoch_ = int(meta.get("best_epoch", -1))
        e.n_features_in_ = d * cfg.window_ticks
        self.estimator_ = e


class _ConvStream:
    """Per-tick scoring of :class:`Conv1dDetector` with a ring buffer of the last window."""

    def __init__(self, det: Conv1dDetector):
        self.det = det
        self.cols = [lb.code for lb in det.limbs_]
        self.W = det.config.window_ticks
        self.buf = TickBuffer(self.W, len(det.limbs_), len(det.channels_), det.config.max_hold_ticks)
        self.scaled = np.zeros((self.W, len(det.limbs_) * len(det.channels_)), np.float32)
        self.okw = np.zeros(self.W, dtype=bool)
        self.pos = 0

    def reset(self) -> None:
        self.buf.reset()
        self.scaled[:] = 0
        self.okw[:] = False
        self.pos = 0

    def score(self, values: np.ndarray, present: np.ndarray, gate: bool) -> np.ndarray:
        out = np.full(len(ARRAY_ORDER), np.nan)
        v, ok = self.buf.push(values[self.cols], present[self.cols])
        allok = bool(ok.all())
        self.okw[self.pos] = allok
        if allok:
            self.scaled[self.pos] = self.det.scaler_(v.reshape(1, -1))[0]
        self.pos = (self.pos + 1) % self.W
        sample = present[self.cols] & gate
        if not (sample.any() and self.okw.all()):
            return out
        i = self.pos
        win = np.concatenate([self.scaled[i:], self.scaled[:i]])[None]
        err = self.det._limb_errors(win)[0]
        for j, c in enumerate(self.cols):
            if sample[j]:
                out[c] = err[j]
        return out
