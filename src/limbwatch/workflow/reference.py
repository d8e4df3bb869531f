"""The reference row of the robot-pool protocol (issue 28): 1 s window statistics, a Ledoit-Wolf distance, a forest.

What a plain baseline does on the same splits as limbwatch, so the table shows where limbwatch's defaults
fall short of it. Pure functions plus two small fitted objects; scikit-learn does the statistics.

**Windows** (:func:`window_stats`): trailing windows of ``window_s`` (1 s) ending every ``hop_s`` (0.25 s)
on the trial's tick grid; a window is used when at least ``min_motion`` (90 %) of its ticks are in motion
(:attr:`TrialFeatures.motion`). Its features: the mean and the standard deviation over the window of every
channel of every limb (missing records left out; a channel with no record in the window is 0), so
``2 x limbs x channels`` numbers. A window's label is the state of its last tick (N or the lost limb).

**Unlabeled** (:class:`MahalanobisReference`): the features standardised by the intact fitting windows,
one Ledoit-Wolf covariance (``sklearn.covariance.LedoitWolf``) fitted on them, the squared Mahalanobis
distance of each window. *Threshold rule*: the largest distance over the windows of the intact
calibration trials (the intact training trials the covariance was not fitted on) times ``margin``
(1.0). The same per limb (a covariance on that limb's features alone, its own largest calibration
distance): the limb named is the one whose distance is the largest multiple of its own level. No
probability: its confidence is reported as None (so it can never count as a *confident* wrong limb).

**Labelled** (:class:`ForestReference`): a random forest (``sklearn.ensemble.RandomForestClassifier``,
200 trees, seeded) on the windows of the labelled training trials (fit + calibration part), classes
N + each limb present; confidence = the forest's probability of the limb named.

**Verdict per trial** (both): an *alarm* when ``confirm`` (2) consecutive windows are abnormal (the
distance over its threshold; the forest's most probable class not N) and, for the forest, name the same
limb. Alarm time: the end of the second window (controller clock, as ``fault_time_ms``). The trial's
verdict is the limb of its first alarm (N when none); after an alarm the rule is re-armed (a new run of
``confirm`` windows) so further alarms on intact motion count as false alarms, as limbwatch's CUSUM does.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from limbwatch.detect.features import STATE_INDEX, TrialFeatures
from limbwatch.limbs import CONDITIONS, Condition

REFERENCE_NAME = "reference"


@dataclass(frozen=True)
class ReferenceConfig:
    window_s: float = 1.0
    hop_s: float = 0.25
    min_motion: float = 0.9  # share of a window's ticks in motion for it to count
    confirm: int = 2  # consecutive abnormal windows for an alarm
    margin: float = 1.0  # Mahalanobis level = margin x the largest intact calibration distance
    n_trees: int = 200
    seed: int = 0


@dataclass(frozen=True)
class Windows:
    """The windows of one trial: features (n, 2 L C), end tick, state of the end tick, limbs of the grid."""

    x: np.ndarray
    end: np.ndarray
    state: np.ndarray
    n_limbs: int
    n_channels: int


def window_stats(f: TrialFeatures, cfg: ReferenceConfig = ReferenceConfig()) -> Windows:
    """The trailing 1 s windows of ``f`` (see the module doc)."""
    g = f.grid
    rate = g.rate_hz or 60.0
    w = max(int(round(cfg.window_s * rate)), 2)
    hop = max(int(round(cfg.hop_s * rate)), 1)
    T, L, C = g.values.shape
    ends = np.arange(w, T + 1, hop)  # exclusive end index
    if ends.size == 0:
        return Windows(np.zeros((0, 2 * L * C)), np.zeros(0, int), np.zeros(0, np.int8), L, C)
    v = g.values.reshape(T, L * C).astype(np.float64)
    ok = np.isfinite(v)
    v0 = np.where(ok, v, 0.0)
    z = np.zeros((1, L * C))
    c1 = np.concatenate([z, np.cumsum(v0, axis=0)])
    c2 = np.concatenate([z, np.cumsum(v0 * v0, axis=0)])
    cn = np.concatenate([z, np.cumsum(ok, axis=0)])
    cm = np.concatenate([[0], np.cumsum(f.motion.astype(np.int64))])
    n = cn[ends] - cn[ends - w]
    s1 = c1[ends] - c1[ends - w]
    s2 = c2[ends] - c2[ends - w]
    nn = np.maximum(n, 1)
    mean = np.where(n > 0, s1 / nn, 0.0)
    var = np.where(n > 1, np.maximum(s2 / nn - mean * mean, 0.0), 0.0)
    moving = (cm[ends] - cm[ends - w]) >= cfg.min_motion * w
    x = np.concatenate([mean, np.sqrt(var)], axis=1)[moving]
    e = ends[moving] - 1
    return Windows(x, e, f.state[e], L, C)


def _limb_columns(L: int, C: int, j: int) -> np.ndarray:
    base = np.arange(j * C, (j + 1) * C)
    return np.concatenate([base, L * C + base])


def _runs(abnormal: np.ndarray, label: np.ndarray, confirm: int) -> list[int]:
    """Indices of the windows at which an alarm fires (``confirm`` in a row with the same label; re-armed)."""
    out, run, prev = [], 0, None
    for i in range(abnormal.size):
        if abnormal[i] and (run == 0 or label[i] == prev):
            run += 1
        elif abnormal[i]:
            run = 1
        else:
            run = 0
        prev = label[i] if abnormal[i] else None
        if run >= confirm:
            out.append(i)
            run, prev = 0, None
    return out


class _Reference:
    cfg: ReferenceConfig
    same_limb = True  # the confirming windows must name the same limb

    def _window_verdicts(self, wins: Windows) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per window: abnormal?, the limb code named (index into CONDITIONS), its confidence (NaN: none)."""
        raise NotImplementedError

    def judge(self, f: TrialFeatures) -> dict:
        """The verdict record of one trial (the fields :func:`limbwatch.workflow.protocol.trial_record` makes)."""
        wins = window_stats(f, self.cfg)
        n_idx = STATE_INDEX[Condition.N]
        if wins.x.shape[0] == 0:
            alarms = []
            ab = lab = conf = np.zeros(0)
        else:
            ab, lab, conf = self._window_verdicts(wins)
            alarms = _runs(ab, lab if self.same_limb else np.zeros_like(lab), self.cfg.confirm)
        g = f.grid
        verdict, confidence, at = "N", None, None
        if alarms:
            i = alarms[0]
            verdict = CONDITIONS[int(lab[i])].value
            c = conf[i - self.cfg.confirm + 1: i + 1]
            confidence = None if not np.isfinite(c).all() else float(np.mean(c))
            at = float(g.t0_ms + 1000.0 * g.time_s[wins.end[i]])
        fa = sum(1 for i in alarms if wins.state[i] == n_idx)
        return {"verdict": verdict, "confidence": confidence, "alarm_time_ms": at, "false_alarms": fa,
                "intact_motion_ticks": int((f.motion & (f.state == n_idx)).sum()), "rate_hz": float(g.rate_hz or 60.0)}


class MahalanobisReference(_Reference):
    """The unlabeled reference: Ledoit-Wolf Mahalanobis distance of the window statistics (module doc)."""

    same_limb = False  # the alarm is the whole-robot distance; the limb is named at the alarm's window

    def __init__(self, cfg: ReferenceConfig = ReferenceConfig()):
        self.cfg = cfg

    def fit(self, fit: Sequence[TrialFeatures], cal: Sequence[TrialFeatures]) -> MahalanobisReference:
        from sklearn.covariance import LedoitWolf

        xs = [window_stats(f, self.cfg) for f in fit if f.condition is None or f.condition.is_intact]
        cs = [window_stats(f, self.cfg) for f in cal if f.condition is None or f.condition.is_intact]
        x = np.concatenate([w.x for w in xs]) if xs else np.zeros((0, 0))
        xc = np.concatenate([w.x for w in cs]) if cs else np.zeros((0, 0))
        if x.shape[0] < 3 or xc.shape[0] < 1:
            raise ValueError("the Mahalanobis reference needs intact windows to fit and others to calibrate on")
        self.L_, self.C_ = xs[0].n_limbs, xs[0].n_channels
        self.mu_ = x.mean(axis=0)
        sd = x.std(axis=0)
        self.sd_ = np.where(sd > 1e-9, sd, 1.0)
        zx, zc = (x - self.mu_) / self.sd_, (xc - self.mu_) / self.sd_
        self.cols_ = [np.arange(zx.shape[1])] + [_limb_columns(self.L_, self.C_, j) for j in range(self.L_)]
        self.cov_ = [LedoitWolf().fit(zx[:, c]) for c in self.cols_]
        self.level_ = np.array([self.cfg.margin * float(m.mahalanobis(zc[:, c]).max())
                                for m, c in zip(self.cov_, self.cols_, strict=True)])
        self.level_ = np.maximum(self.level_, 1e-9)
        limbs = fit[0].grid.limbs
        self.codes_ = [STATE_INDEX[Condition.of(lb)] for lb in limbs]
        self.limbs_ = tuple(lb.name for lb in limbs)
        return self

    def _window_verdicts(self, wins: Windows):
        z = (wins.x - self.mu_) / self.sd_
        d = np.stack([m.mahalanobis(z[:, c]) for m, c in zip(self.cov_, self.cols_, strict=True)], axis=1)
        ratio = d / self.level_
        ab = ratio[:, 0] > 1.0
        j = np.argmax(ratio[:, 1:], axis=1)
        lab = np.asarray(self.codes_)[j]
        return ab, lab, np.full(len(ab), np.nan)


class ForestReference(_Reference):
    """The labelled reference: a random forest on the window statistics, classes N + each limb (module doc)."""

    def __init__(self, cfg: ReferenceConfig = ReferenceConfig()):
        self.cfg = cfg

    def fit(self, train: Sequence[TrialFeatures]) -> ForestReference:
        from sklearn.ensemble import RandomForestClassifier

        ws = [window_stats(f, self.cfg) for f in train]
        x = np.concatenate([w.x for w in ws]) if ws else np.zeros((0, 0))
        y = np.concatenate([w.state for w in ws]) if ws else np.zeros(0)
        if x.shape[0] < 2 or len(np.unique(y)) < 2:
            raise ValueError("the forest reference needs windows of at least two classes (N and a fault)")
        self.forest_ = RandomForestClassifier(n_estimators=self.cfg.n_trees, random_state=self.cfg.seed,
                                              min_samples_leaf=2, n_jobs=1).fit(x, y.astype(int))
        return self

    def _window_verdicts(self, wins: Windows):
        p = self.forest_.predict_proba(wins.x)
        cls = self.forest_.classes_
        k = np.argmax(p, axis=1)
        lab = cls[k]
        n_idx = STATE_INDEX[Condition.N]
        return lab != n_idx, lab, p[np.arange(len(k)), k]


__all__ = ["REFERENCE_NAME", "ForestReference", "MahalanobisReference", "ReferenceConfig", "Windows", "window_stats"]
