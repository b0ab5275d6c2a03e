"""Pulling peers' maps when a push does not come (swarm.node.fusion, swarm.node.link, swarm.node.inbox).

After a router restart Zenoh can stop routing one site's map pushes to the other site
(docs/zenoh-notes.md); a lockstep round then asks the peers for their maps while it waits.
Here: the wait asks after every PULL_AFTER_S missed and returns as soon as the asked-for map
is in; it gives up at wait_peers_s; a map that comes twice (pulled and pushed, or a pulled
full update of a seq that came as a delta) is counted as a duplicate, not as a rejection.
"""
from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

from protocol import keys
from protocol.codec import encode
from protocol.delta import MapEncoder
from swarm.core.fusion.types import RobotMap
from swarm.core.peers import PeerMaps
from swarm.node import fusion as F
from swarm.node.events import PeerMapIn
from swarm.node.inbox import PeerInbox
from swarm.node.status import Counters


def _map(robot: str, n: int = 2, particles: int = 4) -> RobotMap:
    """(L = n landmarks, N = particles) summary with distinct positions [m]."""
    rng = np.random.default_rng(3)
    return RobotMap(robot, np.full(particles, 1 / particles), np.arange(n, dtype=np.int64),
                    rng.normal(size=(n, particles, 2)), np.tile(np.eye(2) * 0.1, (n, 1, 1)), np.zeros(n, np.int64))


def _worker(peers: PeerMaps, wait_s: float, ask) -> F.FusionWorker:
    cfg = SimpleNamespace(robot="r1", wait_peers_s=wait_s)
    return F.FusionWorker(cfg, SimpleNamespace(peers=peers), publish=None, stop=threading.Event(), ask=ask)


@pytest.fixture
def fast_pull(monkeypatch):
    monkeypatch.setattr(F, "PULL_AFTER_S", 0.05)


def test_a_missing_map_is_asked_for_and_the_wait_ends_when_it_comes(fast_pull):
    peers = PeerMaps("r1")
    peers.set_alive("r2", True)
    asked = []

    def ask():  # the reply of the pull: r2's map of step 40
        asked.append(time.monotonic())
        peers.put("r2", 40, _map("r2"))

    t0 = time.monotonic()
    assert _worker(peers, 5.0, ask)._wait_or_ask(40, None)
    assert len(asked) == 1 and asked[0] - t0 >= 0.05 and time.monotonic() - t0 < 1.0


def test_no_ask_when_the_push_is_in_time_and_a_bounded_wait_without_reply(fast_pull):
    peers = PeerMaps("r1")
    peers.set_alive("r2", True)
    peers.put("r2", 40, _map("r2"))
    asked = []
    assert _worker(peers, 5.0, lambda: asked.append(1))._wait_or_ask(40, None) and asked == []
    t0 = time.monotonic()
    assert not _worker(peers, 0.5, lambda: asked.append(1))._wait_or_ask(80, None)  # nobody answers
    waited = time.monotonic() - t0
    assert 0.45 <= waited < 1.5 and 5 <= len(asked) <= 10, (waited, len(asked))


def test_a_map_that_comes_twice_is_a_duplicate_not_a_rejection():
    scenario = SimpleNamespace(comm_range=None, robot_ids=lambda: ["r1", "r2"])
    cfg = SimpleNamespace(robot="r2", swarm="s1", scenario=scenario, core=SimpleNamespace(known_starts=True))
    got, counters = [], Counters("r2")
    inbox = PeerInbox(cfg, SimpleNamespace(on_peer_map=lambda *a: got.append(a)), counters)
    enc, key = MapEncoder("r1", 7), keys.map_summary("s1", "r1")
    first = enc.encode(_map("r1"), 40, 0, 1.0, np.zeros(3))
    moved = _map("r1")
    moved.positions[1] += 1.0
    second = enc.encode(moved, 80, 1, 2.0, np.zeros(3))
    assert first.sent is first.full and second.sent is not second.full  # seq 1 pushed as a delta
    for out in (first, second):
        inbox.take_map(PeerMapIn(key, encode(out.sent)))
    inbox.take_map(PeerMapIn(key, encode(second.full)))  # the pull's reply: seq 1 again, as a full update
    inbox.take_map(PeerMapIn(key, encode(second.sent)))  # and the push once more
    assert [a[1] for a in got] == [40, 80] and inbox.duplicates == 2
    assert sum(counters.rejected.values()) == 0, counters.rejected
