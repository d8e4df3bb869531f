"""The arbiter: the evidence sources' levels into one posterior over {N, LF, LB, RF, RB} (issue 27).

Per tick, source ``s`` gives a level ``e[s, j]`` per limb (nats, :mod:`.sources`). The posterior is a stacked
multinomial logistic regression, limb-symmetric: the logit of "limb j is the faulty one" against N is

    logit_j = b + sum_s ( a_s e[s, j] + d_s e[s, j^3] + m_s e[s, j^2] + l_s e[s, j^1] ) / scale_s

(``j^3`` the diagonal partner, ``j^2`` the left-right mirror, ``j^1`` the same side's other leg, in array
order LF LB RF RB), ``logit_N = 0``, and ``P = softmax(logit / T)``. The weights are fitted on the sources'
**out-of-fold** levels of the calibration trials (every source refitted without the fold that it then scores),
with an L2 penalty: a source whose levels do not help there gets ~0 weight. The temperature ``T`` is fitted on
the out-of-fold posteriors of arbiters refitted without each fold (nested), so the reported confidence is
calibrated on trials neither the sources nor the weights saw. The same out-of-fold posteriors set the sequential
test's level ``h`` (:meth:`StackedArbiter.alarm_step`). Everything here is pure arithmetic on arrays.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import math

import numpy as np
from numba import njit

#: the neighbour of limb code j a weight is shared over: itself, the diagonal partner, the mirror, the same side
NEIGHBOURS = (0, 3, 2, 1)
ROLE_NAMES = ("own", "diagonal", "mirror", "side")


@dataclass(frozen=True)
class ArbiterConfig:
    l2: float = 1.0  # the penalty on each weight (the levels standardised), per 1000 weighted ticks
    folds: int = 4  # folds of calibration trials (by trial) for the out-of-fold levels and the temperature
    name_above: float = 0.5  # a limb is named when its posterior is at least this; below, ``unknown``
    confirm_s: float = 0.25  # a limb named over this many gated seconds in a row is locked in
    release_s: float = 1.0  # a lock is released when another class outweighs it over this many gated seconds
    llr_clip_nats: float = 10.0  # the sequential test's per-tick evidence, clipped
    # the sequential test's reference (nats per second of evidence); None: chosen by :meth:`StackedArbiter.fit`
    # from ``llr_k_grid`` as the rules' test chooses its own (fewest missed faults, then the smallest p95 and
    # median delay, on the calibration trials out of fold, ``h`` recalibrated for each)
    llr_k_nats: float | None = None
    llr_k_grid: tuple[float, ...] = (0.0, 0.5, 1.0, 2.0, 3.0, 5.0)
    h_margin: float = 1.5  # h = margin x the largest out-of-fold intact statistic ...
    h_min_nat_s: float = 0.5  # ... and at least this (nat-seconds: the statistic integrates over time)
    centre: bool = False  # each source's levels less their mean over the four limbs (no common mode)
    max_ticks: int = 30_000  # the weights' training ticks at most (a deterministic stride)
    temperature_bounds: tuple[float, float] = (0.05, 20.0)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["temperature_bounds"] = list(self.temperature_bounds)
        d["llr_k_grid"] = list(self.llr_k_grid)
        return d


def design(levels: np.ndarray, scale: np.ndarray, centre: bool = False) -> np.ndarray:
    """(n, 4, 4S + 1): per tick and limb class the standardised levels of each source in the four roles and 1.

    ``centre``: each source's levels less their mean over the four limbs first, so evidence that rises on every
    limb alike (motion faster than any the calibration saw, a rough floor) moves no limb's logit against N, while
    a fault of one limb, uneven over the limbs, stays. (Taking off only a share of the mean would change
    nothing the weights can fit: the design would be an invertible map of the plain one.)"""
    e = levels / scale[None, :, None]  # (n, S, 4)
    if centre:
        e = e - e.mean(axis=2, keepdims=True)
    n, S, _ = e.shape
    X = np.empty((n, 4, 4 * S + 1))
    for j in range(4):
        for r, nb in enumerate(NEIGHBOURS):
            X[:, j, r:4 * S:4] = e[:, :, j ^ nb]
    X[:, :, -1] = 1.0
    return X


def _logits(X: np.ndarray, theta: np.ndarray, active: np.ndarray) -> np.ndarray:
    """(n, 5) [N, limb 0..3] logits (N = 0; an inactive limb -inf)."""
    lg = X @ theta
    lg = np.where(active[None, :], lg, -np.inf)
    return np.concatenate([np.zeros((len(lg), 1)), lg], axis=1)


def softmax(lg: np.ndarray) -> np.ndarray:
    m = lg.max(axis=-1, keepdims=True)
    p = np.exp(lg - m)
    return p / p.sum(axis=-1, keepdims=True)


def fit_weights(X: np.ndarray, y: np.ndarray, w: np.ndarray, active: np.ndarray, l2: float) -> np.ndarray:
    """The weights minimising the weighted multinomial log loss + ``l2/2 |theta|^2`` (the bias unpenalised)."""
    from scipy.optimize import minimize

    P = X.shape[2]
    Y = np.zeros((len(y), 5))
    Y[np.arange(len(y)), y] = 1.0
    wn = w / max(w.sum(), 1e-12) * 1000.0
    pen = np.full(P, l2)
    pen[-1] = 0.0

    def f(theta):
        lg = _logits(X, theta, active)
        m = lg.max(axis=1, keepdims=True)
        lse = (m + np.log(np.exp(lg - m).sum(axis=1, keepdims=True)))[:, 0]
        ll = np.where(Y > 0, lg, 0.0).sum(axis=1) - lse
        p = np.exp(lg - lse[:, None])
        loss = -(wn * ll).sum() + 0.5 * (pen * theta * theta).sum()
        g = np.einsum("n,nj,njp->p", wn, (p - Y)[:, 1:], X) + pen * theta
        return loss, g

    res = minimize(f, np.zeros(P), jac=True, method="L-BFGS-B")
    return np.asarray(res.x, float)


def fit_temperature(lg: np.ndarray, y: np.ndarray, w: np.ndarray, bounds: tuple[float, float]) -> float:
    """The temperature minimising the weighted log loss of held-out logits (n, 5)."""
    from scipy.optimize import minimize_scalar

    wn = w / max(w.sum(), 1e-12)

    def nll(logt):
        z = lg / np.exp(logt)
        m = z.max(axis=1, keepdims=True)
        lse = (m + np.log(np.exp(z - m).sum(axis=1, keepdims=True)))[:, 0]
        return -(wn * (z[np.arange(len(y)), y] - lse)).sum()

    lo, hi = np.log(bounds[0]), np.log(bounds[1])
    r = minimize_scalar(nll, bounds=(lo, hi), method="bounded")
    return float(np.exp(r.x))


def balanced_weights(y: np.ndarray, owner: np.ndarray) -> np.ndarray:
    """N the same total weight as all the faulty-limb classes together (a tick that tells nothing gives
    ``llr = 0``, even odds of "intact" and "some limb", not the 4 : 1 of five equal classes), the faulty limbs
    alike among themselves, and within a class every trial the same."""
    w = np.zeros(len(y))
    classes = np.unique(y)
    faults = [c for c in classes if c != 0]
    for c in classes:
        share = 0.5 if c == 0 else 0.5 / len(faults)
        if 0 not in classes or not faults:
            share = 1.0 / len(classes)
        m = y == c
        trials = np.unique(owner[m])
        for t in trials:
            mt = m & (owner == t)
            w[mt] = share / (len(trials) * mt.sum())
    return w * len(y)


class StackedArbiter:
    """The fitted arbiter (see the module doc): ``names_`` the weighed sources, ``scale_`` (S,), ``theta_``
    (4S + 1,), ``temperature_``, ``active_`` (4,) the limbs it can name, ``h_`` the alarm level (nat-seconds)."""

    def __init__(self, config: ArbiterConfig | None = None):
        self.config = config if config is not None else ArbiterConfig()

    def fit(self, levels: Sequence[np.ndarray], labels: Sequence[np.ndarray], names: Sequence[str],
            active: np.ndarray, folds: np.ndarray | None = None, dt_s: Sequence[float] | None = None,
            intact: Sequence[np.ndarray] | None = None,
            h_levels: Sequence[np.ndarray] | None = None) -> StackedArbiter:
        """``levels``: per trial (T, S, 4) out-of-fold source levels; ``labels``: per trial (T,) 0 N, 1 + code the
        faulty limb, -1 not an example. ``folds`` (trials,): the fold of each trial (None: no temperature, T = 1,
        no calibrated h). ``dt_s``/``intact``: per trial the tick period and the intact ticks (for ``h``);
        ``h_levels``: per trial other out-of-fold levels to read the intact statistic from (with the fitted
        weights; None: ``levels``, with the weights fitted without each trial's fold)."""
        self.names_ = tuple(names)
        self.active_ = np.asarray(active, bool)
        L = np.concatenate([lv[lb >= 0] for lv, lb in zip(levels, labels, strict=True)])
        y = np.concatenate([lb[lb >= 0] for lb in labels])
        owner = np.concatenate([np.full(int((lb >= 0).sum()), i) for i, lb in enumerate(labels)])
        sd = L.std(axis=(0, 2)) if len(L) else np.ones(len(names))
        self.scale_ = np.where(sd > 1e-9, sd, 1.0)
        stride = max(1, len(y) // self.config.max_ticks)
        L, y, owner = L[::stride], y[::stride], owner[::stride]
        w = balanced_weights(y, owner)
        X = design(L, self.scale_, self.config.centre)
        self.theta_ = fit_weights(X, y, w, self.active_, self.config.l2)
        self.temperature_ = 1.0
        self.h_ = self.config.h_min_nat_s
        self.k_ = 0.0 if self.config.llr_k_nats is None else float(self.config.llr_k_nats)
        self.k_grid_ = []
        self.oof_ = None
        if folds is not None and len(set(np.asarray(folds).tolist())) > 1:
            lg = np.zeros((len(y), 5))
            fo = np.asarray(folds)[owner]
            fold_theta = {}
            for q in np.unique(fo):
                tr, te = fo != q, fo == q
                if len(np.unique(y[tr])) < 2:
                    th = self.theta_
                else:
                    th = fit_weights(X[tr], y[tr], w[tr], self.active_, self.config.l2)
                fold_theta[q] = th
                lg[te] = _logits(X[te], th, self.active_)
            self.temperature_ = fit_temperature(lg, y, w, self.config.temperature_bounds)
            self.oof_ = {"y": y, "p": softmax(lg / self.temperature_), "owner": owner}
            if dt_s is not None and intact is not None:
                self._fit_test(levels, labels, folds, fold_theta, dt_s, intact, h_levels)
        return self

    def _fit_test(self, levels, labels, folds, fold_theta, dt_s, intact, h_levels) -> None:
        """The sequential test's ``k`` and ``h`` from the out-of-fold posteriors: for each candidate ``k``, ``h`` is
        ``h_margin`` x the largest intact statistic (at least ``h_min_nat_s``) and the calibration faults'
        detection delays are read with it; the ``k`` with the fewest missed faults, then the smallest p95 and
        median delay, is kept (a fixed ``llr_k_nats`` skips the choice)."""
        c = self.config
        intact_llr, owners = [], []
        for i, (lv, it) in enumerate(zip(levels if h_levels is None else h_levels, intact, strict=True)):
            sel = np.flatnonzero(it)
            if sel.size:
                th = fold_theta.get(folds[i], self.theta_) if h_levels is None else self.theta_
                intact_llr.append((np.ascontiguousarray(self.llr(self.posterior_rows(lv[sel], th))), dt_s[i]))
                owners.append(i)
        faults = []  # (llr over the evaluated ticks, index of the first damaged one, dt)
        for i, (lv, lb) in enumerate(zip(levels, labels, strict=True)):
            ev = np.flatnonzero(lb >= 0)
            dmg = np.flatnonzero(lb[ev] > 0)
            if dmg.size:
                th = fold_theta.get(folds[i], self.theta_)
                faults.append((np.ascontiguousarray(self.llr(self.posterior_rows(lv[ev], th))), int(dmg[0]),
                               dt_s[i]))
        ks = list(c.llr_k_grid) if c.llr_k_nats is None else [float(c.llr_k_nats)]
        best, grid = None, []
        for k in ks:
            peaks = [_cusum_peak(x, dt, k) for x, dt in intact_llr]
            peak = max(peaks, default=0.0)
            h = max(c.h_min_nat_s, c.h_margin * peak)
            d = np.asarray([_cusum_delay_s(x, onset, dt, k, h) for x, onset, dt in faults], float)
            fin = d[np.isfinite(d)]
            key = (int((~np.isfinite(d)).sum()), float(np.quantile(fin, 0.95)) if fin.size else 1e9,
                   float(np.median(fin)) if fin.size else 1e9)
            grid.append({"k_nats": k, "h_nat_s": h, "intact_peak": peak, "missed": key[0], "faults": len(faults),
                         "p95_delay_s": key[1], "median_delay_s": key[2],
                         "peak_trial": owners[int(np.argmax(peaks))] if peaks else None})
            if best is None or key < best[0]:
                best = (key, k, peak, h)
        _, self.k_, self.intact_peak_, self.h_ = best
        self.k_grid_ = grid

    # ---------------------------------------------------------------- use
    def _matrix(self, theta: np.ndarray) -> np.ndarray:
        """(4, 4S) the map from one tick's levels (S, 4) raveled to the limb logits (the bias aside): the same
        numbers as :func:`design` @ theta."""
        S = len(self.names_)
        M = np.zeros((4, S * 4))
        for j in range(4):
            for s in range(S):
                for r, nb in enumerate(NEIGHBOURS):
                    M[j, s * 4 + (j ^ nb)] += theta[4 * s + r] / self.scale_[s]
        if self.config.centre:  # the centring is linear: (I - 1/4) on each source's four levels, folded in
            P = np.eye(4) - 0.25
            for s in range(S):
                M[:, s * 4:(s + 1) * 4] = M[:, s * 4:(s + 1) * 4] @ P
        return M

    def compiled(self) -> tuple:
        """The arguments :func:`arbiter_tick` takes from the fitted arbiter (M, bias, active, temperature)."""
        c = getattr(self, "_compiled", None)
        if c is None:
            self._compiled = c = (np.ascontiguousarray(self._matrix(self.theta_)), float(self.theta_[-1]),
                                  np.ascontiguousarray(self.active_, dtype=np.bool_), float(self.temperature_))
        return c

    def posterior_fast(self, levels: np.ndarray, out: np.ndarray) -> np.ndarray:
        """One tick's posterior (5,) into ``out``: :meth:`posterior` without the design rows (the tick loop's)."""
        M, bias, active, temperature = self.compiled()
        lg = np.zeros(5)
        lg[1:] = M @ levels.ravel() + bias
        lg[1:][~active] = -np.inf
        lg /= temperature
        m = lg.max()
        np.exp(lg - m, out=out)
        out /= out.sum()
        return out

    def posterior_rows(self, levels: np.ndarray, theta: np.ndarray | None = None) -> np.ndarray:
        """(n, 5) the posterior [N, LF, LB, RF, RB] of levels (n, S, 4)."""
        th = self.theta_ if theta is None else theta
        return softmax(_logits(design(levels, self.scale_, self.config.centre), th, self.active_) / self.temperature_)

    def posterior(self, levels: np.ndarray) -> np.ndarray:
        """(5,) the posterior of one tick's levels (S, 4)."""
        return self.posterior_rows(levels[None])[0]

    def llr(self, p: np.ndarray) -> np.ndarray:
        """log P(some limb) - log P(N), clipped."""
        c = self.config.llr_clip_nats
        with np.errstate(divide="ignore"):
            v = np.log(np.maximum(1.0 - p[..., 0], 1e-300)) - np.log(np.maximum(p[..., 0], 1e-300))
        return np.clip(v, -c, c)

    def weights(self) -> dict[str, dict[str, float]]:
        """Per weighed source its weight in each role (nats per standard deviation of its level) and ``norm``."""
        out = {}
        for s, n in enumerate(self.names_):
            w = {r: float(self.theta_[4 * s + i]) for i, r in enumerate(ROLE_NAMES)}
            w["norm"] = float(np.sqrt(sum(v * v for v in w.values())))
            out[n] = w
        return out

    # ---------------------------------------------------------------- JSON
    def to_json(self) -> dict:
        return {"config": self.config.to_dict(), "names": list(self.names_), "scale": self.scale_.tolist(),
                "theta": self.theta_.tolist(), "temperature": self.temperature_, "active": self.active_.tolist(),
                "h": self.h_, "k": self.k_}

    @classmethod
    def from_json(cls, d: Mapping) -> StackedArbiter:
        cfg = dict(d["config"])
        cfg["temperature_bounds"] = tuple(cfg["temperature_bounds"])
        if "llr_k_grid" in cfg:
            cfg["llr_k_grid"] = tuple(float(v) for v in cfg["llr_k_grid"])
        a = cls(ArbiterConfig(**cfg))
        a.names_ = tuple(d["names"])
        a.scale_ = np.asarray(d["scale"], float).reshape(len(a.names_))
        a.theta_ = np.asarray(d["theta"], float).reshape(4 * len(a.names_) + 1)
        a.temperature_ = float(d["temperature"])
        a.active_ = np.asarray(d["active"], bool).reshape(4)
        a.h_ = float(d["h"])
        # a bundle from before the choice of k ran with its config's fixed reference (0 then)
        a.k_ = float(d["k"]) if "k" in d else float(a.config.llr_k_nats or 0.0)
        if not (np.isfinite(a.theta_).all() and a.temperature_ > 0 and a.h_ > 0 and np.isfinite(a.k_)
                and a.k_ >= 0):
            raise ValueError("bad arbiter state")
        return a


# the decision state of one stream, a float64 array (one compiled call per tick reads and writes it)
ST_L, ST_ALARMED, ST_LOCKED, ST_RUN_J, ST_RUN_S, ST_CONTRA_S, ST_SIZE = 0, 1, 2, 3, 4, 5, 6


def decision_state() -> np.ndarray:
    """A fresh decision state: statistic 0, no alarm, no lock (-1), no limb being confirmed."""
    s = np.zeros(ST_SIZE)
    s[ST_LOCKED] = s[ST_RUN_J] = -1.0
    return s


@njit(cache=True, nogil=True)
def named_limb(p, name_above):  # pragma: no cover - compiled
    """The limb code the posterior ``p`` [N, LF, LB, RF, RB] names, or -1: the top limb when it holds at least
    ``name_above`` of the posterior given that some limb is faulty, ``p_j >= name_above (1 - p_N)`` (the alarm
    says one is). Two limbs the evidence cannot tell apart share that mass and neither reaches a half."""
    j = 0
    for i in range(1, 4):
        if p[1 + i] > p[1 + j]:
            j = i
    if p[1 + j] >= name_above * (1.0 - p[0]):
        return j
    return -1


@njit(cache=True, nogil=True)
def arbiter_tick(levels, M, bias, active, temperature, p, st, gate, dt, k, clip, h, name_above, confirm_s,
                 release_s):  # pragma: no cover - compiled
    """One tick of the arbiter and its decision (:meth:`StackedArbiter.posterior_fast`, :meth:`~.llr`, the
    sequential test and the lock, in that order): the posterior into ``p`` (5,), the state ``st`` updated.

    * ``L = min(max(0, L + (llr - k) dt), 10 h)`` on a gated tick; the alarm up when ``L > h``, down when ``L``
      is back at 0 with no limb locked in;
    * lock: a limb named (:func:`named_limb`, while alarmed) over ``confirm_s`` gated seconds in a row is locked
      in; a locked limb is released when another class (a limb or N) has the larger posterior over
      ``release_s`` gated seconds in a row."""
    S4 = levels.shape[0] * 4
    for j in range(4):
        acc = bias
        for c in range(S4):
            acc += M[j, c] * levels[c // 4, c % 4]
        p[1 + j] = acc / temperature if active[j] else -np.inf
    p[0] = 0.0
    m = p[0]
    for j in range(1, 5):
        if p[j] > m:
            m = p[j]
    tot = 0.0
    for j in range(5):
        p[j] = math.exp(p[j] - m)
        tot += p[j]
    for j in range(5):
        p[j] /= tot
    if not gate:
        return
    a = max(1.0 - p[0], 1e-300)
    b = max(p[0], 1e-300)
    v = min(max(math.log(a) - math.log(b), -clip), clip)
    L = min(max(0.0, st[0] + (v - k) * dt), 10.0 * h)
    st[0] = L
    locked = int(st[2])
    if L > h:
        st[1] = 1.0
    elif L == 0.0 and locked < 0:
        st[1] = 0.0
    if locked >= 0:
        top = 0
        for j in range(1, 5):
            if p[j] > p[top]:
                top = j
        if top != 1 + locked:
            st[5] += dt
            if st[5] >= release_s - 1e-9:
                st[2], st[5], st[3], st[4] = -1.0, 0.0, -1.0, 0.0
        else:
            st[5] = 0.0
        return
    j = named_limb(p, name_above) if st[1] > 0.0 else -1
    if j < 0:
        st[3], st[4] = -1.0, 0.0
        return
    st[4] = st[4] + dt if j == int(st[3]) else dt
    st[3] = float(j)
    if st[4] >= confirm_s - 1e-9:
        st[2], st[5] = float(j), 0.0


@njit(cache=True, nogil=True)
def _cusum_peak(llr, dt, k):  # pragma: no cover - compiled (:func:`cusum_peak`)
    L = peak = 0.0
    for v in llr:
        L = max(0.0, L + (v - k) * dt)
        if L > peak:
            peak = L
    return peak


@njit(cache=True, nogil=True)
def _cusum_delay_s(llr, onset, dt, k, h):  # pragma: no cover - compiled
    """Seconds (evaluated ticks x dt) from tick ``onset`` to the first tick at or after it where
    ``L = max(0, L + (llr - k) dt)`` exceeds ``h``; inf when never."""
    L = 0.0
    for t in range(len(llr)):
        L = max(0.0, L + (llr[t] - k) * dt)
        if L > h and t >= onset:
            return (t - onset) * dt
    return np.inf


def cusum_peak(llr: np.ndarray, dt_s: float, k: float) -> float:
    """The largest ``L = max(0, L + (llr - k) dt)`` over a sequence (nat-seconds)."""
    return float(_cusum_peak(np.ascontiguousarray(llr, dtype=np.float64), float(dt_s), float(k)))


__all__ = ["ArbiterConfig", "NEIGHBOURS", "StackedArbiter", "arbiter_tick", "balanced_weights", "cusum_peak",
           "decision_state", "design", "named_limb",
           "fit_temperature", "fit_weights", "softmax"]
