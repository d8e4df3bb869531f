"""Every limb's signals over a window at once, classified: the supervised twin of :mod:`.window`.

The window source judges each limb against its own intact windows, so motion faster than any calibration trial
moves every limb alike and a lost leg, which changes the whole gait, moves several limbs at once. This source
reads the same window features (per limb, the mean and standard deviation of each of its channels over the last
``window_s`` seconds) of **all four limbs together**, one vector, and a multinomial logistic regression fitted on
the calibration trials' labelled windows (N, and the faulty limb once a fault is on) gives ``logit_j - logit_N``
for each limb: the pattern across limbs (which leg is unloaded, which one carries it) is what it learns, as the
reference row's forest on the same windows does (``workflow/reference.py``), in a form one tick can afford
(one matrix-vector product) and JSON can hold. Its level is that log-odds, clipped to ``[-clip_nats,
clip_nats]``; a limb with no faulty calibration window gets ``-clip_nats`` (no evidence it could be the one).
It needs fault labels: without them it is not fitted and says nothing.

The window is the window source's ring and running sums (:func:`.window.ring_update`), the same code in batch and
stream; the vectorised :meth:`WindowClassSource.levels` is tested equal to the tick loop.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import math

import numpy as np
from numba import njit

from limbwatch.diagnose.calibration import tick_labels
from limbwatch.diagnose.sources.base import Run
from limbwatch.diagnose.sources.window import WindowSource, _State, ring_update


@dataclass(frozen=True)
class WindowClassConfig:
    window_s: float = 1.0
    clip_nats: float = 8.0
    fit_every_s: float = 0.1  # the labelled windows it is fitted on: one every this many seconds
    max_samples: int = 40_000  # labelled windows at most (a deterministic stride)
    l2_c: float = 1.0  # the logistic regression's inverse L2 strength (features standardised)
    min_fault_samples: int = 20  # fewer faulty windows in all: not fitted


@njit(cache=True, nogil=True)
def window_class_step(values, present, codes, idx, ring, okr, pos, s1, s2, n, gate, mean, scale, coef, bias,
                      known, clip, level, work):  # pragma: no cover - compiled
    """One tick: the ring and its sums, and (gated) every limb's log-odds against N from the four limbs' window
    features (the arithmetic of :meth:`WindowClassSource._level`); returns the ring's next slot."""
    nxt = ring_update(values, present, codes, idx, ring, okr, pos, s1, s2, n)
    if not gate:
        return nxt
    C = idx.shape[0]
    D = 2 * C
    for j in range(4):
        for c in range(C):
            cnt = round(n[j, c])
            if cnt <= 0:
                work[j * D + c] = 0.0  # an empty channel: the calibration mean (0 once standardised)
                work[j * D + C + c] = 0.0
                continue
            m = s1[j, c] / cnt
            var = s2[j, c] / cnt - m * m
            work[j * D + c] = (m - mean[j * D + c]) / scale[j * D + c]
            work[j * D + C + c] = (math.sqrt(var if var > 0.0 else 0.0) - mean[j * D + C + c]) / scale[j * D + C + c]
    F = 4 * D
    lg0 = bias[0]
    for f in range(F):
        lg0 += coef[0, f] * work[f]
    for j in range(4):
        if not known[j]:
            level[j] = -clip
            continue
        acc = bias[1 + j]
        for f in range(F):
            acc += coef[1 + j, f] * work[f]
        lv = acc - lg0
        level[j] = min(max(lv, -clip), clip)
    return nxt


class WindowClassSource(WindowSource):
    name = "window_class"
    config_class = WindowClassConfig

    def fit(self, runs: Sequence[Run]) -> WindowClassSource:
        self.fitted_ = False
        windows = self._fit_windows(runs)
        if windows is None:
            return self
        names, per_run = windows
        cfg = self.config
        xs, ys = [], []
        for r, F, W, every in per_run:
            lab = tick_labels(r.features, r.gate)
            lab[:W] = -1  # a window not yet full
            sel = np.flatnonzero(lab >= 0)[::every]
            xs.append(F[sel].reshape(len(sel), -1))
            ys.append(lab[sel])
        X = np.concatenate(xs) if xs else np.zeros((0, 0))
        y = np.concatenate(ys) if ys else np.zeros(0, int)
        if not (y == 0).any() or int((y > 0).sum()) < cfg.min_fault_samples:
            return self
        if len(y) > cfg.max_samples:
            keep = np.linspace(0, len(y) - 1, cfg.max_samples).astype(int)
            X, y = X[keep], y[keep]
        mu = np.nanmean(np.where(np.isfinite(X), X, np.nan), axis=0)
        mu = np.where(np.isfinite(mu), mu, 0.0)
        sd = np.nanstd(np.where(np.isfinite(X), X, np.nan), axis=0)
        sd = np.where(np.isfinite(sd) & (sd > 1e-9), sd, 1.0)
        Z = np.where(np.isfinite(X), (X - mu) / sd, 0.0)
        from sklearn.linear_model import LogisticRegression

        classes = np.unique(y)
        m = LogisticRegression(C=cfg.l2_c, class_weight="balanced", max_iter=500).fit(Z, y)
        D = Z.shape[1]
        coef = np.zeros((5, D))
        bias = np.zeros(5)
        if len(classes) == 2:  # sklearn's binary form: one row, for the second class against the first
            coef[classes[1]] = m.coef_[0]
            bias[classes[1]] = m.intercept_[0]
        else:
            coef[classes] = m.coef_
            bias[classes] = m.intercept_
        self.channels_ = names
        self.mean_, self.scale_, self.coef_, self.bias_ = mu, sd, coef, bias
        self.known_ = np.asarray([(1 + j) in classes for j in range(4)], dtype=bool)
        self.fitted_ = bool(self.known_.any())
        self._contiguous()
        return self

    _ARRAYS = {"mean_": np.float64, "scale_": np.float64, "coef_": np.float64, "bias_": np.float64,
               "known_": np.bool_}

    def _level(self, F: np.ndarray) -> np.ndarray:
        """(n, 4) the level of window features (n, 4, 2C)."""
        X = F.reshape(len(F), -1)
        Z = np.where(np.isfinite(X), (X - self.mean_) / self.scale_, 0.0)
        lg = Z @ self.coef_.T + self.bias_
        c = self.config.clip_nats
        lv = np.clip(lg[:, 1:] - lg[:, :1], -c, c)
        return np.where(self.known_, lv, -c)

    def start(self, channels, rate_hz):
        st = super().start(channels, rate_hz)
        if st is not None:
            st.work = np.zeros(self.coef_.shape[1])
        return st

    def step(self, state: _State, values, present, codes, gate, z):
        state.pos = window_class_step(values, present, codes, state.idx, state.ring, state.okr, state.pos, state.s1,
                                      state.s2, state.n, gate, self.mean_, self.scale_, self.coef_, self.bias_,
                                      self.known_, float(self.config.clip_nats), state.level, state.work)
        return state.level

    def _state_json(self) -> dict:
        return {"channels": list(self.channels_), "mean": self.mean_.tolist(), "scale": self.scale_.tolist(),
                "coef": self.coef_.tolist(), "bias": self.bias_.tolist(), "known": self.known_.tolist()}

    def _load_state(self, d: Mapping) -> None:
        self.channels_ = tuple(d["channels"])
        self.mean_ = np.asarray(d["mean"], float)
        self.scale_ = np.asarray(d["scale"], float)
        D = len(self.mean_)
        self.coef_ = np.asarray(d["coef"], float).reshape(5, D)
        self.bias_ = np.asarray(d["bias"], float).reshape(5)
        self.known_ = np.asarray(d["known"], bool).reshape(4)
        if self.scale_.shape != (D,) or D != 8 * len(self.channels_):
            raise ValueError("window_class: the state's shapes do not match its channels")
        self._contiguous()


__all__ = ["WindowClassConfig", "WindowClassSource", "window_class_step"]
