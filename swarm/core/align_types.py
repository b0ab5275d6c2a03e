"""The data of the frame search (``swarm.core.align``): its parameters, the maps it aligns
(``MapPoints``: local estimates with inflated covariances), a refined fit and a round's result.
Units: metres, radians, squared Mahalanobis distances."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.core.frame_graph import Rigid2
from swarm.core.fusion.association import association_covariances, gate_threshold
from swarm.core.fusion.types import RobotMap, local_estimates


@dataclass(frozen=True)
class AlignParams:
    """Search and acceptance parameters (measured figures in docs/alignment.md).

    sigma_floor : drift floor per map [m]: after the best rigid fit, FastSLAM maps of
        paper-square / swarm-5 differ by 0.03-0.47 m RMS per axis (max 0.9 m).
    gate : chi-square (2 dof) probability of a landmark match. samples : pairs drawn.
    min_baseline, max_baseline, pair_tolerance [m] : seed pairs' lengths and how well
        their distances must agree. verify, keep : triangle check (nn). refine : distinct
        hypotheses refined; iterations : association + fit rounds.
    distinct_m [m], distinct_deg [deg] : two transforms differ when they move b's landmark
        centre farther apart or turn more (also the round-to-round agreement tolerance).
    coverage_m [m], conflict_cost : a conflict is a near miss, an unmatched landmark of one
        map within coverage_m of an unmatched one of the other (``count_conflicts``); each
        adds conflict_cost to a fit's cost.
    """

    sigma_floor: float = 0.3
    gate: float = 0.999
    samples: int = 150
    min_baseline: float = 5.0
    max_baseline: float = 40.0
    pair_tolerance: float = 1.5
    verify: int = 4
    keep: int = 300
    refine: int = 6
    iterations: int = 3
    distinct_m: float = 2.0
    distinct_deg: float = 3.0
    coverage_m: float = 8.0
    conflict_cost: float = 13.8

    @property
    def gate_d2(self) -> float:
        """The gate on d^2: -2 ln(1 - gate) (13.8 at 0.999)."""
        return gate_threshold(self.gate)


@dataclass(frozen=True)
class MapPoints:
    """A map as alignment sees it: ids (L,), xy (L, 2) [m], cov (L, 2, 2) inflated [m^2]."""

    ids: np.ndarray
    xy: np.ndarray
    cov: np.ndarray

    @property
    def count(self) -> int:
        return int(self.ids.shape[0])

    @property
    def iso(self) -> np.ndarray:
        """Isotropic variance per landmark, trace(S) / 2, (L,) [m^2] (rotation-invariant)."""
        return 0.5 * np.trace(self.cov, axis1=1, axis2=2)

    def common(self, other: MapPoints) -> tuple[np.ndarray, np.ndarray]:
        """Indices (ia, ib) of the ids both maps hold, in id order."""
        _, ia, ib = np.intersect1d(self.ids, other.ids, assume_unique=True, return_indices=True)
        return ia, ib


def map_points(m: RobotMap, sigma_floor: float) -> MapPoints:
    """A RobotMap's local estimates and S = spread + mean covariance + floor^2 I."""
    return MapPoints(m.ids, local_estimates(m), association_covariances(m, sigma_floor))


def local_points(ids: np.ndarray, xy: np.ndarray, cov: np.ndarray, sigma_floor: float) -> MapPoints:
    """Local estimates xy (L, 2) [m] with mixture covariances cov (L, 2, 2) (a LocalMap's) + floor^2 I."""
    return MapPoints(np.asarray(ids, dtype=np.int64), np.asarray(xy, dtype=float),
                     np.asarray(cov, dtype=float) + sigma_floor ** 2 * np.eye(2))


@dataclass(frozen=True)
class Fit:
    """A refined hypothesis. pairs (n, 2) : (index in a, index in b); d2 (n,) their squared
    Mahalanobis residuals; covariance (3, 3) of (theta, tx, ty) [rad, m]; inliers : pairs with
    d2 <= gate; chi2 : sum d2; conflicts : ``count_conflicts``; cost : sum min(d2, gate) + gate
    per unmatched candidate + conflict_cost per conflict; centre (2,) : mean of b's matched
    landmarks in b's frame [m]."""

    transform: Rigid2
    covariance: np.ndarray
    pairs: np.ndarray
    d2: np.ndarray
    inliers: int
    chi2: float
    conflicts: int
    cost: float
    centre: np.ndarray


@dataclass(frozen=True)
class RoundAlignment:
    """One round's search: best : the best fit (None without hypotheses); second : the best fit
    distinct from it (None if there is none); hypotheses : how many were scored; candidates :
    b's landmarks (by id: the shared ids) a fit's cost is summed over."""

    best: Fit | None
    second: Fit | None
    hypotheses: int
    candidates: int
