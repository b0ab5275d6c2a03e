"""Oracle of the compiled reweighting loop (``swarm.core.fusion.kernel_reweight``): the numpy
loop of ``swarm.core.fusion.rules._reweight`` it replaced, verbatim (one batched median per
reweighting iteration, D by ``median_distances``, here since the kernel replaced it), and the MP/TMP rules on the oracle
stack (tests/stack_oracle.py). Used by tests/test_stack_kernel.py and bench/fusion.py.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import stack_oracle

from swarm.core.fusion.rules import _weighted_mean, mp_initial_weights, tmp_initial_weights
from swarm.core.fusion.stack import Stack, fused_map
from swarm.core.fusion.types import FusedMap, FusionParams, RobotMap
from swarm.core.fusion.weiszfeld import weiszfeld


def median_distances(px: np.ndarray, py: np.ndarray, own_w: np.ndarray, segments: np.ndarray,
                     seen: np.ndarray, median: np.ndarray,
                     scratch: np.ndarray | None = None) -> np.ndarray:
    """D[c] = sum_i w[c, i] |z[c, i] - O| per landmark and robot (eq. 9), (L, C) [m].

    px, py : (L, P) coordinates of the union of the robots' particles [m], robot by
    robot; own_w : (L, P) each point's normalised particle weight in its own robot, 0 on
    padding; segments : (L, C) flat index (into the (L, P) planes) of robot c's first
    point in row l (the next robot's start where c has no points, up to L P);
    seen : (L, C) which robots have points; median : (L, 2) the medians O [m];
    scratch : optional (>= 2, >= L, P) float buffers. 0 where not seen.
    """
    d, t = scratch[:2, : px.shape[0]] if scratch is not None else np.empty((2,) + px.shape)
    np.square(np.subtract(px, median[:, :1], out=d), out=d)
    np.square(np.subtract(py, median[:, 1:], out=t), out=t)
    np.sqrt(np.add(d, t, out=d), out=d)
    flat = np.multiply(d, own_w, out=d).ravel()
    if segments[-1, -1] >= flat.size:  # trailing robots without points: one zero more
        flat = np.append(flat, 0.0)
    sums = np.add.reduceat(flat, segments.ravel()).reshape(seen.shape)  # eq. 9
    return np.where(seen, sums, 0.0)


def inverse_distance_weights(distances: np.ndarray, seen: np.ndarray,
                             floor: float) -> np.ndarray:
    """W[c] = (1/D[c]) / sum_k (1/D[k]) over the robots that saw it (eqs. 11-14), (L, C).

    distances : (L, C) D [m], guarded below by floor [m]; seen : (L, C) bool.
    """
    inv = np.where(seen, 1.0 / np.maximum(distances, floor), 0.0)
    return inv / inv.sum(axis=1, keepdims=True)  # eqs. 13-14


def _centred_particles(stack: Stack, rows: np.ndarray, n_p: int) -> tuple[np.ndarray, ...]:
    """(px, py) (Lm, n_p) of the shared landmarks' particles, centred per landmark."""
    pts = stack.points[rows, :n_p]
    centre = stack.local[rows].sum(axis=1) / stack.seen[rows].sum(axis=1)[:, None]
    return pts[..., 0] - centre[:, :1], pts[..., 1] - centre[:, 1:], centre


def reweight(stack: Stack, rows: np.ndarray, initial: np.ndarray,
             params: FusionParams) -> tuple[np.ndarray, np.ndarray]:
    """R median reweightings of the landmarks ``rows`` (all shared): (W (m, C), iterations (m,))."""
    n_p = int(stack.sizes[rows].max())
    px, py, _ = _centred_particles(stack, rows, n_p)
    own_w, owner = stack.particle_w[rows, :n_p], stack.owner[rows, :n_p]
    seen, counts = stack.seen[rows], stack.counts[rows]
    weights, out_w = initial[rows], initial[rows]
    iterations = np.zeros(rows.size, dtype=np.int64)
    active = np.arange(rows.size)
    median, previous = None, None
    fixed = np.zeros(1, dtype=bool)
    for r in range(params.R):
        if r == 0 or fixed.any():
            m, n_c = seen.shape
            segments = np.arange(m)[:, None] * n_p + np.cumsum(counts, axis=1) - counts
            flat_owner = owner + n_c * np.arange(m)[:, None]
        wt = np.take(weights, flat_owner) * own_w  # eq. 8
        if median is None or not params.warm_start:
            median = _weighted_mean(px, py, wt)
        median, steps = weiszfeld(px, py, wt, median, params.tol, params.max_iter,
                                  params.newton)  # eqs. 6-7
        distances = median_distances(px, py, own_w, segments, seen, median)  # eq. 9 (fresh buffers)
        weights = inverse_distance_weights(distances, seen, params.distance_floor)
        out_w[active], iterations[active] = weights, iterations[active] + steps
        fixed = np.zeros(1, dtype=bool)
        if previous is not None and r + 1 < params.R:
            fixed = np.all(median == previous, axis=1)
            if fixed.any():
                iterations[active[fixed]] += steps[fixed] * (params.R - 1 - r)
                keep = np.flatnonzero(~fixed)
                if keep.size == 0:
                    break
                active, median, weights = active[keep], median[keep], weights[keep]
                px, py, own_w, owner = px[keep], py[keep], own_w[keep], owner[keep]
                seen, counts = seen[keep], counts[keep]
        previous = median
    return out_w, iterations


def mposterior_weights(stack: Stack, initial: np.ndarray,
                       params: FusionParams) -> tuple[np.ndarray, np.ndarray]:
    """(W (L, C), iterations (L,)) as ``rules.mposterior_weights``, by ``reweight``."""
    weights = initial.copy()
    iterations = np.zeros(stack.ids.size, dtype=np.int64)
    shared = np.flatnonzero(stack.shared)
    if shared.size == 0 or params.R == 0:
        return weights, iterations
    weights[shared], iterations[shared] = reweight(stack, shared, initial, params)
    return weights, iterations


def mp(maps: Sequence[RobotMap], params: FusionParams = FusionParams()) -> FusedMap:
    """MP-CSLAM on the oracle stack and the oracle loop (eqs. 6-16)."""
    stack = stack_oracle.stack_maps(maps)
    weights, iterations = mposterior_weights(stack, mp_initial_weights(stack.seen), params)
    return fused_map(stack, weights, iterations)


def tmp(maps: Sequence[RobotMap], params: FusionParams = FusionParams()) -> FusedMap:
    """TMP-CSLAM on the oracle stack and the oracle loop (eqs. 17-25)."""
    stack = stack_oracle.stack_maps(maps)
    initial = tmp_initial_weights(stack.seen, stack.first_seen, params.a)
    weights, iterations = mposterior_weights(stack, initial, params)
    return fused_map(stack, weights, iterations)


RULES = {"mp": mp, "tmp": tmp}
