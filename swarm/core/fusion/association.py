"""Cross-robot landmark association when the robots' maps share no id space.

``associate(maps, Association.NN)`` combines the robots one after another (sorted by name)
into clusters of landmarks: each robot's landmarks are assigned one-to-one to the
existing clusters by an optimal assignment (``scipy.optimize.linear_sum_assignment``)
on squared Mahalanobis distances between local estimates (eq. 15), gated by a
chi-square test; gated-out landmarks start new clusters. The returned maps carry the
cluster labels as ids, so every fusion rule can then associate by id.

The covariance in the Mahalanobis distance must be honest: FastSLAM's landmark
covariances are far too confident (median NEES in the hundreds), and two robots' maps
of the same landmark differ by the robots' pose errors, not by the filter's claimed
uncertainty. Per robot and landmark it is
    S = particle spread covariance + published mean covariance + sigma_floor^2 I,
where sigma_floor (default 0.7 m) is the map-to-map drift the gate tolerates: with
two robots the per-axis sigma of the difference is ~1 m and the 0.999 gate
(chi-square, 2 dof: 13.8) accepts a disagreement of up to ~3.7 m, well below the
spacing of Bailey's maps (nearest landmarks >= 19 m apart; 7 m in the dense map's
10th percentile) and above the ~1-2 m drift FastSLAM maps show without loop closure.
"""
from __future__ import annotations

from collections import defaultdict
from enum import Enum
from itertools import combinations
from typing import Callable, Sequence

import numpy as np

from swarm.core.fusion.types import RobotMap, local_estimates, spread_covariances

Labels = dict[tuple[str, int], int]


class Association(str, Enum):
    """How landmarks are matched across robots (re-exported by ``swarm.core.fusion.fuse``)."""

    ID = "id"  # by the ids the world gives (simulation, MRCLAM barcodes)
    NN = "nn"  # gated nearest neighbour with an optimal assignment


def gate_threshold(probability: float) -> float:
    """Chi-square quantile with 2 dof: -2 ln(1 - p) (e.g. 13.82 for p = 0.999)."""
    return float(-2.0 * np.log1p(-probability))


def association_covariances(m: RobotMap, sigma_floor: float) -> np.ndarray:
    """S = spread covariance + mean landmark covariance + sigma_floor^2 I, (L, 2, 2) [m^2]."""
    return spread_covariances(m) + m.covariances + sigma_floor ** 2 * np.eye(2)


def mahalanobis2(z: np.ndarray, s: np.ndarray, mu: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Squared Mahalanobis distances (L, K) of z (L, 2) to mu (K, 2) under S_l + C_k.

    s : (L, 2, 2), c : (K, 2, 2) covariances [m^2] (2x2 inverse in closed form).
    """
    diff = z[:, None, :] - mu[None, :, :]
    total = s[:, None] + c[None, :]
    a, b, d = total[..., 0, 0], total[..., 0, 1], total[..., 1, 1]
    dx, dy = diff[..., 0], diff[..., 1]
    return (d * dx * dx - 2.0 * b * dx * dy + a * dy * dy) / (a * d - b * b)


def _assign(cost: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """Optimal one-to-one assignment of rows to columns among entries <= threshold."""
    from scipy.optimize import linear_sum_assignment  # lazy: scipy.optimize ~0.45 s, not at cslam start-up

    if cost.size == 0:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    gated = np.where(cost <= threshold, cost, 1e6 * (1.0 + threshold))
    rows, cols = linear_sum_assignment(gated)
    keep = cost[rows, cols] <= threshold
    return rows[keep], cols[keep]


class _Clusters:
    """Running clusters: mean local estimate mu (K, 2), mean covariance (K, 2, 2)."""

    def __init__(self) -> None:
        self.mu, self.cov, self.count = np.zeros((0, 2)), np.zeros((0, 2, 2)), np.zeros(0)

    def add(self, z: np.ndarray, s: np.ndarray, target: np.ndarray) -> None:
        """Fold estimates z (n, 2), covariances s (n, 2, 2) into clusters ``target``
        (n,), where target == len(clusters) + j opens a new cluster j."""
        new = int(np.sum(target >= self.count.size))
        self.mu = np.concatenate((self.mu, np.zeros((new, 2))))
        self.cov = np.concatenate((self.cov, np.zeros((new, 2, 2))))
        self.count = np.concatenate((self.count, np.zeros(new)))
        n = self.count[target]
        self.mu[target] = (self.mu[target] * n[:, None] + z) / (n + 1)[:, None]
        self.cov[target] = (self.cov[target] * n[:, None, None] + s) / (n + 1)[:, None, None]
        self.count[target] = n + 1


def _labels_nn(ordered: Sequence[RobotMap], gate: float, sigma_floor: float) -> list[np.ndarray]:
    """Cluster labels (L_r,) for each robot's landmarks, robots combined in order."""
    clusters, threshold, out = _Clusters(), gate_threshold(gate), []
    for m in ordered:
        z, s = local_estimates(m), association_covariances(m, sigma_floor)
        rows, cols = _assign(mahalanobis2(z, s, clusters.mu, clusters.cov), threshold)
        labels = np.full(z.shape[0], -1, dtype=np.int64)
        labels[rows] = cols
        fresh = labels < 0
        labels[fresh] = clusters.count.size + np.arange(int(fresh.sum()))
        clusters.add(z, s, labels)
        out.append(labels)
    return out


def _relabel(m: RobotMap, labels: np.ndarray) -> RobotMap:
    """``m`` with ids replaced by ``labels`` and its landmarks sorted by them."""
    order = np.argsort(labels, kind="stable")
    return RobotMap(m.robot, m.weights, labels[order], m.positions[order],
                    m.covariances[order], m.first_seen[order])


def associate(maps: Sequence[RobotMap], mode: Association = Association.ID, gate: float = 0.999,
              sigma_floor: float = 0.7) -> tuple[list[RobotMap], Labels]:
    """Put the robots' landmarks in a common id space.

    maps : RobotMaps. mode : ``Association.ID`` (ids are already common: maps returned
    unchanged) or ``Association.NN`` (gated nearest neighbour with optimal assignment, see
    the module doc); its value ("id"/"nn") is accepted too, anything else is a ValueError.
    gate : chi-square gate probability (2 dof); sigma_floor : drift floor [m].
    Returns (maps with global labels as ids, in input order;
    {(robot, local_id): label}).
    """
    mode = Association(mode)
    if mode is Association.ID:
        return list(maps), {(m.robot, int(i)): int(i) for m in maps for i in m.ids}
    ordered = sorted(maps, key=lambda m: m.robot)
    labels = dict(zip((m.robot for m in ordered), _labels_nn(ordered, gate, sigma_floor)))
    mapping = {(m.robot, int(i)): int(lab) for m in maps for i, lab in zip(m.ids, labels[m.robot])}
    return [_relabel(m, labels[m.robot]) for m in maps], mapping


def _cross_robot_pairs(groups: dict) -> set[frozenset]:
    """Unordered pairs of (robot, local_id) keys of different robots within each group."""
    return {frozenset((a, b)) for members in groups.values()
            for a, b in combinations(members, 2) if a[0] != b[0]}


def association_scores(labels: Labels,
                       truth: Callable[[str, int], int] | None = None) -> dict[str, float]:
    """Pairwise precision and recall of an association over robot pairs.

    labels : {(robot, local_id): label}. truth : (robot, local_id) -> true landmark id;
    default the local id (in simulation the local ids are the true ids).
    A predicted pair = two robots' landmarks with the same label; a true pair = two
    robots' landmarks with the same true id. Empty sets score 1.0.
    Returns dict(precision, recall, pairs_true, pairs_predicted, true_positive), the
    last the number of predicted pairs that are true (to pool rounds).
    """
    truth = truth or (lambda robot, local_id: local_id)
    predicted, true = defaultdict(list), defaultdict(list)
    for key, label in labels.items():
        predicted[label].append(key)
        true[truth(*key)].append(key)
    p, t = _cross_robot_pairs(predicted), _cross_robot_pairs(true)
    hits = len(p & t)
    return {"precision": hits / len(p) if p else 1.0, "recall": hits / len(t) if t else 1.0,
            "pairs_true": len(t), "pairs_predicted": len(p), "true_positive": hits}
