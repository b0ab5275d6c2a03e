"""Evidence for peer trust: pairwise map disagreement and the per-peer vote of a round.

See ``swarm.core.fusion.trust`` for the test as a whole. Pure numpy.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Collection, Sequence

import numpy as np

from swarm.core.fusion.baselines import row_median
from swarm.core.fusion.stack import Stack, stack_maps
from swarm.core.fusion.types import RobotMap, spread_covariances


@dataclass(frozen=True)
class TrustParams:
    """Parameters of the peer-trust test (``swarm.core.fusion.trust``).

    sigma0 [m], drift [m/step] : error model of a local landmark estimate, per axis,
        sigma_c = sigma0 + drift * t_c, t_c the step the robot first saw the landmark.
        Fitted on tuning seeds 1-5 (swarm-5 and paper-square, local maps against truth,
        every fifth round): RMS error per axis grows with t_c from ~0.15 m (t_c < 500) to
        0.6-1.1 m (t_c 2000-3000; paper-square's single loop is the worse), while it falls
        with the landmark's age; the published covariances say ~0.03 m throughout.
    min_shared : landmarks a pair of robots must share before their disagreement counts.
    threshold : largest median d2 over a pair's shared landmarks that is consistent
        (d2 ~ chi-square(2), median 1.39, if the error model were exact). Chosen on tuning
        seeds 1-5 (every round of every honest pair sharing >= 5 landmarks, swarm-5 and
        paper-square, 3660 pair-rounds): honest medians 0.73 / 3.7 / 6.1 / 9.4 at the 50th /
        90th / 99th percentile / maximum (the maximum on paper-square, 7-8 landmarks shared
        just after the rendezvous); 12 = that maximum + ~25 %. The pairs with r3 shifted 5 m
        stayed above 12 throughout (12.2 at the least, at step 4440). It does not separate
        alone: on seeds 6-25 honest pairs reached 13 and 21 (r1 of swarm-5 seeds 7 and 23,
        whose own map drifted 2-3 m), which is why the vote needs two accusers.
    readmit : the same bound for the votes about an EXCLUDED peer: 4, the honest 92nd
        percentile above (stricter, so exclusion is sticky: late in a run the shared
        landmarks are mostly ones first seen late, whose wide sigma_c dilutes the median of a
        faulty peer towards the honest range - r5 rotated 0.05 rad fell to 4.8 by the end).
        Not sticky enough: on byzantine-2of5 evaluation seed 44 the rotated r5 got back in
        late (to TRUSTED, with all three observers; final error 2.2x honest-only).
    exclude_after : consecutive bad rounds that turn a peer EXCLUDED (the first of them
        makes it SUSPECT). recover_after : consecutive good rounds that raise it one level.
    accusers : disagreeing votes the last of those bad rounds needs (all the other robots
        of the round when there are fewer): no single robot - ourselves included - can
        have a peer excluded; on seeds 6-25 (the first evaluation, now development seeds) a
        robot whose own map had drifted 2-3 m (swarm-5 seeds 7, 23) did, alone, and broke
        ties. A peer accused by one stays SUSPECT. Evaluated on seeds 26-45.
    """

    sigma0: float = 0.12
    drift: float = 3e-4
    min_shared: int = 5
    threshold: float = 12.0
    readmit: float = 4.0
    exclude_after: int = 3
    recover_after: int = 5
    accusers: int = 2

    def __post_init__(self) -> None:
        """Reject meaningless values early."""
        if (self.sigma0 <= 0 or self.drift < 0 or self.min_shared < 1 or self.threshold <= 0
                or not 0 < self.readmit <= self.threshold or self.exclude_after < 1
                or self.recover_after < 1 or self.accusers < 1):
            raise ValueError(f"invalid trust parameters: {self}")


class Verdict(Enum):
    """What one round says about one peer."""

    GOOD = "good"
    BAD = "bad"
    NONE = "none"  # no evidence this round


def landmark_covariances(maps: Sequence[RobotMap], ids: np.ndarray,
                         params: TrustParams) -> np.ndarray:
    """(L, C, 2, 2) [m^2] S_c of each landmark and robot (maps sorted by name; 0 if unseen).

    S_c = P_c + spread_c + sigma_c^2 I with sigma_c = sigma0 + drift * t_c.
    """
    out = np.zeros((ids.size, len(maps), 2, 2))
    for c, m in enumerate(sorted(maps, key=lambda m: m.robot)):
        rows = np.searchsorted(ids, m.ids)
        sigma = params.sigma0 + params.drift * m.first_seen.astype(float)  # sigma0 + drift t_c
        out[rows, c] = (m.covariances.astype(float) + spread_covariances(m)
                        + (sigma * sigma)[:, None, None] * np.eye(2))
    return out


def pair_distances(local: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """(L, C, C) squared Mahalanobis distances d2 of every pair of local estimates.

    local : (L, C, 2) [m]; cov : (L, C, 2, 2) [m^2].
    d2[l, p, q] = dz^T (S_p + S_q)^-1 dz, dz = z_p - z_q (closed-form 2x2 inverse).
    """
    dz = local[:, :, None, :] - local[:, None, :, :]  # (L, C, C, 2)
    a = cov[:, :, None] + cov[:, None, :]  # (L, C, C, 2, 2): S_p + S_q
    det = a[..., 0, 0] * a[..., 1, 1] - a[..., 0, 1] * a[..., 1, 0]
    quad = (a[..., 1, 1] * dz[..., 0] ** 2 - (a[..., 0, 1] + a[..., 1, 0]) * dz[..., 0] * dz[..., 1]
            + a[..., 0, 0] * dz[..., 1] ** 2)  # dz^T adj(A) dz
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(det > 0, quad / det, 0.0)


Evidence = tuple[tuple[str, ...], np.ndarray, np.ndarray]  # pair_medians: (robots, medians, shared)


def pair_medians(maps: Sequence[RobotMap], params: TrustParams, stack: Stack | None = None) -> Evidence:
    """Median d2 of every pair of robots over the landmarks both have.

    maps : C RobotMaps (unique names); stack : ``stack_maps(maps)`` if already made. Returns
    (robots (C,) sorted names, medians (C, C) [nan where a pair shares nothing; nan on the
    diagonal], shared (C, C) int64 counts).
    """
    stack = stack_maps(maps, with_particles=False) if stack is None else stack
    n_l, n_c = stack.seen.shape
    pair = stack.seen[:, :, None] & stack.seen[:, None, :]  # (L, C, C) both have l
    pair[:, np.arange(n_c), np.arange(n_c)] = False
    shared = pair.sum(axis=0)
    if n_l == 0:
        return stack.robots, np.full((n_c, n_c), np.nan), shared
    d2 = pair_distances(stack.local, landmark_covariances(maps, stack.ids, params))
    medians = row_median(d2.reshape(n_l, -1).T, pair.reshape(n_l, -1).T).reshape(n_c, n_c)
    return stack.robots, np.where(shared > 0, medians, np.nan), shared


def vote(robots: Sequence[str], medians: np.ndarray, shared: np.ndarray, peer: str,
         own: str, voters: Collection[str], bound: float,
         min_shared: int) -> tuple[Verdict, int, int]:
    """The round's (verdict, agree, disagree) about ``peer``.

    One vote from ``own`` and from each of ``voters`` sharing >= min_shared landmarks with
    the peer: consistent if their median d2 <= bound. Bad if disagree > agree, good if
    agree > disagree, no evidence on a tie (or without votes). Our own vote has no more
    weight than a trusted peer's: when it broke ties (the first version), a robot whose own
    map had drifted 2-3 m (swarm-5 seeds 7 and 23, r1) excluded the honest peers that agreed
    with each other but not with it.
    """
    i = robots.index(peer)
    agree = disagree = 0
    for j, v in enumerate(robots):
        if v == peer or (v != own and v not in voters) or shared[i, j] < min_shared:
            continue
        ok = bool(medians[i, j] <= bound)
        agree, disagree = agree + ok, disagree + (not ok)
    if agree == disagree:
        return Verdict.NONE, agree, disagree
    return (Verdict.BAD if disagree > agree else Verdict.GOOD), agree, disagree
