"""One fusion round of one robot: its own map and its peers' maps -> a fused map per rule.

The maps take part in robot-name order (the robot's own among them), so every robot
holding the same inputs computes the same fused map, whichever robot it is; maps
without landmarks take no part (unless all are empty: then the robot's own alone).
With ``Association.NN`` the landmarks are first matched across robots
(``swarm.core.fusion.association``) and the fused clusters are given the true id most of
their members carry, for evaluation (in simulation local ids are the true ids).

A round is two steps: ``prepare`` (order, drop empty maps, associate) and ``fuse_prepared``
(the rules). Only ``robust`` and ``ddf`` depend on who fuses: given the fusing robot's peer trust
(``swarm.core.fusion.trust``), robust fuses what that robot may admit and ddf only the marginals
of the peers it trusts; the paper's rules do not.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Hashable, Mapping, Sequence, TypeVar

import numpy as np

from swarm.core.fusion.association import Association, associate, association_scores
from swarm.core.fusion.rules import RULES, robust
from swarm.core.fusion.stack import Stack, stack_maps
from swarm.core.fusion.ddf import ddf
from swarm.core.fusion.trust import TrustState
from swarm.core.fusion.types import FusedMap, FusionParams, RobotMap

T = TypeVar("T")
TRUST_RULES = ("robust", "ddf")  # the rules that take the fusing robot's peer trust
PARTICLE_RULES = ("mp", "tmp")  # the rules that read the particles (the others: local estimates)


@dataclass(frozen=True)
class Prepared:
    """A round's maps as the rules take them. labels : {(robot, local id): cluster} (NN) or
    None (ids); scores : the association's scores (NN, >= 2 maps) or None."""

    maps: list[RobotMap]
    labels: dict | None
    scores: dict | None
    _memo: dict = field(default_factory=dict, compare=False, repr=False)

    def once(self, key: Hashable, make: Callable[[], T]) -> T:
        """``make()`` computed once for the round: every rule and every robot holding this round
        (the in-process memo shares it) gets the same value. key names what make computes from
        ``maps`` alone; the value is shared, so callers must not change it."""
        if key not in self._memo:
            self._memo[key] = make()
        return self._memo[key]

    def stack(self, with_particles: bool) -> Stack:
        """``stack_maps(maps, with_particles)`` once for the round (one with particles serves the
        rules that need none)."""
        if ("stack", True) in self._memo:
            return self._memo[("stack", True)]
        return self.once(("stack", with_particles), lambda: stack_maps(self.maps, with_particles=with_particles))

    def split(self, robot: str) -> tuple[RobotMap | None, dict[str, RobotMap]]:
        """(``robot``'s map or None if it took no part, the other maps by robot name)."""
        own = next((m for m in self.maps if m.robot == robot), None)
        return own, {m.robot: m for m in self.maps if m.robot != robot}


def prepare(own: RobotMap, peers: Mapping[str, RobotMap], association: Association = Association.ID) -> Prepared:
    """Order the maps by robot name, drop empty ones (all empty: ``own`` alone), associate (NN)."""
    maps = sorted([own, *peers.values()], key=lambda m: m.robot)
    maps = [m for m in maps if len(m.ids)] or [own]
    if association is Association.ID:
        return Prepared(maps, None, None)
    maps, labels = associate(maps, mode=association)
    return Prepared(maps, labels, association_scores(labels) if len(maps) > 1 else None)


def fuse_prepared(p: Prepared, methods: Sequence[str], params: FusionParams,
                  trust: Mapping[str, TrustState] | None = None) -> dict[str, FusedMap]:
    """method -> FusedMap of a prepared round; ``trust`` (the fusing robot's peer states) goes to
    the rules of ``TRUST_RULES``, None = without trust."""
    if not methods:
        return {}
    out, stack = {}, p.stack(any(m in PARTICLE_RULES for m in methods))
    for m in methods:
        if m == "robust" and trust is not None:
            fused = _robust_once(p, params, trust, stack)
        elif m == "ddf" and trust is not None:  # the trusted robots' marginals only (a suspect's too is dropped)
            fused = ddf(p.maps, params, trust=trust)
        else:
            fused = RULES[m](p.maps, params, stack=stack)
        out[m] = fused if p.labels is None else relabel_to_truth(fused, p.labels)
    return out


def _robust_once(p: Prepared, params: FusionParams, trust: Mapping[str, TrustState], stack: Stack) -> FusedMap:
    """``robust`` with trust, shared by the robots that judge the round's robots alike (the one
    robot absent from ``trust``, the fuser, counts as trusted, as ``robust`` takes it)."""
    judged = [trust.get(m.robot) for m in p.maps]
    if judged.count(None) > 1:  # robust raises on it
        return robust(p.maps, params, trust, stack=stack)
    key = ("robust", params, tuple(TrustState.TRUSTED if j is None else j for j in judged))
    return p.once(key, lambda: robust(p.maps, params, trust, stack=stack))


def fuse_maps(own: RobotMap, peers: Mapping[str, RobotMap], methods: Sequence[str], params: FusionParams,
              association: Association = Association.ID) -> tuple[dict[str, FusedMap], dict | None]:
    """Fuse ``own`` with ``peers`` with each method, without trust; (method -> FusedMap, scores or None)."""
    p = prepare(own, peers, association)
    return fuse_prepared(p, methods, params), p.scores


def relabel_to_truth(fused: FusedMap, labels: dict[tuple[str, int], int]) -> FusedMap:
    """Give each fused cluster label the true id most of its members carry (for evaluation).

    labels : {(robot, local id): cluster label}; in simulation local ids are true ids.
    """
    votes: dict[int, dict[int, int]] = {}
    for (_, local_id), label in labels.items():
        votes.setdefault(label, {}).setdefault(local_id, 0)
        votes[label][local_id] += 1
    truth = np.array([max(votes[int(lab)].items(), key=lambda kv: kv[1])[0] for lab in fused.ids])
    order = np.argsort(truth, kind="stable")
    return FusedMap(truth[order], fused.positions[order], fused.robots, fused.weights[order],
                    fused.iterations[order])
