"""Two sites behind Zenoh routers (``cslam router``), in network namespaces.

Topology (own namespaces, unique names per run, deleted in ``finally``)::

    ns A: world, r1, r2 (127.0.0.1) -- router A (127.0.0.1:7450 | 10.232.0.1:7449)
          ==veth== router B (10.232.0.2:7449 | 127.0.0.1:7450) -- r3, r4 (127.0.0.1) :ns B

Each site's nodes listen on the site's loopback only and connect to nothing but their
site's router (``-e tcp/127.0.0.1:7450``); gossip through the router makes each site a
full mesh, and no node but a router can reach the other site. The routers connect to
each other over the veth pair. Multicast scouting off, lease 2 s, lockstep. The test
process reads the swarm through probes run in site B (``tests/multisite_support.py``):
a client of router B, so every status and result below crossed the routers.

Asserted:
- every robot's ``peers_alive`` (its status queryable, read from site B) lists the 3
  others; each router's status lists the other router as its only router, its site's
  nodes as its peers (A: world, r1, r2; B: r3, r4) and router B sees all 4 robots' tokens;
- the run completes and equals ``cslam simulate`` for the scenario and seed: local maps
  bit for bit, fused maps within 1e-6 m (as tests/test_swarm_nodes.py checks ``cslam up``);
- router B killed (SIGKILL) mid-run (read through router A in site A and robot r3 in site
  B, whose clients outlive router B): within LEASE + 3 s each site sees only itself
  (measured 0.2-0.3 s: a killed process's links reset at once); router B started again on
  the same endpoints: within HEAL_S of its first log line every robot lists the 3 others
  again (measured 0.2-0.7 s), the run completes (site A's map pushes may stay unrouted to
  B after the restart; the robots' lockstep wait asks for the maps, docs/zenoh-notes.md:
  without that ask this timed out in 8 of 9 runs) and the local maps still equal simulate's
  bit for bit. The fused maps are only printed against simulate's: site A fused without B
  during the cut, and only the last round's inputs are the same (measured: equal, 0 m).
The first test runs twice: on tcp/, and secured (``--secure``: ``cslam certs`` material with
routers A and B, every node, router and probe on tls/ with mutual TLS, user/password and the
ACL; routers hold the forwarding rights of protocol/acl.py, so the world's frames, every
robot's maps, statuses and results, and the probes' queries all cross both routers' ACLs).
Skips (with the reason) if not root or namespaces cannot be made.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench import harness as H  # noqa: E402
from multisite_support import EVERYONE, SITES, TwoSites, Watch, results  # noqa: E402
from netns_support import can_make_namespaces  # noqa: E402

LEASE_S = H.LEASE_MS / 1000
START_S = 180  # processes start slowly on a loaded 2-core machine (10-100 s at load 30-40)
SPLIT_S = LEASE_S + 3.0  # router B killed -> each site sees only itself (a SIGKILL resets at once)
HEAL_S = 20.0  # router B back -> every robot sees the 3 others again


def _require_router_command() -> None:
    from swarm.cli.main import COMMANDS

    assert "router" in COMMANDS, "`cslam router` is not registered in swarm.cli.main.COMMANDS"


def _sees(w: Watch, expected: dict[str, set[str]]) -> bool:
    st = w.last()
    return st is not None and all(r in st["robots"] and set(st["robots"][r]["peers_alive"]) == peers
                                  for r, peers in expected.items())


def _full_mesh() -> dict[str, set[str]]:
    return {r: EVERYONE - {r} for r in EVERYONE}


def _done(w: Watch, steps: int) -> bool:
    st = w.last()
    return st is not None and set(st["robots"]) >= EVERYONE and all(
        st["robots"][r]["done"] and st["robots"][r]["step"] == steps for r in EVERYONE)


def _simulated(sc_path: Path, seed: int):
    from sim.builtins import load
    from swarm.run.simulate import simulate

    return simulate(load(str(sc_path)), seed, ["mp", "tmp"])


def _assert_equal_maps(got: dict, res, fused: bool) -> None:
    for rid, m in res.final_local.items():
        assert np.array_equal(got[f"local_{rid}_ids"], m.ids), rid
        assert np.array_equal(got[f"local_{rid}_xy"], m.xy), rid  # bit for bit
    if not fused:
        return
    for method, per in res.final_fused.items():
        assert set(per) == EVERYONE, (method, sorted(per))
        for rid, f in per.items():
            assert np.array_equal(got[f"fused_{method}_{rid}_ids"], f.ids), (method, rid)
            np.testing.assert_allclose(got[f"fused_{method}_{rid}_xy"], f.positions, rtol=0, atol=1e-6)


def _fused_gap(got: dict, res) -> str:
    """How far the fused maps are from simulate's (printed: informative after a cut)."""
    gaps = []
    for method, per in res.final_fused.items():
        for rid, f in per.items():
            xy = got.get(f"fused_{method}_{rid}_xy")
            if xy is None or not np.array_equal(got[f"fused_{method}_{rid}_ids"], f.ids):
                return f"{method} {rid}: other landmarks"
            gaps.append(float(np.max(np.abs(xy - f.positions), initial=0.0)))
    return f"max {max(gaps, default=0.0):.3g} m"


def _setup(tmp_path: Path, steps: int, secure: bool = False) -> TwoSites:
    reason = can_make_namespaces()
    if reason:
        pytest.skip(reason)
    _require_router_command()
    return TwoSites(tmp_path, steps, start_s=START_S, secure=secure)


def _routers_linked(w: Watch) -> bool:
    """Both routers answer, linked to each other only; A routes for 3 peers (world, r1, r2), B for 2."""
    st = w.last()
    rt = (st or {}).get("routers", {})
    return set(rt) == {"A", "B"} and rt["A"]["routers"] == [rt["B"]["zid"]] and \
        rt["B"]["routers"] == [rt["A"]["zid"]] and len(rt["A"]["peers"]) == 3 and len(rt["B"]["peers"]) == 2 \
        and set(rt["B"]["robots_alive"]) == EVERYONE


@pytest.mark.slow
@pytest.mark.parametrize("secure", [False, True], ids=["tcp", "secure"])
def test_two_sites_fuse_as_one_swarm(tmp_path, secure):
    steps = 300
    sw = _setup(tmp_path, steps, secure)
    w = None
    try:
        sw.start()
        w = Watch(sw.net.ns["B"], sw.site_ep, sw.swarm, tmp_path / "watch.log", secure=sw.secure)
        t0 = time.monotonic()
        H.poll(lambda: _sees(w, _full_mesh()), START_S, "every robot to see the 3 others across sites", 0.1, sw.check)
        print(f"full mesh across sites {time.monotonic() - t0:.1f} s after the watch started")
        H.poll(lambda: _routers_linked(w), 10, "the routers linked to each other, each with its site's peers",
               0.1, sw.check)
        H.poll(lambda: _done(w, steps), 120, "the run to complete", 0.2, sw.check)
        got = results(sw.net.ns["B"], sw.site_ep, sw.swarm, sorted(EVERYONE), tmp_path / "maps.npz",
                      secure=sw.secure)
        sw.check()
    finally:
        if w is not None:
            w.close()
        sw.close()
    _assert_equal_maps(got, _simulated(sw.scenario, sw.seed), fused=True)
    for n in sw.nodes.values():
        assert "Traceback" not in n.text(), f"{n.name}:\n{n.text()[-3000:]}"
        assert not secure or ("--secure" in n.argv and not any(a.startswith("tcp/") for a in n.argv)), n.argv


@pytest.mark.slow
def test_router_killed_and_restarted_heals(tmp_path):
    steps = 600
    sw = _setup(tmp_path, steps)
    watches: list[Watch] = []
    try:
        sw.start()
        # site A through its router, site B through robot r3 (peers route for their clients): both
        # watches outlive router B
        wa = Watch(sw.net.ns["A"], sw.site_ep, sw.swarm, tmp_path / "watchA.log")
        wb = Watch(sw.net.ns["B"], sw.robot_ep("r3"), sw.swarm, tmp_path / "watchB.log")
        watches += [wa, wb]
        both = lambda expected: _sees(wa, expected) and _sees(wb, expected)  # noqa: E731
        H.poll(lambda: both(_full_mesh()), START_S, "every robot to see the 3 others across sites", 0.1, sw.check)
        H.poll(lambda: min(s["step"] for s in wb.last()["robots"].values()) >= 80, 60, "step 80", 0.1, sw.check)

        t_kill = time.monotonic()
        sw.kill("routerB")
        split = {r: set(rs) - {r} for rs in SITES.values() for r in rs}
        H.poll(lambda: _sees(wa, {r: split[r] for r in SITES["A"]}) and _sees(wb, {r: split[r] for r in SITES["B"]}),
               SPLIT_S, "each site to see only itself", 0.1, sw.check)
        t_split = time.monotonic()

        sw.start_router("B", append=True)
        H.poll(lambda: sw.nodes["routerB"].text().count("routing swarm") == 2, START_S, "router B to start again",
               0.1, sw.check)
        t_up = time.monotonic()
        H.poll(lambda: both(_full_mesh()), HEAL_S, "the full mesh again after router B's restart", 0.1, sw.check)
        t_heal = time.monotonic()
        print(f"sites split {t_split - t_kill:.2f} s after router B was killed; router B routing again "
              f"{t_up - t_split:.1f} s after its restart; full mesh {t_heal - t_up:.2f} s after that")
        H.poll(lambda: _done(wb, steps) and _done(wa, steps), 120, "the run to complete after the heal", 0.2, sw.check)
        got = results(sw.net.ns["B"], sw.site_ep, sw.swarm, sorted(EVERYONE), tmp_path / "maps.npz")
        sw.check()
    finally:
        for w in watches:
            w.close()
        sw.close()
    res = _simulated(sw.scenario, sw.seed)
    _assert_equal_maps(got, res, fused=False)
    print(f"fused maps after the cut vs simulate: {_fused_gap(got, res)}")
    for n in sw.nodes.values():
        assert "Traceback" not in n.text(), f"{n.name}:\n{n.text()[-3000:]}"
