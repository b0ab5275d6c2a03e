"""Reference fusion rules on the robots' local estimates: mean, best, gm, robust.

They use only the local estimates z_c (eq. 15) and, for ``best``, the particle spread,
never the particles themselves, so they cost a few array operations per round. Like
the MP rules, a landmark seen by one robot keeps that robot's estimate (weight 1).
Each takes an optional ``stack``: ``stack_maps(maps)`` made once for the round's rules.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from swarm.core.fusion.median import geometric_median, weiszfeld_weights
from swarm.core.fusion.stack import Stack, fused_map, stack_maps
from swarm.core.fusion.types import FusedMap, FusionParams, RobotMap


def mean(maps: Sequence[RobotMap], params: FusionParams = FusionParams(),
         stack: Stack | None = None) -> FusedMap:
    """Plain average of the local estimates of the robots that saw each landmark.

    maps : the robots' RobotMaps; params unused. W[c] = 1/|C|, z = sum_c W[c] z_c.
    """
    stack = stack_maps(maps, with_particles=False) if stack is None else stack
    return fused_map(stack, stack.seen / stack.seen.sum(axis=1, keepdims=True))


def best(maps: Sequence[RobotMap], params: FusionParams = FusionParams(),
         stack: Stack | None = None) -> FusedMap:
    """The local estimate of the robot with the smallest particle spread per landmark.

    Spread = weighted RMS distance of a robot's particles to their mean [m] (unseen
    robots have infinite spread). Ties go to the first robot by name.
    """
    stack = stack_maps(maps, with_particles=False) if stack is None else stack
    weights = np.zeros(stack.seen.shape)
    weights[np.arange(stack.ids.size), np.argmin(stack.spread, axis=1)] = 1.0
    return fused_map(stack, weights)


def local_median(stack: Stack, params: FusionParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Geometric median of each landmark's local estimates, equal robot weights.

    Returns (medians (L, 2) [m], effective robot weights (L, C) with
    median = sum_c W[c] z_c at the Weiszfeld fixed point, iterations (L,)).
    """
    medians = stack.local[:, 0].copy()  # single-robot rows: that robot's estimate
    weights = stack.seen.astype(float)
    iterations = np.zeros(stack.ids.size, dtype=np.int64)
    rows = np.flatnonzero(stack.shared)
    if rows.size:
        pts, seen = stack.local[rows], stack.seen[rows].astype(float)
        medians[rows], iterations[rows] = geometric_median(
            pts, seen, params.tol, params.max_iter, newton=params.newton)
        weights[rows] = weiszfeld_weights(pts, seen, medians[rows])
    single = ~stack.shared
    medians[single] = np.einsum("lc,lck->lk", weights[single], stack.local[single])
    return medians, weights, iterations


def gm(maps: Sequence[RobotMap], params: FusionParams = FusionParams(),
       stack: Stack | None = None) -> FusedMap:
    """Geometric median of the robots' local estimates (one point per robot, equal weights).

    The reported weights are the Weiszfeld weights at the solution (proportional to
    1 / distance to the median), so positions = sum_c W[c] z_c up to the tolerance.
    """
    stack = stack_maps(maps, with_particles=False) if stack is None else stack
    medians, weights, iterations = local_median(stack, params)
    return fused_map(stack, weights, iterations, positions=medians)


def row_median(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Median of each row of values (L, C) over the entries where mask (L, C) is True."""
    ordered = np.sort(np.where(mask, values, np.inf), axis=1)
    n = mask.sum(axis=1)
    lo = np.take_along_axis(ordered, ((n - 1) // 2)[:, None], axis=1)[:, 0]
    hi = np.take_along_axis(ordered, (n // 2)[:, None], axis=1)[:, 0]
    return 0.5 * (lo + hi)


def robust_keep(stack: Stack, params: FusionParams) -> np.ndarray:
    """(L, C) bool: the robots that agree with the consensus of the others (leave-one-out).

    For every landmark seen by >= 3 robots and every robot c that saw it: centre = the
    medoid of the *other* robots' local estimates (the one of them with the smallest sum of
    distances to the rest: a robust centre, exact on data points, no iteration), s = their
    median distance to it (floored at params.scale_floor [m]); c is kept if it is within
    params.k * s of that centre.  Leaving c out keeps an outlier from inflating the scale it
    is judged by.  Landmarks seen by one or two robots keep everyone (two robots cannot
    outvote each other); a landmark whose robots would all be dropped keeps all.
    """
    seen = stack.seen
    L, C = seen.shape
    pair = seen[:, :, None] & seen[:, None, :]
    D = np.where(pair, np.linalg.norm(stack.local[:, :, None] - stack.local[:, None, :], axis=3), 0.0)
    total = D.sum(axis=1)  # (L, C): sum of distances from robot j to every robot
    loo = total[:, None, :] - D  # (L, c, j): ... to every robot but c
    candidate = seen[:, None, :] & ~np.eye(C, dtype=bool)[None]
    medoid = np.argmin(np.where(candidate, loo, np.inf), axis=2)  # (L, C): centre of the others of c
    keep = seen.copy()
    voted = seen.sum(axis=1) >= 3
    for c in range(C):  # a loop over robots only
        others = seen & (np.arange(C) != c)[None]
        d = np.take_along_axis(D, np.repeat(medoid[:, c][:, None, None], C, axis=1), axis=2)[:, :, 0]  # (L, C)
        scale = np.maximum(row_median(d, others), params.scale_floor)
        rows = seen[:, c] & voted
        keep[rows, c] = d[rows, c] <= params.k * scale[rows]
    none = ~keep.any(axis=1)
    keep[none] = seen[none]
    return keep


def time_weights(stack: Stack, params: FusionParams) -> np.ndarray:
    """(L, C) inverse-variance weights 1 / (sigma0 + drift * t_c)^2 of the robots that saw each landmark."""
    sigma = params.sigma0 + params.drift * stack.first_seen.astype(float)
    return stack.seen / (sigma * sigma)


def robust(maps: Sequence[RobotMap], params: FusionParams = FusionParams(),
           stack: Stack | None = None) -> FusedMap:
    """Ours: cut the robots that disagree with the majority, then trust early observations most.

    Per landmark, a robot is dropped when it is farther than params.k * s from the
    medoid of the other robots' local estimates, s their median distance to it
    (floored at params.scale_floor; ``robust_keep``: equal weights, so no robot can pull
    the centre unless the others agree with it); the rest are averaged with weights
    1 / (sigma0 + drift * t_c)^2, t_c the robot's first-observation step (a landmark
    mapped early carries less accumulated drift - the paper's Table 1 and TMP-CSLAM's
    premise - but as an explicit error model instead of TMP's reweighting loop, which
    collapses onto the tightest particle cloud, faulty or not).  Why no chi-square gate on
    the published covariances: FastSLAM's are overconfident (median NEES in the hundreds),
    so a gate on them throws out honest robots; the scale taken from the robots' own
    disagreement adapts to the actual spread.  With two robots nothing is cut (both are
    equidistant from the centre).  Measurements that chose this: see the README.
    """
    stack = stack_maps(maps, with_particles=False) if stack is None else stack
    w = robust_keep(stack, params) * time_weights(stack, params)
    return fused_map(stack, w / w.sum(axis=1, keepdims=True))
