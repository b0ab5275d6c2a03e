"""Membership from evidence, live (issue 18, item 4): a liveliness token alone makes no peer.

World + r1, r2 of a three-robot scenario as processes on loopback, paced 2x real time; r3
never starts. A hostile session declares ``alive/robot/r3`` (a robot of the run that never
sends a map: the world starts on it, as a token is all the world waits for) and
``alive/robot/r9`` (not a robot of the run). Asserted against the live processes:

- every robot sees r3's token and lists it ``unverified``; no Status sampled during the run
  lists r3 or r9 in ``peers_alive``, and r9 appears nowhere in the robots' Status;
- a cold ``cslam status`` completes (rc 0) without waiting its timeout for them and shows
  both as ``unverified``;
- once the tokens are withdrawn, r3 is forgotten (not in ``extra.lost``, no map age) and a
  cold status has no row for either.
"""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench import harness as H  # noqa: E402
from bench import harness_zenoh as HZ  # noqa: E402
from protocol import keys  # noqa: E402

STATUS_TIMEOUT_S = 4.0


def _listed(robots: dict, field: str) -> set[str]:
    """Every robot id in the robots' ``extra[field]`` (comma-separated)."""
    return {p for st in robots.values() for p in str(st.extra.get(field, "")).split(",") if p}


@pytest.mark.slow
def test_tokens_alone_stay_unverified_and_are_forgotten(tmp_path):
    sc = H.scenario_file(tmp_path / "three.json", "swarm-8", robots=3, steps=4000)
    sw = HZ.Swarm(tmp_path / "logs", str(sc), ["r1", "r2"], pace="2", linger=2)
    seen_alive: set[str] = set()
    try:
        sw.start()
        with sw.client() as c:
            live = c.session.liveliness()
            tokens = [live.declare_token(keys.alive(sw.swarm, r)) for r in ("r3", "r9")]

            def unverified_everywhere() -> bool:
                _, robots = c.statuses()
                seen_alive.update(p for st in robots.values() for p in st.peers_alive)
                return set(robots) >= {"r1", "r2"} and all(
                    "r3" in str(robots[r].extra.get("unverified", "")).split(",") for r in ("r1", "r2"))
            H.poll(unverified_everywhere, 60, "both robots to list r3 unverified", 0.2, sw.check_alive)
            sw.wait_running(c, 80)  # a few fusion rounds with the tokens there
            _, robots = c.statuses()
            seen_alive.update(p for st in robots.values() for p in st.peers_alive)
            assert "r9" not in _listed(robots, "unverified") | _listed(robots, "lost")

            doc, wall, rc = H.cold_status(sw.world_ep, sw.swarm, timeout=STATUS_TIMEOUT_S)
            assert rc == 0 and doc is not None, (rc, doc)
            assert doc["complete"] and doc["missing"] == [], doc
            assert doc["unverified"] == ["r3", "r9"], doc["unverified"]
            assert {r["id"]: r["state"] for r in doc["robots"]} == {
                "r1": "answered", "r2": "answered", "r3": "unverified", "r9": "unverified"}
            assert wall < STATUS_TIMEOUT_S, f"status waited {wall:.1f} s for unverified tokens"

            for t in tokens:
                t.undeclare()

            def forgotten() -> bool:
                _, robots = c.statuses()
                seen_alive.update(p for st in robots.values() for p in st.peers_alive)
                return set(robots) >= {"r1", "r2"} and not (
                    {"r3", "r9"} & (_listed(robots, "unverified") | _listed(robots, "lost")
                                    | {p for st in robots.values() for p in st.peer_map_age_s}))
            H.poll(forgotten, 30, "r3 forgotten once its token went", 0.2, sw.check_alive)
            doc, _, rc = H.cold_status(sw.world_ep, sw.swarm, timeout=STATUS_TIMEOUT_S)
            assert rc == 0 and doc is not None, (rc, doc)
            assert sorted(r["id"] for r in doc["robots"]) == ["r1", "r2"], doc["robots"]
    finally:
        sw.close()
    assert not {"r3", "r9"} & seen_alive, seen_alive
