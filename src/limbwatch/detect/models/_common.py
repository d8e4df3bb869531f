"""Shared pieces of the extra detectors: causal hold, joint inputs, seeded torch training, NumPy layers.

Conventions (all models of this package):

* Inputs are a trial's grid channels ``channels_`` of the limbs ``limbs_``; a
  missing record of a limb is held from that limb's previous record for at most
  ``max_hold_ticks`` ticks (causal: never from a later record), else unavailable.
* A joint model (all limbs at once) scores tick ``t`` only when every limb is
  available at ``t`` (windowed: at every tick of the window); limb ``L`` is scored
  when it is a sample (in motion, with a real record at ``t``).
* Training: torch, CPU, one thread, deterministic algorithms, a seeded generator
  for initialisation and shuffling; the best epoch on the validation loss is kept.
  Scoring: NumPy only.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from limbwatch.detect.features import STATE_INDEX, TrialFeatures, channel_indices
from limbwatch.detect.nn import numpy_forward, seeded_module, train_module  # noqa: F401  (one loop, one forward)
from limbwatch.errors import ModelError
from limbwatch.limbs import ARRAY_ORDER, Condition, Limb

N_IDX = STATE_INDEX[Condition.N]


def causal_hold(values: np.ndarray, present: np.ndarray, max_hold_ticks: int) -> tuple[np.ndarray, np.ndarray]:
    """Forward-fill each limb's missing cells from its last record, at most ``max_hold_ticks`` ticks.

    ``values`` (T, L, C), ``present`` (T, L). Returns (filled values, available (T, L)).
    """
    T, L = present.shape
    out = values.copy()
    avail = present.copy()
    if T == 0 or present.all():
        return out, avail
    t = np.arange(T)
    for j in range(L):
        have = present[:, j]
        if have.all():
            continue
        last = np.where(have, t, -1)
        last = np.maximum.accumulate(last)
        ok = (last >= 0) & (t - last <= max_hold_ticks)
        fill = ok & ~have
        out[fill, j, :] = values[last[fill], j, :]
        avail[:, j] = ok
    return out, avail


def joint_inputs(f: TrialFeatures, limbs: Sequence[Limb], channels: Sequence[str],
                 max_hold_ticks: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(X (T, L*C) float64 limb-major, all_available (T,), sample (T, L) of ``limbs``).

    ``sample[t, j]``: limb ``limbs[j]`` is a sample at ``t`` (in motion, real record).
    Ticks where a limb is not in the grid at all are unavailable.
    """
    g = f.grid
    T = g.n_ticks
    idx = channel_indices(g, channels, where=f.name)
    C = len(idx)
    vals = np.full((T, len(limbs), C), np.nan)
    pres = np.zeros((T, len(limbs)), dtype=bool)
    for j, lb in enumerate(limbs):
        if lb in g.limbs:
            k = g.limb_index(lb)
            vals[:, j, :] = g.values[:, k][:, idx]
            pres[:, j] = g.present[:, k]
    filled, avail = causal_hold(vals, pres, max_hold_ticks)
    sample = pres & f.motion[:, None]
    return filled.reshape(T, len(limbs) * C), avail.all(axis=1), sample


def intact_motion_ticks(f: TrialFeatures) -> np.ndarray:
    return f.motion & (f.state == N_IDX)


def dense_forward(layers: Sequence[tuple[np.ndarray, np.ndarray]], x: np.ndarray) -> np.ndarray:
    """MLP on NumPy: ReLU after every layer but the last (:func:`limbwatch.detect.nn.numpy_forward`)."""
    return numpy_forward(layers, x, final_relu=False)


def subsample(n: int, k: int, seed: int) -> np.ndarray:
    """At most ``k`` sorted indices of ``range(n)``, chosen with a seeded generator."""
    if n <= k:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, k, replace=False))


def get_array(arrays: Mapping[str, np.ndarray], key: str, shape: tuple[int, ...] | None = None,
              dtype=np.float32) -> np.ndarray:
    if key not in arrays:
        raise ModelError(f"weights: the tensor {key!r} is missing")
    a = np.asarray(arrays[key])
    if shape is not None and tuple(a.shape) != tuple(shape):
        raise ModelError(f"weights: the tensor {key!r} has shape {tuple(a.shape)}, expected {tuple(shape)}")
    if a.dtype != np.dtype(dtype):
        raise ModelError(f"weights: the tensor {key!r} is {a.dtype}, expected {np.dtype(dtype)}")
    if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
        raise ModelError(f"weights: the tensor {key!r} holds non-finite values")
    return np.ascontiguousarray(a)


class TickBuffer:
    """Causal hold + ring buffer of the last ``window`` ticks of all limbs, for streaming scorers.

    ``push(values (L, C), present (L,))`` with limbs in the model's order; ``window_()``
    returns ``(values (W, L, C), available (W, L))`` oldest first, and ``filled`` ticks so far.
    """

    def __init__(self, window: int, n_limbs: int, n_channels: int, max_hold_ticks: int):
        self.window = int(window)
        self.max_hold = int(max_hold_ticks)
        self.vals = np.full((self.window, n_limbs, n_channels), np.nan)
        self.avail = np.zeros((self.window, n_limbs), dtype=bool)
        self.last = np.full((n_limbs, n_channels), np.nan)
        self.age = np.full(n_limbs, 1 << 30)
        self.pos = 0
        self.count = 0

    def reset(self) -> None:
        self.vals[:] = np.nan
        self.avail[:] = False
        self.last[:] = np.nan
        self.age[:] = 1 << 30
        self.pos = 0
        self.count = 0

    def push(self, values: np.ndarray, present: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Add one tick; returns that tick's (held values (L, C), available (L,))."""
        self.age += 1
        self.age[present] = 0
        self.last[present] = values[present]
        ok = self.age <= self.max_hold
        self.vals[self.pos] = self.last
        self.avail[self.pos] = ok
        self.pos = (self.pos + 1) % self.window
        self.count += 1
        return self.last, ok

    def ordered(self) -> tuple[np.ndarray, np.ndarray]:
        i = self.pos
        return (np.concatenate([self.vals[i:], self.vals[:i]]),
                np.concatenate([self.avail[i:], self.avail[:i]]))


class JointTickStream:
    """Per-tick scoring of a joint per-tick model (``pca``, ``dense16``: ``det._limb_errors`` over all
    limbs' channels of one tick) with causal hold; the same numbers as ``score_trial``."""

    def __init__(self, det):
        self.det = det
        self.cols = [lb.code for lb in det.limbs_]
        self.buf = TickBuffer(1, len(det.limbs_), len(det.channels_), det.config.max_hold_ticks)

    def reset(self) -> None:
        self.buf.reset()

    def score(self, values: np.ndarray, present: np.ndarray, gate: bool) -> np.ndarray:
        out = np.full(len(ARRAY_ORDER), np.nan)
        v, ok = self.buf.push(values[self.cols], present[self.cols])
        sample = present[self.cols] & gate
        if not (ok.all() and sample.any()):
            return out
        err = self.det._limb_errors(v.reshape(1, -1))[0]
        for j, c in enumerate(self.cols):
            if sample[j]:
                out[c] = err[j]
        return out


# ------------------------------------------------------------------------------------------ iforest


def joint_score_trial(det, features: TrialFeatures) -> np.ndarray:
    """``score_trial`` of a joint per-tick model: ``det._limb_errors`` on every tick where all limbs'
    channels are known (with causal hold), kept for the limbs that have a sample there."""
    out = np.full((features.grid.n_ticks, len(ARRAY_ORDER)), np.nan)
    x, ok, sample = joint_inputs(features, det.limbs_, det.channels_, det.config.max_hold_ticks)
    rows = np.flatnonzero(ok & sample.any(axis=1))
    if rows.size == 0:
        return out
    err = det._limb_errors(x[rows])
    for j, lb in enumerate(det.limbs_):
        out[rows, lb.code] = np.where(sample[rows, j], err[:, j], np.nan)
    return out
