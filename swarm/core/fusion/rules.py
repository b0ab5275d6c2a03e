"""Fusion rules: MP-CSLAM and TMP-CSLAM (Wen et al. 2019), and the registry ``RULES``.

Each rule is a pure function ``rule(maps, params, stack=None) -> FusedMap``; ``stack`` is the
maps already stacked (``stack_maps(maps)``, with particles), so the rules of one round share
one stack (the rules on local estimates take one without particles too). Landmarks are
associated by id (see ``swarm.core.fusion.association`` for maps without common ids).
A landmark seen by a single robot keeps that robot's local estimate with weight 1.

MP-CSLAM for one landmark seen by the robots C (|C| >= 2), see docs/design.md section 1:
W[c] = 1/|C| (eq. 10); repeat R times: wt[c, i] = W[c] w[c, i] (eq. 8); O = weighted
geometric median of the union of the robots' particles (eqs. 6-7);
D[c] = sum_i w[c, i] |z[c, i] - O| (eq. 9); W[c] = (1/D[c]) / sum_k 1/D[k] (eqs. 11-14);
then z = sum_c W[c] z_c with z_c = sum_i w[c, i] z[c, i] (eqs. 15-16). TMP-CSLAM starts
from W = softmax(-a t_c) over C (eqs. 17-19), t_c the first-observation steps.
The shared landmarks of a round go through one call of the compiled reweighting loop
(``kernel_reweight``), which takes them one after another.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Callable, Mapping, Sequence

import numpy as np

from swarm.core.fusion import baselines
from swarm.core.fusion.baselines import best, gm, mean, robust_keep, row_median, time_weights
from swarm.core.fusion.ddf import ddf
from swarm.core.fusion.stack import Stack, fused_map, stack_maps
from swarm.core.fusion.trust import TrustState, admissible_maps, is_trusted
from swarm.core.fusion.types import FusedMap, FusionParams, RobotMap, widened

Rule = Callable[..., FusedMap]  # rule(maps, params, stack=None) -> FusedMap

__all__ = ["FusionParams", "RULES", "Rule", "SHARED_FRAME_RULES", "fuse", "mp", "tmp", "robust",
           "agrees_with_trusted", "mp_initial_weights", "tmp_initial_weights", "shared_frame_conflict"]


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


def _weighted_mean(px: np.ndarray, py: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted mean (B, 2) of points given as (B, P) coordinate planes, weights (B, P)."""
    xy = np.stack((np.einsum("bp,bp->b", w, px), np.einsum("bp,bp->b", w, py)), axis=1)
    return xy / w.sum(axis=1)[:, None]


def _reweight(stack: Stack, rows: np.ndarray, initial: np.ndarray,
              params: FusionParams) -> tuple[np.ndarray, np.ndarray]:
    """R median reweightings of the landmarks ``rows`` (all shared), one batch (eqs. 6-14).

    The compiled ``kernel_reweight.reweight_rows`` takes one landmark after another: wt = W[c]
    w[c, i] (eq. 8), the median O (eqs. 6-7), D[c] (eq. 9, each robot's own normalised particle
    weights: with eq. 11's product W[c] * W_median the W[c] cancels, docs/design.md section 1)
    and W = 1/D normalised (eqs. 11-14). A landmark whose median came out exactly (bitwise) as in
    the previous iteration is at a fixed point: its D, hence its W, repeat exactly, so it stops,
    its remaining iterations counted as repeats. The first median starts at the weighted mean
    (computed here, numpy's sums), later ones at the previous median (``warm_start``) or again at
    the weighted mean (one kernel call per iteration then). Returns (W (m, C), iterations (m,)).
    """
    from swarm.core.fusion.kernel_reweight import gather_rows, point_weights, reweight_rows  # noqa: PLC0415

    seen, counts = stack.seen[rows], stack.counts[rows]
    sizes = counts.sum(axis=1)
    centre = stack.local[rows].sum(axis=1) / seen.sum(axis=1)[:, None]  # centred near the medians
    px, py, own_w, owner = gather_rows(stack.points, stack.particle_w, stack.owner, rows,
                                       int(sizes.max()), centre)
    starts = np.cumsum(counts, axis=1) - counts  # (m, C) robot c's first point
    weights = np.array(initial[rows], dtype=np.float64, order="C")
    iterations = np.zeros(rows.size, dtype=np.int64)
    active, median = np.ones(rows.size, dtype=bool), np.zeros((rows.size, 2))
    spans = [(0, params.R)] if params.warm_start else [(r, r + 1) for r in range(params.R)]
    for first, last in spans:
        start = _weighted_mean(px, py, point_weights(weights, owner, own_w))  # from eq. 8's wt
        reweight_rows(px, py, own_w, owner, sizes, starts, seen, weights, start, median,
                      active, iterations, first, last, params.R, float(params.tol), int(params.max_iter),
                      bool(params.newton), float(params.distance_floor))
    return weights, iterations


def mposterior_weights(stack: Stack, initial: np.ndarray,
                       params: FusionParams) -> tuple[np.ndarray, np.ndarray]:
    """Robot weights after R median reweightings (eqs. 6-14), and iterations used.

    stack : the round's stacked maps; initial : (L, C) initial robot weights.
    The shared landmarks go through the compiled loop together (``_reweight``), padded to the
    largest landmark's point count; each landmark's medians iterate over its own points only.
    Returns (W (L, C), iterations (L,) Weiszfeld steps summed over the R medians).
    """
    weights = initial.copy()
    iterations = np.zeros(stack.ids.size, dtype=np.int64)
    shared = np.flatnonzero(stack.shared)
    if shared.size == 0 or params.R == 0:
        return weights, iterations
    weights[shared], iterations[shared] = _reweight(stack, shared, initial, params)
    return weights, iterations


def mp(maps: Sequence[RobotMap], params: FusionParams = FusionParams(),
       stack: Stack | None = None) -> FusedMap:
    """MP-CSLAM: uniform initial robot weights 1/|C| (eq. 10), R median reweightings.

    maps : the robots' RobotMaps. Returns the FusedMap, z = sum_c W[c] z_c (eq. 16).
    """
    stack = stack_maps(maps) if stack is None else stack
    weights, iterations = mposterior_weights(stack, mp_initial_weights(stack.seen), params)
    return fused_map(stack, weights, iterations)  # eqs. 15-16


def tmp(maps: Sequence[RobotMap], params: FusionParams = FusionParams(),
        stack: Stack | None = None) -> FusedMap:
    """TMP-CSLAM: initial weights softmax(-a t_c) (eqs. 17-19), then as ``mp``.

    maps : the robots' RobotMaps (``first_seen`` in steps); params.a per step.
    """
    stack = stack_maps(maps) if stack is None else stack
    initial = tmp_initial_weights(stack.seen, stack.first_seen, params.a)
    weights, iterations = mposterior_weights(stack, initial, params)
    return fused_map(stack, weights, iterations)  # eqs. 24-25


def agrees_with_trusted(stack: Stack, trusted: np.ndarray, keep: np.ndarray,
                        params: FusionParams) -> np.ndarray:
    """(L, C) bool: the untrusted robots that agree with the trusted robots' consensus.

    trusted : (C,) bool; keep : (L, C) the trusted robots kept by their own vote. Where >= 2
    trusted robots were kept: centre = the medoid of their local estimates, s = their median
    distance to it; an untrusted robot agrees if it is within k * max(s, scale_floor) [m].
    """
    kept = keep & trusted
    d = np.linalg.norm(stack.local[:, :, None] - stack.local[:, None, :], axis=3)  # (L, C, C)
    cost = np.where(kept, np.where(kept[:, None, :], d, 0.0).sum(axis=2), np.inf)
    centre = np.argmin(cost, axis=1)  # the medoid: least summed distance to the kept others
    to_centre = d[np.arange(len(centre)), :, centre]  # (L, C) distance to the medoid
    scale = np.maximum(row_median(to_centre, kept), params.scale_floor)
    near = to_centre <= params.k * scale[:, None]
    return stack.seen & ~trusted & near & (kept.sum(axis=1) >= 2)[:, None]


def robust(maps: Sequence[RobotMap], params: FusionParams = FusionParams(),
           trust: Mapping[str, TrustState] | None = None, stack: Stack | None = None) -> FusedMap:
    """Ours (``baselines.robust``), optionally restricted by peer trust.

    trust : robot -> TrustState, one robot's ``PeerTrust.states``; the one robot absent (the
    fusing robot) is trusted, two absent is a ValueError; None = ``baselines.robust``
    exactly. With trust: EXCLUDED maps are dropped and landmarks no trusted robot has are
    not adopted (``admissible_maps``); the leave-one-out vote is taken among the trusted
    robots alone, and a SUSPECT robot's estimate joins only where it agrees with the kept
    trusted robots (``agrees_with_trusted``), so suspects never decide which trusted robots
    are kept, and a value only they support never replaces the trusted robots'.
    """
    if trust is None:
        return baselines.robust(maps, params, stack)
    admitted = admissible_maps(maps, trust)
    if stack is None or not _same_maps(admitted, maps):  # the round's stack holds every map as it is
        stack = stack_maps(admitted, with_particles=False)
    trusted = np.array([is_trusted(r, trust) for r in stack.robots])
    inner = replace(stack, robots=tuple(np.array(stack.robots)[trusted]), seen=stack.seen[:, trusted],
                    local=stack.local[:, trusted], first_seen=stack.first_seen[:, trusted],
                    spread=stack.spread[:, trusted], counts=stack.counts[:, trusted])
    keep = np.zeros(stack.seen.shape, dtype=bool)
    keep[:, trusted] = robust_keep(inner, params)  # the vote of the trusted robots alone
    keep |= agrees_with_trusted(stack, trusted, keep, params)
    w = keep * time_weights(stack, params)
    return widened(fused_map(stack, w / w.sum(axis=1, keepdims=True)), tuple(sorted(m.robot for m in maps)))


def _same_maps(admitted: Sequence[RobotMap], maps: Sequence[RobotMap]) -> bool:
    """True if ``admissible_maps`` let every map through unchanged (the very same objects)."""
    ordered = sorted(maps, key=lambda m: m.robot)
    return len(admitted) == len(ordered) and all(a is b for a, b in zip(admitted, ordered))


SHARED_FRAME_RULES = ("ddf",)  # need known starts and id association (``shared_frame_conflict``)


def shared_frame_conflict(methods: Sequence[str], known_starts: bool, by_id: bool) -> str | None:
    """Why a rule of ``SHARED_FRAME_RULES`` among ``methods`` cannot run (None if none can't): its
    marginals are in the robots' shared start frame, on the landmark ids."""
    blocked = [m for m in methods if m in SHARED_FRAME_RULES and not (known_starts and by_id)]
    if not blocked:
        return None
    return (f"--fusion {blocked[0]} needs known starts and --association id "
            "(its marginals are in the robots' shared start frame, on the landmark ids)")
RULES: dict[str, Rule] = {"mp": mp, "tmp": tmp, "mean": mean, "best": best, "gm": gm,
                          "robust": robust, "ddf": ddf}


def fuse(maps: Sequence[RobotMap], method: str = "mp",
         params: FusionParams = FusionParams()) -> FusedMap:
    """Fuse ``maps`` with the rule named ``method`` (a key of ``RULES``)."""
    if method not in RULES:
        raise KeyError(f"unknown fusion rule {method!r}; known: {sorted(RULES)}")
    return RULES[method](maps, params)
