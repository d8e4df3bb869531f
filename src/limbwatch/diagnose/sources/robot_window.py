"""The whole robot's signals over a window, for the alarm without fault labels (``DiagnoserConfig.intact_alarm``).

Every ``hop_s`` seconds, over the last ``window_s`` seconds, the mean and the standard deviation of every channel
of every limb (a channel without a record in the window: 0; limbs in array order, so ``8 C`` numbers). A window
counts when at least ``min_gated_share`` of its ticks are in the Diagnoser's motion gate. Fitted on intact
windows only, with no fault label anywhere:

* the features standardised by the fitting windows, one Ledoit-Wolf covariance (``sklearn.covariance``) over all
  of them (**the robot's distance** ``d0``, a squared Mahalanobis distance) and one per limb on that limb's
  ``2 C`` features alone (``d_j``);
* each distance's **level**: ``margin`` x the largest one over the windows of *other* intact trials (the
  calibration trials when :meth:`RobotWindowSource.fit_split` is given them, else the fitting trials out of
  ``folds`` folds): the ratio ``r = d / level`` above 1 is further from intact motion than any intact window the
  covariance did not see.

So the alarm reads one distance over every channel of every limb at once (a lost leg that unloads its diagonal
partner moves the whole robot's statistics, not one limb's), and the limb is judged by each limb's own distance
over its own intact maximum (:mod:`..intact_arbiter` decides). This is the reference row of the robot-pool
protocol (:class:`limbwatch.workflow.reference.MahalanobisReference`) as an evidence source: the same arithmetic
tick by tick, in batch and stream (a test holds the compiled tick equal to the vectorised windows).

As an evidence source (:mod:`.base`) its per-limb level is ``log r_j`` clipped to ``[-clip_nats, clip_nats]``,
held between evaluations.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from limbwatch.diagnose.sources.base import EvidenceSource, Run
from limbwatch.diagnose.sources.window import WindowRing, limb_arrays, ring_update, shared_channels, whitener


@dataclass(frozen=True)
class RobotWindowConfig:
    window_s: float = 1.0
    hop_s: float = 0.25  # one window judged every this many seconds
    min_gated_share: float = 0.9  # a window counts when this share of its ticks is in the motion gate
    margin: float = 1.0  # level = margin x the largest distance over intact windows the fit did not see
    folds: int = 4  # fit() without calibration trials: the level out of this many folds of trials
    max_fit_samples: int = 50_000  # the covariance's windows at most (a deterministic stride)
    min_fit_samples: int = 20
    clip_nats: float = 8.0

    def __post_init__(self) -> None:
        if not (self.window_s > 0 and self.hop_s > 0 and self.margin > 0):
            raise ValueError("window_s, hop_s and margin must be > 0")
        if not 0 < self.min_gated_share <= 1:
            raise ValueError("min_gated_share must be in (0, 1]")
        if self.folds < 2:
            raise ValueError("folds must be >= 2")


class RobotWindowState(WindowRing):
    """One stream's window (:class:`~.window.WindowRing`), the gate's ring, the last judged window's ratios."""

    __slots__ = ("gring", "cnt", "hop", "need", "feat", "work", "ratio", "judged")

    def __init__(self, W: int, hop: int, need: int, C: int, idx: np.ndarray):
        super().__init__(W, C, idx)
        self.hop, self.need = hop, need
        self.gring = np.zeros(W, dtype=np.int64)
        self.cnt = np.zeros(2, dtype=np.int64)  # ticks seen, gated ticks in the ring
        self.feat = np.zeros(8 * C)
        self.work = np.zeros(8 * C)
        self.ratio = np.zeros(5)  # the last judged window's r0 (the robot) and r_j (array order)
        self.judged = False  # this tick judged a window


@njit(cache=True, nogil=True)
def _distance(feat, mean, whiten, lo, hi, work):  # pragma: no cover - compiled
    """||whiten (feat[lo:hi] - mean)||^2."""
    D = hi - lo
    for c in range(D):
        work[c] = feat[lo + c] - mean[c]
    d2 = 0.0
    for r in range(D):
        acc = 0.0
        for c in range(D):
            acc += whiten[r, c] * work[c]
        d2 += acc * acc
    return d2


@njit(cache=True, nogil=True)
def robot_window_step(values, present, codes, idx, ring, okr, pos, s1, s2, n, gring, cnt, gate, hop, need,
                      mean0, whiten0, mean_l, whiten_l, levels, active, clip, feat, work, ratio,
                      level):  # pragma: no cover - compiled
    """One tick: the ring, its sums and the gate's ring; at a window's end (every ``hop`` ticks once the ring is
    full) with ``need`` gated ticks in it, the ratios ``ratio`` (r0, r_j) and the clipped ``level``. Returns
    (the ring's next slot, whether a window was judged)."""
    W = ring.shape[0]
    g_old = gring[pos]
    nxt = ring_update(values, present, codes, idx, ring, okr, pos, s1, s2, n)
    gnew = 1 if gate else 0
    gring[pos] = gnew
    cnt[1] += gnew - g_old
    cnt[0] += 1
    if cnt[0] < W or (cnt[0] - W) % hop != 0 or cnt[1] < need:
        return nxt, False
    C = idx.shape[0]
    for j in range(4):
        for c in range(C):
            k = n[j, c]
            m = s1[j, c] / k if k > 0 else 0.0
            v = s2[j, c] / k - m * m if k > 1 else 0.0
            feat[j * 2 * C + c] = m
            feat[j * 2 * C + C + c] = math.sqrt(v) if v > 0.0 else 0.0
    ratio[0] = _distance(feat, mean0, whiten0, 0, 8 * C, work) / levels[0]
    for j in range(4):
        if not active[j]:
            ratio[1 + j] = 0.0
            level[j] = 0.0
            continue
        r = _distance(feat, mean_l[j], whiten_l[j], j * 2 * C, (j + 1) * 2 * C, work) / levels[1 + j]
        ratio[1 + j] = r
        lv = math.log(max(r, 1e-300))
        level[j] = min(max(lv, -clip), clip)
    return nxt, True


def _d2(X: np.ndarray, mu: np.ndarray, W: np.ndarray) -> np.ndarray:
    return (((X - mu) @ W.T) ** 2).sum(axis=1)


class RobotWindowSource(EvidenceSource):
    name = "robot_window"
    config_class = RobotWindowConfig


    def _ticks(self, rate_hz: float) -> tuple[int, int, int]:
        """(window, hop, gated ticks needed) at a rate."""
        c = self.config
        W = max(2, int(round(c.window_s * rate_hz)))
        return W, max(1, int(round(c.hop_s * rate_hz))), int(math.ceil(c.min_gated_share * W - 1e-9))

    def windows(self, run: Run, idx: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(features (n, 8C), end ticks (n,)) of the trial's judged windows: the arithmetic of the tick, vectorised."""
        if idx is None:
            idx = np.asarray([run.channels.index(n) for n in self.channels_])
        g = run.features.grid
        T, C = g.n_ticks, len(idx)
        W, hop, need = self._ticks(run.rate_hz)
        x, ok = limb_arrays(g, idx)
        ends = np.arange(W - 1, T, hop)
        if ends.size == 0:
            return np.zeros((0, 8 * C)), np.zeros(0, dtype=np.int64)

        def wsum(a):
            c = np.concatenate([np.zeros((1, *a.shape[1:])), np.cumsum(a, axis=0)])
            return c[ends + 1] - c[ends + 1 - W]

        gated = wsum(run.gate.astype(np.int64))
        keep = gated >= need
        ends = ends[keep]
        s1, s2, k = wsum(x), wsum(x * x), wsum(ok)  # over the kept windows' ends
        kk = np.where(k > 0, k, 1.0)
        m = np.where(k > 0, s1 / kk, 0.0)
        var = np.where(k > 1, s2 / kk - m * m, 0.0)
        sd = np.sqrt(np.maximum(var, 0.0))
        F = np.concatenate([m, sd], axis=2).reshape(len(ends), 8 * C)
        return F, ends

    def _intact_windows(self, runs: Sequence[Run], idxs) -> list[np.ndarray]:
        out = []
        for r, idx in zip(runs, idxs, strict=True):
            F, e = self.windows(r, idx)
            out.append(F[r.features.state[e] == 0] if len(e) else F)
        return out

    def _fit_cov(self, X: np.ndarray, C: int):
        X = X[np.linspace(0, len(X) - 1, min(len(X), self.config.max_fit_samples)).astype(int)]
        m0, w0 = whitener(X)
        ml, wl = [], []
        for j in range(4):
            mj, wj = whitener(X[:, j * 2 * C:(j + 1) * 2 * C])
            ml.append(mj)
            wl.append(wj)
        return m0, w0, np.stack(ml), np.stack(wl)

    def _distances(self, F: np.ndarray, cov, C: int) -> np.ndarray:
        """(n, 5) the robot's and each limb's squared distance of windows ``F``."""
        m0, w0, ml, wl = cov
        d = [_d2(F, m0, w0)] + [_d2(F[:, j * 2 * C:(j + 1) * 2 * C], ml[j], wl[j]) for j in range(4)]
        return np.stack(d, axis=1)

    def fit(self, runs: Sequence[Run]) -> RobotWindowSource:
        """Covariances on every run's intact windows; levels out of ``folds`` folds of the runs."""
        return self.fit_split(runs, None)

    def fit_split(self, runs: Sequence[Run], level_runs: Sequence[Run] | None) -> RobotWindowSource:
        """Covariances on ``runs``' intact windows, levels on ``level_runs``' (None: out of fold over ``runs``)."""
        self.fitted_ = False
        names = shared_channels(list(runs) + list(level_runs or []))
        if names is None:
            return self
        cfg = self.config
        C = len(names)
        xs = self._intact_windows(runs, [np.asarray([r.channels.index(n) for n in names]) for r in runs])
        X = np.concatenate(xs) if xs else np.zeros((0, 8 * C))
        if len(X) < cfg.min_fit_samples:
            return self
        # a limb with no record in any intact window (a three-legged layout) is not judged
        active = np.asarray([bool(np.any(X[:, j * 2 * C:(j + 1) * 2 * C] != 0.0)) for j in range(4)])
        peak = np.zeros(5)
        cov = None
        if level_runs:
            cs = self._intact_windows(level_runs, [np.asarray([r.channels.index(n) for n in names])
                                                   for r in level_runs])
            Xc = np.concatenate(cs) if cs else np.zeros((0, 8 * C))
            if len(Xc) == 0:
                return self
            cov = self._fit_cov(X, C)
            peak = self._distances(Xc, cov, C).max(axis=0)
            n_level = len(level_runs)
        else:
            fold = np.arange(len(xs)) % cfg.folds
            for q in range(min(cfg.folds, len(xs))):
                tr = [x for x, f in zip(xs, fold, strict=True) if f != q]
                te = [x for x, f in zip(xs, fold, strict=True) if f == q and len(x)]
                Xt = np.concatenate(tr) if tr else np.zeros((0, 8 * C))
                if len(Xt) < cfg.min_fit_samples or not te:
                    continue
                peak = np.maximum(peak, self._distances(np.concatenate(te), self._fit_cov(Xt, C), C).max(axis=0))
            n_level = len(xs)
            if not (peak > 0).all():
                return self
        m0, w0, ml, wl = cov if cov is not None else self._fit_cov(X, C)
        self.mean0_, self.whiten0_, self.mean_l_, self.whiten_l_ = m0, w0, ml, wl
        self.levels_ = np.maximum(cfg.margin * peak, 1e-9)
        self.active_ = active
        self.channels_ = names
        self.report_ = {"fit_windows": int(len(X)), "level_trials": int(n_level),
                        "levels": [float(v) for v in self.levels_],
                        "level_from": "calibration trials" if level_runs else f"{cfg.folds} folds of the fit trials"}
        self._contiguous()
        self.fitted_ = True
        return self

    _ARRAYS = {"mean0_": np.float64, "whiten0_": np.float64, "mean_l_": np.float64, "whiten_l_": np.float64,
               "levels_": np.float64, "active_": np.bool_}

    def _contiguous(self) -> None:
        for name, dtype in self._ARRAYS.items():
            setattr(self, name, np.ascontiguousarray(getattr(self, name), dtype=dtype))

    def ratios(self, run: Run) -> tuple[np.ndarray, np.ndarray]:
        """(ratios (n, 5): r0 and r_j, end ticks (n,)) of the trial's judged windows (vectorised)."""
        F, e = self.windows(run)
        C = len(self.channels_)
        r = self._distances(F, (self.mean0_, self.whiten0_, self.mean_l_, self.whiten_l_), C) / self.levels_
        r[:, 1:][:, ~self.active_] = 0.0
        return r, e

    # ---------------------------------------------------------------- per tick
    def start(self, channels, rate_hz):
        if not self.fitted or not set(self.channels_) <= set(channels):
            return None
        idx = np.asarray([list(channels).index(n) for n in self.channels_], dtype=np.int64)
        W, hop, need = self._ticks(rate_hz)
        return RobotWindowState(W, hop, need, len(idx), idx)

    def step(self, state, values, present, codes, gate, z):
        s = state
        s.pos, s.judged = robot_window_step(
            values, present, codes, s.idx, s.ring, s.okr, s.pos, s.s1, s.s2, s.n, s.gring, s.cnt, gate, s.hop,
            s.need, self.mean0_, self.whiten0_, self.mean_l_, self.whiten_l_, self.levels_, self.active_,
            float(self.config.clip_nats), s.feat, s.work, s.ratio, s.level)
        return s.level

    # ---------------------------------------------------------------- JSON
    def _state_json(self) -> dict:
        return {"channels": list(self.channels_), "mean0": self.mean0_.tolist(), "whiten0": self.whiten0_.tolist(),
                "mean_limb": self.mean_l_.tolist(), "whiten_limb": self.whiten_l_.tolist(),
                "levels": self.levels_.tolist(), "active": self.active_.tolist(), "report": self.report_}

    def _load_state(self, d: Mapping) -> None:
        self.channels_ = tuple(d["channels"])
        self.mean0_ = np.asarray(d["mean0"], float)
        self.whiten0_ = np.asarray(d["whiten0"], float)
        self.mean_l_ = np.asarray(d["mean_limb"], float)
        self.whiten_l_ = np.asarray(d["whiten_limb"], float)
        self.levels_ = np.asarray(d["levels"], float)
        self.active_ = np.asarray(d["active"], bool)
        self.report_ = dict(d.get("report") or {})
        D = 2 * len(self.channels_)
        if self.whiten0_.shape != (4 * D, 4 * D) or self.whiten_l_.shape != (4, D, D) or self.levels_.shape != (5,) \
                or self.mean0_.shape != (4 * D,) or self.mean_l_.shape != (4, D) or self.active_.shape != (4,):
            raise ValueError("robot_window: the arrays' shapes do not match its channels")
        self._contiguous()


__all__ = ["RobotWindowConfig", "RobotWindowSource", "RobotWindowState", "robot_window_step"]
