"""The current ceiling: a motor whose current is cut off below what its mirror leg's motor draws (issue 13,
the ``weak`` fault: a driver's current limit at 30-50 % of its rating).

A weak motor shows in neither the mean nor the spread of its current, nor in the leg's posture (the
leg sags by a few millimetres at most): only the top of its current distribution is cut. Two numbers per
motor, over the recent gated ticks (a histogram of ``|current|`` in ``bin_a`` bins whose counts are forgotten at
``half_life_s``, so that a motor gone weak mid-run is not diluted by its intact past; None: every tick since the
stream began):

* the plateau ``P``: the share of ticks within ``plateau_a`` below the motor's own 99.5th percentile (a
  clipped current sits at its limit; an intact one passes its peak), counted only below ``plateau_below`` x the
  largest current of the intact calibration ticks (an intact motor in a hard gait reaches its driver's own
  limit and sits there too: a weak one's plateau is at 30-50 % of it);
* the ratio ``R``: the mirror leg's (left <-> right, same end: the same phase of a symmetric gait) 99th
  percentile of the same motor over this motor's own (the mirror needs more than this motor can give).

A motor whose 99.5th percentile is below ``min_current_a`` (a stump, a leg in the air) is not judged.
Every ``every_s`` of gated motion, once a limb has ``min_motion_s`` of it, the statistic
``e = max(P / level_P, R / level_R)`` per limb (the largest over its motors, levels per current channel)
is computed; the test fires for the limb with the largest ``e`` above 1 at ``confirm`` evaluations in a row
(the early estimates, from few ticks, are the noisiest). ``level = margin x`` the largest value over the
intact calibration ticks (every limb, every evaluation point), so the intact calibration trials never
reach it; ``level_P`` is at least :data:`MIN_PLATEAU_SHARE`.

Off for data without a current channel; the channels are those whose name holds ``current``.
One evaluation's arithmetic is :func:`ceiling_step` (compiled), the same in batch and streaming.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

# a tick's rows and a trial's, the same way as the joint signature's (signed and held: the step takes |current|
# and counts only the ticks with a record)
from limbwatch.diagnose.config import same_rate
from limbwatch.diagnose.joint_signature import joint_inputs as ceiling_inputs
from limbwatch.diagnose.joint_signature import limb_inputs as ceiling_trial_inputs
from limbwatch.limbs import ARRAY_ORDER, Limb

#: The largest current a bin holds (A); beyond it the last bin.
MAX_CURRENT_A = 80.0
#: The smallest plateau level: a share of ticks no intact motor below its driver's limit was seen near (5 %;
#: the intact Minitaur's median is ~1 %, a weak motor's 13-50 %).
MIN_PLATEAU_SHARE = 0.05


def current_channels(channels: Sequence[str]) -> tuple[str, ...]:
    """The current channels among a layout's channel names (Minitaur: both motors; A1: each joint's)."""
    return tuple(c for c in channels if "current" in c)


@njit(cache=True, nogil=True)
def _upper(h, n, frac, top):  # pragma: no cover - compiled
    """The bin of the ``1 - frac`` quantile of a histogram (n entries), walked down from its highest filled bin
    ``top`` (the walk is the tail's length, not the histogram's)."""
    need = max(1.0, frac * n)
    cum = 0.0
    for b in range(top, -1, -1):
        cum += h[b]
        if cum >= need:
            return b
    return 0


@njit(cache=True, nogil=True)
def ceiling_step(cur, pres, hist, top, n, m, gate, judged, bin_a, plateau_bins, min_bin, min_n, every, decay, cap,
                 lvP, lvR, P, R, E):  # pragma: no cover - compiled
    """Add a gated tick's ``|cur|`` (4, M) to the histograms (4, M, NB) (``top`` (4, M): each one's highest filled
    bin; ``n`` (4,) their weights, ``m`` (4,) the gated ticks counted); every ``every`` ticks of a limb, the
    histograms and weights are multiplied by ``decay`` (1: the evidence since the stream began), then its ``P``,
    ``R`` (4, M) and ``E`` (4,) (NaN where not judged). A plateau at or above ``cap`` (M,) A is the driver's own
    limit, which intact motors reach too: ``P`` 0 there. Returns -2 when this tick did not evaluate, else the code
    of the limb with the largest ``E`` above 1, or -1."""
    if not gate:
        return -2
    NB = hist.shape[2]
    M = hist.shape[1]
    for j in range(4):
        if pres[j] and judged[j]:
            for q in range(M):
                b = int(abs(cur[j, q]) / bin_a)
                if b >= NB:
                    b = NB - 1
                hist[j, q, b] += 1.0
                if b > top[j, q]:
                    top[j, q] = b
            n[j] += 1.0
            m[j] += 1.0
    # evaluate on the ticks where the first judged limb's count reaches a multiple of `every`
    lead = -1
    for j in range(4):
        if judged[j]:
            lead = j
            break
    if lead < 0 or not pres[lead] or m[lead] < min_n or (int(m[lead]) % every) != 0:
        return -2
    if decay < 1.0:
        for j in range(4):
            n[j] *= decay
            for q in range(M):
                for b in range(top[j, q] + 1):
                    hist[j, q, b] *= decay
    for j in range(4):
        E[j] = np.nan
        for q in range(M):
            P[j, q] = np.nan
            R[j, q] = np.nan
    for j in range(4):
        mj = j ^ 2  # the mirror: LF <-> RF, LB <-> RB (codes 0 <-> 2, 1 <-> 3)
        if not judged[j] or m[j] < min_n:
            continue
        e = -1.0
        for q in range(M):
            b995 = _upper(hist[j, q], n[j], 0.005, top[j, q])
            if b995 < min_bin:
                continue
            lo = max(0, b995 - plateau_bins)
            s = 0.0
            for b in range(lo, b995 + 1):
                s += hist[j, q, b]
            P[j, q] = s / n[j] if (b995 + 0.5) * bin_a < cap[q] else 0.0
            v = P[j, q] / lvP[q]
            if judged[mj] and m[mj] >= min_n:
                own = (_upper(hist[j, q], n[j], 0.01, top[j, q]) + 0.5) * bin_a
                mir = (_upper(hist[mj, q], n[mj], 0.01, top[mj, q]) + 0.5) * bin_a
                R[j, q] = mir / own
                v = max(v, R[j, q] / lvR[q])
            if v > e:
                e = v
        if e > -1.0:
            E[j] = e
    best, arg = 1.0, -1
    for j in range(4):
        if E[j] > best:  # NaN compares False
            best, arg = E[j], j
    return arg


@njit(cache=True, nogil=True)
def ceiling_run(cur, pres, use, judged, bin_a, plateau_bins, min_bin, min_n, every, decay, cap, lvP, lvR, confirm,
                n_bins):  # pragma: no cover - compiled
    """A whole trial through :func:`ceiling_step` from a fresh state (``cur`` (T, 4, M), ``pres`` (T, 4), ``use``
    (T,) the gate): the largest ``P`` and ``R`` per channel over its evaluations (M,) each (-inf where none), and
    the tick and limb code at which the test first fired (``confirm`` evaluations in a row naming the same limb;
    -1, -1 if never). The stream's :meth:`CeilingTest.step` does the same tick by tick."""
    T, M = cur.shape[0], cur.shape[2]
    hist = np.zeros((4, M, n_bins))
    top = np.zeros((4, M), dtype=np.int64)
    n = np.zeros(4)
    m = np.zeros(4)
    P = np.full((4, M), np.nan)
    R = np.full((4, M), np.nan)
    E = np.full(4, np.nan)
    pkP = np.full(M, -np.inf)
    pkR = np.full(M, -np.inf)
    run_limb, run_n, fire_t, fire_l = -1, 0, -1, -1
    for t in range(T):
        arg = ceiling_step(cur[t], pres[t], hist, top, n, m, use[t], judged, bin_a, plateau_bins, min_bin, min_n,
                           every, decay, cap, lvP, lvR, P, R, E)
        if arg == -2:
            continue
        for j in range(4):
            for q in range(M):
                if P[j, q] > pkP[q]:  # NaN compares False
                    pkP[q] = P[j, q]
                if R[j, q] > pkR[q]:
                    pkR[q] = R[j, q]
        if arg < 0 or arg != run_limb:
            run_limb, run_n = arg, 0
        if arg >= 0:
            run_n += 1
            if run_n >= confirm and fire_t < 0:
                fire_t, fire_l = t, arg
    return pkP, pkR, fire_t, fire_l


class CeilingState:
    """One stream's current ceiling: the histograms, the counts, the last statistics."""

    __slots__ = ("hist", "top", "n", "m", "P", "R", "E", "cur", "pres", "fired", "run_limb", "run_n", "locked",
                 "rate_hz")

    def __init__(self, n_motors: int, n_bins: int, rate_hz: float | None = None):
        self.rate_hz = rate_hz  # the data's rate, when not the fit's (its seconds in ticks of it)
        self.hist = np.zeros((4, n_motors, n_bins))
        self.top = np.zeros((4, n_motors), dtype=np.int64)
        self.n = np.zeros(4)  # the histograms' weights (the gated ticks, forgotten at the half-life)
        self.m = np.zeros(4)  # the gated ticks counted
        self.P = np.full((4, n_motors), np.nan)
        self.R = np.full((4, n_motors), np.nan)
        self.E = np.full(4, np.nan)
        self.cur = np.zeros((4, n_motors))
        self.pres = np.zeros(4, dtype=np.bool_)
        self.fired: Limb | None = None
        self.run_limb: Limb | None = None  # the limb over its level at the last evaluations, and how many
        self.run_n = 0
        self.locked = False  # the Diagnoser locked its verdict in (the kind then holds weak)

    def rearm(self) -> None:
        self.fired = None
        self.run_limb, self.run_n = None, 0
        self.locked = False


@dataclass(frozen=True)
class CeilingLevels:
    channels: tuple[str, ...]  # the current channels, in the order of the levels
    cap_a: tuple[float, ...]  # plateaus at or above this current (A) are the driver's own limit
    level_p: tuple[float, ...]
    level_r: tuple[float, ...]
    peak_p: tuple[float, ...]  # the largest intact values
    peak_r: tuple[float, ...]
    rate_hz: float


class CeilingTest:
    """The current ceiling's settings and fitted levels (see the module doc)."""

    def __init__(self, *, bin_a: float = 0.1, plateau_a: float = 0.5, min_current_a: float = 2.0,
                 min_motion_s: float = 10.0, every_s: float = 0.5, margin: float = 1.1, confirm: int = 20,
                 plateau_below: float = 0.8, half_life_s: float | None = 3.0, over_learned: bool = True):
        if not (bin_a > 0 and plateau_a >= bin_a and min_current_a >= 0 and min_motion_s > 0 and every_s > 0
                and margin > 0 and confirm >= 1 and 0 < plateau_below <= 1
                and (half_life_s is None or half_life_s > 0)):
            raise ValueError("bad current ceiling settings")
        self.half_life_s = None if half_life_s is None else float(half_life_s)
        #: the limb named here replaces one the learned isolation locked in (not one named by rules 8-9 or told by
        #: the controller); False: it yields to every lock
        self.over_learned = bool(over_learned)
        self.bin_a = float(bin_a)
        self.plateau_a = float(plateau_a)
        self.min_current_a = float(min_current_a)
        self.min_motion_s = float(min_motion_s)
        self.every_s = float(every_s)
        self.margin = float(margin)
        self.confirm = int(confirm)
        self.plateau_below = float(plateau_below)
        self.levels_: CeilingLevels | None = None
        self._argv: tuple | None = None  # (rate_hz, the step's settings at that rate), computed once

    @property
    def n_bins(self) -> int:
        return int(np.ceil(MAX_CURRENT_A / self.bin_a)) + 1

    def _args(self, rate_hz: float):
        if self._argv is not None and self._argv[0] == rate_hz:
            return self._argv[1]
        every = max(1, int(round(self.every_s * rate_hz)))
        decay = 1.0 if self.half_life_s is None else 0.5 ** (every / rate_hz / self.half_life_s)
        args = (self.bin_a, int(round(self.plateau_a / self.bin_a)), int(self.min_current_a / self.bin_a),
                max(1.0, round(self.min_motion_s * rate_hz)), every, decay)
        self._argv = (rate_hz, args)
        return args

    def state(self, rate_hz: float | None = None) -> CeilingState:
        """A fresh stream state; ``rate_hz`` the data's rate (None, or the fit's but for a log's jitter: the fit's)."""
        other = not same_rate(rate_hz, self.levels_.rate_hz)
        return CeilingState(len(self.levels_.channels), self.n_bins, float(rate_hz) if other else None)

    def step(self, st: CeilingState, judged: np.ndarray, gate: bool) -> Limb | None:
        rate = self.levels_.rate_hz if st.rate_hz is None else st.rate_hz
        arg = ceiling_step(st.cur, st.pres, st.hist, st.top, st.n, st.m, gate, judged,
                           *self._args(rate), self._cap, self._lvP, self._lvR, st.P, st.R, st.E)
        if arg == -2:
            return None
        over = ARRAY_ORDER[arg] if arg >= 0 else None
        if over is None or over is not st.run_limb:
            st.run_limb, st.run_n = over, 0
        if over is None:
            return None
        st.run_n += 1
        return over if st.run_n >= self.confirm else None

    def fit(self, trials: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]], judged: np.ndarray,
            channels: Sequence[str]) -> CeilingTest:
        """``trials``: ``(cur (T, 4, M), pres (T, 4), gate (T,), intact (T,), rate_hz)`` per calibration trial (the
        currents as :func:`ceiling_trial_inputs` gives them).
        No levels without a current channel, without an intact trial long enough, or at rates 2 % apart."""
        self.levels_ = None
        M = len(channels)
        if M == 0 or not trials:
            return self
        rates = np.asarray([float(t[4]) for t in trials])
        rate = float(np.median(rates))
        if not (rate > 0 and np.all(np.abs(rates / rate - 1.0) < 0.02)):
            return self
        ones = np.ones(M)
        imax = np.zeros(M)  # the largest |current| of the intact gated ticks, per channel
        for cur, pres, gate, intact, _ in trials:
            use = (gate & intact)[:, None] & pres
            if use.any():
                imax = np.fmax(imax, np.abs(cur)[use].max(axis=0))
        cap = self.plateau_below * imax
        pk_p, pk_r = np.full(M, -np.inf), np.full(M, -np.inf)
        for cur, pres, gate, intact, _ in trials:  # the peaks only: a confirmation never reached
            p, r, _t, _l = ceiling_run(np.ascontiguousarray(cur, dtype=np.float64), np.ascontiguousarray(pres),
                                       np.ascontiguousarray(gate & intact), judged, *self._args(rate), cap, ones,
                                       ones, 1 << 30, self.n_bins)
            pk_p, pk_r = np.maximum(pk_p, p), np.maximum(pk_r, r)
        if not np.all(pk_r > 0):  # a channel never judged (-inf: no evaluation) or without a mirror ratio
            return self
        # a channel whose intact plateaus all sit at the driver's limit has no plateau peak: a plateau then needs
        # MIN_PLATEAU_SHARE of the ticks
        pk_p = np.maximum(pk_p, MIN_PLATEAU_SHARE / self.margin)
        self.levels_ = CeilingLevels(channels=tuple(channels), cap_a=tuple(float(x) for x in cap),
                                     level_p=tuple(float(x) for x in self.margin * pk_p),
                                     level_r=tuple(float(x) for x in self.margin * pk_r),
                                     peak_p=tuple(float(x) for x in pk_p), peak_r=tuple(float(x) for x in pk_r),
                                     rate_hz=rate)
        self._set()
        return self

    def _set(self) -> None:
        self._cap = np.asarray(self.levels_.cap_a)
        self._lvP = np.asarray(self.levels_.level_p)
        self._lvR = np.asarray(self.levels_.level_r)

    # ---------------------------------------------------------------- persistence
    def to_state(self) -> dict:
        lv = self.levels_
        return {"bin_a": self.bin_a, "plateau_a": self.plateau_a, "min_current_a": self.min_current_a,
                "min_motion_s": self.min_motion_s, "every_s": self.every_s, "margin": self.margin,
                "confirm": self.confirm, "plateau_below": self.plateau_below, "half_life_s": self.half_life_s,
                "over_learned": self.over_learned, "levels": None if lv is None else {
                    "channels": list(lv.channels), "cap_a": list(lv.cap_a), "level_p": list(lv.level_p), "level_r": list(lv.level_r),
                    "peak_p": list(lv.peak_p), "peak_r": list(lv.peak_r), "rate_hz": lv.rate_hz}}

    @classmethod
    def from_state(cls, d: Mapping) -> CeilingTest:
        t = cls(bin_a=float(d["bin_a"]), plateau_a=float(d["plateau_a"]), min_current_a=float(d["min_current_a"]),
                min_motion_s=float(d["min_motion_s"]), every_s=float(d["every_s"]), margin=float(d["margin"]),
                confirm=int(d["confirm"]), plateau_below=float(d["plateau_below"]),
                half_life_s=None if d.get("half_life_s") is None else float(d["half_life_s"]),  # older: None
                over_learned=bool(d.get("over_learned", False)))  # older: yields to every lock
        v = d["levels"]
        if v is not None:
            lv = CeilingLevels(channels=tuple(str(c) for c in v["channels"]),
                               cap_a=tuple(float(x) for x in v["cap_a"]),
                               level_p=tuple(float(x) for x in v["level_p"]),
                               level_r=tuple(float(x) for x in v["level_r"]),
                               peak_p=tuple(float(x) for x in v["peak_p"]), peak_r=tuple(float(x) for x in v["peak_r"]),
                               rate_hz=float(v["rate_hz"]))
            M = len(lv.channels)
            nums = np.asarray([*lv.level_p, *lv.level_r, *lv.cap_a, lv.rate_hz])
            if not (M and len(lv.level_p) == M and len(lv.level_r) == M and len(lv.cap_a) == M
                    and np.isfinite(nums).all()
                    and (nums > 0).all()):
                raise ValueError("bad current ceiling levels")
            t.levels_ = lv
            t._set()
        return t

    def report(self) -> dict | None:
        lv = self.levels_
        if lv is None:
            return None
        return {c: {"level_p": round(p, 4), "level_r": round(r, 4)}
                for c, p, r in zip(lv.channels, lv.level_p, lv.level_r, strict=True)}


__all__ = ["CeilingLevels", "CeilingState", "CeilingTest", "ceiling_inputs", "ceiling_run", "ceiling_step",
           "ceiling_trial_inputs", "current_channels"]
