"""Pure node state: in-order frame delivery with gaps, peers' latest maps, fusion inputs."""
from __future__ import annotations

import threading

import numpy as np

from swarm.core.fusion.types import FusionParams, RobotMap
from swarm.core.fusion.fuse import fuse_maps
from swarm.core.peers import PEER_HISTORY, PeerMaps
from swarm.node.state import FrameSequencer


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


def test_fuse_maps_skips_empty_maps_and_orders_robots_by_name():
    rng = np.random.default_rng(1)
    own, a, b = _map("r2", [0, 1], rng), _map("r1", [1, 2], rng), _map("r3", [], rng)
    fused, scores = fuse_maps(own, {"r3": b, "r1": a}, ("mp", "tmp"), FusionParams())
    for f in fused.values():
        assert list(f.ids) == [0, 1, 2] and tuple(f.robots) == ("r1", "r2")
    again, _ = fuse_maps(a, {"r2": own, "r3": b}, ("mp",), FusionParams())  # the same inputs, r1's view
    assert np.array_equal(again["mp"].positions, fused["mp"].positions) and scores is None
    alone, _ = fuse_maps(_map("r1", [], rng), {}, ("mp",), FusionParams())
    assert len(alone["mp"].ids) == 0


class _ArchiveSession:
    """Narrow fake of ``zenoh.Session.get`` for the frame archive: the world has published ``frames``."""

    def __init__(self, swarm: str, robot: str, frames: list[bytes]) -> None:
        from protocol import keys

        self.key, self.frames, self.spans = keys.frame_archive(swarm, robot), frames, []

    def get(self, selector: str, **_):
        from types import SimpleNamespace

        from protocol import keys

        key, _, params = selector.partition("?")
        assert key == self.key
        lo, hi = keys.parse_archive_parameters(params)  # raises on a span the world would refuse
        self.spans.append((lo, hi))
        sample = lambda b: SimpleNamespace(key_expr=key, payload=SimpleNamespace(to_bytes=lambda: b))  # noqa: E731
        return [SimpleNamespace(ok=sample(b)) for b in self.frames[max(lo, 1) - 1:hi]]


def _fetching_node(steps: int, published: int):
    """A RobotNode on a fake archive holding the world's first ``published`` frames of r1."""
    from protocol.codec import encode
    from protocol.messages import SensorFrame
    from sim.world import World
    from sim.builtins import load as load_scenario
    from swarm.node.robot import scenario_robot
    from swarm.node.robot import RobotNode

    sc = load_scenario("paper-square", steps)
    world = World(sc, 3)
    payloads = [encode(SensorFrame.from_frame(world.advance()["r1"])) for _ in range(published)]
    node = RobotNode(None, scenario_robot(sc, 0, 3, "t"))
    node.link.session = _ArchiveSession("t", "r1", payloads)
    applied: list[int] = []
    node.loop.apply = lambda frame: applied.append(frame.step)
    return node, payloads, applied


def test_fetch_stops_where_the_live_frames_begin():
    """Frames that arrived live while fetching are taken between queries; the archive is
    asked only for the steps before them, and the catch-up ends there."""
    from protocol import keys

    node, payloads, applied = _fetching_node(10_000, 3500)
    for b in payloads[3000:]:  # steps 3001.. came in live meanwhile
        node.loop.frames_q.put((keys.frames("t", "r1"), b))
    node.loop.catchup = {"resumed_from": 0, "t0": 0.0}
    node.loop.fetch(node.loop.sequencer.next_step, 10_000)
    assert applied == list(range(1, 3501))
    assert max(hi for _, hi in node.link.session.spans) == 3000, node.link.session.spans
    assert "catchup_s" in node.loop.catchup and node.loop.frames_q.empty()  # the catch-up is over


def test_fetch_asks_the_archive_in_chunks_and_stops_where_the_world_is():
    """A robot far behind (a resume, 250 000 steps to go) fetches in FETCH_CHUNK spans, in order,
    up to the world's last published step, then stops asking (regression: one query for the
    whole remaining run exceeded MAX_ARCHIVE_SPAN and killed the filter thread in the soak)."""
    from swarm.node import frames as frames_mod

    published = 4500
    node, _, applied = _fetching_node(250_000, published)
    fake = node.link.session
    node.loop.fetch(node.loop.sequencer.next_step, 250_000)
    chunk = frames_mod.FETCH_CHUNK
    assert applied == list(range(1, published + 1))
    assert all(hi - lo + 1 <= chunk for lo, hi in fake.spans), fake.spans
    # each query starts at the step the filter needs next; the last one brought nothing: stop
    assert [lo for lo, _ in fake.spans] == [*range(1, published + 1, chunk), published + 1]


def test_a_failing_filter_thread_stops_the_node_and_marks_it_failed(capsys):
    from sim.builtins import load as load_scenario
    from swarm.node.robot import scenario_robot
    from swarm.node.robot import RobotNode

    node = RobotNode(None, scenario_robot(load_scenario("paper-square", 10), 0, 3, "t"))

    def broken():
        raise RuntimeError("boom")

    node.loop.run = broken
    node.loop._main()
    assert node.loop.failed and node.stop.is_set()
    assert "filter thread failed at step 0" in capsys.readouterr().err
