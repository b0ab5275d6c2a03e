"""One stack and one robust fusion per round, shared by the round's rules and robots (``Prepared``):
the shared results equal each rule run on its own, bit for bit; robots that judge the round's
robots differently do not share robust; the trust evidence made once equals each robot's own.
Synthetic maps from test_trust.py.
"""
from __future__ import annotations

import numpy as np

from swarm.core.fusion.evidence import pair_medians
from swarm.core.fusion.fuse import fuse_prepared, prepare
from swarm.core.fusion.rules import RULES, FusionParams, robust
from swarm.core.fusion.trust import PeerTrust, TrustState
from test_trust import world

T, S, E = TrustState.TRUSTED, TrustState.SUSPECT, TrustState.EXCLUDED
P = FusionParams()


def assert_same(a, b):
    """Two FusedMaps equal bit for bit."""
    for field in ("ids", "positions", "weights", "iterations"):
        assert np.array_equal(getattr(a, field), getattr(b, field)), field
    assert a.robots == b.robots


def round_of(seed, shifts=None):
    """A prepared round of five robots' maps (own = "a")."""
    _, maps = world(np.random.default_rng(seed), robots=("a", "b", "c", "d", "e"), shifts=shifts)
    return maps, prepare(maps["a"], {r: m for r, m in maps.items() if r != "a"})


def test_rules_sharing_the_round_stack_equal_each_rule_alone():
    maps, prep = round_of(31)
    got = fuse_prepared(prep, list(RULES), P)
    assert len(prep._memo) == 1  # one stack (with particles) served all six rules
    for name, rule in RULES.items():
        assert_same(got[name], rule(list(maps.values()), P))


def test_robust_is_shared_only_between_robots_that_judge_alike():
    maps, prep = round_of(32, shifts={"c": (5.0, 0.0)})
    every = list(maps.values())
    judged = {"a": {"b": T, "c": S, "d": T, "e": T},  # a fuses; c suspect
              "b": {"a": T, "c": S, "d": T, "e": T},  # judges alike: shares a's result
              "d": {"a": T, "b": T, "c": E, "e": T}}  # c excluded: its own result
    got = {r: fuse_prepared(prep, ["robust"], P, trust)["robust"] for r, trust in judged.items()}
    for r, trust in judged.items():
        assert_same(got[r], robust(every, P, trust))
    assert got["b"] is got["a"] and got["d"] is not got["a"]
    c = got["d"].robots.index("c")  # the excluded map is out (weight 0), not a's result reused
    assert not got["d"].weights[:, c].any() and got["a"].weights[:, got["a"].robots.index("c")].any()


def test_trust_update_with_the_round_evidence_equals_its_own():
    maps, prep = round_of(33, shifts={"e": (4.0, -3.0)})
    evidence = pair_medians(prep.maps, PeerTrust("a").params, prep.stack(False))
    for robot in ("a", "c"):
        own, peers = prep.split(robot)
        alone, shared = PeerTrust(robot), PeerTrust(robot)
        for k in range(6):
            assert alone.update(own, peers, 40 * k) == shared.update(own, peers, 40 * k, evidence)
        assert alone.states == shared.states and shared.states["e" if robot != "e" else "a"] is E
