"""The compiled MP/TMP reweighting loop of ``swarm.core.fusion.rules`` (eqs. 8-14).

One landmark after another (numba ``njit``, float64, ``cache=True`` as ``swarm.core.kernel``):
wt = W[c] w[c, i] (eq. 8), the weighted geometric median O of the compiled
``kernel_median._median`` (eqs. 6-7), D[c] = sum_i w[c, i] |z[c, i] - O| (eq. 9) and
W[c] = (1/D[c]) / sum_k 1/D[k] (eqs. 11-14), repeated; a landmark whose median repeats
bitwise stops (a fixed point, ``rules._reweight``). The sums are numpy's: ``pairwise_sum`` is
numpy's pairwise summation (the inner loop of np.add.reduce), so D and W are the same numbers as
the numpy version this replaced (its oracle, tests/reweight_oracle.py).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from swarm.core.fusion.kernel_median import STATE, _median
from swarm.core.kernel_algebra import JIT


@njit(**JIT)
def _block(a, lo, hi):
    """numpy's pairwise sum of a[lo:hi] up to 128 terms: below 8 left to right from -0.0, else
    in 8 interleaved partial sums combined as a tree, the remainder added last."""
    n = hi - lo
    if n < 8:
        res = -0.0
        for i in range(lo, hi):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = lo + 8
    while i < hi - n % 8:
        r0, r1, r2, r3 = r0 + a[i], r1 + a[i + 1], r2 + a[i + 2], r3 + a[i + 3]
        r4, r5, r6, r7 = r4 + a[i + 4], r5 + a[i + 5], r6 + a[i + 6], r7 + a[i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    for k in range(i, hi):
        res += a[k]
    return res


@njit(**JIT)
def pairwise_sum(a, lo, hi):
    """sum(a[lo:hi]) exactly as numpy's pairwise summation (np.add.reduce's inner loop) adds it:
    up to 128 terms ``_block``, above split in two halves (the first a multiple of 8 long) and
    their sums added. The recursion runs on an explicit stack (numba's cache does not load
    recursive functions safely): a node's stage is 0 new, 1 left half summed, 2 both."""
    if hi - lo <= 128:
        return _block(a, lo, hi)
    nodes, left = np.empty((64, 3), dtype=np.int64), np.empty(64)  # (lo, hi, stage) per level
    top, value = 0, 0.0
    nodes[0, 0], nodes[0, 1], nodes[0, 2] = lo, hi, 0
    while top >= 0:
        first, end, stage = nodes[top, 0], nodes[top, 1], nodes[top, 2]
        half = (end - first) // 2
        half -= half % 8
        if end - first <= 128:  # a leaf: its sum goes to its parent
            value = _block(a, first, end)
            top -= 1
        elif stage == 2:  # both halves summed
            value = left[top] + value
            top -= 1
        else:  # descend into the left (stage 0) or the right (stage 1) half
            if stage == 1:
                left[top] = value
            nodes[top, 2] = stage + 1
            top += 1
            nodes[top, 0] = first if stage == 0 else first + half
            nodes[top, 1] = first + half if stage == 0 else end
            nodes[top, 2] = 0
    return value


@njit(**JIT)
def _reweigh(px, py, own_w, size, starts, seen, ox, oy, floor, dw, inv, weights):
    """One landmark's robot weights from its median (ox, oy) [m], written to weights (C,).

    px, py, own_w : (P,) the landmark's points [m] and own particle weights (0 on padding);
    size : its number of points (the rest is padding); starts : (C,) robot c's first point;
    seen : (C,) bool; floor : guard on D [m]; dw (P,), inv (C,) : scratch. Robot c's sum runs
    to the next robot's start, the last robot's to the row's end (the padding's zeros included:
    np.add.reduceat sums them, and they shift the pairwise summation's blocks).
    """
    n_c, n_p = seen.shape[0], px.shape[0]
    for p in range(n_p):
        dx, dy = px[p] - ox, py[p] - oy
        dw[p] = math.sqrt(dx * dx + dy * dy) * own_w[p] if p < size else 0.0  # w[c, i] |z[c, i] - O|
    for c in range(n_c):
        inv[c] = 0.0
        if seen[c]:
            end = starts[c + 1] if c + 1 < n_c else n_p
            d = dw[starts[c]] + pairwise_sum(dw, starts[c] + 1, end)  # eq. 9 (reduceat's order)
            inv[c] = 1.0 / max(d, floor)  # eqs. 11-12
    total = pairwise_sum(inv, 0, n_c)
    for c in range(n_c):
        weights[c] = inv[c] / total  # eqs. 13-14


@njit(**JIT)
def gather_rows(points, particle_w, owner, rows, n_p, centre):
    """The landmarks ``rows`` (m,) of a stack as planes (px, py, own_w, owner), each (m, n_p).

    points (L, P, 2) [m], particle_w (L, P), owner (L, P) int64 : the stack's; n_p <= P : the
    width kept; centre (m, 2) [m] : subtracted from the points (centred near the medians).
    """
    m = rows.shape[0]
    px, py, own_w = np.empty((m, n_p)), np.empty((m, n_p)), np.empty((m, n_p))
    own = np.empty((m, n_p), dtype=np.int64)
    for b in range(m):
        lm = rows[b]
        for p in range(n_p):
            px[b, p], py[b, p] = points[lm, p, 0] - centre[b, 0], points[lm, p, 1] - centre[b, 1]
            own_w[b, p], own[b, p] = particle_w[lm, p], owner[lm, p]
    return px, py, own_w, own


@njit(**JIT)
def point_weights(weights, owner, own_w):
    """wt = W[c] w[c, i] (eq. 8), (B, P): weights (B, C) W, owner (B, P) int64, own_w (B, P)."""
    wt = np.empty(own_w.shape)
    for b in range(own_w.shape[0]):
        for p in range(own_w.shape[1]):
            wt[b, p] = weights[b, owner[b, p]] * own_w[b, p]  # eq. 8
    return wt


@njit(**JIT)
def reweight_rows(px, py, own_w, owner, sizes, starts, seen, weights, start, median, active,
                  iterations, first, last, total, tol, max_iter, newton, floor):
    """Reweighting iterations first..last-1 (of total R) of the landmarks still active (in place).

    px, py, own_w : (B, P) float64 centred points [m] and own particle weights; owner : (B, P)
    int64 robot of each point; sizes : (B,) int64 points per landmark (the median skips the
    padding: its zero weights add exact zeros); starts : (B, C) int64 robot c's first point;
    seen : (B, C) bool;
    weights : (B, C) robot weights W, updated; start : (B, 2) [m] the first iteration's start;
    median : (B, 2) [m] the last median, updated; active : (B,) bool, cleared at a fixed point;
    iterations : (B,) int64 Weiszfeld evaluations, incremented (a fixed point's remaining
    iterations counted as repeats); tol [m], max_iter, newton : the median's; floor [m] on D.
    """
    n_b, n_p = px.shape
    wt, dw, inv, st = np.empty(n_p), np.empty(n_p), np.empty(seen.shape[1]), np.empty(STATE)
    for b in range(n_b):
        yx, yy = start[b, 0], start[b, 1]
        n = sizes[b]
        for r in range(first, last):
            if not active[b]:
                break
            for p in range(n):
                wt[p] = weights[b, owner[b, p]] * own_w[b, p]  # eq. 8
            ox, oy, k = _median(px[b, :n], py[b, :n], wt[:n], yx, yy, tol, max_iter, newton, st)  # eqs. 6-7
            iterations[b] += k
            _reweigh(px[b], py[b], own_w[b], n, starts[b], seen[b], ox, oy, floor, dw, inv, weights[b])
            if r >= 1 and r + 1 < total and ox == median[b, 0] and oy == median[b, 1]:
                iterations[b] += k * (total - 1 - r)  # a fixed point: the rest repeats
                active[b] = False
            median[b, 0], median[b, 1] = ox, oy
            yx, yy = ox, oy
