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

from limbwatch.detect.features import TrialFeatures, channel_indices
from limbwatch.detect.models._common import TickBuffer, causal_hold
from limbwatch.detect.models.window import MahalanobisScorer
from limbwatch.detect.perlimb import LimbDetector
from limbwatch.detect.threshold import ThresholdRule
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


class _Trial:
    """A trial as winstats reads it (the windows are computed per limb)."""

    def __init__(self, f: TrialFeatures):
        self.f = f


class WinStatsDetector(LimbDetector):
    """Per limb: Mahalanobis distance of trailing-window means and standard deviations to the intact ones
    (:class:`~limbwatch.detect.models.window.MahalanobisScorer`, unclipped)."""

    name = "winstats"
    config_class = WinStatsConfig
    score_name = "window-statistics distance"
    score_unit = "squared Mahalanobis distance per feature"

    def __init__(self, config: WinStatsConfig | None = None, threshold_rule: ThresholdRule | None = None):
        super().__init__(config, threshold_rule)

    @classmethod
    def quick_config(cls, seed: int = 0) -> WinStatsConfig:
        return WinStatsConfig(max_train_windows=20_000, seed=seed)

    def _trial_inputs(self, f: TrialFeatures, training: bool) -> _Trial:
        return _Trial(f)

    def _limb_samples(self, f: TrialFeatures, limb, inputs: _Trial):
        cfg = self.config
        x, ok = _limb_windows(f, limb, self.channels_, cfg.window_ticks, cfg.max_hold_ticks)
        m = ok & f.limb_mask(limb)
        return m, (x[m] if m.any() else None)

    def _check_samples(self, limb, x):
        if x is None or len(x) < 3:
            raise ValueError(f"winstats: too few intact training windows of {limb.name}")
        return x

    def _max_train_samples(self) -> tuple[int, int]:
        return self.config.max_train_windows, self.config.seed

    def _limb_estimator(self, limb) -> MahalanobisScorer:
        return MahalanobisScorer(shrinkage=self.config.shrinkage, feature_clip=0.0, min_std=1e-12,
                                 contamination=None)

    def stream_scorer(self) -> _WinStatsStream:
        return _WinStatsStream(self)

    def _state(self) -> tuple[dict, dict[str, np.ndarray]]:
        arrays = {}
        for lb, est in self.estimators_.items():
            arrays.update({f"{lb.name}.{k}": v for k, v in est.state()[1].items()})
        return {}, arrays

    def _load_state(self, meta: Mapping, arrays: Mapping[str, np.ndarray]) -> None:
        d = 2 * len(self.channels_)
        self.estimators_ = {}
        for lb in self.limbs_:
            sub = {k.split(".", 1)[1]: v for k, v in arrays.items() if k.startswith(lb.name + ".")}
            self.estimators_[lb] = self._limb_estimator(lb).load({}, sub, d)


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
            out[lb.code] = self.det.estimators_[lb]._anomaly(feat)[0]
        return out
