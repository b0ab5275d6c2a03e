"""Stacking of several robots' maps into padded per-landmark arrays, and the final sum.

Every fusion rule works on the union of the robots' landmark ids. ``stack_maps`` lays
the maps out as arrays indexed by landmark l and robot c (local estimates, spreads, time
stamps), and, for the MP rules, the union of every landmark's particles over the robots
that saw it, in a loop over robots only (the merging is the compiled ``kernel_stack``;
its numpy oracle is tests/stack_oracle.py). Robots are sorted by name: the rules are
exactly invariant to input order.

Duplicate merging: after resampling most of a robot's particles carry identical copies
of a landmark (on FastSLAM maps the number of distinct positions per landmark and robot
has median 1; only the landmarks in view have ~N). Identical points of one robot are
merged into one point carrying the sum of their weights. The weighted geometric median
of eqs. 6-7, the distances D[c] of eq. 9 and the local estimates are exactly invariant
under that (each is a sum over points of weight x function of position), so the rules
give the same answer on far fewer points. Points are compacted per landmark and padded
only to the largest landmark's count P, not to C x N. Copies made by resampling are
neighbours along the particle axis, so merging runs of equal neighbours (no sort)
finds them all: on swarm-5 at step 3000 it leaves exactly as many points as there are
distinct positions (1133 of 10500 particles for 35 landmarks x 3 robots).
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Sequence

import numpy as np

from swarm.core.fusion.types import FusedMap, RobotMap, normalised_weights

class Merge(Enum):
    """How a robot's identical particles are merged in the stack (same answers, fewer points)."""

    RUNS = "runs"  # neighbours along the particle axis: every copy on FastSLAM maps
    ALL = "all"  # each landmark's particles sorted first: any order
    NONE = "none"  # every particle kept (for checking the merging)


MERGE_DUPLICATES = Merge.RUNS  # default of stack_maps(merge=None)


@dataclass(frozen=True)
class Stack:
    """The maps of one fusion round on a common landmark axis (L = |union of ids|).

    ids : (L,) int64 sorted union of ids; robots : (C,) sorted names.
    seen : (L, C) bool, robot c has landmark l.
    local : (L, C, 2) local estimates z_c (eq. 15) [m], 0 where not seen.
    first_seen : (L, C) int64 first-observation step, 0 where not seen.
    spread : (L, C) particle spread [m], inf where not seen.
    points : (L, P, 2) the union of each landmark's particle positions over the robots
        that saw it [m], robot by robot (robot 0's points first), identical points of a
        robot merged (see the module doc), 0-padded to P = the largest count.
    particle_w : (L, P) each point's normalised particle weight w[c, i] in its own
        robot (summed over merged copies), 0 on padding.
    owner : (L, P) int64 robot index c of each point (0 on padding).
    counts : (L, C) int64 number of points of each robot (0 where not seen).
    Without particles (``with_particles=False``) points/particle_w/owner are empty
    (L, 0[, 2]) arrays and counts is zeros.
    """

    ids: np.ndarray
    robots: tuple[str, ...]
    seen: np.ndarray
    local: np.ndarray
    first_seen: np.ndarray
    spread: np.ndarray
    points: np.ndarray
    particle_w: np.ndarray
    owner: np.ndarray
    counts: np.ndarray

    @property
    def shared(self) -> np.ndarray:
        """(L,) bool: landmarks seen by two robots or more (these need a median)."""
        return self.seen.sum(axis=1) >= 2

    @property
    def sizes(self) -> np.ndarray:
        """(L,) int64: number of points of each landmark (its row length before padding)."""
        return self.counts.sum(axis=1)


def _sorted_unique(maps: Sequence[RobotMap]) -> list[RobotMap]:
    """The maps sorted by robot name; raises on an empty list or repeated names."""
    if len(maps) == 0:
        raise ValueError("fusion needs at least one map")
    ordered = sorted(maps, key=lambda m: m.robot)
    names = [m.robot for m in ordered]
    if len(set(names)) != len(names):
        raise ValueError(f"robot names must be unique, got {names}")
    return ordered


def _sorted_rows(pos: np.ndarray, w: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Merge.ALL: one robot's rows (pos (L_c, N_c, 2) [m], w (L_c, N_c)) padded to n particles
    with copies of the last one of weight 0, each row sorted on the float32 bit patterns of
    (x, y), so that any identical pair meets (two float64 points with the same float32 key may
    still interleave with a third and stay unmerged: still exact). Returns (L_c, n) arrays."""
    if pos.shape[1] < n:
        pos = np.concatenate([pos, np.repeat(pos[:, -1:], n - pos.shape[1], axis=1)], axis=1)
        w = np.concatenate([w, np.zeros((w.shape[0], n - w.shape[1]))], axis=1)
    key = np.ascontiguousarray(pos.astype(np.float32)).view(np.uint64)[..., 0]
    order = np.argsort(key, axis=1)
    return np.take_along_axis(pos, order[..., None], axis=1), np.take_along_axis(w, order, axis=1)


def _merged_particles(robots: Sequence[tuple[np.ndarray, ...]], n_l: int, merge: Merge):
    """(points (L, P, 2), particle_w (L, P), owner (L, P), counts (L, C)) of the round.

    robots : per robot c (sorted) its positions (L_c, N_c, 2) float64 [m], normalised weights
    (N_c,), landmark rows (L_c,) and the counts (L_c,) of ``kernel_stack.count_runs`` (with
    merging unless ``merge`` is NONE; recounted here for ALL). In every (robot, landmark) row of particles the runs of
    identical neighbours are merged (after resampling the copies of a particle are neighbours:
    stratified resampling draws non-decreasing ancestor indices, and compositions of such draws
    stay non-decreasing), a run's weights summed, by the compiled ``kernel_stack`` (two passes:
    count, then write each robot's points after those of robots 0..c-1; rows padded to the
    longest, P). merge: RUNS as described; ALL sorts each row first (``_sorted_rows``); NONE
    keeps every particle.
    """
    from swarm.core.fusion.kernel_stack import count_runs, fill_runs  # noqa: PLC0415  lazy: numba

    n, merging = max(w.size for _, w, _, _ in robots), merge is not Merge.NONE
    counts = np.zeros((n_l, len(robots)), dtype=np.int64)
    rows_of = []
    for c, (pos, w, rows, cnt) in enumerate(robots):
        wr = w[None, :]  # (1, N_c): the same weights in every row
        if merge is Merge.ALL:
            pos, wr = _sorted_rows(pos, np.broadcast_to(w, (rows.size, w.size)), n)
            count_runs(pos, np.zeros((rows.size, 2)), True, cnt, np.empty(wr.shape))
        counts[rows, c] = cnt
        rows_of.append((pos, wr, rows))
    n_p = int(counts.sum(axis=1).max()) if n_l else 0
    points, particle_w = np.zeros((n_l, n_p, 2)), np.zeros((n_l, n_p))
    owner = np.zeros((n_l, n_p), dtype=np.int64)
    starts = np.cumsum(counts, axis=1) - counts  # (L, C) first slot of robot c
    for c, (pos, wr, rows) in enumerate(rows_of):
        fill_runs(pos, wr, rows, c, merging, starts, points, particle_w, owner)
    return points, particle_w, owner, counts


def stack_maps(maps: Sequence[RobotMap], with_particles: bool = True,
               merge: Merge | None = None) -> Stack:
    """Stack the robots' maps on the union of their ids (a loop over robots only).

    maps : C RobotMaps (any order, unique robot names, possibly different N).
    with_particles : also fill ``points``/``particle_w``/``owner``/``counts`` (only the
    MP rules need them). merge : how a robot's identical points are merged (``Merge``);
    default ``MERGE_DUPLICATES``.
    """
    from swarm.core.fusion.kernel_stack import count_runs  # noqa: PLC0415  lazy: numba

    ordered = _sorted_unique(maps)
    all_ids = np.concatenate([m.ids for m in ordered])
    ids = np.unique(all_ids)
    n_l, n_c = ids.size, len(ordered)
    robots, merge, local_c, spread_c = [], MERGE_DUPLICATES if merge is None else merge, [], []
    for m in ordered:
        w, pos = normalised_weights(m), m.positions.astype(float)
        local_c.append(w @ pos)  # eq. 15, as local_estimates(m)
        cnt, squared = np.empty(m.ids.size, dtype=np.int64), np.empty(pos.shape[:2])
        count_runs(pos, local_c[-1], merge is not Merge.NONE, cnt, squared)  # |z_i - z_c|^2, runs
        spread_c.append(np.sqrt(squared @ w))  # as particle_spread(m)
        robots.append((pos, w, cnt))
    rows = np.searchsorted(ids, all_ids)  # every robot's landmark rows, robot by robot
    cols = np.repeat(np.arange(n_c), [m.ids.size for m in ordered])
    seen = np.zeros((n_l, n_c), dtype=bool)
    local, first_seen = np.zeros((n_l, n_c, 2)), np.zeros((n_l, n_c), dtype=np.int64)
    spread = np.full((n_l, n_c), np.inf)
    seen[rows, cols] = True
    local[rows, cols] = np.concatenate(local_c)
    first_seen[rows, cols] = np.concatenate([m.first_seen for m in ordered])
    spread[rows, cols] = np.concatenate(spread_c)
    per_robot = np.split(rows, np.cumsum([m.ids.size for m in ordered])[:-1])
    robots = [(pos, w, rows_c, cnt) for (pos, w, cnt), rows_c in zip(robots, per_robot)]
    if with_particles:
        particles = _merged_particles(robots, n_l, merge)
    else:
        particles = (np.zeros((n_l, 0, 2)), np.zeros((n_l, 0)), np.zeros((n_l, 0), np.int64),
                     np.zeros((n_l, n_c), dtype=np.int64))
    return Stack(ids, tuple(m.robot for m in ordered), seen, local, first_seen, spread,
                 *particles)


def fused_map(stack: Stack, weights: np.ndarray, iterations: np.ndarray | None = None,
              positions: np.ndarray | None = None) -> FusedMap:
    """The FusedMap of robot weights W (L, C): z = sum_c W[c] z_c (paper eq. 16).

    weights : (L, C), zero where not seen, rows summing to 1. iterations : (L,)
    Weiszfeld iterations (default zeros). positions : (L, 2) [m] to use instead of the
    weighted sum (the median rules).
    """
    if positions is None:
        positions = np.einsum("lc,lck->lk", weights, stack.local)  # eq. 16
    if iterations is None:
        iterations = np.zeros(stack.ids.size, dtype=np.int64)
    return FusedMap(stack.ids, positions, stack.robots, weights, iterations)
