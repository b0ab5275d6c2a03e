"""Compact, incremental map summaries (protocol.compact / protocol.delta) on real and random maps."""
from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from bench.wire_size import full_summary, fused_difference, real_maps, robot_map
from protocol import compact as C
from protocol import keys
from protocol.codec import decode, encode
from protocol.delta import MapDecoder, MapEncoder
from protocol.mapupdate import MapUpdate
from swarm.core.robot import MapOut
from swarm.node.config import MapWire
from swarm.node.events import PeerMapIn
from swarm.node.inbox import PeerInbox
from swarm.node.link import RobotLink
from swarm.node.status import Counters
from tests import compact_support as S

STABLE_RULES = ("mp", "tmp", "mean", "best", "robust")  # gm: the median of two points is any point between
FUSED_BOUND_M = 1e-4  # FusionParams.tol, where Weiszfeld stops


@pytest.fixture(scope="module")
def rounds():
    """paper-square, both robots, a round every 40 steps up to step 640 (deltas start near step 440)."""
    return list(real_maps("paper-square", steps=640))


def assert_within_bound(m, positions: np.ndarray, c: C.Compact) -> None:
    """Every decoded position within resolution/2 + one float32 ulp of the sent one (module bound)."""
    p = np.asarray(m.positions, np.float32)
    err = np.abs(positions.astype(np.float64) - p.astype(np.float64))
    res = C.resolution(c.scale)[:, None, None]
    assert (err <= res / 2 + np.spacing(np.abs(p)).astype(np.float64)).all()
    span = np.abs(p.astype(np.float64) - p[:, :1].astype(np.float64)).max(axis=(1, 2), initial=0.0)
    assert (C.resolution(c.scale) / 2 <= np.maximum(2.0**-21, span / 32767) * (1 + 1e-9)).all()
    single = c.counts == 1
    assert positions[single].tobytes() == p[single].tobytes()  # one distinct position: exact


@pytest.mark.parametrize("spread", [0.0, 1e-6, 1e-3, 1.0, 300.0, 1e6])
def test_compact_is_lossless_and_quantise_within_the_bound(spread):
    rng = np.random.default_rng(int(spread * 7) + 1)
    m = S.robot_map(rng, 6, 9, spread=spread)
    positions, cov = C.expand(C.compact(m.positions, m.covariances), 9)
    assert positions.tobytes() == m.positions.tobytes() and cov.tobytes() == m.covariances.tobytes()
    grid = C.compact(m.positions, m.covariances, exact=False)
    q = C.quantise(m.positions)
    assert q.tobytes() == C.expand(grid, 9)[0].tobytes() and (grid.scale != C.RAW).all()
    assert_within_bound(m, q, grid)
    same = lambda a: (a[:, 1:] == a[:, :-1]).all(axis=2)  # noqa: E731
    assert np.array_equal(same(q), same(m.positions)) or spread < 1e-5  # runs kept (tiny spreads may merge)
    again = C.compact(q, m.covariances)  # on the grid: lossless with int16 offsets, and idempotent
    assert (again.scale != C.RAW).all() and C.quantise(q).tobytes() == q.tobytes()
    assert len(again.raw) == 0 and C.expand(again, 9)[0].tobytes() == q.tobytes()


def _empty(m):
    """``m`` without landmarks."""
    return dataclasses.replace(m, ids=m.ids[:0], positions=m.positions[:0], covariances=m.covariances[:0],
                               first_seen=m.first_seen[:0])


def _expected_bytes(u: MapUpdate) -> int:
    """Landmark bytes of ``u``: id 8, first_seen 8, cov 12, count 2, origin 8, scale 1 per landmark, 4 per
    offset, 8 per raw position, 2 per explicit run length."""
    counts, n, raw = u.counts.astype(np.int64), len(u.weights), u.scale == C.RAW
    return (39 * len(counts) + 4 * int((counts[~raw] - 1).sum()) + 8 * int((counts[raw] - 1).sum())
            + 2 * int(counts[(counts > 1) & (counts < n)].sum()))


def test_converged_landmarks_cost_39_bytes():
    rng = np.random.default_rng(3)
    one = np.repeat(rng.normal(size=(50, 1, 2)), 100, axis=1).astype(np.float32)
    m = dataclasses.replace(S.robot_map(rng, 50, 100), positions=one)
    per = (len(encode(S.full_update(m))) - len(encode(S.full_update(_empty(m))))) / 50
    assert 39 <= per < 39.2  # + msgpack length bytes


def _update(m, step: int, quantise: bool) -> MapUpdate:
    """m's full update through the codec, exact or on the grid."""
    out = MapEncoder(m.robot, 7, quantise=quantise).encode(m, step, 1, 0.0, np.zeros(3))
    return decode(encode(out.full), MapUpdate)


def test_real_maps_exact_and_on_the_grid(rounds):
    for step, maps, poses in rounds:
        for m in maps.values():
            exact, grid = _update(m, step, False), _update(m, step, True)
            assert exact.expanded()[0].tobytes() == m.positions.tobytes()
            assert exact.expanded()[1].tobytes() == m.covariances.tobytes()
            assert_within_bound(m, grid.expanded()[0], grid.compact)
            assert (grid.scale != C.RAW).all() and not len(grid.raw)
            empty = len(encode(S.full_update(_empty(m), step)))
            for u in (exact, grid):
                assert _expected_bytes(u) <= len(encode(u)) - empty <= _expected_bytes(u) + 12  # + msgpack lengths
            full = len(encode(full_summary(m, step, 1, 0.0, poses[m.robot])))
            full_empty = len(encode(full_summary(_empty(m), step, 1, 0.0, poses[m.robot])))
            assert len(encode(grid)) - empty < 0.55 * (full - full_empty)
            assert len(encode(grid)) < len(encode(exact)) <= full


def _fused_worst(rounds, quantise: bool) -> dict[str, float]:
    dec, worst = MapDecoder(), {}
    for step, maps, _ in rounds:
        got = {r: robot_map(dec.take(_update(m, step, quantise))) for r, m in maps.items()}
        worst = {k: max(worst.get(k, 0.0), v) for k, v in fused_difference(maps, got).items()}
    return worst


def test_fused_maps_equal_exactly_and_within_the_tolerance_on_the_grid(rounds):
    assert set(_fused_worst(rounds, False).values()) == {0.0}  # lossless: every rule, bit for bit
    worst = _fused_worst(rounds, True)
    assert all(worst[r] <= FUSED_BOUND_M for r in STABLE_RULES), worst


def test_fused_maps_would_differ_with_a_coarse_grid(rounds, monkeypatch):
    monkeypatch.setattr(C, "RES_EXP0", 0)  # 1 m steps: the test above must be able to fail
    assert max(_fused_worst(rounds[-2:], True)[r] for r in STABLE_RULES) > FUSED_BOUND_M


@pytest.mark.parametrize("quantise", [False, True])
def test_deltas_decode_bit_exactly_to_the_full_updates(rounds, quantise):
    enc = {r: MapEncoder(r, epoch=5, quantise=quantise) for r in rounds[0][1]}
    via_delta, via_full, sizes = MapDecoder(), MapDecoder(), []
    for seq, (step, maps, poses) in enumerate(rounds):
        for r, m in maps.items():
            out = enc[r].encode(m, step, seq, step * 0.025, poses[r])
            sent, full = encode(out.sent), encode(out.full)
            assert via_delta.take(decode(sent, MapUpdate)) == via_full.take(decode(full, MapUpdate))
            sizes.append((out.sent.is_full, len(sent), len(full)))
    deltas = [(s, f) for is_full, s, f in sizes if not is_full]
    assert deltas and all(s < f for s, f in deltas) and via_delta.refused == 0
    assert via_delta.deltas == len(deltas) and sum(e.fulls for e in enc.values()) == len(sizes) - len(deltas)


def kinds(enc: MapEncoder, maps, start: int = 1) -> list[str]:
    return ["full" if enc.encode(m, 9, start + i, 0.0, np.zeros(3)).sent.is_full else "delta"
            for i, m in enumerate(maps)]


def test_full_every_force_and_all_changed():
    rng = np.random.default_rng(4)
    m = S.robot_map(rng, 5, 6)
    moved = dataclasses.replace(m, positions=m.positions + np.float32(0.5))
    enc = MapEncoder("r1", 1, full_every=3)
    assert kinds(enc, [m] * 7) == ["full", "delta", "delta", "full", "delta", "delta", "full"]
    enc.force_full()
    assert kinds(enc, [m, m, moved, m], 8) == ["full", "delta", "full", "full"]  # all changed: full
    fewer = dataclasses.replace(m, weights=np.full(5, 0.2), positions=m.positions[:, :5])
    assert kinds(enc, [fewer], 12) == ["full"]  # N changed
    with pytest.raises(ValueError):
        MapEncoder("r1", 1, full_every=0)


def test_delta_carries_changed_added_and_dropped_landmarks():
    rng = np.random.default_rng(5)
    m = S.robot_map(rng, 4, 6)  # ids 0 3 6 9
    nxt = S.robot_map(rng, 4, 6, ids=np.array([0, 6, 9, 12]))
    keep = np.array([0, 2])  # ids 0, 6 unchanged; 9 changed; 12 new; 3 dropped
    nxt = dataclasses.replace(nxt, positions=np.concatenate([m.positions[keep], nxt.positions[2:]]),
                              covariances=np.concatenate([m.covariances[keep], nxt.covariances[2:]]),
                              first_seen=np.concatenate([m.first_seen[keep], nxt.first_seen[2:]]))
    enc, dec, ref = MapEncoder("r1", 2), MapDecoder(), MapDecoder()
    dec.take(enc.encode(m, 9, 1, 0.0, np.zeros(3)).sent)
    out = enc.encode(nxt, 9, 2, 0.0, np.zeros(3))
    assert out.sent.ids.tolist() == [9, 12] and out.sent.dropped.tolist() == [3] and out.sent.base == 1
    assert dec.take(decode(encode(out.sent))) == ref.take(out.full)


def test_decoder_refuses_deltas_without_their_base():
    rng = np.random.default_rng(6)
    m = S.robot_map(rng, 3, 4)
    enc, dec = MapEncoder("r1", 3), MapDecoder(keep=2)
    first, second = enc.encode(m, 9, 1, 0.0, np.zeros(3)), enc.encode(m, 9, 2, 0.0, np.zeros(3))
    assert not second.sent.is_full and dec.take(second.sent) is None and dec.refused == 1
    assert dec.take(second.sent.replace(epoch=4)) is None and dec.refused == 2  # another session's base
    dec.take(first.sent)
    assert dec.take(second.sent) == MapDecoder().take(second.full)
    dec.take(S.full_update(m, seq=7, epoch=3))  # a newer full one (or a forged one): the base is still held
    assert dec.take(second.sent) is not None
    dec.take(S.full_update(m, seq=8, epoch=3))
    assert dec.take(second.sent) is None and dec.refused == 3  # keep=2: the base was forgotten
    dec.take(first.sent)
    dec.forget("r1")
    assert dec.take(second.sent) is None


def test_decoder_rejects_a_delta_that_does_not_fit_its_base():
    rng = np.random.default_rng(7)
    base = S.full_update(S.robot_map(rng, 3, 4), seq=1, epoch=3)
    other_n = S.full_update(S.robot_map(rng, 3, 5), seq=2, epoch=3).replace(base=1)
    dec = MapDecoder(limits=dataclasses.replace(MapDecoder().limits, max_array_elems=30))
    dec.take(base)
    for delta, reason in [(other_n, "shape"), (base.replace(seq=2, base=1, ids=base.ids + 1), "too_large")]:
        with pytest.raises(Exception) as err:
            dec.take(delta)
        assert getattr(err.value, "reason", None) == reason


def _inbox(robot: str, scenario, known_starts: bool = True) -> tuple[PeerInbox, list, Counters]:
    got, counters = [], Counters(robot)
    core = SimpleNamespace(on_peer_map=lambda peer, step, m: got.append((peer, step, m)))
    cfg = SimpleNamespace(robot=robot, swarm="s1", scenario=scenario, core=SimpleNamespace(known_starts=known_starts))
    return PeerInbox(cfg, core, counters), got, counters


def test_maps_say_their_frame_and_a_robot_of_the_other_mode_is_not_fused(rounds):
    """--unknown-starts summaries say "local" (both wires); a robot with known starts ignores them."""
    scenario = SimpleNamespace(comm_range=None, robot_ids=lambda: ["r1", "r2"])
    step, maps, poses = rounds[-1]
    for wire in (MapWire.SUMMARY, MapWire.COMPACT):
        cfg = SimpleNamespace(robot="r1", swarm="s1", scenario=scenario, map_wire=wire,
                              core=SimpleNamespace(known_starts=False))
        link, sent = RobotLink(None, cfg, Counters("r1")), []
        link.map_pub = SimpleNamespace(put=sent.append)
        link.put_map(MapOut(step, step * 0.025, poses["r1"], maps["r1"], True))
        assert decode(sent[0]).frame == "local", wire
        for known, kept in ((True, 0), (False, 1)):
            inbox, got, counters = _inbox("r2", scenario, known_starts=known)
            inbox.take_map(PeerMapIn(keys.map_summary("s1", "r1"), sent[0]))
            assert len(got) == kept and counters.rejected.get("frame_mismatch", 0) == 1 - kept, (wire, known)


def test_link_publishes_updates_and_inbox_rebuilds_the_maps(rounds):
    scenario = SimpleNamespace(comm_range=None, robot_ids=lambda: ["r1", "r2"])
    cfg = SimpleNamespace(robot="r1", swarm="s1", scenario=scenario, map_wire=MapWire.COMPACT,
                          core=SimpleNamespace(known_starts=True))
    link, sent = RobotLink(None, cfg, Counters("r1")), []
    link.map_pub = SimpleNamespace(put=sent.append)
    fulls = []
    for step, maps, poses in rounds:
        link.put_map(MapOut(step, step * 0.025, poses["r1"], maps["r1"], True))
        fulls.append((step, maps["r1"]))
    key = keys.map_summary("s1", "r1")
    deltas = [p for p in sent if not decode(p).is_full]
    assert link.map_seq == len(rounds) and deltas and decode(sent[0]).is_full
    inbox, got, counters = _inbox("r2", scenario)
    for payload in sent:
        inbox.take_map(PeerMapIn(key, payload))
    assert len(got) == len(sent) and sum(counters.rejected.values()) == 0
    for (robot, step, m), (sent_step, orig) in zip(got, fulls):  # lossless: the very maps r1's core made
        assert robot == "r1" and step == sent_step
        for name in ("weights", "ids", "positions", "covariances", "first_seen"):
            assert getattr(m, name).tobytes() == getattr(orig, name).tobytes(), name
    late, got, counters = _inbox("r2", scenario)  # joined after r1's last full update
    assert decode(deltas[0]).seq < link.map_seq - 1
    late.take_map(PeerMapIn(key, deltas[0]))
    assert got == [] and counters.rejected["no_base"] == 1 and "r1" in late.verified
    late.take_map(PeerMapIn(key, link.latest_map))  # a map query's answer: the full update
    assert len(got) == 1


def test_expected_may_be_a_tuple_of_classes():
    from protocol.messages import MapSummary, StepDone

    update = S.random_update(3, 5, 2)
    summary = full_summary(S.robot_map(np.random.default_rng(1), 2, 3), 4, 1, 0.0, np.zeros(3))
    assert decode(encode(update), (MapSummary, MapUpdate)) == update
    assert decode(encode(summary), (MapSummary, MapUpdate)) == summary
    with pytest.raises(Exception) as err:
        decode(encode(update), (MapSummary, StepDone))
    assert err.value.reason == "schema" and "MapSummary or StepDone" in str(err.value)
