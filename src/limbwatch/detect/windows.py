"""Windowed and gait-cycle features: a causal, composable transformer any scorer can sit on.

At tick ``t`` the transformer looks at the trailing window of ``window_ticks`` ticks
(``t`` included; never a later tick, so it streams) of every limb, each limb's missing
records held for at most ``max_hold_ticks`` ticks (:func:`~limbwatch.detect.models._common.causal_hold`),
and gives, **per limb** ``L``, one feature vector:

* per channel, the window's statistics named in ``stats``: ``mean``, ``std``,
  ``range`` (max - min) — how the limb moves over a gait cycle or two, which a
  per-sample model cannot see (a limb that follows its commanded trajectory without
  load looks, sample by sample, like an intact leg in swing);
* ``load_share`` (when the data has current channels): the window mean of ``L``'s
  absolute motor currents over the sum of the four limbs' — a lost limb carries
  nothing, the other three carry more;
* ``phase`` (when the data has ``position_m`` and ``velocity_mps``): against each other
  limb ``M`` (array order), the window correlations ``corr(x_L, x_M)`` and
  ``corr(x_L, v_M)`` of extension ``x`` and extension velocity ``v``; for a periodic
  gait these are the cosine and (minus) the sine of the phase lag between the two
  legs, so a leg that falls out of step, or stops, changes them.

With ``contrast`` the per-channel statistics are taken relative to the same statistic of
all limbs in the same window (the mean: minus the limbs' average, over their average spread; the
spread and the range: the log of the ratio to the limbs' average: ``x -> a x + b`` on every
limb at once cancels), so what the robot as a whole does (its
mass, the slope, its speed, its motor strength: each trial a different robot) cancels,
and what sets one leg apart from the others remains.

A limb's statistics need ``min_share`` of the window's ticks available for it; the
cross-limb relations (and the contrast) need ``min_share`` of ticks with every limb available. A vector
with any unavailable part is NaN (no score): nothing is invented.

Pure functions: :func:`window_features` on a whole trial, and :class:`WindowStream`
tick by tick, which give the same numbers (both call :func:`_features_of_windows`);
:class:`WindowFeatures` is the same as a scikit-learn transformer (``Pipeline``-ready).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.utils.validation import check_is_fitted, validate_data

from limbwatch.detect.features import TrialFeatures, channel_indices
from limbwatch.limbs import ARRAY_ORDER, Limb

STATS = ("mean", "std", "range")
_EPS = 1e-9
_CHUNK = 512


@dataclass(frozen=True)
class WindowFeatureConfig:
    """The transformer's settings (all in ticks of the log's grid; 60 ticks = 1 s at 60 Hz)."""

    window_ticks: int = 60
    stats: tuple[str, ...] = STATS
    load_share: bool = True
    phase: bool = True
    min_share: float = 0.8
    max_hold_ticks: int = 3
    contrast: bool = False

    def __post_init__(self) -> None:
        if self.window_ticks < 4:
            raise ValueError("window_ticks must be >= 4")
        bad = [s for s in self.stats if s not in STATS]
        if bad or not self.stats:
            raise ValueError(f"stats must be a non-empty subset of {STATS}, got {self.stats}")
        if not 0 < self.min_share <= 1:
            raise ValueError("min_share must be in (0, 1]")
        if self.max_hold_ticks < 0:
            raise ValueError("max_hold_ticks must be >= 0")


@dataclass(frozen=True)
class _Layout:
    """Where the channels the features need sit in the model's channel list."""

    n_channels: int
    currents: tuple[int, ...]
    position: int | None
    velocity: int | None


def layout(channels: Sequence[str]) -> _Layout:
    ch = list(channels)
    return _Layout(len(ch), tuple(i for i, c in enumerate(ch) if c.startswith("current")),
                   ch.index("position_m") if "position_m" in ch else None,
                   ch.index("velocity_mps") if "velocity_mps" in ch else None)


def feature_names(cfg: WindowFeatureConfig, channels: Sequence[str], limb: Limb,
                  limbs: Sequence[Limb] = ARRAY_ORDER) -> list[str]:
    """The names of limb ``limb``'s features, in order."""
    lay = layout(channels)
    names = [f"{s}({c})" for s in cfg.stats for c in channels]
    if cfg.load_share and lay.currents:
        names.append("load_share")
    if cfg.phase and lay.position is not None and lay.velocity is not None:
        others = [m for m in limbs if m is not limb]
        names += [f"corr(x,x_{m.name})" for m in others] + [f"corr(x,v_{m.name})" for m in others]
    return names


def n_features(cfg: WindowFeatureConfig, channels: Sequence[str], n_limbs: int = 4) -> int:
    lay = layout(channels)
    n = len(cfg.stats) * lay.n_channels
    if cfg.load_share and lay.currents:
        n += 1
    if cfg.phase and lay.position is not None and lay.velocity is not None:
        n += 2 * (n_limbs - 1)
    return n


def _features_of_windows(x: np.ndarray, a: np.ndarray, cfg: WindowFeatureConfig, lay: _Layout) -> np.ndarray:
    """Windows ``x`` (N, W, L, C) with availability ``a`` (N, W, L) -> features (N, L, F) (NaN: unavailable)."""
    N, W, L, C = x.shape
    w = a.astype(np.float64)
    x0 = np.where(a[..., None], x, 0.0)
    n = w.sum(axis=1)  # (N, L)
    ok_limb = n >= cfg.min_share * W
    nn = np.maximum(n, 1.0)[..., None]  # (N, L, 1)
    mean = x0.sum(axis=1) / nn  # (N, L, C)
    sd = None
    if "std" in cfg.stats or cfg.contrast:
        d = np.where(a[..., None], x - mean[:, None], 0.0)
        sd = np.sqrt((d * d).sum(axis=1) / nn)
    parts = []
    for s in cfg.stats:
        if s == "mean":
            parts.append(mean)
        elif s == "std":
            parts.append(sd)
        else:
            hi = np.where(a[..., None], x, -np.inf).max(axis=1)
            lo = np.where(a[..., None], x, np.inf).min(axis=1)
            parts.append(np.where(ok_limb[..., None], hi - lo, 0.0))
    if cfg.contrast:
        parts = _contrast(parts, cfg.stats, sd, ok_limb)
    feats = np.concatenate(parts, axis=2)  # (N, L, S*C)
    feats[~ok_limb] = np.nan
    extra = []
    if cfg.load_share and lay.currents:
        load = np.abs(np.where(a[..., None], x[..., list(lay.currents)], 0.0)).sum(axis=(1, 3)) / nn[..., 0]
        tot = load.sum(axis=1, keepdims=True)
        share = load / np.maximum(tot, _EPS)
        share[~ok_limb.all(axis=1)] = np.nan
        extra.append(share[..., None])
    if cfg.phase and lay.position is not None and lay.velocity is not None and L > 1:
        j = a.all(axis=2)  # (N, W): every limb available
        nj = j.sum(axis=1).astype(np.float64)  # (N,)
        ok_j = nj >= cfg.min_share * W
        wj = j.astype(np.float64)[..., None]  # (N, W, 1)
        njj = np.maximum(nj, 1.0)[:, None, None]

        def centred(k):
            v = np.where(j[..., None], x[..., k], 0.0)  # (N, W, L)
            m = (v * wj).sum(axis=1, keepdims=True) / njj
            c = (v - m) * wj
            return c, np.sqrt((c * c).sum(axis=1) / njj[:, 0])  # (N, W, L), (N, L)

        px, sx = centred(lay.position)
        pv, sv = centred(lay.velocity)
        cxx = np.einsum("nwl,nwm->nlm", px, px) / njj
        cxv = np.einsum("nwl,nwm->nlm", px, pv) / njj
        rxx = cxx / (sx[:, :, None] * sx[:, None, :] + _EPS)
        rxv = cxv / (sx[:, :, None] * sv[:, None, :] + _EPS)
        off = ~np.eye(L, dtype=bool)
        ph = np.concatenate([rxx[:, off].reshape(N, L, L - 1), rxv[:, off].reshape(N, L, L - 1)], axis=2)
        ph[~ok_j] = np.nan
        extra.append(ph)
    if extra:
        feats = np.concatenate([feats, *extra], axis=2)
    return feats


def _contrast(parts: list[np.ndarray], stats: Sequence[str], sd: np.ndarray, ok_limb: np.ndarray) -> list[np.ndarray]:
    """Each statistic (N, L, C) relative to the limbs' average in the same window: the mean minus the
    limbs' average mean, in units of the limbs' average spread; the log of the ratio to the limbs'
    average for the spread and the range. A change common to every limb, ``x -> a x + b``, cancels.
    NaN unless every limb is available."""
    all_ok = ok_limb.all(axis=1)  # (N,)
    scale = sd.mean(axis=1, keepdims=True) + _EPS  # (N, 1, C)
    out = []
    for s, v in zip(stats, parts):
        ref = v.mean(axis=1, keepdims=True)  # (N, 1, C)
        r = (v - ref) / scale if s == "mean" else np.log((v + _EPS) / (ref + _EPS))
        r[~all_ok] = np.nan
        out.append(r)
    return out


def _held_inputs(f: TrialFeatures, limbs: Sequence[Limb], channels: Sequence[str],
                 max_hold: int) -> tuple[np.ndarray, np.ndarray]:
    """(values (T, L, C), available (T, L)) of ``limbs`` with the causal hold; absent limbs unavailable."""
    from limbwatch.detect.models._common import causal_hold

    g = f.grid
    idx = channel_indices(g, channels, where=f.name)
    vals = np.full((g.n_ticks, len(limbs), len(idx)), np.nan)
    pres = np.zeros((g.n_ticks, len(limbs)), dtype=bool)
    for j, lb in enumerate(limbs):
        if lb in g.limbs:
            k = g.limb_index(lb)
            vals[:, j, :] = g.values[:, k][:, idx]
            pres[:, j] = g.present[:, k] & np.isfinite(g.values[:, k][:, idx]).all(axis=1)
    return causal_hold(vals, pres, max_hold)


def _held_window_features(vals: np.ndarray, avail: np.ndarray, cfg: WindowFeatureConfig,
                          channels: Sequence[str]) -> np.ndarray:
    """Features (T, L, F) of held values (T, L, C) with availability (T, L); NaN where incomplete."""
    lay = layout(channels)
    T, L = avail.shape
    W = cfg.window_ticks
    out = np.full((T, L, n_features(cfg, channels, L)), np.nan)
    if T < W:
        return out
    xv = np.lib.stride_tricks.sliding_window_view(vals, W, axis=0)  # (T-W+1, L, C, W)
    av = np.lib.stride_tricks.sliding_window_view(avail, W, axis=0)  # (T-W+1, L, W)
    for s in range(0, T - W + 1, _CHUNK):
        e = min(s + _CHUNK, T - W + 1)
        xw = np.ascontiguousarray(np.moveaxis(xv[s:e], 3, 1))  # (n, W, L, C)
        aw = np.ascontiguousarray(np.moveaxis(av[s:e], 2, 1))  # (n, W, L)
        out[s + W - 1:e + W - 1] = _features_of_windows(xw, aw, cfg, lay)
    return out


def window_features(f: TrialFeatures, cfg: WindowFeatureConfig, channels: Sequence[str],
                    limbs: Sequence[Limb] = ARRAY_ORDER) -> np.ndarray:
    """Features of every tick of a trial: (T, len(limbs), F); NaN before the first full window and where
    data is missing (see the module doc)."""
    if f.grid.n_ticks < cfg.window_ticks:
        return np.full((f.grid.n_ticks, len(limbs), n_features(cfg, channels, len(limbs))), np.nan)
    vals, avail = _held_inputs(f, limbs, channels, cfg.max_hold_ticks)
    return _held_window_features(vals, avail, cfg, channels)


def tick_matrix(f: TrialFeatures, channels: Sequence[str], limbs: Sequence[Limb] = ARRAY_ORDER) -> np.ndarray:
    """A trial's ticks as rows (T, L*C), limb-major, NaN where a limb has no record: the input of
    :class:`WindowFeatures`."""
    g = f.grid
    idx = channel_indices(g, channels, where=f.name)
    out = np.full((g.n_ticks, len(limbs), len(idx)), np.nan)
    for j, lb in enumerate(limbs):
        if lb in g.limbs:
            k = g.limb_index(lb)
            v = g.values[:, k][:, idx]
            out[:, j, :] = np.where(g.present[:, k][:, None], v, np.nan)
    return out.reshape(g.n_ticks, -1)


class WindowFeatures(TransformerMixin, BaseEstimator):
    """The window features as a scikit-learn transformer, for a ``Pipeline``.

    ``X``: one stream of ticks in time order, (T, L*C) limb-major (:func:`tick_matrix`), NaN
    where a limb has no record. ``transform(X)``: the features of limb ``limb`` (index into the
    L limbs), (T, F), or of every limb, (T, L*F), when ``limb`` is ``None``. Rows whose window is
    incomplete are NaN (``incomplete="nan"``, one row per tick) or left out (``"drop"``, what an
    estimator after it in a ``Pipeline`` can fit on). The same numbers as :func:`window_features`.
    Stateless: ``fit`` only checks the width.
    """

    def __init__(self, channels: tuple[str, ...] = ("position_m", "velocity_mps"), n_limbs: int = 4,
                 limb: int | None = None, window_ticks: int = 60, stats: tuple[str, ...] = STATS,
                 load_share: bool = True, phase: bool = True, min_share: float = 0.8, max_hold_ticks: int = 3,
                 incomplete: str = "nan", contrast: bool = False):
        self.channels = channels
        self.n_limbs = n_limbs
        self.limb = limb
        self.window_ticks = window_ticks
        self.stats = stats
        self.load_share = load_share
        self.phase = phase
        self.min_share = min_share
        self.max_hold_ticks = max_hold_ticks
        self.incomplete = incomplete
        self.contrast = contrast

    def config(self) -> WindowFeatureConfig:
        return WindowFeatureConfig(self.window_ticks, tuple(self.stats), self.load_share, self.phase,
                                   self.min_share, self.max_hold_ticks, self.contrast)

    def fit(self, X, y=None) -> WindowFeatures:
        X = validate_data(self, X, dtype=np.float64, ensure_all_finite="allow-nan")
        if X.shape[1] != self.n_limbs * len(self.channels):
            raise ValueError(f"X has {X.shape[1]} columns, expected n_limbs * len(channels) = "
                             f"{self.n_limbs * len(self.channels)}")
        if self.incomplete not in ("nan", "drop"):
            raise ValueError(f"incomplete must be 'nan' or 'drop', got {self.incomplete!r}")
        self.config()  # validates
        return self

    def transform(self, X) -> np.ndarray:
        check_is_fitted(self)
        X = validate_data(self, X, dtype=np.float64, ensure_all_finite="allow-nan", reset=False)
        from limbwatch.detect.models._common import causal_hold

        T = X.shape[0]
        vals = X.reshape(T, self.n_limbs, len(self.channels))
        vals, avail = causal_hold(vals, np.isfinite(vals).all(axis=2), self.max_hold_ticks)
        F = _held_window_features(vals, avail, self.config(), self.channels)
        out = F.reshape(T, -1) if self.limb is None else F[:, self.limb, :]
        return out[np.isfinite(out).all(axis=1)] if self.incomplete == "drop" else out

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.input_tags.allow_nan = True
        return tags


class WindowStream:
    """The same features tick by tick: ``push(values (L, C), present (L,)) -> (L, F)`` (NaN until full)."""

    def __init__(self, cfg: WindowFeatureConfig, channels: Sequence[str], n_limbs: int = 4):
        from limbwatch.detect.models._common import TickBuffer

        self.cfg = cfg
        self.lay = layout(channels)
        self.F = n_features(cfg, channels, n_limbs)
        self.L = n_limbs
        self.buf = TickBuffer(cfg.window_ticks, n_limbs, len(channels), cfg.max_hold_ticks)

    def reset(self) -> None:
        self.buf.reset()

    def push(self, values: np.ndarray, present: np.ndarray) -> np.ndarray:
        present = np.asarray(present, bool) & np.isfinite(values).all(axis=1)
        self.buf.push(np.asarray(values, np.float64), present)
        if self.buf.count < self.cfg.window_ticks:
            return np.full((self.L, self.F), np.nan)
        vals, avail = self.buf.ordered()
        return _features_of_windows(vals[None], avail[None], self.cfg, self.lay)[0]
