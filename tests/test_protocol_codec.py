"""Codec round trips and targeted rejection cases for protocol.codec / protocol.messages."""
from __future__ import annotations

import pickle

import msgpack
import numpy as np
import pytest

from protocol import codec
from protocol.codec import Limits, decode, encode
from protocol.errors import REASONS, ProtocolError
from protocol.framebatch import SensorFrames
from protocol.mapupdate import MapUpdate
from protocol.messages import (MESSAGE_TYPES, CommGraph, FusedMapMessage, GroundTruth, MapSummary,
                               SensorFrame, Status, StepDone)
from swarm.core.frames import Frame
from tests.compact_support import random_update


def map_summary(n: int = 5, l: int = 3, seq: int = 0, robot: str = "r1") -> MapSummary:
    rng = np.random.default_rng(n * 100 + l)
    w = rng.uniform(0.5, 1.5, n)
    return MapSummary(
        robot=robot, step=7 + l, seq=seq, t=0.7, pose=rng.normal(size=3), weights=w / w.sum(),
        ids=np.arange(l, dtype=np.int64) * 2, first_seen=np.arange(l, dtype=np.int64),
        positions=rng.normal(size=(l, n, 2)).astype(np.float32),
        covariances=np.tile(np.eye(2, dtype=np.float32), (l, 1, 1)))


def samples() -> list:
    rng = np.random.default_rng(1)
    return [
        SensorFrame(robot="r1", step=3, t=0.30000000000000004, dt=0.1,
                    control=np.array([1.5, -0.0]), observed=True,
                    z=rng.normal(size=(4, 2)), ids=np.array([0, 5, 9, 2**40])),
        SensorFrame(robot="r-2_x", step=0, t=0.0, dt=0.0, control=np.array([5e-324, 1e308]),
                    observed=False, z=np.zeros((0, 2)), ids=np.zeros(0, dtype=np.int64)),
        map_summary(), map_summary(n=1, l=0),
        FusedMapMessage(robot="r1", step=9, seq=4, method="tmp", ids=np.array([3, 1]),
                 positions=rng.normal(size=(2, 2)), robots=["r1", "r2", "r3"],
                 weights=rng.uniform(size=(2, 3)), round_ms=12.5),
        FusedMapMessage(robot="r1", step=9, seq=0, method="mp", ids=np.zeros(0, dtype=np.int64),
                 positions=np.zeros((0, 2)), robots=["r1"], weights=np.zeros((0, 1)),
                 round_ms=0.0),
        StepDone(robot="r3", step=12),
        CommGraph(step=2, edges=[["r1", "r2"], ["r2", "r3"]]), CommGraph(step=0, edges=[]),
        Status(role="robot", id="r1", pid=1234, step=5, lag_s=0.02, landmarks_local=4,
               landmarks_fused=6, neff=31.5, peers_alive=["r2"], peer_map_age_s={"r2": 0.5},
               fusion_round_ms=3.0, bytes_in=10, bytes_out=20, msgs_in=1, msgs_out=2,
               rejected={"stale": 2}, extra={"a": 1, "b": 2.5, "c": "x", "d": True, "e": None}),
        Status(role="world", id="world", pid=1, step=0),
        GroundTruth(step=4, landmarks=rng.normal(size=(3, 2)), robots=["r1", "r2"],
                    poses=rng.normal(size=(2, 3))),
        GroundTruth(step=4, landmarks=np.zeros((2, 2)), ids=np.array([7, 9]), robots=[],
                    poses=np.zeros((0, 3))),
        random_update(1, 7, 5), random_update(2, 3, 0), random_update(3, 9, 4, seq=5, delta=True),
        SensorFrames.from_frames([Frame("r1", 5, 0.5, 0.025, np.array([1.0, 0.1]), True, rng.normal(size=(2, 2)),
                                        np.array([4, 8]), ("r2",), np.array([[3.0, -0.5]])),
                                  Frame("r1", 6, 0.525, 0.025, np.array([1.0, 0.0]))]),
    ]


SAMPLES = samples()


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: m.kind)
def test_round_trip_bit_exact(msg):
    out = decode(encode(msg))
    assert type(out) is type(msg) and out == msg
    for name in type(msg).model_fields:
        a, b = getattr(msg, name), getattr(out, name)
        if isinstance(a, np.ndarray):
            assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
            assert not b.flags.writeable
    assert decode(encode(msg), expected=type(msg)) == msg
    with pytest.raises(ProtocolError) as err:
        decode(encode(msg), expected=StepDone if msg.kind != "step_done" else Status)
    assert err.value.reason == "schema"


def test_every_kind_has_a_sample():
    core = set(MESSAGE_TYPES)  # protocol.messages (SensorFrame's class lives in protocol.frames)
    assert {m.kind for m in SAMPLES} == core | {"map_update", "sensor_frames"} and len(core) == 7
    assert codec.MESSAGE_TYPES["map_update"] is MapUpdate and "map_update" not in MESSAGE_TYPES
    assert codec.MESSAGE_TYPES["sensor_frames"] is SensorFrames and "sensor_frames" not in MESSAGE_TYPES


def test_frame_round_trip_exact():
    frame = Frame("r1", 2, 0.1 + 0.2, 0.1, np.array([np.nextafter(1.0, 2.0), -0.0]), True,
                  np.array([[1e-310, np.pi]]), np.array([3]))
    back = decode(encode(SensorFrame.from_frame(frame)), SensorFrame).to_frame()
    assert isinstance(back, Frame) and back.robot == "r1" and back.step == 2
    assert back.t == frame.t and back.dt == frame.dt and back.observed
    for name in ("control", "z", "ids"):
        a, b = getattr(frame, name), getattr(back, name)
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes()
    empty = SensorFrame.from_frame(Frame("r1", 1, 0.1, 0.1, np.zeros(2))).to_frame()
    assert empty.z.shape == (0, 2) and empty.ids.shape == (0,) and empty.ids.dtype == np.int64


def test_decoded_arrays_do_not_alias_input():
    buf = bytearray(encode(SAMPLES[0]))
    msg = decode(buf)
    before = msg.z.copy()
    buf[:] = bytes(len(buf))
    assert np.array_equal(msg.z, before) and not msg.z.flags.writeable


def test_constructor_copies_user_arrays():
    z = np.ones((1, 2))
    msg = SensorFrame(robot="r1", step=0, t=0.0, dt=0.1, control=np.zeros(2), observed=True,
                      z=z, ids=np.array([1]))
    z[0, 0] = 5.0
    assert msg.z[0, 0] == 1.0 and z.flags.writeable and not msg.z.flags.writeable


def raw(msg) -> dict:
    return msgpack.unpackb(encode(msg))


def reason_of(fields: dict, limits: Limits = codec.DEFAULT_LIMITS) -> str:
    with pytest.raises(ProtocolError) as err:
        decode(msgpack.packb(fields), limits=limits)
    assert "\n" not in str(err.value)
    return err.value.reason


def test_array_header_errors():
    base = raw(map_summary())
    cases = [({"dtype": "complex128"}, "shape"), ({"dtype": 3}, "schema"),
             ({"shape": [5, -1]}, "shape"), ({"shape": "5"}, "schema"),
             ({"shape": [5, True]}, "schema"), ({"data": b"\x00"}, "shape"),
             ({"data": "text"}, "schema"), ({"dtype": "float32", "data": b"\x00" * 20}, "shape"),
             ({"shape": [5, 1], "data": b"\x00" * 40}, "shape")]
    cases += [({"dtype": d, "data": b"\x00" * 40}, "shape")  # outside the allowlist
              for d in ["object", "O", "<U1", "V8", "M8[s]", "float16", ">f8", "int8"]]
    for patch, reason in cases:
        fields = dict(base, weights=dict(base["weights"], **patch))
        assert reason_of(fields) == reason, patch
    assert reason_of(dict(base, weights={"dtype": "float64", "shape": [5]})) == "schema"


def test_limits_checked_before_data():
    fields = raw(map_summary())
    big = dict(fields, weights={"dtype": "float64", "shape": [20_000], "data": b""})
    assert reason_of(big) == "too_large"
    huge = dict(fields, weights={"dtype": "float64", "shape": [2**62, 2**62], "data": b""})
    assert reason_of(huge) == "too_large"
    small = Limits(max_landmarks=2)
    assert reason_of(fields, small) == "too_large"
    assert decode(encode(SAMPLES[1]), limits=Limits(max_landmarks=0)) == SAMPLES[1]  # K=0 fits


def test_max_bytes_checked_before_unpacking(monkeypatch):
    def boom(*args, **kwargs):
        raise AssertionError("unpacked an oversized payload")

    monkeypatch.setattr(msgpack, "unpackb", boom)
    with pytest.raises(ProtocolError) as err:
        decode(b"\xc1" * 101, limits=Limits(max_bytes=100))
    assert err.value.reason == "too_large"


def test_encode_limit_and_type():
    with pytest.raises(ProtocolError) as err:
        encode(map_summary(n=50, l=20), limits=Limits(max_bytes=1000))
    assert err.value.reason == "too_large"
    with pytest.raises(TypeError):
        encode({"kind": "status"})


@pytest.mark.parametrize("data", [
    "text", None, 3, [b"x"], b"", b"\xc1", msgpack.packb([1, 2]), msgpack.packb(b"x"),
    msgpack.packb({"v": 1, "kind": "step_done", "robot": msgpack.ExtType(5, b"ab")}),
    msgpack.packb({"v": 1, "t": msgpack.Timestamp(1, 2)}, datetime=False)])
def test_non_bytes_ext_types_and_non_maps_are_malformed(data):
    with pytest.raises(ProtocolError) as err:
        decode(data)
    assert err.value.reason == "malformed"


def test_protocol_error_reasons_are_fixed():
    assert len(set(REASONS)) == 11 and {"malformed", "implausible_seq", "duplicate"} <= set(REASONS)
    with pytest.raises(ValueError):
        ProtocolError("bogus")
    err = ProtocolError("shape", "a\nb  " + "x" * 500)
    assert "\n" not in str(err) and len(str(err)) < 200 and err.reason == "shape"
    assert pickle.loads(pickle.dumps(err)).reason == "shape"


def _with(msg, **changes):
    fields = {name: getattr(msg, name) for name in type(msg).model_fields}
    return lambda: type(msg)(**dict(fields, **changes))


FRAME, SUMMARY, FUSED, GRAPH, STATUS, TRUTH = (SAMPLES[0], SAMPLES[2], SAMPLES[4], SAMPLES[7],
                                              SAMPLES[9], SAMPLES[12])
I64 = np.int64
VALUE_CASES = [
    (_with(FRAME, ids=np.array([0, -1, 2, 3], I64)), "schema"),
    (_with(FRAME, dt=-0.1), "schema"), (_with(FRAME, step=-1), "schema"),
    (_with(FRAME, robot="r" * 33), "schema"), (_with(FRAME, observed=1), "schema"),
    (_with(FRAME, control=[1.0, 2.0]), "schema"), (_with(FRAME, v=2), "version"),
    (_with(SUMMARY, ids=np.array([0, 4, 2], I64)), "schema"),
    (_with(SUMMARY, ids=np.array([0, 2, 2], I64)), "schema"),
    (_with(SUMMARY, ids=np.array([-2, 0, 2], I64)), "schema"),
    (_with(SUMMARY, first_seen=np.array([0, 1, 11], I64)), "schema"),
    (_with(SUMMARY, first_seen=np.array([-1, 1, 2], I64)), "schema"),
    (_with(SUMMARY, seq=2**63), "schema"), (_with(SUMMARY, t=float("nan")), "non_finite"),
    (_with(FUSED, ids=np.array([1, 1], I64)), "schema"),
    (_with(FUSED, robots=["r1", "r1", "r2"]), "schema"),
    (_with(FUSED, method="m/p"), "schema"), (_with(FUSED, round_ms=-1.0), "schema"),
    (_with(GRAPH, edges=[["r1", "r1"]]), "schema"), (_with(GRAPH, edges=[["a", "b", "c"]]),
                                                       "schema"),
    (_with(GRAPH, edges=[("r1", "r2")]), "schema"),
    (_with(STATUS, extra={"a": b"x"}), "schema"), (_with(STATUS, extra={"a": [1]}), "schema"),
    (_with(STATUS, extra={"a b": 1}), "schema"), (_with(STATUS, rejected={"Bad!": 1}), "schema"),
    (_with(STATUS, rejected={"stale": -1}), "schema"), (_with(STATUS, role="monitor"), "schema"),
    (_with(STATUS, peer_map_age_s={"r2": float("inf")}), "non_finite"),
    (_with(STATUS, extra={"a": float("nan")}), "non_finite"),
    (_with(SAMPLES[11], robots=["r1", "r1"]), "schema"),
    (_with(TRUTH, ids=np.array([1, 2, 3], I64)), "shape"),
]


@pytest.mark.parametrize("build,reason", VALUE_CASES)
def test_value_constraints_raise_protocol_error(build, reason):
    with pytest.raises(ProtocolError) as err:
        build()
    assert err.value.reason == reason


def test_messages_are_frozen_and_helpers_work():
    with pytest.raises(Exception):
        FRAME.step = 5
    with pytest.raises(ValueError):
        FRAME.z[0, 0] = 1.0
    truth = SAMPLES[11]
    assert truth.landmark_ids().tolist() == [0, 1, 2] and TRUTH.landmark_ids().tolist() == [7, 9]
    assert np.array_equal(truth.pose("r2"), truth.poses[1]) and SAMPLES[0] != SAMPLES[1]
    assert FRAME.replace(step=9).step == 9 and FRAME.replace(step=9).z is FRAME.z
    with pytest.raises(ProtocolError):
        FRAME.replace(step=-1)
    with pytest.raises(KeyError):
        truth.pose("nobody")


def test_non_string_field_names_are_schema():
    fields = dict(raw(SAMPLES[6]))
    fields[b"robot"] = fields.pop("robot")
    assert reason_of(fields) == "schema"


def test_unexpected_internal_errors_become_malformed(monkeypatch):
    def broken(cls):
        raise RuntimeError("internal bug")

    monkeypatch.setattr(codec, "array_specs", broken)
    with pytest.raises(ProtocolError) as err:
        decode(encode(SAMPLES[0]))
    assert err.value.reason == "malformed" and "RuntimeError" in str(err.value)


@pytest.mark.parametrize("make", [lambda: samples()[0], map_summary])
def test_a_message_is_validated_once_decoded_or_built(make, monkeypatch):
    """model_validate must not call Message.__init__ and validate the whole message again (it did:
    twice the cost of every decoded frame); building one directly still validates, once."""
    msg = make()
    calls = []
    original = type(msg)._check
    monkeypatch.setattr(type(msg), "_check", lambda self: calls.append(1) or original(self))
    assert decode(encode(msg)) == msg and len(calls) == 1
    type(msg)(**{k: getattr(msg, k) for k in type(msg).model_fields})
    assert len(calls) == 2
    with pytest.raises(ProtocolError):
        type(msg)(**{**{k: getattr(msg, k) for k in type(msg).model_fields}, "step": -1})
