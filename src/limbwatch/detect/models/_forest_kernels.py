"""Compiled walks of isolation trees (Numba; PyOD, which fits the default model, already requires it).

:func:`prepare` turns the padded arrays of
:class:`limbwatch.detect.models.baselines._Forest` (``feature``, ``threshold``,
``left``, ``right``, ``leaf_adj``, shape (trees, nodes); a leaf has feature -1) into
a walk without branches, one 16-byte record per node (one cache line per step, which
counts when another process has left the caches cold): ``rec[t, node, 0]`` the
threshold (a leaf: +inf) and ``rec[t, node, 1]`` = ``left | right << 21 | feature << 42``
(exact in a float64; a leaf is its own child both ways), and ``leaf_value`` = the node's
depth + the leaf's ``c(n)`` (the path length of a sample that ends there). A sample
then takes exactly ``max_depth`` steps down each tree, to the right when
``not (x <= threshold)`` (scikit-learn's test: the float32 value against the float64
threshold; NaN goes right), and four walks are interleaved so that their memory
latencies overlap.

The per-tree path lengths are summed in tree order and divided by the tree count,
then the score is ``2 ** (-mean / denom)``: the operations of the NumPy walk they
replace (``_Forest.score_numpy``), so the scores agree with it to the last bits
(tests: within 1e-12; scikit-learn's ``-score_samples`` within 1e-9).
"""

from __future__ import annotations

import numpy as np
from numba import njit

_MASK = (1 << 21) - 1
#: The most nodes a tree and the most features a forest may have for the packed record.
MAX_NODES = 1 << 21
MAX_FEATURES = 1 << 10


@njit(cache=True, nogil=True)
def prepare(feature, threshold, left, right, leaf_adj):  # pragma: no cover - compiled
    """(rec, leaf_value, max_depth) for the branch-free walk (see the module doc)."""
    nt, nn = feature.shape
    rec = np.zeros((nt, nn, 2))
    leaf_value = np.zeros((nt, nn))
    max_depth = 0
    stack_n = np.zeros(nn + 1, dtype=np.int64)
    stack_d = np.zeros(nn + 1, dtype=np.int64)
    for t in range(nt):
        for n in range(nn):
            if feature[t, n] >= 0:
                rec[t, n, 0] = threshold[t, n]
                rec[t, n, 1] = np.float64(np.int64(left[t, n]) | (np.int64(right[t, n]) << 21)
                                          | (np.int64(feature[t, n]) << 42))
            else:
                rec[t, n, 0] = np.inf
                rec[t, n, 1] = np.float64(np.int64(n) | (np.int64(n) << 21))
        # depths from the root (a corrupt tree with a cycle is cut at nn levels)
        stack_n[0] = 0
        stack_d[0] = 0
        top = 1
        while top > 0:
            top -= 1
            n = stack_n[top]
            d = stack_d[top]
            if feature[t, n] < 0:
                leaf_value[t, n] = d + leaf_adj[t, n]
                if d > max_depth:
                    max_depth = d
            elif d < nn and top + 2 <= nn + 1:
                stack_n[top] = left[t, n]
                stack_d[top] = d + 1
                stack_n[top + 1] = right[t, n]
                stack_d[top + 1] = d + 1
                top += 2
    return rec, leaf_value, max_depth


@njit(cache=True, nogil=True, inline="always")
def _down(x, rec_t, a):  # pragma: no cover - compiled
    """One step from node ``a`` of a tree (its records ``rec_t``) for the sample ``x``."""
    p = np.int64(rec_t[a, 1])
    if x[p >> 42] <= rec_t[a, 0]:
        return p & _MASK
    return (p >> 21) & _MASK


@njit(cache=True, nogil=True, inline="always")
def _one_sample(xi, t0, t1, rec, leaf_value, max_depth):  # pragma: no cover - compiled
    """The sum over trees t0..t1-1 (in order) of one sample's path lengths; four trees at a time."""
    acc = 0.0
    t = t0
    while t + 4 <= t1:
        r0 = rec[t]
        r1 = rec[t + 1]
        r2 = rec[t + 2]
        r3 = rec[t + 3]
        a = 0
        b = 0
        c = 0
        d = 0
        for _ in range(max_depth):
            a = _down(xi, r0, a)
            b = _down(xi, r1, b)
            c = _down(xi, r2, c)
            d = _down(xi, r3, d)
        acc += leaf_value[t, a]
        acc += leaf_value[t + 1, b]
        acc += leaf_value[t + 2, c]
        acc += leaf_value[t + 3, d]
        t += 4
    while t < t1:
        r0 = rec[t]
        a = 0
        for _ in range(max_depth):
            a = _down(xi, r0, a)
        acc += leaf_value[t, a]
        t += 1
    return acc


@njit(cache=True, nogil=True)
def forest_scores(x, rec, leaf_value, max_depth, denom, out):  # pragma: no cover - compiled
    """Scores of the samples ``x`` (n, F) float32 into ``out`` (n,) float64, one forest.

    Trees outside, samples inside, four samples at a time (one tree's records stay in cache)."""
    n = x.shape[0]
    nt = rec.shape[0]
    acc = np.zeros(n)
    for t in range(nt):
        rt = rec[t]
        lv = leaf_value[t]
        i = 0
        while i + 4 <= n:
            x0 = x[i]
            x1 = x[i + 1]
            x2 = x[i + 2]
            x3 = x[i + 3]
            a = 0
            b = 0
            c = 0
            d = 0
            for _ in range(max_depth):
                a = _down(x0, rt, a)
                b = _down(x1, rt, b)
                c = _down(x2, rt, c)
                d = _down(x3, rt, d)
            acc[i] += lv[a]
            acc[i + 1] += lv[b]
            acc[i + 2] += lv[c]
            acc[i + 3] += lv[d]
            i += 4
        while i < n:
            x0 = x[i]
            a = 0
            for _ in range(max_depth):
                a = _down(x0, rt, a)
            acc[i] += lv[a]
            i += 1
    for i in range(n):
        out[i] = 2.0 ** (-(acc[i] / nt) / denom)


@njit(cache=True, nogil=True)
def stacked_scores(values, present, codes, tree_start, n_trees, rec, leaf_value, max_depth, denom,
                   out):  # pragma: no cover - compiled
    """One tick, one sample per forest of a stack: forest ``i`` (trees ``tree_start[i]`` ..
    ``tree_start[i] + n_trees[i] - 1``) scores row ``codes[i]`` of ``values`` (L, F) float64 (cast to
    float32; a value then not finite counts as 0) when ``present[codes[i]]``. ``out`` (L,): the scores,
    NaN elsewhere."""
    k = codes.shape[0]
    out[:] = np.nan
    xi = np.zeros(values.shape[1], dtype=np.float32)
    for i in range(k):
        r = codes[i]
        if not present[r]:
            continue
        for f in range(values.shape[1]):
            v = np.float32(values[r, f])
            xi[f] = v if np.isfinite(v) else np.float32(0.0)
        t0 = tree_start[i]
        acc = _one_sample(xi, t0, t0 + n_trees[i], rec, leaf_value, max_depth)
        out[r] = 2.0 ** (-(acc / n_trees[i]) / denom[i])


# ---------------------------------------------------------------------------------------------
# The level-order walk (issue 14, the per-tick tail): the default forests (256 samples a tree,
# depth <= 8) as complete binary trees, one tree = three short rows.
#
# The node walk above reads one 16-byte record per step from a tree of ~250 padded nodes and a
# separate leaf row: the 4 x 100 trees of the default model take 2.3 MB, more than this
# machine's 2 MB L2 per core, and after another process has run on the core every tick pays
# ~3,500 cache misses (measured: 11 us a tick warm, 110 us after 32 MB of another process's
# traffic). Here a tree of depth <= D is stored as the complete tree of depth D in level order
# (the children of slot s are 2s+1 and 2s+2): ``th[t, s]`` the threshold as float32, rounded
# down (for a float32 x, ``x <= t`` exactly when ``x <= the largest float32 <= t``: the same
# test as scikit-learn's float32 value against the float64 threshold; NaN goes right),
# ``ft[t, s]`` the feature (uint8 for up to 256 features), and ``lv[t, i]`` the path length of
# leaf slot i (depth + the leaf's c(n)); a leaf above depth D fills every leaf slot under it,
# so whatever way the slots below it lead, the value is the leaf's. Every sample takes exactly
# D steps, no index needs unpacking, and the forests take 1.3 MB (measured: 7 us warm, 65 us
# after the same traffic). The path lengths are summed in the same tree order: the same scores,
# bit for bit, as the node walk.

#: The deepest trees stored in level order (2 ** depth slots a tree); deeper ones take the node walk.
MAX_LEVEL_DEPTH = 10


def threshold_f32_down(threshold: np.ndarray) -> np.ndarray:
    """The largest float32 <= each float64 threshold (-inf below the float32 range, +inf stays)."""
    t = np.asarray(threshold, dtype=np.float64)
    with np.errstate(over="ignore"):
        f = t.astype(np.float32)
    up = f.astype(np.float64) > t
    f[up] = np.nextafter(f[up], np.float32(-np.inf))
    return f


@njit(cache=True, nogil=True)
def tree_depth(feature, left, right):  # pragma: no cover - compiled
    """The largest leaf depth over the trees (a corrupt tree with a cycle is cut at nn levels)."""
    nt, nn = feature.shape
    stack_n = np.zeros(nn + 1, dtype=np.int64)
    stack_d = np.zeros(nn + 1, dtype=np.int64)
    deepest = 0
    for t in range(nt):
        stack_n[0] = 0
        stack_d[0] = 0
        top = 1
        while top > 0:
            top -= 1
            n = stack_n[top]
            d = stack_d[top]
            if feature[t, n] < 0:
                if d > deepest:
                    deepest = d
            elif d < nn and top + 2 <= nn + 1:
                stack_n[top] = left[t, n]
                stack_d[top] = d + 1
                stack_n[top + 1] = right[t, n]
                stack_d[top + 1] = d + 1
                top += 2
    return deepest


@njit(cache=True, nogil=True)
def fill_levels(feature, thr32, left, right, leaf_adj, depth, th, ft, lv):  # pragma: no cover - compiled
    """The level-order rows (see above) of trees of depth <= ``depth`` into ``th``, ``ft`` (nt, 2 ** depth)
    and ``lv`` (nt, 2 ** depth). A node found at depth ``depth`` that is not a leaf (a corrupt tree) ends
    there as a leaf of its own ``leaf_adj``."""
    nt, nn = feature.shape
    S = 1 << depth
    stack_n = np.zeros(S + 1, dtype=np.int64)
    stack_s = np.zeros(S + 1, dtype=np.int64)
    stack_d = np.zeros(S + 1, dtype=np.int64)
    for t in range(nt):
        for s in range(S):
            th[t, s] = np.float32(np.inf)
            ft[t, s] = 0
        stack_n[0] = 0
        stack_s[0] = 0
        stack_d[0] = 0
        top = 1
        while top > 0:
            top -= 1
            n = stack_n[top]
            s = stack_s[top]
            d = stack_d[top]
            if feature[t, n] < 0 or d >= depth:
                lo = s
                hi = s
                for _ in range(depth - d):
                    lo = 2 * lo + 1
                    hi = 2 * hi + 2
                v = d + leaf_adj[t, n]
                for i in range(lo - (S - 1), hi - (S - 1) + 1):
                    lv[t, i] = v
            else:
                th[t, s] = thr32[t, n]
                ft[t, s] = feature[t, n]
                stack_n[top] = left[t, n]
                stack_s[top] = 2 * s + 1
                stack_d[top] = d + 1
                stack_n[top + 1] = right[t, n]
                stack_s[top + 1] = 2 * s + 2
                stack_d[top + 1] = d + 1
                top += 2


def prepare_levels(feature, threshold, left, right, leaf_adj, depth: int):
    """(th, ft, lv, depth) of the level-order walk for trees of depth <= ``depth`` (see above)."""
    nt = feature.shape[0]
    S = 1 << int(depth)
    th = np.empty((nt, S), dtype=np.float32)
    ft = np.empty((nt, S), dtype=np.uint8 if int(feature.max(initial=0)) < 256 else np.uint16)
    lv = np.zeros((nt, S), dtype=np.float64)
    fill_levels(feature, threshold_f32_down(threshold), left, right, leaf_adj, int(depth), th, ft, lv)
    return th, ft, lv, int(depth)


@njit(cache=True, nogil=True, inline="always")
def _lv_down(x, th, ft, t, s):  # pragma: no cover - compiled
    """One step of the level-order walk from slot ``s`` of tree ``t`` (indexed in 2-D: views of the rows
    cost registers the eight interleaved walks need). Arithmetic, not a branch: the direction is a coin flip
    to the branch predictor (measured: a branch costs 3x)."""
    return 2 * s + 1 + (0 if x[ft[t, s]] <= th[t, s] else 1)


@njit(cache=True, nogil=True, inline="always")
def _lv_sample(xi, t0, t1, th, ft, lv, depth):  # pragma: no cover - compiled
    """The sum over trees t0..t1-1 (in order) of one sample's path lengths; eight trees at a time."""
    base = (1 << depth) - 1
    acc = 0.0
    t = t0
    while t + 8 <= t1:
        a0 = 0
        a1 = 0
        a2 = 0
        a3 = 0
        a4 = 0
        a5 = 0
        a6 = 0
        a7 = 0
        for _ in range(depth):
            a0 = _lv_down(xi, th, ft, t, a0)
            a1 = _lv_down(xi, th, ft, t + 1, a1)
            a2 = _lv_down(xi, th, ft, t + 2, a2)
            a3 = _lv_down(xi, th, ft, t + 3, a3)
            a4 = _lv_down(xi, th, ft, t + 4, a4)
            a5 = _lv_down(xi, th, ft, t + 5, a5)
            a6 = _lv_down(xi, th, ft, t + 6, a6)
            a7 = _lv_down(xi, th, ft, t + 7, a7)
        acc += lv[t, a0 - base]
        acc += lv[t + 1, a1 - base]
        acc += lv[t + 2, a2 - base]
        acc += lv[t + 3, a3 - base]
        acc += lv[t + 4, a4 - base]
        acc += lv[t + 5, a5 - base]
        acc += lv[t + 6, a6 - base]
        acc += lv[t + 7, a7 - base]
        t += 8
    while t < t1:
        a0 = 0
        for _ in range(depth):
            a0 = _lv_down(xi, th, ft, t, a0)
        acc += lv[t, a0 - base]
        t += 1
    return acc


@njit(cache=True, nogil=True)
def level_forest_scores(x, th, ft, lv, depth, denom, out):  # pragma: no cover - compiled
    """:func:`forest_scores` on the level-order rows: trees outside, samples inside, eight samples at a time."""
    n = x.shape[0]
    nt = th.shape[0]
    base = (1 << depth) - 1
    acc = np.zeros(n)
    for t in range(nt):
        i = 0
        while i + 8 <= n:
            x0 = x[i]
            x1 = x[i + 1]
            x2 = x[i + 2]
            x3 = x[i + 3]
            x4 = x[i + 4]
            x5 = x[i + 5]
            x6 = x[i + 6]
            x7 = x[i + 7]
            a0 = 0
            a1 = 0
            a2 = 0
            a3 = 0
            a4 = 0
            a5 = 0
            a6 = 0
            a7 = 0
            for _ in range(depth):
                a0 = _lv_down(x0, th, ft, t, a0)
                a1 = _lv_down(x1, th, ft, t, a1)
                a2 = _lv_down(x2, th, ft, t, a2)
                a3 = _lv_down(x3, th, ft, t, a3)
                a4 = _lv_down(x4, th, ft, t, a4)
                a5 = _lv_down(x5, th, ft, t, a5)
                a6 = _lv_down(x6, th, ft, t, a6)
                a7 = _lv_down(x7, th, ft, t, a7)
            acc[i] += lv[t, a0 - base]
            acc[i + 1] += lv[t, a1 - base]
            acc[i + 2] += lv[t, a2 - base]
            acc[i + 3] += lv[t, a3 - base]
            acc[i + 4] += lv[t, a4 - base]
            acc[i + 5] += lv[t, a5 - base]
            acc[i + 6] += lv[t, a6 - base]
            acc[i + 7] += lv[t, a7 - base]
            i += 8
        while i < n:
            x0 = x[i]
            a0 = 0
            for _ in range(depth):
                a0 = _lv_down(x0, th, ft, t, a0)
            acc[i] += lv[t, a0 - base]
            i += 1
    for i in range(n):
        out[i] = 2.0 ** (-(acc[i] / nt) / denom)


@njit(cache=True, nogil=True)
def level_stacked_scores(values, present, codes, tree_start, n_trees, th, ft, lv, depth, denom,
                         out):  # pragma: no cover - compiled
    """:func:`stacked_scores` on the level-order rows of a stack of forests (all of one ``depth``)."""
    k = codes.shape[0]
    out[:] = np.nan
    xi = np.zeros(values.shape[1], dtype=np.float32)
    for i in range(k):
        r = codes[i]
        if not present[r]:
            continue
        for f in range(values.shape[1]):
            v = np.float32(values[r, f])
            xi[f] = v if np.isfinite(v) else np.float32(0.0)
        t0 = tree_start[i]
        acc = _lv_sample(xi, t0, t0 + n_trees[i], th, ft, lv, depth)
        out[r] = 2.0 ** (-(acc / n_trees[i]) / denom[i])
