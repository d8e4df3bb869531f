"""The Diagnoser's per-tick arithmetic, compiled (Numba): the same rule as the NumPy code it replaced.

Each function does, for one tick, the operations of the NumPy expressions named in its
docstring, in the same order (sums oldest first, limbs in array order), so batch
(:meth:`Diagnoser._run`) and streaming (:meth:`Diagnoser.update_one`), which both call
them, agree exactly, and the previous NumPy implementation to rounding (tests: 1e-12).
A tick of the robot's computer then costs a few calls instead of a hundred small NumPy
operations (issue 14: p99 <= 100 us per tick).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from limbwatch.detect.models._forest_kernels import level_stacked_scores

_BIG = 1.7976931348623157e308  # np.nan_to_num's stand-in for +-inf


@njit(cache=True, nogil=True)
def gate_raw(v2, n, pos, vel, present, ws, wl, thr, ratio):  # pragma: no cover - compiled
    """One tick of :class:`MotionGate`'s ring: store ``nan_to_num(vel) ** 2`` of the present limbs at
    ``pos``; the windowed RMS of the last ``ws`` and ``wl`` ticks (summed oldest first); raw motion.
    Returns (raw, next pos)."""
    L = v2.shape[1]
    for j in range(L):
        if present[j]:
            x = vel[j]
            if np.isnan(x):
                x = 0.0
            elif x == np.inf:
                x = _BIG
            elif x == -np.inf:
                x = -_BIG
            v2[pos, j] = x * x
            n[pos, j] = 1.0
        else:
            v2[pos, j] = 0.0
            n[pos, j] = 0.0
    pos = (pos + 1) % wl
    short = _rms(v2, n, pos, wl, ws)
    long = _rms(v2, n, pos, wl, wl) if ratio > 0 else 0.0
    raw = short > thr and (ratio <= 0 or short >= ratio * long)
    return raw, pos


@njit(cache=True, nogil=True, inline="always")
def _rms(v2, n, pos, wl, w):  # pragma: no cover - compiled
    """``_windowed_rms`` of the sums of the last ``w`` of the ``wl`` ring rows (oldest = row ``pos``)."""
    L = v2.shape[1]
    tot = 0.0
    k = 0
    for j in range(L):
        acc = 0.0
        cnt = 0.0
        for q in range(wl - w, wl):
            r = (pos + q) % wl
            acc += v2[r, j]
            cnt += n[r, j]
        if cnt > 0.5:
            tot += math.sqrt(max(acc, 0.0) / cnt)
            k += 1
    return tot / k if k > 0 else 0.0


@njit(cache=True, nogil=True)
def tick_inputs(tv, tp, codes, ch_idx, vel_idx, vals, pres, vel, ring, count, pos, filled, active,
                min_share):  # pragma: no cover - compiled
    """A tick's rows into array order: ``vals`` (4, C) the model's channels (NaN where no record), ``pres``
    (a record with every channel finite), ``vel`` (the extension velocity, 0 where not present); the
    presence ring (``count`` = its column sums). Returns (next pos, filled, ok_share): every active limb
    present in at least ``min_share`` of the ring's ticks (False when no limb is active)."""
    W = ring.shape[0]
    for j in range(vals.shape[0]):
        pres[j] = False
        vel[j] = 0.0
        for c in range(vals.shape[1]):
            vals[j, c] = np.nan
    for i in range(codes.shape[0]):
        if tp[i]:
            r = codes[i]
            ok = True
            for c in range(ch_idx.shape[0]):
                v = tv[i, ch_idx[c]]
                vals[r, c] = v
                if not np.isfinite(v):
                    ok = False
            pres[r] = ok
            vel[r] = tv[i, vel_idx] if ok else 0.0
    for j in range(vals.shape[0]):
        count[j] += (1 if pres[j] else 0) - ring[pos, j]
        ring[pos, j] = 1 if pres[j] else 0
    pos = (pos + 1) % W
    filled = min(filled + 1, W)
    any_active = False
    ok_share = True
    for j in range(vals.shape[0]):
        if active[j]:
            any_active = True
            if count[j] / filled < min_share:
                ok_share = False
    return pos, filled, ok_share and any_active


@njit(cache=True, nogil=True)
def z_scores(scores, eps, mu, sd, clip, out):  # pragma: no cover - compiled
    """``clip((log(max(s, 0) + eps) - mu) / sd, -clip, clip)`` per element of ``scores`` (T, 4); NaN stays NaN."""
    T, L = scores.shape
    for t in range(T):
        for j in range(L):
            s = scores[t, j]
            if np.isnan(s):
                out[t, j] = np.nan
                continue
            z = (math.log(max(s, 0.0) + eps[j]) - mu[j]) / sd[j]
            out[t, j] = min(max(z, -clip), clip)


@njit(cache=True, nogil=True)
def learned_step(E, alpha, z, scores, thr, n_upd, sum_score, n_scored, n_flagged, feat_mean, feat_scale,
                 hidden_w, hidden_b, coef, intercept, fault_rows, n_row, fault_codes, post,
                 L, llr_k, llr_clip, h, work):  # pragma: no cover - compiled
    """One gated tick of the learned rule; returns (updated, L). ``updated`` False: no limb scored.

    EWMAs ``E += alpha (z - E)`` where z is finite; the evidence sums; the features
    ``sign(E) log(1 + |E|)`` (spans x limbs, row-major); logits (``hidden_w`` with 0 rows: no
    hidden layer); ``llr = logsumexp(fault logits) - N logit`` clipped; ``L = min(max(L + llr - k, 0),
    10 h)``; the isolation posterior (softmax of the fault logits) into ``post``."""
    S, NL = E.shape
    any_ok = False
    for j in range(NL):
        if np.isfinite(z[j]):
            any_ok = True
    if not any_ok:
        return False, L
    for j in range(NL):
        if np.isfinite(z[j]):
            for s in range(S):
                E[s, j] = E[s, j] + alpha[s] * (z[j] - E[s, j])
            n_upd[j] += 1
            sc = scores[j]
            sum_score[j] += sc
            n_scored[j] += 1
            if sc > thr[j]:
                n_flagged[j] += 1
    nf = S * NL
    x = work[:nf]
    for s in range(S):
        for j in range(NL):
            e = E[s, j]
            sg = 1.0 if e > 0 else (-1.0 if e < 0 else 0.0)
            x[s * NL + j] = (sg * math.log1p(abs(e)) - feat_mean[s * NL + j]) * feat_scale[s * NL + j]
    H = hidden_w.shape[0]
    if H > 0:
        hid = work[nf:nf + H]
        for r in range(H):
            acc = 0.0
            for c in range(nf):
                acc += x[c] * hidden_w[r, c]
            v = acc + hidden_b[r]
            hid[r] = v if v > 0.0 else 0.0
        x = hid
    K = coef.shape[0]
    lg = work[nf + H:nf + H + K]
    for r in range(K):
        acc = 0.0
        for c in range(x.shape[0]):
            acc += x[c] * coef[r, c]
        lg[r] = acc + intercept[r]
    m = -np.inf
    for i in range(fault_rows.shape[0]):
        m = max(m, lg[fault_rows[i]])
    mm = m if np.isfinite(m) else 0.0
    tot = 0.0
    for i in range(fault_rows.shape[0]):
        tot += math.exp(lg[fault_rows[i]] - mm)
    llr = mm + math.log(tot) - lg[n_row]
    llr = min(max(llr, -llr_clip), llr_clip)
    L = min(max(L + llr - llr_k, 0.0), 10.0 * h)
    psum = 0.0
    for i in range(fault_rows.shape[0]):
        psum += math.exp(lg[fault_rows[i]] - m)
    for j in range(post.shape[0]):
        post[j] = 0.0
    for i in range(fault_rows.shape[0]):
        post[fault_codes[i]] = math.exp(lg[fault_rows[i]] - m) / psum
    return True, L


@njit(cache=True, nogil=True)
def tick_z(scores, active, eps, mu, sd, clip, z):  # pragma: no cover - compiled
    """One streamed tick's ``scores[~active] = NaN`` (in place) and :func:`z_scores` of the (4,) row into ``z``:
    one call instead of a mask, a reshape and a copy (the same arithmetic)."""
    for j in range(scores.shape[0]):
        if not active[j]:
            scores[j] = np.nan
        s = scores[j]
        if np.isnan(s):
            z[j] = np.nan
            continue
        v = (math.log(max(s, 0.0) + eps[j]) - mu[j]) / sd[j]
        z[j] = min(max(v, -clip), clip)


@njit(cache=True, nogil=True)
def fused_forest_tick(tv, tp, codes, ch_idx, vel_idx, vals, pres, vel, ring, count, ppos, pfilled, active, min_share,
                      v2, n, gpos, off_run, since_on, ws, wl, gthr, ratio, rest, warm,
                      fcodes, tree_start, n_trees, th, ft, lv, depth, denom, s,
                      eps, mu, sd, clip, z,
                      E, alpha, thr, n_upd, sum_score, n_scored, n_flagged, feat_mean, feat_scale, hidden_w, hidden_b,
                      coef, intercept, fault_rows, n_row, fault_codes, post, L, llr_k, llr_clip, h,
                      work):  # pragma: no cover - compiled
    """One streamed tick of the default configuration (the level-order forests, :class:`MotionGate`, learned
    detection) in one call: :func:`tick_inputs`, :func:`gate_raw` and the gate's bout rule
    (``MotionGate._bout``), then on a gated tick the forests
    (:func:`limbwatch.detect.models._forest_kernels.level_stacked_scores`), :func:`tick_z` and
    :func:`learned_step`: the same functions the separate calls run, in the same order, so the same numbers.
    Returns (presence pos, filled, ok_share, gate pos, off_run, since_on, gate, L)."""
    ppos, pfilled, ok_share = tick_inputs(tv, tp, codes, ch_idx, vel_idx, vals, pres, vel, ring, count, ppos,
                                          pfilled, active, min_share)
    raw, gpos = gate_raw(v2, n, gpos, vel, pres, ws, wl, gthr, ratio)
    if not raw:
        off_run += 1
        gate = False
    else:
        if off_run >= rest:
            since_on = 0
        off_run = 0
        since_on += 1
        gate = since_on > warm
    if gate:
        level_stacked_scores(vals, pres, fcodes, tree_start, n_trees, th, ft, lv, depth, denom, s)
        tick_z(s, active, eps, mu, sd, clip, z)
        _, L = learned_step(E, alpha, z, s, thr, n_upd, sum_score, n_scored, n_flagged, feat_mean, feat_scale,
                            hidden_w, hidden_b, coef, intercept, fault_rows, n_row, fault_codes, post, L, llr_k,
                            llr_clip, h, work)
    return ppos, pfilled, ok_share, gpos, off_run, since_on, gate, L
