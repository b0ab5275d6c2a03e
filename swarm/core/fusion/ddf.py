"""The ``ddf`` rule (ours, after DDF-SAM, Cunningham et al.): add what each robot's own data says.

Each robot sends, with its particle summary, the Gaussian marginal of its own data's MAP over
its landmarks (``Condensed``: mean mu_c (L_c, 2), information Lambda_c; ``swarm.run.condense``).
The robots' data are disjoint, so their likelihoods multiply: the fused landmarks are
z = (sum_c Lambda_c)^-1 sum_c Lambda_c mu_c over every robot of the round that sent one (each
Lambda_c placed on the round's landmark axis). With known starts that is the centralised batch
MAP of the landmarks up to linearisation at each robot's own estimate (docs/design.md, "ddf").
No robot's estimate is counted twice: a robot's marginal holds its own data only, whatever
feedback moved its filter. A robot's weight for a landmark is its share of the trace of the
landmark's information. Maps without a marginal take no part; with the fusing robot's peer trust,
neither do the marginals of peers it does not trust (a suspect's included).
"""
from __future__ import annotations

from typing import Mapping, Protocol, Sequence

import numpy as np

from swarm.core.frames import Frame
from swarm.core.fusion.trust import TrustState, is_trusted
from swarm.core.fusion.types import Condensed, FusedMap, FusionParams, RobotMap, widened


class Condenser(Protocol):
    """A robot's own-data smoother, as the core drives it (``swarm.run.condense.SoloSmoother``)."""

    last: Condensed | None  # the marginal made last (None before the first)

    def add(self, frame: Frame) -> None:
        """The robot's next frame."""

    def exact(self) -> Condensed | None:
        """The marginal of every frame added so far (None before the first landmark)."""

    def latest(self) -> Condensed | None:
        """``exact()`` when the graph has grown enough since ``last``, else ``last``."""

    def state_dict(self) -> dict:
        """What a checkpoint keeps."""

    def load_state_dict(self, d: dict) -> None:
        """Inverse of ``state_dict``."""


def combine(parts: Sequence[Condensed]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ids (L,), z (L, 2) [m], share (L, C)) of marginals ``parts`` (C of them).

    z = Lambda^-1 eta with Lambda = sum_c P_c Lambda_c P_c^T, eta = sum_c P_c Lambda_c mu_c (P_c places
    robot c's landmarks on the union axis); share[l, c] = tr(Lambda_c, l block) / tr(Lambda, l block).
    """
    ids = np.unique(np.concatenate([p.ids for p in parts])) if parts else np.zeros(0, np.int64)
    L = len(ids)
    lam, eta, share = np.zeros((2 * L, 2 * L)), np.zeros(2 * L), np.zeros((L, len(parts)))
    for c, p in enumerate(parts):
        rows = np.searchsorted(ids, p.ids)
        axis = np.stack((2 * rows, 2 * rows + 1), axis=1).reshape(-1)
        lam[np.ix_(axis, axis)] += p.info  # P_c Lambda_c P_c^T
        eta[axis] += p.info @ p.mean.reshape(-1)  # P_c Lambda_c mu_c
        d = np.diag(p.info)
        share[rows, c] = d[0::2] + d[1::2]  # tr of each landmark's 2 x 2 block of Lambda_c
    total = share.sum(axis=1, keepdims=True)
    return ids, _solve(lam, eta).reshape(-1, 2), np.divide(share, total, out=np.zeros_like(share), where=total > 0)


def _solve(lam: np.ndarray, eta: np.ndarray) -> np.ndarray:
    """Lambda^-1 eta by Cholesky (Lambda is a sum of information matrices); least squares if
    Lambda is not positive definite (a marginal of rank short of 2L)."""
    import scipy.linalg  # noqa: PLC0415  lazy: ~0.17 s that every world, status, record and view process paid

    try:
        return scipy.linalg.cho_solve(scipy.linalg.cho_factor(lam), eta)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(lam, eta, rcond=None)[0]


def ddf(maps: Sequence[RobotMap], params: FusionParams = FusionParams(), stack=None,
        trust: Mapping[str, TrustState] | None = None) -> FusedMap:
    """Fuse the robots' condensed marginals (module docstring); ``params`` and ``stack`` unused.

    maps : the round's RobotMaps; trust : the fusing robot's peer states (only the marginals of
    trusted robots are added, ``is_trusted``), None = every marginal. FusedMap.robots are all the
    round's robots (as every rule's, so a robot's fused maps share one robot list); a robot whose
    marginal took no part has weight 0."""
    taking = [m for m in sorted(maps, key=lambda m: m.robot)
              if m.condensed is not None and (trust is None or is_trusted(m.robot, trust))]
    ids, z, share = combine([m.condensed for m in taking])
    fused = FusedMap(ids, z, tuple(m.robot for m in taking), share, np.zeros(len(ids), np.int64))
    return widened(fused, tuple(sorted(m.robot for m in maps)))
