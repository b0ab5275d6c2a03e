"""Cooperation that reaches back: a robot folds the round's fused map into its own filter.

Method (``--feedback``): covariance intersection (CI; Julier and Uhlmann 1997) of the robot's
own estimate of a landmark with the fused estimate, then every particle's estimate of that
landmark moves by the same shift, so the map's drift is corrected where the swarm agrees and
the particles' poses follow at their next observations of it.

Per landmark l that the robot has mapped and that at least two robots fused:
- own: a = the particle-weighted mean (paper eq. 15), with the honest covariance
  A = spread + mean landmark covariance + sigma(t)^2 I, sigma(t) = sigma0 + drift t the error
  model of the robust rule (t the first-observation step; FastSLAM's own covariances are
  overconfident, median NEES in the hundreds);
- fused: z = the fused position, F = (sum_c W_c A_c^-1)^-1 over the robots c that took part,
  W_c the rule's robot weights: itself a CI of the robots' estimates;
- CI: P^-1 = w A^-1 + (1 - w) F^-1, m = P (w A^-1 a + (1 - w) F^-1 z) with the fast-CI weight
  w = tr F / (tr A + tr F) (Niehsen 2002; minimising det P instead is ill-conditioned when A and
  F are alike, as they are here, and jumps between w = 0 and 1); the shift is m - a.
Why CI: the fused map already holds what the peers got from us (and we from them); CI is
consistent for any unknown correlation between the two, so nothing is counted twice. The
particles' covariances are left as they are: feedback never makes the filter more confident.
"""
from __future__ import annotations

from enum import Enum

import numpy as np

from swarm.core.fusion.types import FusedMap, FusionParams, RobotMap, local_estimates, spread_covariances
from swarm.core.gauss import inv2

class Feedback(str, Enum):
    """Whether a robot folds the fused map back into its filter."""

    OFF = "off"  # the paper's design: cooperation ends at the map
    CI = "ci"  # covariance intersection of the fused estimate (see the module docstring)
    SMOOTH = "smooth"  # the peers' estimates corrected along the path (``swarm.core.smoothing``)


def honest_covariances(m: RobotMap, params: FusionParams) -> np.ndarray:
    """A = spread + mean covariance + (sigma0 + drift t)^2 I per landmark of ``m``, (L, 2, 2) [m^2]."""
    sigma = params.sigma0 + params.drift * np.asarray(m.first_seen, float)  # robust rule's error model
    return spread_covariances(m) + np.asarray(m.covariances, float) + (sigma ** 2)[:, None, None] * np.eye(2)


def weighted_information(maps: dict[str, RobotMap], fused: FusedMap, params: FusionParams,
                         skip: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(F^-1 (L, 2, 2) [1/m^2], F^-1 z (L, 2) [1/m]) per fused landmark: sum_c W_c A_c^-1 and
    sum_c W_c A_c^-1 a_c over the robots c that took part (all but ``skip``), W_c the rule's
    robot weights, A_c the honest covariances and a_c the local estimates (eq. 15); 0 where none did."""
    info, vec = np.zeros((len(fused.ids), 2, 2)), np.zeros((len(fused.ids), 2))
    for c, robot in enumerate(fused.robots):
        m = maps.get(robot)
        if robot == skip or m is None or not len(m.ids):
            continue
        rows = np.minimum(np.searchsorted(fused.ids, m.ids), len(fused.ids) - 1)
        ok = fused.ids[rows] == m.ids
        a_inv = fused.weights[rows[ok], c][:, None, None] * inv2(honest_covariances(m, params)[ok])  # W_c A_c^-1
        info[rows[ok]] += a_inv
        vec[rows[ok]] += (a_inv @ local_estimates(m)[ok][..., None])[..., 0]
    return info, vec


def ci_shift(own: RobotMap, maps: dict[str, RobotMap], fused: FusedMap,
             params: FusionParams) -> tuple[np.ndarray, np.ndarray]:
    """(ids (K,), shift (K, 2) [m]): how far each landmark of ``own`` moves under feedback.

    maps : every robot's summary that took part (``own`` among them). Only landmarks that
    ``own`` mapped and at least two robots fused are moved.
    """
    shared = (fused.weights > 0).sum(axis=1) >= 2
    keep = np.isin(own.ids, fused.ids[shared])
    if not keep.any():
        return np.zeros(0, np.int64), np.zeros((0, 2))
    rows = np.searchsorted(fused.ids, own.ids[keep])
    a = local_estimates(own)[keep]  # eq. 15
    a_info = inv2(honest_covariances(own, params)[keep])  # A^-1
    f_info = weighted_information(maps, fused, params)[0][rows]  # F^-1
    z = fused.positions[rows]
    tr_a = np.trace(inv2(a_info), axis1=1, axis2=2)  # tr A
    tr_f = np.trace(inv2(f_info), axis1=1, axis2=2)  # tr F
    w = (tr_f / (tr_a + tr_f))[:, None, None]  # fast CI: w = tr F / (tr A + tr F)
    p_info = w * a_info + (1 - w) * f_info  # P^-1 = w A^-1 + (1 - w) F^-1
    rhs = w * a_info @ a[..., None] + (1 - w) * f_info @ z[..., None]  # w A^-1 a + (1 - w) F^-1 z
    m = (inv2(p_info) @ rhs)[..., 0]  # m = P (w A^-1 a + (1 - w) F^-1 z)
    return own.ids[keep].astype(np.int64), m - a
