"""The batched Weiszfeld-Vardi-Zhang iteration with safeguarded Newton steps (eqs. 6-7).

Works on prepared arrays: point coordinates as separate x and y planes (B, P), weights
(B, P) (zeros = padding), float64. See ``swarm.core.fusion.median`` for the algorithm.

The iteration is the compiled kernel ``swarm.core.fusion.kernel_median`` (one set after
another, scalar code per set: numpy's call overhead, not arithmetic, dominated the small
batches of a fusion round when it was vectorised over sets). This module is its Python
entry point: it hands the kernel C-contiguous float64 arrays, so one compiled signature
serves every caller (compiled once per machine: ``python -m swarm.core.warm``), and imports
it on the first call, so that importing the fusion does not load numba (~0.4 s of every
``cslam`` start-up; tests/test_cli_status.py).
"""
from __future__ import annotations

import numpy as np

__all__ = ["COINCIDE", "weiszfeld"]

COINCIDE = 1e-12  # [m] the kernel's (kernel_median.COINCIDE, tested equal), here without numba


def _plane(a: np.ndarray) -> np.ndarray:
    """a as a C-contiguous, writable float64 array (a copy only when needed)."""
    return np.require(a, dtype=np.float64, requirements=("C", "W"))


def weiszfeld(px: np.ndarray, py: np.ndarray, w: np.ndarray, start: np.ndarray,
              tol: float, max_iter: int, newton: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Batched Weiszfeld-Vardi-Zhang iteration on prepared arrays (eqs. 6-7).

    px, py : (B, P) float64 coordinates [m], best centred near the medians;
    w : (B, P) float64 weights >= 0 (zeros = padding); start : (B, 2) [m];
    tol [m] : a set stops (and no longer changes) once its step is shorter;
    max_iter : cap (a set still moving then returns the Vardi-Zhang point of its best
    evaluated iterate); newton : propose safeguarded Newton steps.
    Inputs are never modified.
    Returns (medians (B, 2) [m], iterations (B,) int64: evaluations per set).
    """
    from swarm.core.fusion.kernel_median import weiszfeld_sets  # noqa: PLC0415  lazy: numba ~0.4 s, at the first median

    start = _plane(start).reshape(-1, 2)
    return weiszfeld_sets(_plane(px), _plane(py), _plane(w), start, float(tol), int(max_iter),
                          bool(newton))
