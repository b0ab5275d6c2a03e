"""Stacking of several robots' maps into padded per-landmark arrays, and the final sum.

Every fusion rule works on the union of the robots' landmark ids. ``stack_maps`` lays
the maps out as arrays indexed (landmark l, robot c, particle n), padding robots that
did not see a landmark, and robots with fewer particles, with zero particle weights, so
that a fusion round is a handful of batched numpy operations instead of a loop over
landmarks. Robots are sorted by name: the rules are exactly invariant to input order.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from swarm.fusion.types import (FusedMap, RobotMap, local_estimates, normalised_weights,
                                particle_spread)


@dataclass(frozen=True)
class Stack:
    """The maps of one fusion round on a common landmark axis (L = |union of ids|).

    ids : (L,) int64 sorted union of ids; robots : (C,) sorted names.
    seen : (L, C) bool, robot c has landmark l.
    local : (L, C, 2) local estimates z_c (eq. 15) [m], 0 where not seen.
    first_seen : (L, C) int64 first-observation step, 0 where not seen.
    spread : (L, C) particle spread [m], inf where not seen.
    points : (L, C, N, 2) particle landmark positions [m], N = max particles, 0-padded.
    particle_w : (L, C, N) normalised particle weights w[c, i], 0 where padded/unseen.
    """

    ids: np.ndarray
    robots: tuple[str, ...]
    seen: np.ndarray
    local: np.ndarray
    first_seen: np.ndarray
    spread: np.ndarray
    points: np.ndarray
    particle_w: np.ndarray

    @property
    def shared(self) -> np.ndarray:
        """(L,) bool: landmarks seen by two robots or more (these need a median)."""
        return self.seen.sum(axis=1) >= 2


def _sorted_unique(maps: Sequence[RobotMap]) -> list[RobotMap]:
    """The maps sorted by robot name; raises on an empty list or repeated names."""
    if len(maps) == 0:
        raise ValueError("fusion needs at least one map")
    ordered = sorted(maps, key=lambda m: m.robot)
    names = [m.robot for m in ordered]
    if len(set(names)) != len(names):
        raise ValueError(f"robot names must be unique, got {names}")
    return ordered


def stack_maps(maps: Sequence[RobotMap], with_particles: bool = True) -> Stack:
    """Stack the robots' maps on the union of their ids (a loop over robots only).

    maps : C RobotMaps (any order, unique robot names, possibly different N).
    with_particles : also fill ``points``/``particle_w`` (only the MP rules need them;
    otherwise they are (L, C, 0[, 2]) empty arrays).
    """
    ordered = _sorted_unique(maps)
    ids = np.unique(np.concatenate([m.ids for m in ordered]))
    n_l, n_c = ids.size, len(ordered)
    n_p = max(m.n_particles for m in ordered) if with_particles else 0
    seen = np.zeros((n_l, n_c), dtype=bool)
    local = np.zeros((n_l, n_c, 2))
    first_seen = np.zeros((n_l, n_c), dtype=np.int64)
    spread = np.full((n_l, n_c), np.inf)
    points = np.zeros((n_l, n_c, n_p, 2))
    particle_w = np.zeros((n_l, n_c, n_p))
    for c, m in enumerate(ordered):
        rows = np.searchsorted(ids, m.ids)
        seen[rows, c] = True
        local[rows, c] = local_estimates(m)
        first_seen[rows, c] = m.first_seen
        spread[rows, c] = particle_spread(m)
        if with_particles:
            points[rows, c, : m.n_particles] = m.positions
            particle_w[rows, c, : m.n_particles] = normalised_weights(m)
    return Stack(ids, tuple(m.robot for m in ordered), seen, local, first_seen, spread,
                 points, particle_w)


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
