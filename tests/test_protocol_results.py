"""RobotResult / TruthLog: codec round trip, Recorder -> message -> unpack_result, rejects."""
from __future__ import annotations

import numpy as np
import pytest

from protocol.codec import decode, encode
from protocol.errors import ProtocolError
from protocol.results import RobotResult, TruthLog, result, result_all, truth_log
from swarm.core.filter import LocalMap
from swarm.core.fusion.types import FusedMap
from swarm.core.record import Recorder
from swarm.node.record import result_message, unpack_result


def _recorder(rng) -> Recorder:
    rec = Recorder("r1", 80, np.zeros(3), ("mp", "tmp"))
    for k in range(1, 81):
        rec.pose(k, rng.normal(size=3))
        if k % 40 == 0:
            n = k // 20
            ids = np.arange(n, dtype=np.int64)
            rec.local_map(k, LocalMap(ids, rng.normal(size=(n, 2)), np.tile(np.eye(2), (n, 1, 1)),
                                      np.full(n, 4, np.int64)))
            for m in rec.methods:
                rec.fused_map(k, m, FusedMap(ids, rng.normal(size=(n, 2)), ("r1", "r2"),
                                             np.full((n, 2), 0.5), np.arange(n)))
    rec.trust_event({"peer": "r2", "step": 40, "from": "suspect", "to": "trusted", "agree": 1, "disagree": 0,
                     "own_median": 0.7, "own_shared": 6})
    rec.trust_event({"peer": "r3", "step": 80, "from": "suspect", "to": "excluded", "agree": 0, "disagree": 2,
                     "own_median": None, "own_shared": 0})
    rec.filter_done = True
    rec.fusion_finished(80)
    return rec


def _message(rec: Recorder, done: bool):
    return result_message(rec.record(), rec.methods, rec.step, done)


def test_robot_result_round_trip_and_unpack():
    rng = np.random.default_rng(5)
    rec = _recorder(rng)
    assert rec.done()
    msg = result_message(rec.record(), rec.methods, rec.step, True)
    back = decode(encode(msg), RobotResult)
    assert back == msg
    parts = unpack_result(back)
    assert parts.steps == [40, 80]
    for (ids, xy), (want_ids, want_xy) in zip(parts.local, rec.local):
        assert np.array_equal(ids, want_ids) and np.array_equal(xy, want_xy)
    for m in rec.methods:
        for k in (40, 80):
            ids, xy = parts.fused[m][k]
            assert np.array_equal(ids, rec.fused[m][k].ids) and np.array_equal(xy, rec.fused[m][k].positions)
        f = parts.final_fused[m]
        assert f.robots == ("r1", "r2") and np.array_equal(f.positions, rec.fused[m][80].positions)
    assert np.array_equal(parts.final_local.xy, rec.final_local.xy)
    assert np.array_equal(back.traj_est, rec.traj)
    assert parts.trust_events == rec.trust_events and parts.trust_events[1]["own_median"] is None


def test_trust_events_with_bad_keys_are_rejected():
    msg = _message(_recorder(np.random.default_rng(6)), True)
    for bad in ({"Peer!": "r2"}, {"peer": [1, 2]}):
        data = encode(msg.replace(trust_events=[]))
        with pytest.raises(ProtocolError):
            decode(encode_with(data, trust_events=[bad]), RobotResult)


def test_sighting_counts_round_trip_and_bad_ones_are_rejected():
    rec = _recorder(np.random.default_rng(7))
    counts = {"held": 9, "applied": 6, "excluded": 0, "untracked": 1, "gated": 1, "expired": 0}
    msg = result_message(rec.record(), rec.methods, rec.step, True, sightings=counts)
    assert decode(encode(msg), RobotResult).sighting_counts == counts
    assert _message(rec, True).sighting_counts == {}  # sightings off
    for bad in ({"applied": -1}, {"Applied!": 1}, {"applied": 1.5}, {f"k{i}": 0 for i in range(17)}):
        with pytest.raises(ProtocolError):
            decode(encode_with(encode(msg), sighting_counts=bad), RobotResult)


def encode_with(data: bytes, **fields) -> bytes:
    """``data`` (an encoded message) with ``fields`` replaced, bypassing the model's checks."""
    import msgpack

    d = msgpack.unpackb(data, raw=False)
    d.update(fields)
    return msgpack.packb(d, use_bin_type=True)


def test_empty_recorder_message_round_trips():
    rec = Recorder("r2", 10, np.zeros(3), ())
    msg = result_message(rec.record(), rec.methods, rec.step, False)
    assert decode(encode(msg), RobotResult) == msg
    assert unpack_result(msg).final_fused == {}


def test_truth_log_round_trip_and_keys():
    msg = TruthLog(step=3, done=True, robots=["r1", "r2"], traj=np.zeros((2, 4, 3)),
                   landmarks=np.ones((5, 2)))
    assert decode(encode(msg)) == msg
    assert result("s", "r1") == "cslam/s/result/r1" and result_all("s") == "cslam/s/result/*"
    assert truth_log("s") == "cslam/s/truthlog"


def test_inconsistent_counts_rejected():
    msg = _message(_recorder(np.random.default_rng(1)), True)
    data = msg.model_dump()
    data["local_counts"] = np.array([1, 1], np.int64)
    with pytest.raises(ProtocolError) as err:
        RobotResult(**data)
    assert err.value.reason == "schema"
    with pytest.raises(ProtocolError):
        TruthLog(step=0, done=False, robots=["r1"], traj=np.zeros((2, 1, 3)), landmarks=np.zeros((0, 2)))


def test_result_kinds_decode_without_importing_protocol_results_first():
    """The codec's dispatch table lists the collection messages itself (no registration on import)."""
    import subprocess
    import sys

    code = ("from protocol.codec import MESSAGE_TYPES; import protocol.messages as m; "
            "assert {'robot_result', 'truth_log'} <= set(MESSAGE_TYPES); "
            "assert 'robot_result' not in m.MESSAGE_TYPES")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
