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
