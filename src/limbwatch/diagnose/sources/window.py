"""The limbs' own signals over a window: per limb, the mean and standard deviation of each of its channels over
the last ``window_s`` seconds, and a Ledoit-Wolf Mahalanobis distance to that limb's intact windows (fitted on
the intact gated ticks of the calibration trials; no fault label needed). A limb's level is
``log(d2 / median intact d2)``, clipped to ``[-clip_nats, clip_nats]``: 0 for a typical intact window, positive
the further the limb's signals are from its own intact motion.

The window is kept as running sums (per tick O(channels), per gated tick one small matrix product), the same code
in batch and stream (:meth:`EvidenceSource.levels` is the tick loop).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import math

import numpy as np
from numba import njit

from limbwatch.diagnose.sources.base import EvidenceSource, Run

_EXCLUDE = ("time", "tick", "limb", "code")


@dataclass(frozen=True)
class WindowConfig:
    window_s: float = 1.0
    clip_nats: float = 8.0
    fit_every_s: float = 0.1  # the intact windows the distance is fitted on: one every this many seconds
    max_samples_per_limb: int = 20_000
    min_samples: int = 20  # fewer intact windows of a limb: the limb is not judged


class WindowRing:
    """A stream's trailing window of ``W`` ticks of ``C`` channels per limb: the ring (:func:`ring_update`), its
    running sums, the channels ``idx`` it reads, and the per-limb level the source last gave."""

    __slots__ = ("W", "ring", "okr", "pos", "s1", "s2", "n", "level", "idx")

    def __init__(self, W: int, C: int, idx: np.ndarray):
        self.W = W
        self.ring = np.zeros((W, 4, C))
        self.okr = np.zeros((W, 4, C))
        self.pos = 0
        self.s1 = np.zeros((4, C))
        self.s2 = np.zeros((4, C))
        self.n = np.zeros((4, C))
        self.level = np.zeros(4)
        self.idx = idx


class _State(WindowRing):
    __slots__ = ("work",)

    def __init__(self, W: int, C: int, idx: np.ndarray):
        super().__init__(W, C, idx)
        self.work = np.zeros(2 * C)


def limb_arrays(grid, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(values (T, 4, C), present (T, 4, C)) of the channels ``idx`` in array order: 0 and False where a limb has no
    record or a value is not finite (what :func:`ring_update` adds, tick by tick)."""
    T = grid.n_ticks
    x = np.zeros((T, 4, len(idx)))
    ok = np.zeros((T, 4, len(idx)))
    for r, lb in enumerate(grid.limbs):
        v = grid.values[:, r][:, idx]
        good = grid.present[:, r][:, None] & np.isfinite(v)
        x[:, lb.code] = np.where(good, v, 0.0)
        ok[:, lb.code] = good
    return x, ok


def whitener(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mean, W) of a Ledoit-Wolf covariance fitted on ``X`` standardised: ``d2 = ||W (x - mean)||^2``."""
    from sklearn.covariance import LedoitWolf

    mu, sd = X.mean(axis=0), X.std(axis=0)
    sd = np.where(sd > 1e-9, sd, 1.0)
    lw = LedoitWolf().fit((X - mu) / sd)
    prec = np.linalg.pinv(lw.covariance_)
    w, V = np.linalg.eigh((prec + prec.T) / 2)
    return mu, (V * np.sqrt(np.maximum(w, 0.0))).T / sd


def window_features(s1: np.ndarray, s2: np.ndarray, n: np.ndarray) -> np.ndarray:
    """(..., 4, 2C) the windows' mean and std per channel from the running sums (NaN where a channel is empty)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        m = np.where(n > 0, s1 / np.where(n > 0, n, 1.0), np.nan)
        v = np.where(n > 0, s2 / np.where(n > 0, n, 1.0) - m * m, np.nan)
    return np.concatenate([m, np.sqrt(np.maximum(v, 0.0))], axis=-1)


@njit(cache=True, nogil=True)
def ring_update(values, present, codes, idx, ring, okr, pos, s1, s2, n):  # pragma: no cover - compiled
    """One tick into the window's ring: the oldest tick's values out of the running sums, this tick's in; returns
    the ring's next slot."""
    C = idx.shape[0]
    for j in range(4):
        for c in range(C):
            v = ring[pos, j, c]
            s1[j, c] -= v
            s2[j, c] -= v * v
            n[j, c] -= okr[pos, j, c]
            ring[pos, j, c] = 0.0
            okr[pos, j, c] = 0.0
    for r in range(codes.shape[0]):
        if present[r]:
            j = codes[r]
            for c in range(C):
                v = values[r, idx[c]]
                if np.isfinite(v):
                    ring[pos, j, c] = v
                    okr[pos, j, c] = 1.0
                    s1[j, c] += v
                    s2[j, c] += v * v
                    n[j, c] += 1.0
    return (pos + 1) % ring.shape[0]


@njit(cache=True, nogil=True)
def window_step(values, present, codes, idx, ring, okr, pos, s1, s2, n, gate, mean, whiten, scale, active, clip,
                level, work):  # pragma: no cover - compiled
    """One tick of the window source: the ring and its running sums, and (gated) the level of every judged limb
    (the arithmetic of :func:`window_features` and :meth:`WindowSource._level`); returns the ring's next slot."""
    nxt = ring_update(values, present, codes, idx, ring, okr, pos, s1, s2, n)
    if not gate:
        return nxt
    C = idx.shape[0]
    D = 2 * C
    for j in range(4):
        ok = active[j]
        for c in range(C):
            cnt = round(n[j, c])
            if cnt <= 0:
                ok = False
                break
            m = s1[j, c] / cnt
            var = s2[j, c] / cnt - m * m
            work[c] = m - mean[j, c]
            work[C + c] = math.sqrt(var if var > 0.0 else 0.0) - mean[j, C + c]
        if not ok:
            level[j] = 0.0
            continue
        d2 = 0.0
        for r in range(D):
            acc = 0.0
            for c in range(D):
                acc += whiten[j, r, c] * work[c]
            d2 += acc * acc
        lv = math.log(max(d2, 1e-300) / scale[j])
        level[j] = min(max(lv, -clip), clip)
    return nxt


def window_channels(names: Sequence[str]) -> tuple[str, ...]:
    """The channels the window sources read: every one but the excluded (:data:`_EXCLUDE`)."""
    return tuple(n for n in names if not any(n.lower().startswith(e) for e in _EXCLUDE))


def shared_channels(runs: Sequence[Run]) -> tuple[str, ...] | None:
    """The window channels of the first run, when it has any and every run has them all; else None (a window
    source is then not fitted on these runs)."""
    if not runs:
        return None
    names = window_channels(runs[0].channels)
    if not names or any(not set(names) <= set(r.channels) for r in runs):
        return None
    return names


class WindowSource(EvidenceSource):
    name = "window"
    config_class = WindowConfig

    def _window_trace(self, run: Run, idx: np.ndarray) -> np.ndarray:
        """(T, 4, 2C) the window features after every tick (cumulative sums; what the tick loop keeps)."""
        g = run.features.grid
        T = g.n_ticks
        x, ok = limb_arrays(g, idx)
        W = max(2, int(round(self.config.window_s * run.rate_hz)))

        def wsum(a):
            c = np.concatenate([np.zeros((1, *a.shape[1:])), np.cumsum(a, axis=0)])
            lo = np.maximum(np.arange(T) + 1 - W, 0)
            return c[np.arange(T) + 1] - c[lo]

        return window_features(wsum(x), wsum(x * x), wsum(ok))

    def _fit_windows(self, runs: Sequence[Run]):
        """(channels, per run (run, window features (T, 4, 2C), window ticks, fit stride in ticks)) of the
        calibration runs, one run's features at a time; None when the first run has no channel to read or
        another run lacks one of them (the source is then not fitted)."""
        names = shared_channels(runs)
        if names is None:
            return None
        cfg = self.config

        def each():
            for r in runs:
                idx = np.asarray([r.channels.index(n) for n in names])
                yield (r, self._window_trace(r, idx), max(2, int(round(cfg.window_s * r.rate_hz))),
                       max(1, int(round(cfg.fit_every_s * r.rate_hz))))

        return names, each()

    def fit(self, runs: Sequence[Run]) -> WindowSource:
        self.fitted_ = False
        windows = self._fit_windows(runs)
        if windows is None:
            return self
        names, per_run = windows
        cfg = self.config
        feats = [[] for _ in range(4)]
        for r, F, W, every in per_run:
            intact = r.gate & (r.features.state == 0)
            intact[:W] = False
            sel = np.flatnonzero(intact)[::every]
            for j in range(4):
                f = F[sel, j]
                feats[j].append(f[np.isfinite(f).all(axis=1)])
        D = 2 * len(names)
        self.mean_ = np.zeros((4, D))
        self.whiten_ = np.zeros((4, D, D))
        self.scale_ = np.ones(4)
        self.active_ = np.zeros(4, dtype=bool)
        for j in range(4):
            X = np.concatenate(feats[j]) if feats[j] else np.zeros((0, D))
            if len(X) < cfg.min_samples:
                continue
            X = X[np.linspace(0, len(X) - 1, min(len(X), cfg.max_samples_per_limb)).astype(int)]
            mu, Wm = whitener(X)  # d2 = ||Wm (f - mu)||^2
            d2 = (((X - mu) @ Wm.T) ** 2).sum(axis=1)
            self.mean_[j], self.whiten_[j] = mu, Wm
            self.scale_[j] = max(float(np.median(d2)), 1e-9)
            self.active_[j] = True
        self.channels_ = names
        self.fitted_ = bool(self.active_.any())
        self._contiguous()
        return self

    #: the learned arrays the compiled tick reads, and their dtypes
    _ARRAYS = {"mean_": np.float64, "whiten_": np.float64, "scale_": np.float64, "active_": np.bool_}

    def _contiguous(self) -> None:
        for name, dtype in self._ARRAYS.items():
            setattr(self, name, np.ascontiguousarray(getattr(self, name), dtype=dtype))

    def _level(self, F: np.ndarray) -> np.ndarray:
        """(..., 4) the level of window features (..., 4, 2C)."""
        d = F - self.mean_
        d2 = np.einsum("...jk,jlk->...jl", np.nan_to_num(d), self.whiten_)
        d2 = (d2 ** 2).sum(axis=-1)
        with np.errstate(divide="ignore"):
            lv = np.log(np.maximum(d2, 1e-300) / self.scale_)
        c = self.config.clip_nats
        bad = ~np.isfinite(F).all(axis=-1) | ~self.active_
        return np.where(bad, 0.0, np.clip(lv, -c, c))

    # ---------------------------------------------------------------- per tick
    def start(self, channels, rate_hz):
        if not self.fitted or not set(self.channels_) <= set(channels):
            return None
        idx = np.asarray([list(channels).index(n) for n in self.channels_], dtype=np.int64)
        return _State(max(2, int(round(self.config.window_s * rate_hz))), len(idx), idx)

    def step(self, state, values, present, codes, gate, z):
        state.pos = window_step(values, present, codes, state.idx, state.ring, state.okr, state.pos, state.s1,
                                state.s2, state.n, gate, self.mean_, self.whiten_, self.scale_, self.active_,
                                float(self.config.clip_nats), state.level, state.work)
        return state.level

    def levels(self, run: Run, gait=None) -> np.ndarray:  # judges no gait: ``gait`` is ignored
        """Vectorised: the window features of every tick from cumulative sums, the level at the gated ticks, held
        between them (a test holds it equal to the tick loop)."""
        T = run.features.grid.n_ticks
        out = np.zeros((T, 4))
        if not self.fitted or not set(self.channels_) <= set(run.channels):
            return out
        idx = np.asarray([run.channels.index(n) for n in self.channels_])
        F = self._window_trace(run, idx)
        g = np.flatnonzero(run.gate)
        if g.size == 0:
            return out
        lv = self._level(F[g])
        pos = np.searchsorted(g, np.arange(T), side="right") - 1
        return np.where((pos >= 0)[:, None], lv[np.maximum(pos, 0)], 0.0)

    # ---------------------------------------------------------------- JSON
    def _state_json(self) -> dict:
        return {"channels": list(self.channels_), "mean": self.mean_.tolist(), "whiten": self.whiten_.tolist(),
                "scale": self.scale_.tolist(), "active": self.active_.tolist()}

    def _load_state(self, d: Mapping) -> None:
        self.channels_ = tuple(d["channels"])
        self.mean_ = np.asarray(d["mean"], float)
        self.whiten_ = np.asarray(d["whiten"], float)
        self.scale_ = np.asarray(d["scale"], float)
        self.active_ = np.asarray(d["active"], bool)
        self._contiguous()


__all__ = ["WindowConfig", "WindowRing", "WindowSource", "limb_arrays", "ring_update", "whitener",
           "window_features"]
