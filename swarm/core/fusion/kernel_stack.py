"""The compiled duplicate merging of ``swarm.core.fusion.stack`` (numba ``njit``, float64, ``cache=True``).

One robot at a time: ``count_runs`` counts the runs of identical neighbours in each of its
(landmark) rows of particles (and, in the same pass, the particles' squared distances to the
robot's local estimate, for its spread), ``fill_runs`` writes each run as one point, carrying the sum of the
run's weights, into the round's padded (L, P) layout. The sums are taken left to right from 0.0,
as ``np.bincount`` takes them in the numpy version this replaced (its oracle,
tests/stack_oracle.py), so the points and weights are the same numbers.
"""
from __future__ import annotations

from numba import njit

from swarm.core.kernel_algebra import JIT


@njit(**JIT)
def _new_run(pos, row, i):
    """Whether particle i of ``row`` starts a run: the first, or not equal to particle i - 1."""
    return i == 0 or pos[row, i, 0] != pos[row, i - 1, 0] or pos[row, i, 1] != pos[row, i - 1, 1]


@njit(**JIT)
def count_runs(pos, local, merge, counts, squared):
    """Points of each row of one robot after merging, and the particles' squared distances to
    the local estimates (both written in place).

    pos : (L_c, N, 2) float64 particle positions [m]; local : (L_c, 2) z_c [m] (eq. 15);
    merge : bool, False = every particle is a point (N per row); counts : (L_c,) int64;
    squared : (L_c, N) float64 |z_i - z_c|^2 [m^2] (the spread's, ``types.cloud_spread``).
    """
    for row in range(pos.shape[0]):
        k = 0
        for i in range(pos.shape[1]):
            dx, dy = pos[row, i, 0] - local[row, 0], pos[row, i, 1] - local[row, 1]
            squared[row, i] = dx * dx + dy * dy
            if not merge or _new_run(pos, row, i):
                k += 1
        counts[row] = k


@njit(**JIT)
def fill_runs(pos, w, rows, c, merge, starts, points, particle_w, owner):
    """Write one robot's merged points into the round's layout (in place).

    pos : (L_c, N, 2) float64 [m]; w : (L_c, N) or (1, N) (every row's) float64 normalised
    particle weights;
    rows : (L_c,) int64 landmark row of each of the robot's rows; c : robot index;
    merge : bool as in ``count_runs``; starts : (L, C) int64 first slot of robot c in row l;
    points (L, P, 2) [m], particle_w (L, P), owner (L, P) int64 : the outputs. A run's
    weight is ((0 + w_i) + w_i+1) + ... (np.bincount's order).
    """
    for row in range(pos.shape[0]):
        lm, k, wr = rows[row], starts[rows[row], c] - 1, row if w.shape[0] > 1 else 0
        for i in range(pos.shape[1]):
            if not merge:
                k += 1
                particle_w[lm, k] = w[wr, i]
            elif _new_run(pos, row, i):
                k += 1
                particle_w[lm, k] = 0.0 + w[wr, i]
            else:
                particle_w[lm, k] += w[wr, i]
                continue
            points[lm, k, 0], points[lm, k, 1] = pos[row, i, 0], pos[row, i, 1]
            owner[lm, k] = c
