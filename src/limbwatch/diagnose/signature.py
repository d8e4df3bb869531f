"""The loss signature: a fast test for a limb lost mid-gait, judged against the running gait (issue 14).

A leg lost below the hip meets no ground. At the first touchdown after the loss it stays
extended while the other legs compress, and its motors draw little current while theirs carry
the robot. The per-sample detector sees each limb alone and needs a sustained change to beat its
alarm level (a median of ~34 samples on the ``paper`` closed loop); the signature compares each
limb with the others *at the same tick*, so it shows within the first stance after the loss.

Per gated tick, for every judged limb j (the limbs of the running gait; a tripod's stump is not
judged and not compared with):

* ``A_j = (m_j - r_j) / (m_j + current_a)``, the load deficit: ``r_j`` the RMS motor current
  (both motors) over the last ``window_ticks`` ticks, ``m_j`` the median of the other judged
  limbs' ``r``;
* ``B_j = x_j - median_k x_k`` over the other judged limbs, the extension excess (m);
* ``C_j = min(A_j / a, B_j / b)``: both at once (a leg that is unloaded *and* extended beyond the
  others), ``a`` and ``b`` the ``load_quantile`` and ``extension_quantile`` percentiles of ``A`` and
  ``B`` over the calibration ticks of that gait; clipped to ``+-clip``;
* ``S_j = max(0, S_j + C_j - k)``, a CUSUM per limb; the signature fires for limb j when
  ``S_j > h``, with ``h = margin x`` the largest ``S`` over the calibration trials of that gait
  (at least ``h_min``).

The levels ``(a, b, h)`` are fitted per gait (:class:`SignatureTest`): the quadrupedal gait from
the intact ticks of the calibration trials, each tripod without X from the whole-trial X trials
(the pronk presets' whole-trial lost-limb trials run that tripod), so that after a switch the
three working legs are judged against the tripod's own behaviour, not the four-legged gait's.
A gait with no calibration trials has no levels: the test stays silent there. So does a stream
or a log whose gait nobody told (:func:`gait_key` None): a log of a tripod, judged with the
four-legged levels, shows a working leg unloaded by the tripod's own load shift. The controller
knows its gait (the closed loop tells the monitor, :meth:`Diagnoser.set_gait`).

One tick's arithmetic is :func:`signature_step` (compiled), the same in batch and streaming.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from limbwatch.limbs import ARRAY_ORDER, Condition, FaultKind, Limb
from limbwatch.verdict import Gait

#: The channels the signature reads (gait log format v1's names): extension and both motors' currents.
SIGNATURE_CHANNELS = ("position_m", "current_alpha_A", "current_beta_A")
QUAD = "pronk"


def gait_key(gait: Gait | None) -> str | None:
    """The levels a gait is judged with: ``tripod_no_X`` for a tripod, the quadrupedal levels for the pronk;
    None (no test) when not told, standing, or sparing a leg (which shifts the load shares on purpose)."""
    if gait is None:
        return None
    if gait.missing_limb is not None:
        return gait.value
    return QUAD if gait is Gait.PRONK else None


@njit(cache=True, nogil=True)
def signature_inputs(tv, tp, codes, ix, ia, ib, x, cur2, pres):  # pragma: no cover - compiled
    """A tick's rows (L, C) into array order: extension ``x``, ``cur2`` = alpha^2 + beta^2 and ``pres`` (4,) (a
    record with the three channels finite; 0 where not)."""
    for j in range(4):
        x[j] = 0.0
        cur2[j] = 0.0
        pres[j] = False
    for i in range(codes.shape[0]):
        if tp[i]:
            v, a, b = tv[i, ix], tv[i, ia], tv[i, ib]
            if np.isfinite(v) and np.isfinite(a) and np.isfinite(b):
                r = codes[i]
                x[r] = v
                cur2[r] = a * a + b * b
                pres[r] = True


@njit(cache=True, nogil=True)
def signature_push(cur2, pres, ring, rpos):  # pragma: no cover - compiled
    """Push the tick's ``cur2`` (4,) into the current ring (W, 4) (0 where no record); the next position."""
    for j in range(4):
        ring[rpos, j] = cur2[j] if pres[j] else 0.0
    return (rpos + 1) % ring.shape[0]


@njit(cache=True, nogil=True)
def signature_terms(x, cur2, pres, ring, rpos, judged, current_a, A, B):  # pragma: no cover - compiled
    """Push the tick's ``cur2`` (4,) into the ring (W, 4) and write ``A``, ``B`` (4,) of the judged limbs
    (NaN elsewhere). Returns (next ring position, every judged limb has a record at this tick)."""
    W = ring.shape[0]
    rpos = signature_push(cur2, pres, ring, rpos)
    ok = True
    r = np.zeros(4)
    for j in range(4):
        A[j] = np.nan
        B[j] = np.nan
        if judged[j]:
            if not pres[j]:
                ok = False
            s = 0.0
            for w in range(W):
                s += ring[w, j]
            r[j] = np.sqrt(s / W)
    if not ok:
        return rpos, False
    o_r = np.zeros(3)
    o_x = np.zeros(3)
    for j in range(4):
        if not judged[j]:
            continue
        n = 0
        for i in range(4):
            if i != j and judged[i]:
                o_r[n] = r[i]
                o_x[n] = x[i]
                n += 1
        if n == 0:
            continue
        mr = np.median(o_r[:n])
        mx = np.median(o_x[:n])
        A[j] = (mr - r[j]) / (mr + current_a)
        B[j] = x[j] - mx
    return rpos, True


@njit(cache=True, nogil=True)
def signature_step(x, cur2, pres, ring, rpos, judged, current_a, a, b, clip, k, S, A, B):  # pragma: no cover
    """One gated tick of the signature: the terms, then the CUSUM ``S`` (4,) in place. Returns (next ring
    position, updated). A tick where a judged limb has no record leaves ``S`` as it was."""
    rpos, ok = signature_terms(x, cur2, pres, ring, rpos, judged, current_a, A, B)
    if not ok:
        return rpos, False
    for j in range(4):
        if judged[j]:
            c = min(A[j] / a, B[j] / b)
            c = min(max(c, -clip), clip)
            S[j] = max(0.0, S[j] + c - k)
        else:
            S[j] = 0.0
    return rpos, True


@njit(cache=True, nogil=True)
def _cusum_peak(A, B, use, judged, a, b, clip, k):  # pragma: no cover - compiled
    """The largest CUSUM ``S`` of a trial's terms (T, 4) over the ticks ``use`` (the fit's calibration peak)."""
    S = np.zeros(4)
    peak = 0.0
    for t in range(A.shape[0]):
        if not use[t]:
            continue
        for j in range(4):
            if judged[j]:
                c = min(A[t, j] / a, B[t, j] / b)
                c = min(max(c, -clip), clip)
                S[j] = max(0.0, S[j] + c - k)
                if S[j] > peak:
                    peak = S[j]
    return peak


@dataclass(frozen=True)
class SignatureLevels:
    """The fitted levels of one gait: the scales of the two terms and the alarm level."""

    a: float
    b: float
    h: float
    peak: float  # the largest S over the calibration trials
    ticks: int  # calibration ticks


class SignatureState:
    """One stream's signature: the current ring, the CUSUMs, the running gait."""

    __slots__ = ("ring", "rpos", "S", "A", "B", "x", "cur2", "pres", "gait", "fired")

    def __init__(self, window_ticks: int):
        self.ring = np.zeros((window_ticks, 4))
        self.rpos = 0
        self.S = np.zeros(4)
        self.A = np.full(4, np.nan)
        self.B = np.full(4, np.nan)
        self.x = np.zeros(4)
        self.cur2 = np.zeros(4)
        self.pres = np.zeros(4, dtype=np.bool_)
        self.gait: str | None = None  # the levels' key (gait_key); None: no test
        self.fired: Limb | None = None

    def rearm(self) -> None:
        self.S[:] = 0.0
        self.fired = None


class SignatureTest:
    """The loss signature's fitted levels per gait (see the module doc); state per stream in
    :class:`SignatureState`."""

    def __init__(self, *, window_ticks: int = 3, k: float = 1.0, load_quantile: float = 99.9,
                 extension_quantile: float = 99.99, margin: float = 1.5, h_min: float = 0.25, current_a: float = 10.0,
                 clip: float = 5.0):
        if window_ticks < 1 or not (0 < load_quantile < 100 and 0 < extension_quantile < 100) or margin <= 0 \
                or h_min <= 0 or current_a <= 0 or clip <= 0:
            raise ValueError("bad signature settings")
        self.window_ticks = int(window_ticks)
        self.k = float(k)
        self.load_quantile = float(load_quantile)
        self.extension_quantile = float(extension_quantile)
        self.margin = float(margin)
        self.h_min = float(h_min)
        self.current_a = float(current_a)
        self.clip = float(clip)
        self.levels_: dict[str, SignatureLevels] = {}

    # ---------------------------------------------------------------- per tick
    def state(self) -> SignatureState:
        return SignatureState(self.window_ticks)

    def step(self, st: SignatureState, x: np.ndarray, cur2: np.ndarray, pres: np.ndarray, judged: np.ndarray,
             gate: bool) -> Limb | None:
        """One tick (values in array order): the limb whose signature is over ``h`` of the running gait at
        this tick, else None. Off the gate only the current ring moves."""
        lv = self.levels_.get(st.gait) if st.gait is not None else None
        if lv is None or not gate:
            st.rpos = signature_push(cur2, pres, st.ring, st.rpos)
            return None
        st.rpos, ok = signature_step(x, cur2, pres, st.ring, st.rpos, judged, self.current_a, lv.a, lv.b,
                                     self.clip, self.k, st.S, st.A, st.B)
        if not ok:
            return None
        j = int(np.argmax(st.S))
        return ARRAY_ORDER[j] if st.S[j] > lv.h else None

    # ---------------------------------------------------------------- fit
    def _terms(self, x: np.ndarray, cur2: np.ndarray, pres: np.ndarray, judged: np.ndarray):
        """(T, 4) A and B of a trial (NaN where not computed), and (T,) ticks with every judged limb present."""
        T = x.shape[0]
        ring = np.zeros((self.window_ticks, 4))
        A, B = np.full((T, 4), np.nan), np.full((T, 4), np.nan)
        ok = np.zeros(T, dtype=bool)
        rpos = 0
        for t in range(T):
            rpos, ok[t] = signature_terms(x[t], cur2[t], pres[t], ring, rpos, judged, self.current_a, A[t], B[t])
        return A, B, ok

    def _peak(self, A, B, ok, gate, judged, a, b) -> float:
        return float(_cusum_peak(A, B, gate & ok, judged, a, b, self.clip, self.k))

    def fit(self, trials: Sequence[tuple]) -> SignatureTest:
        """``trials``: ``(x, cur2, pres, gate, state_is_intact, whole_trial_condition)`` per calibration trial
        (arrays (T, 4) in array order, (T,) gate and intact ticks; the condition of a whole-trial fault trial,
        else None). The quadrupedal levels from the intact ticks of every trial; a tripod's from the
        whole-trial trials of its missing limb."""
        groups: dict[str, list] = {QUAD: []}
        for x, cur2, pres, gate, intact, cond in trials:
            groups[QUAD].append((x, cur2, pres, gate & intact, np.ones(4, dtype=bool)))
            if cond is not None and cond.limb is not None:
                judged = np.ones(4, dtype=bool)
                judged[cond.limb.code] = False
                groups.setdefault(Gait.tripod_without(cond.limb).value, []).append((x, cur2, pres, gate, judged))
        self.levels_ = {}
        for key, rows in groups.items():
            terms = [(self._terms(x, c2, p, jd), g, jd) for x, c2, p, g, jd in rows]
            As = [A[g & ok][:, jd] for (A, B, ok), g, jd in terms]
            Bs = [B[g & ok][:, jd] for (A, B, ok), g, jd in terms]
            n = sum(len(v) for v in As)
            if n < 600:  # less than 10 s of gated motion at 60 Hz: no levels for this gait
                continue
            a = float(np.percentile(np.concatenate(As).ravel(), self.load_quantile))
            b = float(np.percentile(np.concatenate(Bs).ravel(), self.extension_quantile))
            if not (a > 0 and b > 0):
                continue
            peak = max(self._peak(A, B, ok, g, jd, a, b) for (A, B, ok), g, jd in terms)
            self.levels_[key] = SignatureLevels(a=a, b=b, h=max(self.margin * peak, self.h_min), peak=peak, ticks=n)
        return self

    # ---------------------------------------------------------------- persistence
    def to_state(self) -> dict:
        return {"window_ticks": self.window_ticks, "k": self.k, "load_quantile": self.load_quantile,
                "extension_quantile": self.extension_quantile, "margin": self.margin,
                "h_min": self.h_min, "current_a": self.current_a, "clip": self.clip,
                "levels": {k: dataclasses.asdict(v) for k, v in self.levels_.items()}}

    @classmethod
    def from_state(cls, d: Mapping) -> SignatureTest:
        t = cls(window_ticks=int(d["window_ticks"]), k=float(d["k"]), load_quantile=float(d["load_quantile"]),
                extension_quantile=float(d["extension_quantile"]), margin=float(d["margin"]), h_min=float(d["h_min"]), current_a=float(d["current_a"]),
                clip=float(d["clip"]))
        levels = {}
        for key, v in dict(d["levels"]).items():
            if key != QUAD:
                Gait(key)  # a tripod's name; anything else is refused
            lv = SignatureLevels(a=float(v["a"]), b=float(v["b"]), h=float(v["h"]), peak=float(v["peak"]),
                                 ticks=int(v["ticks"]))
            if not (lv.a > 0 and lv.b > 0 and lv.h > 0 and np.isfinite([lv.a, lv.b, lv.h]).all()):
                raise ValueError(f"bad signature levels for {key!r}")
            levels[key] = lv
        t.levels_ = levels
        return t

    def report(self) -> dict:
        return {k: {"a": round(v.a, 4), "b": round(v.b, 4), "h": round(v.h, 4), "peak": round(v.peak, 4),
                    "ticks": v.ticks} for k, v in self.levels_.items()}


def signature_index(channels: Sequence[str]) -> tuple[int, int, int] | None:
    """The indices of :data:`SIGNATURE_CHANNELS` among ``channels`` (None: one is missing)."""
    try:
        return tuple(list(channels).index(n) for n in SIGNATURE_CHANNELS)
    except ValueError:
        return None


def trial_inputs(values: np.ndarray, present: np.ndarray, limbs: Sequence[Limb], channels: Sequence[str]):
    """(x, cur2, pres), each (T, 4) in array order, from a grid's values (T, L, C) and channel names; None when
    the channels lack one of :data:`SIGNATURE_CHANNELS`."""
    idx = signature_index(channels)
    if idx is None:
        return None
    ix, ia, ib = idx
    T = values.shape[0]
    x, cur2 = np.zeros((T, 4)), np.zeros((T, 4))
    pres = np.zeros((T, 4), dtype=bool)
    for j, lb in enumerate(limbs):
        v = values[:, j]
        ok = present[:, j] & np.isfinite(v[:, [ix, ia, ib]]).all(axis=1)
        pres[:, lb.code] = ok
        x[:, lb.code] = np.where(ok, v[:, ix], 0.0)
        cur2[:, lb.code] = np.where(ok, v[:, ia] ** 2 + v[:, ib] ** 2, 0.0)
    return x, cur2, pres


def tripod_condition(features, kind) -> Condition | None:
    """The condition of a whole-trial lost-limb trial (its every tick lost, ``kind`` lost or unlabelled: the pronk
    presets run the tripod without that limb), else None (intact, mid-run, or another fault kind)."""
    c = features.condition
    if c is None or c.is_intact or not bool(np.all(features.damaged)) or kind not in (None, FaultKind.LOST):
        return None
    return c


__all__ = ["QUAD", "SIGNATURE_CHANNELS", "SignatureLevels", "SignatureState", "SignatureTest", "gait_key",
           "signature_index", "signature_inputs", "signature_push", "signature_step", "signature_terms", "trial_inputs", "tripod_condition"]
