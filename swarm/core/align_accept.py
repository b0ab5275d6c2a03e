"""When to believe a transform between two robots' frames: the acceptance test, round to round.

``PairAligner`` (one per robot pair, robot a aligning robot b's map to its own) runs
``swarm.core.align.align_round`` every fusion round and applies this test.

A round passes when its best fit F1 (lowest cost; n1 inliers, n pairs fitted, residual
chi2, k1 conflicts, cost c1) and its best rival F2 (a fit whose transform differs from
F1's by more than ``distinct_m`` m at F1's matched landmarks' centre or ``distinct_deg``
deg, sharing fewer than half of its pairs with F1; n2 inliers, cost c2) satisfy all of
(``AcceptParams``, defaults in brackets):

1. enough inliers: n1 >= ``min_inliers`` (8; a robot aligning by ids uses 4,
   ``swarm.core.align_swarm.align_config``);
2. few conflicts: k1 <= ``conflict_fraction`` (0.3) x n1, k1 the near misses of
   ``swarm.core.align.count_conflicts`` (unmatched landmarks of both maps within
   ``coverage_m`` = 8 m of each other: both robots mapped the place and disagree);
3. residual over every landmark both robots mapped (``residual_test``): chi2 + gate x k1 <=
   the chi-square quantile with 2 (n + k1) - 3 degrees of freedom at ``residual_p`` (0.999;
   Wilson-Hilferty), chi2 = sum of the n fitted pairs' squared Mahalanobis residuals under the
   inflated covariances S_a + R S_b R^T; each of the k1 near misses is a landmark pair the fit
   leaves unmatched, so its residual is beyond the gate and counts at the gate (a lower bound);
4. no ambiguity: n1 - n2 >= ``count_margin`` (1) and (c2' - c1) / 2 >= ``log_ratio`` (3:
   F1 is e^3 = 20 times likelier), c = sum over the candidates of min(d^2, gate) +
   conflict_cost per conflict (a truncated Gaussian log likelihood x -2), c2' = min(c2,
   gate x candidates) (no overlap at all is a rival too); no rival: n2 = 0.

A transform is accepted when ``rounds`` (3) passing rounds in a row give the same
transform (each within ``distinct_m`` / ``distinct_deg`` of the first of the run, at its
matched centre); a failing round ends the run. Once accepted, every passing round that
agrees replaces it with the newer fit (the maps grow); a run of ``rounds`` passing rounds
that agree with each other but not with it replaces it too (counted in ``switches``);
failing rounds leave it as it is.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from statistics import NormalDist

import numpy as np

from swarm.core.align import AlignParams, Fit, MapPoints, RoundAlignment, align_round, map_points
from swarm.core.frame_graph import FrameEdge, Rigid2, same_transform
from swarm.core.fusion.types import RobotMap


class Reject(str, Enum):
    """Why a round's best hypothesis was not taken."""

    NO_HYPOTHESIS = "no_hypothesis"  # fewer than 2 landmarks (by id: shared ids) or no consistent pair
    FEW_INLIERS = "few_inliers"
    CONFLICTS = "conflicts"
    RESIDUAL = "residual"
    AMBIGUOUS = "ambiguous"


@dataclass(frozen=True)
class AcceptParams:
    """The acceptance test's thresholds (module doc; measured figures in docs/alignment.md)."""

    min_inliers: int = 8
    conflict_fraction: float = 0.3  # 0.5 let a turned square fit through (3 conflicts, 8 inliers): docs/alignment.md
    residual_p: float = 0.999  # of chi2 + gate x conflicts at 2 (n + conflicts) - 3 dof: residual_test
    count_margin: int = 1
    log_ratio: float = 3.0
    rounds: int = 3


def chi2_quantile(p: float, dof: int) -> float:
    """Chi-square quantile (Wilson-Hilferty): k (1 - 2/(9k) + z_p sqrt(2/(9k)))^3."""
    k = float(dof)
    return k * (1.0 - 2.0 / (9.0 * k) + NormalDist().inv_cdf(p) * np.sqrt(2.0 / (9.0 * k))) ** 3


def residual_test(f: Fit, prm: AlignParams, acc: AcceptParams) -> tuple[float, float]:
    """Rule 3 of the module doc for fit ``f``: (statistic, bound), both squared Mahalanobis units.

    The n fitted pairs (d2 (n,)) and the k near misses (``count_conflicts``: landmarks both maps
    hold there, left unmatched, so d2 > gate each) are n + k pairs of 2 residuals, 3 fitted.
    """
    n, k = f.pairs.shape[0], f.conflicts
    statistic = f.chi2 + prm.gate_d2 * k  # sum d2 + gate k: a near miss counted at the gate
    return statistic, chi2_quantile(acc.residual_p, 2 * (n + k) - 3)  # chi2_p(2 (n + k) - 3)


def round_verdict(r: RoundAlignment, prm: AlignParams, acc: AcceptParams) -> tuple[Reject | None, float]:
    """The round test of the module doc: (None if it passes else the first failed rule, log ratio)."""
    best = r.best
    if best is None:
        return Reject.NO_HYPOTHESIS, 0.0
    null_cost = prm.gate_d2 * r.candidates  # no overlap: every candidate unmatched, no conflict
    second_cost = min(r.second.cost, null_cost) if r.second is not None else null_cost
    ratio = 0.5 * (second_cost - best.cost)  # log of the likelihood ratio of F1 over F2
    n2 = r.second.inliers if r.second is not None else 0
    if best.inliers < acc.min_inliers:
        return Reject.FEW_INLIERS, ratio
    if best.conflicts > acc.conflict_fraction * best.inliers:
        return Reject.CONFLICTS, ratio
    statistic, bound = residual_test(best, prm, acc)
    if statistic > bound:
        return Reject.RESIDUAL, ratio
    if best.inliers - n2 < acc.count_margin or ratio < acc.log_ratio:
        return Reject.AMBIGUOUS, ratio
    return None, ratio


@dataclass(frozen=True)
class AlignmentState:
    """After a round: accepted : the accepted fit of T_ab (None until accepted); accepted_step : the
    round it was first accepted; fit : this round's best fit; verdict : this round's rejection
    (None = passed); streak : passing rounds in a row agreeing; log_ratio : this round's;
    rejected : rounds rejected per ``Reject`` value; switches : accepted transforms replaced."""

    step: int
    accepted: Fit | None
    accepted_step: int | None
    fit: Fit | None
    verdict: Reject | None
    streak: int
    log_ratio: float
    rejected: dict[str, int] = field(default_factory=dict)
    switches: int = 0

    @property
    def transform(self) -> Rigid2 | None:
        """The accepted T_ab (robot b's frame into robot a's), None until accepted."""
        return self.accepted.transform if self.accepted is not None else None

    @property
    def covariance(self) -> np.ndarray | None:
        """Covariance (3, 3) of the accepted (theta, tx, ty) [rad, m] (WLS: (J^T W J)^-1)."""
        return self.accepted.covariance if self.accepted is not None else None

    def edge(self, a: str, b: str) -> FrameEdge | None:
        """The accepted transform as an edge of ``swarm_frames`` (weight: its inliers), or None."""
        acc = self.accepted
        return FrameEdge(a, b, acc.transform, float(acc.inliers)) if acc is not None else None


class PairAligner:
    """Round-to-round alignment of robot b's map into robot a's frame (module doc).

    rng : RANSAC's draws (inject one stream per pair); params : the search's; accept : the
    test's; by_id : associate by landmark ids.
    """

    def __init__(self, rng: np.random.Generator, params: AlignParams = AlignParams(), by_id: bool = True,
                 accept: AcceptParams = AcceptParams()) -> None:
        self.rng, self.params, self.accept, self.by_id = rng, params, accept, by_id
        self.accepted: Fit | None = None
        self.accepted_step: int | None = None
        self.run_first: Fit | None = None
        self.streak, self.switches = 0, 0
        self.rejected = {r.value: 0 for r in Reject}

    def _points(self, m: RobotMap | MapPoints) -> MapPoints:
        return m if isinstance(m, MapPoints) else map_points(m, self.params.sigma_floor)

    def _same(self, f: Fit, g: Fit) -> bool:
        return same_transform(f.transform, g.transform, f.centre, self.params.distinct_m, self.params.distinct_deg)

    def update(self, map_a: RobotMap | MapPoints, map_b: RobotMap | MapPoints, step: int) -> AlignmentState:
        """One fusion round of ``step``: search T_ab in the newest maps (with ``self.rng``), apply the test."""
        return self.judge(align_round(self._points(map_a), self._points(map_b), self.params, self.rng, self.by_id),
                          step)

    def judge(self, r: RoundAlignment, step: int) -> AlignmentState:
        """Apply the test to a round searched elsewhere (``align_round`` with these params)."""
        verdict, ratio = round_verdict(r, self.params, self.accept)
        if verdict is not None:
            self.rejected[verdict.value] += 1
            self.streak, self.run_first = 0, None
        elif self.accepted is not None and self._same(r.best, self.accepted):
            self.accepted, self.streak, self.run_first = r.best, 0, None
        else:
            self._extend_run(r.best, step)
        return AlignmentState(step, self.accepted, self.accepted_step, r.best, verdict, self.streak, ratio,
                              dict(self.rejected), self.switches)

    def _extend_run(self, fit: Fit, step: int) -> None:
        """A passing round not agreeing with the accepted transform: extend or restart the run."""
        if self.run_first is not None and self._same(fit, self.run_first):
            self.streak += 1
        else:
            self.run_first, self.streak = fit, 1
        if self.streak >= self.accept.rounds:
            if self.accepted is not None:
                self.switches += 1
            if self.accepted_step is None:
                self.accepted_step = step
            self.accepted, self.streak, self.run_first = fit, 0, None

    def state_dict(self) -> dict:
        """Plain-data checkpoint: the accepted and run-start fits, counters, the rng state."""
        return {"accepted": _fit_state(self.accepted), "accepted_step": self.accepted_step,
                "run_first": _fit_state(self.run_first), "streak": self.streak, "switches": self.switches,
                "rejected": dict(self.rejected), "rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict) -> None:
        """Restore ``state_dict()`` (the rng continues where it was)."""
        self.accepted, self.run_first = _fit_from(state["accepted"]), _fit_from(state["run_first"])
        self.accepted_step, self.streak = state["accepted_step"], int(state["streak"])
        self.switches, self.rejected = int(state["switches"]), {k: int(v) for k, v in state["rejected"].items()}
        self.rng.bit_generator.state = state["rng"]


def _fit_state(f: Fit | None) -> dict | None:
    if f is None:
        return None
    return {"transform": f.transform.as_array().tolist(), "covariance": f.covariance.tolist(),
            "pairs": f.pairs.tolist(), "d2": f.d2.tolist(), "inliers": f.inliers, "chi2": f.chi2,
            "conflicts": f.conflicts, "cost": f.cost, "centre": f.centre.tolist()}


def _fit_from(s: dict | None) -> Fit | None:
    if s is None:
        return None
    return Fit(Rigid2.from_array(s["transform"]), np.asarray(s["covariance"], dtype=float),
               np.asarray(s["pairs"], dtype=np.int64).reshape(-1, 2), np.asarray(s["d2"], dtype=float),
               int(s["inliers"]), float(s["chi2"]), int(s["conflicts"]), float(s["cost"]),
               np.asarray(s["centre"], dtype=float))
