"""Peer trust: judge each peer by its whole map, not landmark by landmark.

A faulty robot is faulty everywhere: it disagrees with the honest robots on every landmark
they share. Each robot keeps a ``PeerTrust`` and, every fusion round, updates it from its own
map and the peer maps it holds:

1. Pair test. For every pair of robots (p, q) - ourselves included - and every landmark l
   both have: d2 = (z_p - z_q)^T A^-1 (z_p - z_q), A = S_p + S_q, the squared Mahalanobis
   distance of the two local estimates (eq. 15) under the sum of their covariances, where
   S_c = (published covariance + particle spread) + sigma_c^2 I and sigma_c = sigma0 +
   drift * t_c, t_c the step at which robot c first saw l. The error model is needed because
   FastSLAM's covariances are far too confident (median NEES in the hundreds): a landmark's
   error grows with the step of its first observation, not with its age (swarm-5 / paper-
   square tuning seeds 1-5; see ``TrustParams``). The pair's statistic is the median of d2
   over the landmarks they share; it is judged once they share ``min_shared`` landmarks:
   consistent if median <= ``threshold`` (``readmit`` when judging an EXCLUDED peer),
   else inconsistent.
2. Vote. Peer p gets one vote from each voter it has a judged pair with: ourselves and the
   peers TRUSTED at the start of the round (trust grows outward from our own map: a faulty
   peer nobody agrees with never becomes TRUSTED, so never votes; disagreeing with a
   SUSPECT or EXCLUDED peer is no evidence). The round is bad for p when more voters find
   it inconsistent than consistent, good when fewer; a tie, or no votes, is no evidence
   (the state and the streaks stay). Alone with one peer, our vote decides.
3. States. A new peer starts SUSPECT, unjudged: what only it has seen is not adopted until
   someone can vouch for it (measured in ``bench/trust.py``: adopting it at once let the
   faulty robot's early map in for the ~1300 steps before anyone shared enough with it).
   Its first verdict decides: good -> TRUSTED, bad -> SUSPECT with a bad streak of 1.
   Then, hysteresis: TRUSTED -> SUSPECT on a bad round; SUSPECT -> EXCLUDED after
   ``exclude_after`` consecutive bad rounds (counting the first; the last with at least
   ``accusers`` = 2 disagreeing votes, or all the other robots); SUSPECT -> TRUSTED and
   EXCLUDED -> SUSPECT after ``recover_after`` consecutive good rounds. Rounds without
   evidence neither extend nor break a streak. Why an honest peer is hard to exclude: a
   peer votes only once a voter found it consistent, so a robot faulty (beyond threshold)
   from the start never votes, and one that turns late votes at most in the round it turns;
   so it takes two trusted robots that outvote the peer's supporters - honest robots whose
   own maps disagree with it beyond the threshold, or faulty peers that agree with each
   other (collusion is not handled).

What an untrusted peer's map may contribute (``admissible``): an EXCLUDED peer's map is
dropped; of a SUSPECT peer's map only the landmarks a trusted robot (ourselves or a TRUSTED
peer) also has are kept, so what only an untrusted peer claims is never adopted. The rule
``robust(..., trust=...)`` (``swarm.core.fusion.rules``) adds that a suspect's estimate is
used only where at least two trusted robots saw the landmark and the vote keeps a majority
of them. The pair statistic and the votes are in ``swarm.core.fusion.evidence``.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from enum import Enum
from typing import Mapping, Sequence

import numpy as np

from swarm.core.fusion.evidence import Evidence, TrustParams, Verdict, pair_medians, vote
from swarm.core.fusion.types import RobotMap

__all__ = ["PeerTrust", "TrustEvent", "TrustParams", "TrustState", "Verdict", "admissible",
           "admissible_maps", "is_trusted"]


class TrustState(str, Enum):
    """How far a robot trusts one peer's map."""

    TRUSTED = "trusted"  # fused as any robot's map
    SUSPECT = "suspect"  # fused only where trusted robots also saw the landmark
    EXCLUDED = "excluded"  # not fused at all


@dataclass(frozen=True)
class TrustEvent:
    """A change of one peer's trust state at one round, with the evidence behind it.

    agree / disagree : votes of the round (voters finding the peer consistent / not).
    own_median : median d2 between the peer and us over our shared landmarks (nan if we
    share none; our vote counts only from min_shared on); own_shared : how many we share.
    """

    peer: str
    step: int
    old: TrustState
    new: TrustState
    agree: int
    disagree: int
    own_median: float
    own_shared: int


@dataclass
class _Record:
    """One peer's state and its streaks of consecutive bad / good rounds."""

    state: TrustState = TrustState.SUSPECT
    bad: int = 0
    good: int = 0
    judged: bool = False  # has had a verdict


def _advance(r: _Record, verdict: Verdict, corroborated: bool, params: TrustParams) -> TrustState:
    """The next state of ``r`` after a round's verdict (updates its streaks in place).

    corroborated : the round had enough accusers to exclude (``TrustParams.accusers``).
    """
    if verdict is Verdict.NONE:
        return r.state
    first, r.judged = not r.judged, True
    if verdict is Verdict.BAD:
        r.bad, r.good = r.bad + 1, 0
        if r.state is TrustState.TRUSTED:
            return TrustState.SUSPECT
        if r.state is TrustState.SUSPECT and r.bad >= params.exclude_after and corroborated:
            return TrustState.EXCLUDED
        return r.state
    r.good, r.bad = r.good + 1, 0
    if first or (r.good >= params.recover_after and r.state is not TrustState.TRUSTED):
        r.good = 0
        return TrustState.TRUSTED if r.state is TrustState.SUSPECT else TrustState.SUSPECT
    return r.state


class PeerTrust:
    """One robot's trust in each of its peers (deterministic; see the module docstring)."""

    def __init__(self, robot: str, params: TrustParams = TrustParams()):
        self.robot, self.params = robot, params
        self._peers: dict[str, _Record] = {}

    def state(self, peer: str) -> TrustState:
        """The trust state of ``peer`` (SUSPECT for a peer not heard of)."""
        r = self._peers.get(peer)
        return r.state if r is not None else TrustState.SUSPECT

    @property
    def states(self) -> dict[str, TrustState]:
        """Every peer heard of so far -> its trust state (for ``robust(trust=...)``: update
        with the peers before fusing them, a peer missing there would be taken as trusted)."""
        return {p: r.state for p, r in sorted(self._peers.items())}

    def update(self, own: RobotMap, peers: Mapping[str, RobotMap], step: int,
               evidence: Evidence | None = None) -> list[TrustEvent]:
        """Judge every peer of this round from our map and theirs; the state changes made.

        own : our RobotMap (robot == self.robot); peers : peer name -> its latest RobotMap;
        step : the round's step (recorded in the events). Peers absent keep their state.
        evidence : ``pair_medians([own, *peers], self.params)`` if the round already has it.
        """
        if (own.robot != self.robot or self.robot in peers
                or any(name != m.robot for name, m in peers.items())):
            raise ValueError(f"{self.robot}: own map is {own.robot!r}, peers {sorted(peers)}")
        for name in peers:
            self._peers.setdefault(name, _Record())
        voters = {p for p, r in self._peers.items() if r.state is TrustState.TRUSTED}
        maps = [own] + [peers[p] for p in sorted(peers)]
        robots, medians, shared = pair_medians(maps, self.params) if evidence is None else evidence
        events = []
        for peer in sorted(peers):
            r = self._peers[peer]
            old = r.state
            bound = self.params.readmit if old is TrustState.EXCLUDED else self.params.threshold
            verdict, agree, disagree = vote(robots, medians, shared, peer, self.robot, voters,
                                            bound, self.params.min_shared)
            accusers = min(self.params.accusers, len(robots) - 1)
            r.state = _advance(r, verdict, disagree >= accusers, self.params)
            if r.state is not old:
                i, j = robots.index(peer), robots.index(self.robot)
                events.append(TrustEvent(peer, step, old, r.state, agree, disagree,
                                         float(medians[i, j]), int(shared[i, j])))
        return events

    def state_dict(self) -> dict:
        """Plain-JSON checkpoint: {"robot": name, "peers": {peer: {state, bad, good, judged}}}."""
        return {"robot": self.robot,
                "peers": {p: {"state": r.state.value, "bad": r.bad, "good": r.good,
                              "judged": r.judged} for p, r in sorted(self._peers.items())}}

    def load_state_dict(self, state: dict) -> None:
        """Restore a ``state_dict`` of this robot (ValueError on another robot or bad values)."""
        if state.get("robot") != self.robot:
            raise ValueError(f"{self.robot}: checkpoint is of robot {state.get('robot')!r}")
        peers = {}
        for p, rec in state["peers"].items():
            bad, good = int(rec["bad"]), int(rec["good"])
            if bad < 0 or good < 0 or p == self.robot:
                raise ValueError(f"{self.robot}: bad trust record of {p!r}: {rec}")
            peers[p] = _Record(TrustState(rec["state"]), bad, good, bool(rec["judged"]))
        self._peers = peers


def is_trusted(robot: str, trust: Mapping[str, TrustState]) -> bool:
    """True for a TRUSTED robot; a robot absent from ``trust`` (ourselves) is trusted."""
    return trust.get(robot, TrustState.TRUSTED) is TrustState.TRUSTED


def _restricted(m: RobotMap, keep: np.ndarray) -> RobotMap:
    """``m`` with only the landmarks where keep (L,) bool is True."""
    return replace(m, ids=m.ids[keep], positions=m.positions[keep],
                   covariances=m.covariances[keep], first_seen=m.first_seen[keep])


def admissible_maps(maps: Sequence[RobotMap], trust: Mapping[str, TrustState]) -> list[RobotMap]:
    """The maps as they may enter fusion, sorted by robot name.

    trust : robot -> state; one robot may be absent, taken as trusted (the fusing robot).
    EXCLUDED maps are dropped; SUSPECT maps keep only the landmarks some trusted robot has
    (none left: dropped). Raises ValueError when two robots are absent from ``trust`` (a
    peer that was never judged must not pass for trusted).
    """
    absent = sorted(m.robot for m in maps if m.robot not in trust)
    if len(absent) > 1:
        raise ValueError(f"robots {absent} have no trust state (only the fusing robot may lack one)")
    trusted = [m for m in maps if is_trusted(m.robot, trust)]
    if not trusted:
        raise ValueError(f"no trusted map among {sorted(m.robot for m in maps)}")
    vouched = np.unique(np.concatenate([m.ids for m in trusted]))
    out = list(trusted)
    for m in maps:
        if trust.get(m.robot) is TrustState.SUSPECT:
            keep = np.isin(m.ids, vouched)
            if keep.any():
                out.append(_restricted(m, keep))
    return sorted(out, key=lambda m: m.robot)


def admissible(own: RobotMap, peers: Mapping[str, RobotMap],
               trust: Mapping[str, TrustState]) -> dict[str, RobotMap]:
    """The peer maps ``own``'s robot may fuse, by name (see ``admissible_maps``).

    own : our map (always trusted); peers : name -> map; trust : peer -> state, every peer
    named (``PeerTrust.states`` after ``update`` with these peers; else ValueError).
    """
    missing = sorted(set(peers) - set(trust))
    if missing:
        raise ValueError(f"peers {missing} have no trust state")
    maps = admissible_maps([own] + list(peers.values()), {**trust, own.robot: TrustState.TRUSTED})
    return {m.robot: m for m in maps if m.robot != own.robot}


def trust_change(ev: TrustEvent) -> dict:
    """A TrustEvent as a plain record: peer, step, from / to (state values), agree / disagree
    (votes), own_median (median d2 with us, None if we share no landmark), own_shared."""
    med = None if not np.isfinite(ev.own_median) else round(float(ev.own_median), 3)
    return {"peer": ev.peer, "step": int(ev.step), "from": ev.old.value, "to": ev.new.value,
            "agree": int(ev.agree), "disagree": int(ev.disagree), "own_median": med, "own_shared": int(ev.own_shared)}
