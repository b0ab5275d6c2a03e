"""The ddf marginal on the wire: MapSummary and MapUpdate (full and delta) carry it bit for bit, the
decoder refuses every malformed one."""
import numpy as np
import pytest

from protocol.codec import decode, encode
from protocol.delta import MapDecoder, MapEncoder, marginal_fields
from protocol.errors import ProtocolError
from protocol.messages import MapSummary
from swarm.core.fusion.types import Condensed, RobotMap


def marginal(rng, ids) -> Condensed:
    a = rng.normal(size=(2 * len(ids), 2 * len(ids)))
    info = a @ a.T + np.eye(2 * len(ids))
    return Condensed(np.asarray(ids, np.int64), rng.normal(size=(len(ids), 2)), 0.5 * (info + info.T))


def robot_map(rng, with_marginal: bool = True) -> RobotMap:
    ids = np.array([2, 5, 8])
    return RobotMap("r1", np.full(4, 0.25), ids, rng.normal(size=(3, 4, 2)).astype(np.float32),
                    np.tile(np.eye(2, dtype=np.float32), (3, 1, 1)), np.array([1, 2, 3]),
                    marginal(rng, [2, 5, 8, 11]) if with_marginal else None)


def summary(m: RobotMap, **extra) -> MapSummary:
    fields = {"marginal_ids": None, "marginal_mean": None, "marginal_info": None} | marginal_fields(m) | extra
    return MapSummary(robot=m.robot, step=9, seq=1, t=0.5, pose=np.zeros(3), weights=m.weights, ids=m.ids,
                      first_seen=m.first_seen, positions=m.positions, covariances=m.covariances, **fields)


def test_a_summary_carries_the_marginal_bit_for_bit():
    m = robot_map(np.random.default_rng(1))
    got = decode(encode(summary(m)))
    assert np.array_equal(got.marginal_ids, m.condensed.ids)
    assert np.array_equal(got.marginal_mean, m.condensed.mean) and np.array_equal(got.marginal_info, m.condensed.info)
    plain = decode(encode(summary(robot_map(np.random.default_rng(1), with_marginal=False))))
    assert plain.marginal_ids is None and plain.marginal_info is None


@pytest.mark.parametrize("change, reason", [
    (lambda c: {"marginal_info": None}, "schema"),  # not all three
    (lambda c: {"marginal_ids": c.ids[:3], "marginal_mean": c.mean[:3]}, "schema"),  # info 8 x 8 for M = 3
    (lambda c: {"marginal_ids": c.ids[::-1].copy()}, "schema"),  # not sorted
    (lambda c: {"marginal_info": c.info + np.triu(np.full_like(c.info, 1e-3), 1)}, "schema"),  # not symmetric
    (lambda c: {"marginal_info": c.info - np.diag(np.diag(c.info))}, "schema"),  # zero diagonal
    (lambda c: {"marginal_mean": np.full_like(c.mean, np.nan)}, "non_finite"),
    (lambda c: {"marginal_mean": c.mean[:2]}, "shape"),  # M differs between ids and mean
    (lambda c: {"marginal_info": c.info[:, :6].copy()}, "shape"),  # not square
])
def test_a_malformed_marginal_is_refused(change, reason):
    m = robot_map(np.random.default_rng(2))
    with pytest.raises(ProtocolError) as err:
        summary(m, **change(m.condensed))
    assert err.value.reason == reason


def test_compact_updates_carry_the_marginal_in_fulls_and_deltas():
    rng = np.random.default_rng(3)
    enc, dec = MapEncoder("r1", 7), MapDecoder()
    m = robot_map(rng)
    first = enc.encode(m, 10, 0, 0.25, np.zeros(3))
    moved = RobotMap(m.robot, m.weights, m.ids, m.positions.copy(), m.covariances, m.first_seen, marginal(rng, [2, 5]))
    moved.positions[1] += 1.0
    second = enc.encode(moved, 20, 1, 0.5, np.zeros(3))
    assert first.sent.is_full and not second.sent.is_full  # a delta: one landmark changed
    for sent, want in ((first.sent, m.condensed), (second.sent, moved.condensed)):
        got = dec.take(decode(encode(sent)))
        assert np.array_equal(got.marginal_ids, want.ids) and np.array_equal(got.marginal_info, want.info)
        assert np.array_equal(got.marginal_mean, want.mean)
