"""Oracle of the compiled duplicate merging (``swarm.core.fusion.kernel_stack``): the numpy
``stack_maps`` of ``swarm.core.fusion.stack`` it replaced, verbatim (every robot's particle rows
stacked, runs of equal neighbours marked, weights summed by np.bincount, points scattered to
their slots; the spread by the einsum of ``types.particle_spread`` before).
Used by tests/test_stack_kernel.py, tests/reweight_oracle.py and bench/fusion.py.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from swarm.core.fusion.stack import MERGE_DUPLICATES, Merge, Stack, _sorted_unique
from swarm.core.fusion.types import RobotMap, _deviations, local_estimates, normalised_weights


def particle_spread(m: RobotMap) -> np.ndarray:
    """The spread (L,) [m] as ``types.particle_spread`` computed it before (einsum)."""
    dev = _deviations(m)
    return np.sqrt(np.einsum("lnk,lnk->ln", dev, dev) @ normalised_weights(m))


def _particle_rows(ordered: Sequence[RobotMap], ids: np.ndarray):
    """Every robot's particle rows stacked: (pos (R, N, 2) float64, w (R, N), landmark
    row (R,), robot (R,)), R = sum of the robots' L_c, N = max particles. A robot with
    fewer particles is padded with copies of its last particle of weight 0 (they merge
    into its last run and change nothing)."""
    n = max(m.n_particles for m in ordered)
    pos, w, rows, robot = [], [], [], []
    for c, m in enumerate(ordered):
        p = m.positions.astype(float)
        wc = np.broadcast_to(normalised_weights(m), (m.ids.size, m.n_particles))
        if m.n_particles < n:
            p = np.concatenate([p, np.repeat(p[:, -1:], n - m.n_particles, axis=1)], axis=1)
            wc = np.concatenate([wc, np.zeros((m.ids.size, n - m.n_particles))], axis=1)
        pos.append(p)
        w.append(wc)
        rows.append(np.searchsorted(ids, m.ids))
        robot.append(np.full(m.ids.size, c))
    return (np.concatenate(pos), np.concatenate(w), np.concatenate(rows),
            np.concatenate(robot))


def _merged_particles(ordered: Sequence[RobotMap], ids: np.ndarray, merge: Merge):
    """(points (L, P, 2), particle_w (L, P), owner (L, P), counts (L, C)) of the round.

    Vectorised over robots and landmarks: in every (robot, landmark) row of particles
    the runs of identical neighbours are marked (after resampling the copies of a
    particle are neighbours: stratified resampling draws non-decreasing ancestor
    indices, and compositions of such draws stay non-decreasing), the weights of a run
    summed with np.bincount, and each run's point scattered to its slot in the
    landmark's row: robot c's points start after those of robots 0..c-1; rows padded
    to the longest, P. merge: RUNS as described; ALL sorts each row first on the
    float32 bit patterns of (x, y), so that any identical pair meets (two float64
    points with the same float32 key may still interleave with a third and stay
    unmerged: still exact); NONE keeps every particle.
    """
    n_l, n_c = ids.size, len(ordered)
    pos, w, lm, robot = _particle_rows(ordered, ids)
    n_r, n = w.shape
    if merge is Merge.ALL:
        key = np.ascontiguousarray(pos.astype(np.float32)).view(np.uint64)[..., 0]
        order = np.argsort(key, axis=1)
        pos = np.take_along_axis(pos, order[..., None], axis=1)
        w = np.take_along_axis(w, order, axis=1)
    pos, w = pos.reshape(-1, 2), w.ravel()
    cnt = np.full(n_r, n)
    if merge is Merge.NONE and any(m.n_particles < n for m in ordered):  # drop the padding copies
        cnt = np.repeat([m.n_particles for m in ordered], [m.ids.size for m in ordered])
        real = (np.arange(n) < cnt[:, None]).ravel()
        pos, w = pos[real], w[real]
    elif merge is not Merge.NONE and n > 1:
        new = np.empty((n_r, n), dtype=bool)
        new[:, 0] = True
        ends = pos.reshape(n_r, n, 2)
        np.logical_or(ends[:, 1:, 0] != ends[:, :-1, 0], ends[:, 1:, 1] != ends[:, :-1, 1],
                      out=new[:, 1:])
        if not new.all():
            cnt = new.sum(axis=1)
            new = new.ravel()
            w = np.bincount(np.cumsum(new) - 1, weights=w)
            pos = pos[np.flatnonzero(new)]
    counts = np.zeros((n_l, n_c), dtype=np.int64)
    counts[lm, robot] = cnt
    sizes = counts.sum(axis=1)
    n_p = int(sizes.max()) if n_l else 0
    points = np.zeros((n_l * n_p, 2))
    particle_w = np.zeros(n_l * n_p)
    owner = np.zeros(n_l * n_p, dtype=np.int64)
    if w.size:
        cell_start = np.cumsum(counts, axis=1) - counts  # (L, C) first slot of robot c
        # flat destination of each point: its landmark row, robot c's first slot there,
        # its rank among the robot's points of that landmark
        shift = lm * n_p + cell_start[lm, robot] - (np.cumsum(cnt) - cnt)
        dest = np.arange(w.size) + np.repeat(shift, cnt)
        points[dest] = pos
        particle_w[dest] = w
        owner[dest] = np.repeat(robot, cnt)
    points = points.reshape(n_l, n_p, 2)
    particle_w, owner = particle_w.reshape(n_l, n_p), owner.reshape(n_l, n_p)
    return points, particle_w, owner, counts


def stack_maps(maps: Sequence[RobotMap], with_particles: bool = True,
               merge: Merge | None = None) -> Stack:
    """Stack the robots' maps on the union of their ids (a loop over robots only).

    maps : C RobotMaps (any order, unique robot names, possibly different N).
    with_particles : also fill ``points``/``particle_w``/``owner``/``counts`` (only the
    MP rules need them). merge : how a robot's identical points are merged (``Merge``);
    default ``MERGE_DUPLICATES``.
    """
    ordered = _sorted_unique(maps)
    ids = np.unique(np.concatenate([m.ids for m in ordered]))
    n_l, n_c = ids.size, len(ordered)
    seen = np.zeros((n_l, n_c), dtype=bool)
    local = np.zeros((n_l, n_c, 2))
    first_seen = np.zeros((n_l, n_c), dtype=np.int64)
    spread = np.full((n_l, n_c), np.inf)
    for c, m in enumerate(ordered):
        rows = np.searchsorted(ids, m.ids)
        seen[rows, c] = True
        local[rows, c] = local_estimates(m)
        first_seen[rows, c] = m.first_seen
        spread[rows, c] = particle_spread(m)
    if with_particles:
        particles = _merged_particles(ordered, ids, MERGE_DUPLICATES if merge is None else merge)
    else:
        particles = (np.zeros((n_l, 0, 2)), np.zeros((n_l, 0)), np.zeros((n_l, 0), np.int64),
                     np.zeros((n_l, n_c), dtype=np.int64))
    return Stack(ids, tuple(m.robot for m in ordered), seen, local, first_seen, spread,
                 *particles)
