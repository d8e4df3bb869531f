"""The joint signature: a limb that carries no load, or a joint that does not move, named from its own joints
(issue 13; robots with joint channels, such as the A1's JointState logs).

The per-sample detectors see each limb alone, and on the A1 they name the faulty limb in few trials: a
three-legged gait (the controller's response to a lost leg) or a seized joint changes every limb's
signals. But the faulty limb's own joints say it plainly, compared with the other limbs':

* a leg without its lower part (``lost`` or ``lower``) carries no load: the RMS of its knee (calf) effort
  over the last ``window_s`` is a few per cent of the most loaded other leg's, where an intact leg's stays
  above ~14 % (0.1th percentile, on the A1) even in the phases of a walk where it bears least;
* a seized joint (``locked``) does not move: the RMS of its velocity is at the encoder's noise, a few per
  cent of the same joint's on the fastest other leg.

Per tick and judged limb j, for every watched channel q (the knee effort, each joint's velocity), the ratio
``rel_jq = r_jq / max_{i != j} r_iq`` of windowed RMS values, and the evidence
``e_j = max_q log(level_q / rel_jq)``, clipped to ``+-clip``: positive when some channel of the limb is
below its level. ``level_q = factor x`` the ``quantile`` percentile of ``rel_q`` over the intact gated
ticks of the calibration trials. A CUSUM per limb, ``S_j = max(0, S_j + e_j)`` on gated ticks; the test
fires for the limb with the largest ``S`` once it exceeds ``h = max(margin x`` the largest intact ``S``,
``hold_s`` x the rate), i.e. at least ``hold_s`` of evidence at the clip.

Unlike the loss signature (:mod:`.signature`) the levels do not depend on the gait: a stump does not
carry load in any gait, and a seized joint moves in none. The test is off for data without the channels
(the Minitaur's logs), so nothing measured on them changes. One tick's arithmetic is
:func:`joint_step` (compiled), the same in batch and streaming.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from limbwatch.limbs import ARRAY_ORDER, Limb

#: The channels the joint signature watches: the knee's effort (load) and each joint's velocity (motion).
JOINT_SIGNATURE_CHANNELS = ("calf_tau_Nm", "hip_dq_radps", "thigh_dq_radps", "calf_dq_radps")
#: The smallest ratio the evidence takes a logarithm of.
_REL_FLOOR = 1e-9


@njit(cache=True, nogil=True)
def joint_inputs(tv, tp, codes, idx, vals, pres):  # pragma: no cover - compiled
    """A tick's rows (L, C) into ``vals`` (4, Q) in array order (a limb without a finite record keeps its last
    values: held, as the motion gate holds them) and ``pres`` (4,)."""
    Q = idx.shape[0]
    for j in range(4):
        pres[j] = False
    for i in range(codes.shape[0]):
        if tp[i]:
            ok = True
            for q in range(Q):
                if not np.isfinite(tv[i, idx[q]]):
                    ok = False
            if ok:
                r = codes[i]
                for q in range(Q):
                    vals[r, q] = tv[i, idx[q]]
                pres[r] = True


@njit(cache=True, nogil=True)
def joint_step(vals, ring, rpos, count, judged, gate, log_level, clip, S, E):  # pragma: no cover - compiled
    """Push the tick's ``vals`` (4, Q) squared into the ring (W, 4, Q); on a gated tick with a full window, the
    evidence ``E`` (4,) of the judged limbs and their CUSUM ``S`` in place. Returns (next position, ticks in
    the ring, updated)."""
    W, Q = ring.shape[0], ring.shape[2]
    for j in range(4):
        E[j] = np.nan
        for q in range(Q):
            ring[rpos, j, q] = vals[j, q] * vals[j, q]
    rpos = (rpos + 1) % W
    if count < W:
        count += 1
    if count < W or not gate:
        return rpos, count, False
    r = np.zeros((4, Q))
    for j in range(4):
        for q in range(Q):
            s = 0.0
            for w in range(W):
                s += ring[w, j, q]
            r[j, q] = np.sqrt(s / W)
    for j in range(4):
        if not judged[j]:
            S[j] = 0.0
            continue
        e = -clip
        for q in range(Q):
            m = 0.0
            for i in range(4):
                if i != j and judged[i] and r[i, q] > m:
                    m = r[i, q]
            if m <= 0.0:
                continue
            v = log_level[q] - np.log(max(r[j, q] / m, _REL_FLOOR))
            if v > e:
                e = v
        e = min(max(e, -clip), clip)
        E[j] = e
        S[j] = max(0.0, S[j] + e)
    return rpos, count, True


@njit(cache=True, nogil=True)
def _joint_peak(vals, use, W, judged, log_level, clip):  # pragma: no cover - compiled
    """The largest CUSUM of a trial's inputs (T, 4, Q) over the ticks ``use`` (the fit's intact peak)."""
    ring = np.zeros((W, 4, vals.shape[2]))
    S = np.zeros(4)
    E = np.zeros(4)
    rpos, count, peak = 0, 0, 0.0
    for t in range(vals.shape[0]):
        rpos, count, _ = joint_step(vals[t], ring, rpos, count, judged, use[t], log_level, clip, S, E)
        for j in range(4):
            if S[j] > peak:
                peak = S[j]
    return peak


def joint_signature_index(channels: Sequence[str]) -> np.ndarray | None:
    """The indices of :data:`JOINT_SIGNATURE_CHANNELS` among ``channels`` (None: one is missing)."""
    have = list(channels)
    try:
        return np.asarray([have.index(n) for n in JOINT_SIGNATURE_CHANNELS], dtype=np.int64)
    except ValueError:
        return None


def limb_inputs(values: np.ndarray, present: np.ndarray, limbs: Sequence[Limb], channels: Sequence[str],
                want: Sequence[str]) -> tuple[np.ndarray, np.ndarray] | None:
    """(vals (T, 4, Q), pres (T, 4)) of a grid's channels ``want``, in array order, held over missing records as
    :func:`joint_inputs` holds them (zeros before a limb's first); None when ``channels`` lack one of them."""
    names = list(channels)
    try:
        idx = [names.index(c) for c in want]
    except ValueError:
        return None
    T = values.shape[0]
    vals = np.zeros((T, 4, len(idx)))
    pres = np.zeros((T, 4), dtype=bool)
    for j, lb in enumerate(limbs):
        v = values[:, j][:, idx]
        ok = present[:, j] & np.isfinite(v).all(axis=1)
        pres[:, lb.code] = ok
        last = np.where(ok, np.arange(T), -1)
        np.maximum.accumulate(last, out=last)
        vals[:, lb.code] = np.where(last[:, None] >= 0, v[np.maximum(last, 0)], 0.0)
    return vals, pres


def joint_trial_inputs(values: np.ndarray, present: np.ndarray, limbs: Sequence[Limb],
                       channels: Sequence[str]) -> tuple[np.ndarray, np.ndarray] | None:
    """:func:`limb_inputs` of :data:`JOINT_SIGNATURE_CHANNELS`."""
    return limb_inputs(values, present, limbs, channels, JOINT_SIGNATURE_CHANNELS)


class JointSignatureState:
    """One stream's joint signature: the ring of squared values, the CUSUMs, the tick's inputs."""

    __slots__ = ("ring", "rpos", "count", "S", "E", "vals", "pres", "fired")

    def __init__(self, window_ticks: int, n_channels: int = len(JOINT_SIGNATURE_CHANNELS)):
        self.ring = np.zeros((window_ticks, 4, n_channels))
        self.rpos = 0
        self.count = 0
        self.S = np.zeros(4)
        self.E = np.full(4, np.nan)
        self.vals = np.zeros((4, n_channels))
        self.pres = np.zeros(4, dtype=np.bool_)
        self.fired: Limb | None = None

    def rearm(self) -> None:
        self.S[:] = 0.0
        self.fired = None


@dataclass(frozen=True)
class JointSignatureLevels:
    """The fitted levels: per watched channel the ratio below which a limb shows evidence, and the alarm level."""

    level: tuple[float, ...]  # per channel of JOINT_SIGNATURE_CHANNELS
    h: float
    peak: float  # the largest intact S over the calibration trials
    ticks: int  # intact calibration ticks
    rate_hz: float  # the data's rate at the fit (the window is in ticks of it)


class JointSignatureTest:
    """The joint signature's settings and fitted levels (see the module doc); state per stream in
    :class:`JointSignatureState`."""

    def __init__(self, *, window_s: float = 0.25, quantile: float = 0.1, factor: float = 0.5, hold_s: float = 0.1,
                 margin: float = 1.5, clip: float = 1.0):
        if not (window_s > 0 and 0 < quantile < 100 and factor > 0 and hold_s > 0 and margin > 0 and clip > 0):
            raise ValueError("bad joint signature settings")
        self.window_s = float(window_s)
        self.quantile = float(quantile)
        self.factor = float(factor)
        self.hold_s = float(hold_s)
        self.margin = float(margin)
        self.clip = float(clip)
        self.levels_: JointSignatureLevels | None = None
        self._log_level = None

    def window_ticks(self, rate_hz: float) -> int:
        return max(2, int(round(self.window_s * rate_hz)))

    # ---------------------------------------------------------------- per tick
    def state(self) -> JointSignatureState:
        return JointSignatureState(self.window_ticks(self.levels_.rate_hz))

    def step(self, st: JointSignatureState, judged: np.ndarray, gate: bool) -> Limb | None:
        """One tick (inputs already in ``st.vals``): the limb over ``h`` with the largest statistic, else None."""
        st.rpos, st.count, upd = joint_step(st.vals, st.ring, st.rpos, st.count, judged, gate, self._log_level,
                                            self.clip, st.S, st.E)
        if not upd:
            return None
        j = int(np.argmax(st.S))
        return ARRAY_ORDER[j] if st.S[j] > self.levels_.h else None

    # ---------------------------------------------------------------- fit
    @staticmethod
    def _ratios(vals: np.ndarray, W: int) -> np.ndarray:
        """(T, 4, Q) the windowed-RMS ratios of a trial's held inputs (NaN before the window is full)."""
        T = vals.shape[0]
        out = np.full(vals.shape, np.nan)
        if T < W:
            return out
        c = np.concatenate([np.zeros((1, *vals.shape[1:])), np.cumsum(vals ** 2, axis=0)])
        r = np.sqrt(np.maximum(c[W:] - c[:-W], 0.0) / W)  # (T-W+1, 4, Q), window ending at tick W-1+t
        m = np.stack([np.delete(r, j, axis=1).max(axis=1) for j in range(4)], axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            out[W - 1:] = np.where(m > 0, r / m, np.nan)
        return out

    def fit(self, trials: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray, float]],
            judged: np.ndarray) -> JointSignatureTest:
        """``trials``: ``(vals (T, 4, Q), gate (T,), intact (T,), rate_hz)`` per calibration trial (its held
        inputs, the motion gate, the ticks before any fault, the log's rate). No levels (the test off) with less
        than 5 s of intact gated motion, or trials at rates more than 2 % apart."""
        self.levels_ = None
        self._log_level = None
        if not trials:
            return self
        rates = np.asarray([float(t[3]) for t in trials])
        rate = float(np.median(rates))
        if not (rate > 0 and np.all(np.abs(rates / rate - 1.0) < 0.02)):  # one rate (a log's jitter aside)
            return self
        W = self.window_ticks(rate)
        J = np.flatnonzero(judged)
        rels = []
        for vals, gate, intact, _ in trials:
            rel = self._ratios(vals, W)[gate & intact][:, J]
            rels.append(rel.reshape(-1, rel.shape[-1]))
        rel = np.concatenate(rels) if rels else np.zeros((0, len(JOINT_SIGNATURE_CHANNELS)))
        rel = rel[np.isfinite(rel).all(axis=1)]
        n_ticks = len(rel) // max(len(J), 1)
        if n_ticks < 5 * rate:
            return self
        level = tuple(float(self.factor * np.percentile(rel[:, q], self.quantile)) for q in range(rel.shape[1]))
        if not all(v > 0 for v in level):
            return self
        log_level = np.log(np.asarray(level))
        peak = max(float(_joint_peak(np.ascontiguousarray(vals), gate & intact, W, judged, log_level, self.clip))
                   for vals, gate, intact, _ in trials)
        h = max(self.margin * peak, self.hold_s * rate * self.clip)
        self.levels_ = JointSignatureLevels(level=level, h=h, peak=peak, ticks=n_ticks, rate_hz=rate)
        self._log_level = log_level
        return self

    # ---------------------------------------------------------------- persistence
    def to_state(self) -> dict:
        lv = self.levels_
        return {"window_s": self.window_s, "quantile": self.quantile, "factor": self.factor, "hold_s": self.hold_s,
                "margin": self.margin, "clip": self.clip, "channels": list(JOINT_SIGNATURE_CHANNELS),
                "levels": None if lv is None else {"level": list(lv.level), "h": lv.h, "peak": lv.peak,
                                                   "ticks": lv.ticks, "rate_hz": lv.rate_hz}}

    @classmethod
    def from_state(cls, d: Mapping) -> JointSignatureTest:
        t = cls(window_s=float(d["window_s"]), quantile=float(d["quantile"]), factor=float(d["factor"]),
                hold_s=float(d["hold_s"]), margin=float(d["margin"]), clip=float(d["clip"]))
        if tuple(d["channels"]) != JOINT_SIGNATURE_CHANNELS:
            raise ValueError(f"joint signature channels {d['channels']!r}, expected {list(JOINT_SIGNATURE_CHANNELS)}")
        v = d["levels"]
        if v is not None:
            lv = JointSignatureLevels(level=tuple(float(x) for x in v["level"]), h=float(v["h"]),
                                      peak=float(v["peak"]), ticks=int(v["ticks"]), rate_hz=float(v["rate_hz"]))
            vals = np.asarray([*lv.level, lv.h, lv.rate_hz])
            if len(lv.level) != len(JOINT_SIGNATURE_CHANNELS) or not (np.isfinite(vals).all() and (vals > 0).all()):
                raise ValueError("bad joint signature levels")
            t.levels_ = lv
            t._log_level = np.log(np.asarray(lv.level))
        return t

    def report(self) -> dict | None:
        lv = self.levels_
        if lv is None:
            return None
        return {"level": dict(zip(JOINT_SIGNATURE_CHANNELS, (round(x, 5) for x in lv.level), strict=True)),
                "h": round(lv.h, 3), "peak": round(lv.peak, 3), "ticks": lv.ticks, "rate_hz": lv.rate_hz}


__all__ = ["JOINT_SIGNATURE_CHANNELS", "JointSignatureLevels", "JointSignatureState", "JointSignatureTest",
           "joint_inputs", "joint_signature_index", "joint_step", "joint_trial_inputs", "limb_inputs"]
