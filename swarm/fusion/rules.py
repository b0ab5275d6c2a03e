"""Fusion rules: MP-CSLAM and TMP-CSLAM (Wen et al. 2019), and the registry ``RULES``.

Each rule is a pure function ``rule(maps, params) -> FusedMap``. Landmarks are
associated by id (see ``swarm.fusion.association`` for maps without common ids).
A landmark seen by a single robot keeps that robot's local estimate with weight 1.

MP-CSLAM for one landmark seen by the robots C (|C| >= 2), see DESIGN.md section 1:
W[c] = 1/|C| (eq. 10); repeat R times: wt[c, i] = W[c] w[c, i] (eq. 8); O = weighted
geometric median of the union of the robots' particles (eqs. 6-7);
D[c] = sum_i w[c, i] |z[c, i] - O| (eq. 9); W[c] = (1/D[c]) / sum_k 1/D[k] (eqs. 11-14);
then z = sum_c W[c] z_c with z_c = sum_i w[c, i] z[c, i] (eqs. 15-16). TMP-CSLAM starts
from W = softmax(-a t_c) over C (eqs. 17-19), t_c the first-observation steps.
All landmarks of a round go through one batched median per reweighting iteration.
"""
from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from swarm.fusion.baselines import best, gm, mean, robust
from swarm.fusion.stack import Stack, fused_map, stack_maps
from swarm.fusion.types import FusedMap, FusionParams, RobotMap
from swarm.fusion.weiszfeld import rowdot, weiszfeld
from swarm.fusion.workspace import Workspace

Rule = Callable[[Sequence[RobotMap], FusionParams], FusedMap]

__all__ = ["FusionParams", "RULES", "Rule", "fuse", "mp", "tmp", "mp_initial_weights",
           "tmp_initial_weights", "median_distances", "inverse_distance_weights"]


def mp_initial_weights(seen: np.ndarray) -> np.ndarray:
    """W[c] = 1/|C| over the robots that saw each landmark (eq. 10), (L, C).

    seen : (L, C) bool, every row with at least one True.
    """
    return seen / seen.sum(axis=1, keepdims=True)  # eq. 10


def tmp_initial_weights(seen: np.ndarray, first_seen: np.ndarray, a: float) -> np.ndarray:
    """W = softmax(-a t_c) over the robots that saw each landmark (eqs. 17-19), (L, C).

    seen : (L, C) bool; first_seen : (L, C) steps t_c; a : divergence per step.
    For two robots W_i = 1 / (1 + exp(-a (t_j - t_i))), W_j = 1 - W_i. Stable: the
    largest logit of each row is subtracted before exponentiating.
    """
    logits = np.where(seen, -a * first_seen.astype(float), -np.inf)
    logits -= logits.max(axis=1, keepdims=True)
    e = np.exp(logits)  # exp(-inf) = 0 for robots that did not see the landmark
    return e / e.sum(axis=1, keepdims=True)  # eqs. 17-19


def median_distances(px: np.ndarray, py: np.ndarray, particle_w: np.ndarray,
                     median: np.ndarray, scratch: np.ndarray | None = None) -> np.ndarray:
    """D[c] = sum_i w[c, i] |z[c, i] - O| per landmark and robot (eq. 9), (L, C) [m].

    px, py : (L, C*N) particle coordinates [m]; particle_w : (L, C, N) each robot's
    own normalised particle weights; median : (L, 2) the medians O [m];
    scratch : optional (>= 2, >= L, C*N) float buffers.
    """
    d, t = scratch[:2, : px.shape[0]] if scratch is not None else np.empty((2,) + px.shape)
    np.square(np.subtract(px, median[:, :1], out=d), out=d)
    np.square(np.subtract(py, median[:, 1:], out=t), out=t)
    np.sqrt(np.add(d, t, out=d), out=d)
    return rowdot(particle_w, d.reshape(particle_w.shape))  # eq. 9


def inverse_distance_weights(distances: np.ndarray, seen: np.ndarray,
                             floor: float) -> np.ndarray:
    """W[c] = (1/D[c]) / sum_k (1/D[k]) over the robots that saw it (eqs. 11-14), (L, C).

    distances : (L, C) D [m], guarded below by floor [m]; seen : (L, C) bool.
    """
    inv = np.where(seen, 1.0 / np.maximum(distances, floor), 0.0)
    return inv / inv.sum(axis=1, keepdims=True)  # eqs. 13-14


def _centred_particles(stack: Stack, rows: np.ndarray) -> tuple[np.ndarray, ...]:
    """(px, py) (Lm, C*N) of the shared landmarks' particles, centred per landmark."""
    pts = stack.points[rows]
    centre = stack.local[rows].sum(axis=1) / stack.seen[rows].sum(axis=1)[:, None]
    px = (pts[..., 0] - centre[:, 0, None, None]).reshape(rows.size, -1)
    py = (pts[..., 1] - centre[:, 1, None, None]).reshape(rows.size, -1)
    return px, py, centre


def _weighted_mean(px: np.ndarray, py: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted mean (B, 2) of points given as (B, P) coordinate planes, weights (B, P)."""
    xy = np.stack((np.einsum("bp,bp->b", w, px), np.einsum("bp,bp->b", w, py)), axis=1)
    return xy / w.sum(axis=1)[:, None]


def mposterior_weights(stack: Stack, initial: np.ndarray,
                       params: FusionParams) -> tuple[np.ndarray, np.ndarray]:
    """Robot weights after R median reweightings (eqs. 6-14), and iterations used.

    stack : the round's stacked maps; initial : (L, C) initial robot weights.
    Returns (W (L, C), iterations (L,) Weiszfeld steps summed over the R medians).
    """
    weights = initial.copy()
    iterations = np.zeros(stack.ids.size, dtype=np.int64)
    rows = np.flatnonzero(stack.shared)
    if rows.size == 0 or params.R == 0:
        return weights, iterations
    px, py, _ = _centred_particles(stack, rows)
    own_w, seen = stack.particle_w[rows], stack.seen[rows]
    workspace, wt, median = Workspace.reused(*px.shape), np.empty(own_w.shape), None
    for _ in range(params.R):
        np.multiply(weights[rows][:, :, None], own_w, out=wt)  # eq. 8
        if median is None or not params.warm_start:  # start at the weighted mean
            median = _weighted_mean(px, py, wt.reshape(px.shape))
        median, steps = weiszfeld(px, py, wt.reshape(px.shape), median, params.tol,
                                  params.max_iter, params.newton, workspace)  # eqs. 6-7
        # Eq. 9 weights the distances with wt = W[c] w[c, i]; used with W_median = 1/D
        # alone the robot weights would flip every iteration (W' ~ 1/W). With eq. 11's
        # product W[c] * W_median the W[c] cancels, so D uses each robot's own
        # normalised particle weights w[c, i], and W = 1/D normalised (DESIGN.md s. 1).
        distances = median_distances(px, py, own_w, median, workspace.scratch)  # eq. 9
        weights[rows] = inverse_distance_weights(distances, seen, params.distance_floor)
        iterations[rows] += steps
    return weights, iterations


def mp(maps: Sequence[RobotMap], params: FusionParams = FusionParams()) -> FusedMap:
    """MP-CSLAM: uniform initial robot weights 1/|C| (eq. 10), R median reweightings.

    maps : the robots' RobotMaps. Returns the FusedMap, z = sum_c W[c] z_c (eq. 16).
    """
    stack = stack_maps(maps)
    weights, iterations = mposterior_weights(stack, mp_initial_weights(stack.seen), params)
    return fused_map(stack, weights, iterations)  # eqs. 15-16


def tmp(maps: Sequence[RobotMap], params: FusionParams = FusionParams()) -> FusedMap:
    """TMP-CSLAM: initial weights softmax(-a t_c) (eqs. 17-19), then as ``mp``.

    maps : the robots' RobotMaps (``first_seen`` in steps); params.a per step.
    """
    stack = stack_maps(maps)
    initial = tmp_initial_weights(stack.seen, stack.first_seen, params.a)
    weights, iterations = mposterior_weights(stack, initial, params)
    return fused_map(stack, weights, iterations)  # eqs. 24-25


RULES: dict[str, Rule] = {"mp": mp, "tmp": tmp, "mean": mean, "best": best, "gm": gm,
                          "robust": robust}


def fuse(maps: Sequence[RobotMap], method: str = "mp",
         params: FusionParams = FusionParams()) -> FusedMap:
    """Fuse ``maps`` with the rule named ``method`` (a key of ``RULES``)."""
    if method not in RULES:
        raise KeyError(f"unknown fusion rule {method!r}; known: {sorted(RULES)}")
    return RULES[method](maps, params)
