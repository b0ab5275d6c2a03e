"""Pure node state: in-order frame delivery with gaps, peers' latest maps, fusion inputs."""
from __future__ import annotations

import threading

import numpy as np

from swarm.fusion.types import FusionParams, RobotMap
from swarm.node.fusion import fuse_round
from swarm.node.state import PEER_HISTORY, FrameSequencer, PeerMaps


def _map(robot: str, ids, rng) -> RobotMap:
    n, ids = 20, np.asarray(ids, np.int64)
    return RobotMap(robot, np.full(n, 1 / n), ids, rng.normal(size=(len(ids), n, 2)).astype(np.float32),
                    np.tile(np.eye(2, dtype=np.float32), (len(ids), 1, 1)), np.full(len(ids), 4))


def test_sequencer_orders_buffers_and_reports_gaps():
    seq = FrameSequencer()
    assert seq.push(3, "c") and seq.pop_ready() == [] and seq.gap() == (1, 2)
    assert seq.push(1, "a") and seq.pop_ready() == ["a"] and seq.gap() == (2, 2)
    assert not seq.push(1, "a again")  # already applied
    assert seq.push(2, "b") and seq.pop_ready() == ["b", "c"]
    assert seq.gap() is None and seq.next_step == 4 and seq.newest == 3
    assert seq.push(4, "d") and not seq.push(4, "dup")


def test_peer_maps_latest_per_step_and_liveliness():
    rng = np.random.default_rng(0)
    peers = PeerMaps("r1")
    for r in ("r1", "r2", "r3"):
        peers.set_alive(r, True)
    peers.put("r1", 40, _map("r1", [0], rng))  # own: ignored
    for k in range(40, 40 * (PEER_HISTORY + 3), 40):
        peers.put("r2", k, _map("r2", [0, 1], rng))
    assert peers.peers() == ["r2", "r3"]
    assert set(peers.at(1000)) == {"r2"} and peers.newest_step("r2") == 40 * (PEER_HISTORY + 2)
    assert peers.at(39) == {}
    assert not peers.wait_for(80, timeout=0.05)  # r3 has sent nothing
    peers.set_alive("r3", False)
    assert peers.wait_for(80, timeout=0.05)
    t = threading.Timer(0.05, lambda: peers.put("r2", 10_000, _map("r2", [1], rng)))
    t.start()
    assert peers.wait_for(10_000, timeout=5.0)
    t.join()


def test_fuse_round_skips_empty_maps_and_orders_peers():
    rng = np.random.default_rng(1)
    own, a, b = _map("r1", [0, 1], rng), _map("r2", [1, 2], rng), _map("r3", [], rng)
    fused = fuse_round(own, {"r3": b, "r2": a}, ("mp", "tmp"), FusionParams())
    for f in fused.values():
        assert list(f.ids) == [0, 1, 2] and tuple(f.robots) == ("r1", "r2")
    alone = fuse_round(_map("r1", [], rng), {}, ("mp",), FusionParams())
    assert len(alone["mp"].ids) == 0
