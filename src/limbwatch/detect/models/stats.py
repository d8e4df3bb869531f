"""``winstats``: per-limb statistics of a trailing window, scored by their Mahalanobis distance.

At tick ``t``, for each limb: the mean and the standard deviation of each channel over
the last ``window_ticks`` ticks (``t`` included; default 30 = 0.5 s, about one hop
cycle and a half), its missing records held for at most ``max_hold_ticks``. Per limb,
these 2C features are standardised on the intact training windows and scored by the
squared Mahalanobis distance to the intact windows (covariance shrunk by
``shrinkage`` towards the identity), divided by the number of features.

Why: a lost limb changes *how a limb moves over time* (an unloaded stump is held
still, or flails); a per-sample reconstruction error can be low for such a simple
signal when it sits in a pose intact legs also pass through (the simulator's
``--lost-leg touchdown``), while its windowed standard deviations are far outside
the intact ones. Causal (samples at or before ``t`` only), NumPy only, a few microseconds per tick.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from limbwatch.detect.base import Detector
from limbwatch.detect.features import TrialFeatures
from limbwatch.detect.models._common import TickBuffer, causal_hold, get_array, intact_motion_ticks, subsample
from limbwatch.detect.features import channel_indices
from limbwatch.limbs import ARRAY_ORDER


@dataclass(frozen=True)
class WinStatsConfig:
    window_ticks: int = 30
    shrinkage: float = 0.05
    max_train_windows: int = 200_000
    max_hold_ticks: int = 3
    seed: int = 0

    def __post_init__(self) -> None:
        if self.window_ticks < 2 or not 0 <= self.shrinkage <= 1:
            raise ValueError("need window_ticks >= 2 and 0 <= shrinkage <= 1")


def _limb_windows(f: TrialFeatures, limb, channels, w: int, max_hold: int) -> tuple[np.ndarray, np.ndarray]:
    """(features (T, 2C), valid (T,)) of one limb: trailing mean and std per channel."""
    g = f.grid
    T = g.n_ticks
    C = len(channels)
    out = np.full((T, 2 * C), np.nan)
    valid = np.zeros(T, dtype=bool)
    if limb not in g.limbs or T < w:
        return out, valid
    idx = channel_indices(g, channels, where=f.name)
    j = g.limb_index(limb)
    vals, avail = causal_hold(g.values[:, j:j + 1][:, :, idx], g.present[:, j:j + 1], max_hold)
    x = vals[:, 0, :]
    ok = avail[:, 0]
    c_ok = np.concatenate([[0], np.cumsum(~ok)])
    win_ok = np.zeros(T, dtype=bool)
    win_ok[w - 1:] = (c_ok[w:] - c_ok[:T - w + 1]) == 0
    ends = np.flatnonzero(win_ok)
    if ends.size:
        wins = np.lib.stride_tricks.sliding_window_view(np.where(ok[:, None], x, 0.0), w, axis=0)  # (T-w+1, C, w)
        sel = wins[ends - (w - 1)]
        out[ends, :C] = sel.mean(axis=2)
        out[ends, C:] = sel.std(axis=2)
    valid[ends] = True
    return out, valid


class WinStatsDetector(Detector):
    """Per limb: Mahalanobis distance of trailing-window means and standard deviations to the intact ones."""

    name = "winstats"
    config_class = WinStatsConfig
    score_name = "window-statistics distance"
    score_unit = "squared Mahalanobis distance per feature"

    @classmethod
    def quick_config(cls, seed: int = 0) -> WinStatsConfig:
        return WinStatsConfig(max_train_windows=20_000, seed=seed)

    def _fit(self, train: list[TrialFeatures], val: list[TrialFeatures]) -> None:
        cfg = self.config
        self.mean_, self.scale_, self.prec_ = {}, {}, {}
        for lb in self.limbs_:
            xs = []
            for f in train:
                x, ok = _limb_windows(f, lb, self.channels_, cfg.window_ticks, cfg.max_hold_ticks)
                xs.append(x[ok & intact_motion_ticks(f) & f.limb_mask(lb)])
            x = np.concatenate(xs) if xs else np.zeros((0, 2 * len(self.channels_)))
            if len(x) < 3:
                raise ValueError(f"winstats: too few intact training windows of {lb.name}")
            x = x[subsample(len(x), cfg.max_train_windows, cfg.seed)]
            mu = x.mean(axis=0)
            sd = x.std(axis=0)
            sc = np.where(sd > 1e-12, 1.0 / np.where(sd > 1e-12, sd, 1.0), 1.0)
            zz = (x - mu) * sc
            cov = np.cov(zz, rowvar=False)
            cov = (1 - cfg.shrinkage) * cov + cfg.shrinkage * np.eye(cov.shape[0])
            self.mean_[lb], self.scale_[lb] = mu, sc
            self.prec_[lb] = np.linalg.inv(cov)

    def _dist(self, lb, x: np.ndarray) -> np.ndarray:
        zz = (x - self.mean_[lb]) * self.scale_[lb]
        return np.einsum("ij,jk,ik->i", zz, self.prec_[lb], zz) / zz.shape[1]

    def score_trial(self, features: TrialFeatures) -> np.ndarray:
        f = features
        cfg = self.config
        out = np.full((f.grid.n_ticks, len(ARRAY_ORDER)), np.nan)
        for lb in self.limbs_:
            x, ok = _limb_windows(f, lb, self.channels_, cfg.window_ticks, cfg.max_hold_ticks)
            m = ok & f.limb_mask(lb)
            if m.any():
                out[m, lb.code] = self._dist(lb, x[m])
        return out

    def stream_scorer(self) -> _WinStatsStream:
        return _WinStatsStream(self)

    def _state(self) -> tuple[dict, dict[str, np.ndarray]]:
        arrays = {}
        for lb in self.limbs_:
            arrays[f"{lb.name}.mean"] = self.mean_[lb]
            arrays[f"{lb.name}.scale"] = self.scale_[lb]
            arrays[f"{lb.name}.precision"] = self.prec_[lb]
        return {}, arrays

    def _load_state(self, meta: Mapping, arrays: Mapping[str, np.ndarray]) -> None:
        d = 2 * len(self.channels_)
        self.mean_, self.scale_, self.prec_ = {}, {}, {}
        for lb in self.limbs_:
            self.mean_[lb] = get_array(arrays, f"{lb.name}.mean", (d,), np.float64)
            self.scale_[lb] = get_array(arrays, f"{lb.name}.scale", (d,), np.float64)
            self.prec_[lb] = get_array(arrays, f"{lb.name}.precision", (d, d), np.float64)


class _WinStatsStream:
    """Per-tick scoring of :class:`WinStatsDetector` with a ring buffer per limb."""

    def __init__(self, det: WinStatsDetector):
        self.det = det
        self.cols = [lb.code for lb in det.limbs_]
        self.W = det.config.window_ticks
        self.buf = TickBuffer(self.W, len(det.limbs_), len(det.channels_), det.config.max_hold_ticks)

    def reset(self) -> None:
        self.buf.reset()

    def score(self, values: np.ndarray, present: np.ndarray, gate: bool) -> np.ndarray:
        out = np.full(len(ARRAY_ORDER), np.nan)
        self.buf.push(values[self.cols], present[self.cols])
        if not gate or self.buf.count < self.W:
            return out
        vals, avail = self.buf.ordered()  # (W, L, C), (W, L)
        C = vals.shape[2]
        for j, lb in enumerate(self.det.limbs_):
            if not (present[lb.code] and avail[:, j].all()):
                continue
            x = vals[:, j, :]
            feat = np.concatenate([x.mean(axis=0), x.std(axis=0)]).reshape(1, 2 * C)
            out[lb.code] = self.det._dist(lb, feat)[0]
        return out
