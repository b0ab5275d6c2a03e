"""Reused float64 scratch planes of a fusion round (``swarm.core.fusion.rules``).

Fresh large arrays are slow here: malloc maps every temporary above 128 kB anew and
each first touch of a page faults (in this VM that was ~10 % of a fusion round), so
scratch planes are preallocated and reused across medians and rounds
(``Workspace.reused``; ``rules.median_distances`` takes them for eq. 9's distances). The
compiled kernels of a round (``kernel_median``, ``kernel_stack``, ``kernel_reweight``) need no
such buffers: they work point by point.
"""
from __future__ import annotations

import threading

import numpy as np

_CACHE = threading.local()


class Workspace:
    """Float64 buffers for up to ``sets`` rows of ``points`` points.

    scratch : (2, sets, points) working planes (eq. 9's distances and their squares).
    """

    def __init__(self, sets: int, points: int):
        self.scratch = np.empty((2, sets, points))

    def fits(self, sets: int, points: int) -> bool:
        """Whether B = sets rows of P = points points fit."""
        return self.scratch.shape[1] >= sets and self.scratch.shape[2] == points

    @classmethod
    def reused(cls, sets: int, points: int) -> "Workspace":
        """A workspace that fits, kept per thread across calls so that its pages stay
        mapped (fusion rounds repeat with the same sizes); at most 4 sizes are kept."""
        cache = _CACHE.__dict__.setdefault("workspaces", {})
        ws = cache.pop(points, None)
        if ws is None or not ws.fits(sets, points):
            ws = cls(sets, points)
        cache[points] = ws  # most recently used last
        while len(cache) > 4:
            cache.pop(next(iter(cache)))
        return ws
