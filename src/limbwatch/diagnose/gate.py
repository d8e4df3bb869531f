"""The motion gate: evidence only while the robot is in steady motion, judged causally.

:class:`MotionGate` serves batch (:meth:`MotionGate.run`, a whole trial) and streaming
(:meth:`MotionGate.step`, one tick) and both give the same gate; its ring of squared
velocities is per-stream state (a fresh gate per stream). :func:`trial_gate` is the gate
of one trial's features (velocities from the data's motion channel, at the grid's rate).
"""

from __future__ import annotations

import numpy as np

from limbwatch.detect.features import TrialFeatures
from limbwatch.diagnose._kernels import gate_raw
from limbwatch.diagnose.config import DiagnoserConfig, rate_or_default
from limbwatch.trial import MINITAUR_MOTION, MotionSpec


class MotionGate:
    """The causal in-motion gate, one tick at a time (the same object serves batch and streaming).

    Per tick, from each limb's extension velocity: ``short`` and ``long`` = the RMS over the
    last ``gate_window_s`` and ``steady_window_s`` (mean over the limbs with records). Raw
    motion: ``short > gate_velocity_rms_mps`` and ``short >= steady_ratio * long`` (the
    second drops within a few ticks when the robot lands for good, while a trailing window
    alone would still count the settling as motion). A *bout* starts when raw motion
    follows at least ``rest_s`` without; its first ``warmup_s`` are
    not evidence (the first hops after standing). The gate is raw motion past the warm-up.
    """

    def __init__(self, config: DiagnoserConfig, rate_hz: float = 60.0, motion: MotionSpec = MINITAUR_MOTION):
        self.ws = max(1, int(round(config.gate_window_s * rate_hz)))
        self.wl = max(self.ws, int(round(config.steady_window_s * rate_hz)))
        self.thr = float(config.gate_velocity_rms_mps if config.gate_velocity_rms_mps is not None
                         else motion.rms_threshold)
        self.ratio = float(config.steady_ratio)
        ticks = config.ticks(rate_hz)
        self.rest = ticks.rest
        self.warm = ticks.warmup
        self.reset()

    def reset(self) -> None:
        self.v2 = np.zeros((self.wl, 4))
        self.n = np.zeros((self.wl, 4))
        self.pos = 0
        self.off_run = self.rest
        self.since_on = 0

    def _raw(self, short: np.ndarray, long: np.ndarray) -> np.ndarray:
        """Raw motion from the windowed RMS values (short, long), any leading shape."""
        return (short > self.thr) & ((self.ratio <= 0) | (short >= self.ratio * long))

    def _bout(self, raw: bool) -> bool:
        if not raw:
            self.off_run += 1
            return False
        if self.off_run >= self.rest:
            self.since_on = 0
        self.off_run = 0
        self.since_on += 1
        return self.since_on > self.warm

    def step(self, velocity: np.ndarray, present: np.ndarray) -> bool:
        """One tick: velocities (4,) and presence (4,) in array order; True when the tick is evidence.

        The ring holds ``nan_to_num(v) ** 2`` of the present limbs; the windows are summed oldest
        first, as :meth:`run` sums them (compiled: :func:`limbwatch.diagnose._kernels.gate_raw`)."""
        raw, self.pos = gate_raw(self.v2, self.n, self.pos, np.asarray(velocity, dtype=np.float64),
                                 np.asarray(present, dtype=np.bool_), self.ws, self.wl, self.thr, self.ratio)
        return self._bout(raw)

    def run(self, velocity: np.ndarray, present: np.ndarray) -> np.ndarray:
        """The gate over a whole trial, velocities (T, 4) and presence (T, 4): what :meth:`step` gives tick by tick."""
        T = len(present)
        v2 = np.where(present, np.nan_to_num(velocity) ** 2, 0.0)
        n = present.astype(np.float64)

        def window_sums(w):
            acc, cnt = np.zeros((T, 4)), np.zeros((T, 4))
            for k in range(min(w, T) - 1, -1, -1):  # oldest first, as the ring is summed (k >= T adds nothing)
                acc[k:] += v2[:T - k]
                cnt[k:] += n[:T - k]
            return acc, cnt

        short = _windowed_rms(*window_sums(self.ws))
        long = _windowed_rms(*window_sums(self.wl)) if self.ratio > 0 else np.zeros(T)
        raw = self._raw(short, long)
        self.reset()
        return np.array([self._bout(bool(r)) for r in raw], dtype=bool)


def _windowed_rms(acc: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Mean over the limbs with records of sqrt(sum v^2 / count); (..., 4) -> (...)."""
    have = n > 0.5
    rms = np.sqrt(np.where(have, np.maximum(acc, 0.0) / np.where(have, n, 1.0), 0.0))
    k = have.sum(axis=-1)
    return np.where(k > 0, rms.sum(axis=-1) / np.maximum(k, 1), 0.0)


def motion_gate(velocity: np.ndarray, present: np.ndarray, config: DiagnoserConfig,
                motion: MotionSpec = MINITAUR_MOTION) -> np.ndarray:
    """The :class:`MotionGate` over a whole trial: velocities (T, 4), presence (T, 4) -> (T,) bool."""
    return MotionGate(config, motion=motion).run(velocity, present)


def trial_presence(features: TrialFeatures) -> np.ndarray:
    """(T, 4) in array order: the limb had a record at the tick."""
    g = features.grid
    p = np.zeros((g.n_ticks, 4), dtype=bool)
    for j, lb in enumerate(g.limbs):
        p[:, lb.code] = g.present[:, j]
    return p


def trial_gate(features: TrialFeatures, config: DiagnoserConfig) -> np.ndarray:
    """The gate of one trial (T,): velocities of the data's motion channel, windows at the grid's rate
    (15 and 60 ticks at the Minitaur's 60 Hz); all False when the data has no motion channel."""
    g = features.grid
    vel = np.full((g.n_ticks, 4), np.nan)
    pres = np.zeros((g.n_ticks, 4), dtype=bool)
    try:
        ci = g.channel_index(g.motion.channel)
    except KeyError:
        return np.zeros(g.n_ticks, dtype=bool)
    for j, lb in enumerate(g.limbs):
        vel[:, lb.code] = g.values[:, j, ci]
        pres[:, lb.code] = g.present[:, j]
    return MotionGate(config, rate_or_default(g.rate_hz), g.motion).run(vel, pres)


__all__ = ["MotionGate", "motion_gate", "trial_gate", "trial_presence"]
