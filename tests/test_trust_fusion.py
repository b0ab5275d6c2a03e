"""Peer trust (issue 17), what it lets into fusion: ``admissible``, ``robust(trust=...)``;
and the drift / rotate faults with their scenario keys. Synthetic maps from test_trust.py.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from sim.builtins import builtin
from sim.scenario import ScenarioError, scenario_from_dict, scenario_to_dict
from swarm.core.faults import Fault, FaultKind, corrupt
from swarm.core.fusion import baselines
from swarm.core.fusion.rules import RULES, FusionParams, robust
from swarm.core.fusion.trust import PeerTrust, TrustState, admissible
from swarm.core.fusion.types import RobotMap, local_estimates
from test_trust import robot_map, world

T, S, E = TrustState.TRUSTED, TrustState.SUSPECT, TrustState.EXCLUDED


def test_admissible_drops_excluded_and_what_only_a_suspect_saw():
    rng = np.random.default_rng(16)
    truth = rng.uniform(0.0, 100.0, (12, 2))
    own = robot_map(rng, "a", range(0, 4), truth)
    peers = {"b": robot_map(rng, "b", range(3, 8), truth),
             "c": robot_map(rng, "c", [1, 2, 7, 8, 9], truth),
             "d": robot_map(rng, "d", range(0, 12), truth)}
    got = admissible(own, peers, {"b": T, "c": S, "d": E})
    assert sorted(got) == ["b", "c"] and got["b"] is peers["b"]
    assert list(got["c"].ids) == [1, 2, 7]  # 8 and 9 only the suspect has
    np.testing.assert_array_equal(got["c"].positions, peers["c"].positions[:3])
    assert admissible(own, peers, {"b": T, "c": T, "d": T}) == peers
    with pytest.raises(ValueError, match="'d'"):
        admissible(own, peers, {"b": T, "c": T})  # an unjudged peer never passes for trusted
    with pytest.raises(ValueError, match="no trust state"):
        robust([own, *peers.values()], FusionParams(), trust={"b": T, "c": T})


def test_robust_without_trust_or_all_trusted_is_todays_rule():
    rng = np.random.default_rng(17)
    _, maps = world(rng, robots=("a", "b", "c", "d", "e"), shifts={"c": (5.0, 0.0)})
    ms, p = list(maps.values()), FusionParams()
    expected = baselines.robust(ms, p)
    for got in (robust(ms, p), RULES["robust"](ms, p), robust(ms, p, trust={r: T for r in maps})):
        np.testing.assert_array_equal(got.positions, expected.positions)
        np.testing.assert_array_equal(got.weights, expected.weights)


def test_robust_with_trust_keeps_an_excluded_map_out_entirely():
    rng = np.random.default_rng(18)
    _, maps = world(rng, shifts={"c": (5.0, 0.0)})
    rest = [m for r, m in maps.items() if r != "c"]
    got = robust(list(maps.values()), FusionParams(), trust={"b": T, "c": E, "d": T})
    expected = baselines.robust(rest, FusionParams())
    np.testing.assert_array_equal(got.ids, expected.ids)
    np.testing.assert_allclose(got.positions, expected.positions, atol=1e-12)
    assert got.robots == ("a", "b", "c", "d") and not got.weights[:, 2].any()  # c named, with weight 0


def test_robust_with_a_suspect_never_overrides_the_trusted_robots():
    """Own + a suspect that saw the landmark first: robust takes the suspect's value (time
    weights), robust(trust) keeps ours; with >= 2 trusted robots the vote cuts the suspect."""
    rng = np.random.default_rng(19)
    truth = np.array([[10.0, 0.0], [50.0, 50.0]])
    own = robot_map(rng, "a", [0, 1], truth, first_seen=[3000, 3000])
    bad = robot_map(rng, "s", [0, 1], truth, shift=(5.0, 0.0), first_seen=[0, 0])
    b = robot_map(rng, "b", [1], truth, first_seen=[3000])
    p = FusionParams()
    plain = robust([own, bad, b], p)
    got = robust([own, bad, b], p, trust={"s": S, "b": T})
    assert plain.weights[0, 2] > 0.9  # robots (a, b, s): the suspect dominates landmark 0
    np.testing.assert_allclose(got.positions[0], local_estimates(own)[0], atol=1e-12)
    np.testing.assert_array_equal(got.weights[1] > 0, [True, True, False])


def test_two_suspects_that_agree_cannot_outvote_the_trusted_robots():
    rng = np.random.default_rng(21)
    truth = np.array([[20.0, 30.0]])
    a, b = (robot_map(rng, r, [0], truth, first_seen=[1000]) for r in ("a", "b"))
    s1, s2 = (robot_map(rng, r, [0], truth, shift=(6.0, 0.0), first_seen=[0]) for r in ("s1", "s2"))
    plain = robust([a, b, s1, s2], FusionParams())
    got = robust([a, b, s1, s2], FusionParams(), trust={"b": T, "s1": S, "s2": S})
    assert plain.weights[0, 2:].sum() > 0.9  # 2 against 2: nobody cut, the earlier pair wins
    np.testing.assert_array_equal(got.weights[0] > 0, [True, True, False, False])
    np.testing.assert_allclose(got.positions[0], (local_estimates(a)[0] + local_estimates(b)[0]) / 2)


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("states", [(T, S, S, E, T), (S, T, T, S, E)])
def test_robust_with_trust_invariants_on_random_scenes(seed, states):
    """Excluded maps take no part; every landmark has a trusted robot; the trusted robots
    kept are exactly those robust keeps on the trusted maps alone (suspects do not sway the
    vote); a suspect counts only where >= 2 trusted robots are kept (c, e shifted)."""
    rng = np.random.default_rng(300 + seed)
    names = ("a", "b", "c", "d", "e", "f")
    _, maps = world(rng, robots=names, seen=0.5, shifts={"c": (4.0, 1.0), "e": (-3.0, 0.0)})
    trust = dict(zip(names[1:], states))
    fused = robust(list(maps.values()), FusionParams(), trust=trust)
    excluded = np.array([trust.get(r, T) is E for r in fused.robots])
    assert fused.robots == names and not fused.weights[:, excluded].any()  # every robot named, excluded at 0
    trusted = np.array([trust.get(r, T) is T for r in fused.robots])
    suspect = np.array([trust.get(r, T) is S for r in fused.robots])
    used = fused.weights > 0
    seen = np.array([[lid in maps[r].ids for r in fused.robots] for lid in fused.ids])
    assert np.all((seen & trusted).sum(axis=1) >= 1) and np.any(used[:, suspect])
    alone = baselines.robust([m for r, m in maps.items() if trust.get(r, T) is T], FusionParams())
    np.testing.assert_array_equal(alone.ids, fused.ids)
    np.testing.assert_array_equal(alone.weights > 0, used[:, trusted])
    assert not np.any(used[used[:, trusted].sum(axis=1) < 2][:, suspect])
    np.testing.assert_allclose(fused.weights.sum(axis=1), 1.0)


def test_an_empty_own_map_adopts_only_trusted_peers():
    rng = np.random.default_rng(22)
    truth = rng.uniform(0.0, 100.0, (5, 2))
    empty = RobotMap("a", np.ones(2) / 2, np.zeros(0, np.int64), np.zeros((0, 2, 2), np.float32),
                     np.zeros((0, 2, 2)), np.zeros(0, np.int64))
    b = robot_map(rng, "b", range(5), truth)
    assert PeerTrust("a").update(empty, {"b": b}, 0) == []
    assert [robust([empty, b], FusionParams(), trust={"b": st}).ids.size for st in (T, S, E)] == [5, 0, 0]


def test_drift_and_rotate_faults():
    rng = np.random.default_rng(20)
    truth = rng.uniform(0.0, 100.0, (5, 2))
    m = robot_map(rng, "r1", range(5), truth)
    drift = Fault("r1", FaultKind.DRIFT, vx=1e-3, vy=-2e-3, from_step=100)
    for step, moved in ((100, 0.0), (600, 0.5)):
        d = corrupt(m, drift, truth, rng, step=step)
        np.testing.assert_allclose(local_estimates(d) - local_estimates(m), [[moved, -2 * moved]] * 5,
                                   atol=1e-4)
    with pytest.raises(ValueError):
        corrupt(m, drift, truth, rng)
    rot = corrupt(m, Fault("r1", "rotate", angle=np.pi / 2, cx=10.0, cy=20.0), truth, rng)
    before, after = local_estimates(m) - [10.0, 20.0], local_estimates(rot) - [10.0, 20.0]
    np.testing.assert_allclose(after, np.stack([-before[:, 1], before[:, 0]], axis=1), atol=1e-3)
    np.testing.assert_allclose(rot.covariances, m.covariances, atol=1e-9)  # isotropic stays


def test_scenario_keys_of_drift_and_rotate():
    d = scenario_to_dict(builtin("swarm-5"))
    d["faults"] = [{"robot": "r2", "kind": "drift", "vx": 1e-3, "vy": 0, "from_step": 500},
                   {"robot": "r4", "kind": "rotate", "angle": 0.1, "cx": 1, "cy": 2}]
    sc = scenario_from_dict(d)
    assert sc.faults == (Fault("r2", FaultKind.DRIFT, vx=1e-3, from_step=500),
                         Fault("r4", FaultKind.ROTATE, angle=0.1, cx=1.0, cy=2.0))
    assert scenario_from_dict(json.loads(json.dumps(scenario_to_dict(sc)))).faults == sc.faults
    for bad, word in (({"robot": "r2", "kind": "drift", "dx": 1}, "'dx'"),
                      ({"robot": "r2", "kind": "rotate", "sigma": 1}, "'sigma'"),
                      ({"robot": "r2", "kind": "spin"}, "rotate")):
        with pytest.raises(ScenarioError, match=word):
            scenario_from_dict(dict(d, faults=[bad]))
    two = builtin("byzantine-2of5")
    assert [(f.robot, f.kind) for f in two.faults] == [("r3", FaultKind.OFFSET), ("r5", FaultKind.ROTATE)]
