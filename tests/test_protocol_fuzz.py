"""Property-based hardening of protocol.codec.decode: every bad input -> ProtocolError(reason)."""
from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocol.codec import MESSAGE_TYPES, Limits, decode, encode
from protocol.errors import ProtocolError
from protocol.framebatch import SensorFrames
from protocol.mapupdate import MapUpdate
from protocol.messages import (CommGraph, FusedMapMessage, GroundTruth, MapSummary,
                               Message, SensorFrame, Status, StepDone)
from swarm.core.frames import Frame
from tests.compact_support import random_update

FUZZ = settings(derandomize=True, max_examples=120, deadline=None,
                suppress_health_check=[HealthCheck.too_slow])
names = st.text("abcxyz0189_-", min_size=1, max_size=8)
finite = st.floats(-1e6, 1e6, allow_nan=False)
ints = st.integers(-(2**63), 2**64 - 1)  # what msgpack can carry
BAD_FLOATS = [math.nan, math.inf, -math.inf]
WRONG = [b"\x00", {"$": b""}, [None], "zz$"]  # no field accepts any of these
CORE_KINDS = ["sensor_frame", "map_summary", "fused_map", "step_done", "comm_graph", "status",
              "ground_truth", "map_update", "sensor_frames"]


def farr(rng: np.random.Generator, *shape: int, dtype=np.float64) -> np.ndarray:
    return rng.normal(size=shape).astype(dtype)


def marginal(rng: np.random.Generator, m: int) -> dict:
    """A MapSummary's ddf marginal over m landmarks: sorted ids, means, a symmetric information matrix."""
    a = rng.normal(size=(2 * m, 2 * m))
    info = a @ a.T + np.eye(2 * m)
    return {"marginal_ids": np.sort(rng.choice(1000, size=m, replace=False)).astype(np.int64),
            "marginal_mean": farr(rng, m, 2), "marginal_info": 0.5 * (info + info.T)}


def track(rng: np.random.Generator, size: int) -> dict:
    """A summary's robot track of ``size`` poses: increasing t [s], xy [m], symmetric covariances [m^2]."""
    a = rng.normal(size=(size, 2, 2))
    cov = a @ a.transpose(0, 2, 1)
    return {"track_t": np.cumsum(rng.uniform(1e-3, 1.0, size)) + rng.normal(), "track_xy": farr(rng, size, 2),
            "track_cov": 0.5 * (cov + cov.transpose(0, 2, 1))}


def burst(rng: np.random.Generator, robot: str, first: int, others: list[str], b: int) -> SensorFrames:
    """A SensorFrames of ``b`` consecutive frames from step ``first``: 0-3 landmarks and a random
    subset of ``others`` seen in each frame."""
    frames = []
    for i in range(b):
        k = int(rng.integers(0, 4))
        seen = [r for r in others if rng.random() < 0.5]
        frames.append(Frame(robot=robot, step=first + i, t=float(rng.normal()), dt=float(abs(rng.normal())),
                            control=farr(rng, 2), observed=bool(rng.random() < 0.5), z=farr(rng, k, 2),
                            ids=rng.integers(0, 99, k), robots_seen=tuple(seen),
                            z_robots=sightings(rng, seen)["z_robots"].reshape(-1, 2)))
    return SensorFrames.from_frames(frames)


def sightings(rng: np.random.Generator, others: list[str]) -> dict:
    """A SensorFrame's sightings of ``others``: ranges [m] >= 0, bearings [rad]."""
    j = len(others)
    return {"robots_seen": others, "z_robots": np.column_stack([np.abs(farr(rng, j)), farr(rng, j)])}


@st.composite
def messages(draw) -> Message:
    """A random valid message of any kind (small sizes, seeded numpy content)."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    n, l, k = draw(st.integers(1, 6)), draw(st.integers(0, 4)), draw(st.integers(0, 4))
    robot, step, seq = draw(names), draw(st.integers(l, 10**6)), draw(st.integers(0, 2**63 - 1))
    robots = draw(st.lists(names, min_size=1, max_size=3, unique=True))
    w = rng.uniform(0.1, 1.0, n)
    ids = np.sort(rng.choice(1000, size=l, replace=False)).astype(np.int64)
    others = draw(st.lists(names.filter(lambda r: r != robot), max_size=3, unique=True))
    tracked = track(rng, draw(st.integers(0, 4))) if draw(st.booleans()) else {}
    options = [
        lambda: SensorFrame(robot=robot, step=step, t=draw(finite), dt=abs(draw(finite)),
                            control=farr(rng, 2), observed=draw(st.booleans()),
                            z=farr(rng, k, 2), ids=rng.integers(0, 99, k), **sightings(rng, others)),
        lambda: MapSummary(robot=robot, step=step, seq=seq, t=draw(finite), pose=farr(rng, 3),
                           weights=w / w.sum(), ids=ids, first_seen=rng.integers(0, l + 1, l),
                           positions=farr(rng, l, n, 2, dtype=np.float32),
                           covariances=farr(rng, l, 2, 2, dtype=np.float32),
                           **(marginal(rng, k) if draw(st.booleans()) else {}), **tracked),
        lambda: FusedMapMessage(robot=robot, step=step, seq=seq, method="tmp", ids=ids,
                         positions=farr(rng, l, 2), robots=robots,
                         weights=rng.uniform(0, 1, (l, len(robots))), round_ms=abs(draw(finite))),
        lambda: StepDone(robot=robot, step=step),
        lambda: CommGraph(step=step, edges=[[a, b] for a, b in zip(robots, robots[1:])]),
        lambda: Status(role="robot", id=robot, pid=seq, step=step, lag_s=draw(finite),
                       peer_map_age_s={r: draw(finite) for r in robots},
                       extra={"x": draw(finite)}),
        lambda: GroundTruth(step=step, landmarks=farr(rng, k, 2), ids=np.arange(k) + 10,
                            robots=robots, poses=farr(rng, len(robots), 3)),
        lambda: random_update(int(rng.integers(2**32)), n, l, robot, step, seq,
                              delta=draw(st.booleans())).replace(**tracked),
        lambda: burst(rng, robot, step, others, n),
    ]
    return options[draw(st.integers(0, len(options) - 1))]()


def env(a: np.ndarray) -> dict:
    """The wire envelope of ``a`` (written independently of the codec)."""
    data = a.astype(a.dtype.newbyteorder("<")).tobytes()
    return {"dtype": a.dtype.name, "shape": list(a.shape), "data": data}


def arr(field: dict) -> np.ndarray:
    wire = np.dtype(field["dtype"]).newbyteorder("<")
    return np.frombuffer(field["data"], wire).reshape(field["shape"]).copy()


def raw(msg: Message) -> dict:
    return msgpack.unpackb(encode(msg))


def reason(payload, limits: Limits = Limits()) -> str:
    """Decode ``payload`` (dict -> packed first); must raise ProtocolError; return its reason."""
    data = msgpack.packb(payload) if isinstance(payload, dict) else payload
    with pytest.raises(ProtocolError) as err:
        decode(data, limits=limits)
    return err.value.reason


def decodes_or_rejects(data) -> None:
    try:
        assert isinstance(decode(data), Message)
    except ProtocolError:
        pass



EXAMPLES = [
    SensorFrame(robot="r1", step=1, t=0.1, dt=0.1, control=np.ones(2), observed=True,
                z=np.ones((2, 2)), ids=np.array([1, 2]), robots_seen=["r2"], z_robots=np.ones((1, 2))),
    MapSummary(robot="r1", step=3, seq=1, t=0.3, pose=np.zeros(3), weights=np.full(2, 0.5),
               ids=np.array([4]), first_seen=np.array([2]),
               positions=np.ones((1, 2, 2), np.float32),
               covariances=np.ones((1, 2, 2), np.float32)),
    FusedMapMessage(robot="r1", step=3, seq=1, method="mp", ids=np.array([4]), positions=np.ones((1, 2)),
             robots=["r1", "r2"], weights=np.full((1, 2), 0.5), round_ms=2.0),
    StepDone(robot="r1", step=3), CommGraph(step=3, edges=[["r1", "r2"]]),
    Status(role="robot", id="r1", pid=9, step=3, lag_s=0.1, neff=2.0, peers_alive=["r2"],
           peer_map_age_s={"r2": 0.1}, fusion_round_ms=1.0, rejected={"stale": 1},
           extra={"q": 1.5}),
    GroundTruth(step=3, landmarks=np.ones((2, 2)), ids=np.array([4, 5]), robots=["r1"],
                poses=np.zeros((1, 3))),
    random_update(5, 4, 3, delta=True),
    SensorFrames.from_frames([Frame("r1", 4, 0.4, 0.1, np.ones(2), True, np.ones((2, 2)), np.array([1, 2]),
                                    ("r2",), np.ones((1, 2))), Frame("r1", 5, 0.5, 0.1, np.ones(2))]),
]


@FUZZ
@given(st.binary(max_size=400))
def test_random_bytes(data):
    decodes_or_rejects(data)


@FUZZ
@given(messages(), st.data())
def test_mutated_and_truncated_payloads(msg, data):
    payload = bytearray(encode(msg))
    assert reason(bytes(payload[: data.draw(st.integers(0, len(payload) - 1))])) == "malformed"
    for _ in range(data.draw(st.integers(1, 4))):
        payload[data.draw(st.integers(0, len(payload) - 1))] = data.draw(st.integers(0, 255))
    decodes_or_rejects(bytes(payload))


@FUZZ
@given(st.recursive(st.none() | st.booleans() | ints | finite | st.text(max_size=4)
                    | st.binary(max_size=4), lambda c: st.lists(c, max_size=3)
                    | st.dictionaries(st.text(max_size=4), c, max_size=3), max_leaves=12),
       st.sampled_from(CORE_KINDS))
def test_random_structures(value, kind):
    decodes_or_rejects(msgpack.packb({"v": 1, "kind": kind, "robot": value, "step": value}))
    decodes_or_rejects(msgpack.packb(value))


@FUZZ
@given(messages())
def test_oversized_payloads_and_arrays(msg):
    payload = encode(msg)
    assert reason(payload, Limits(max_bytes=len(payload) - 1)) == "too_large"
    values = [getattr(msg, name) for name in type(msg).model_fields]
    sizes = [v.size for v in values if isinstance(v, np.ndarray)]
    if sizes and max(sizes) > 0:
        assert reason(payload, Limits(max_array_elems=max(sizes) - 1)) == "too_large"
    if isinstance(msg, (MapSummary, MapUpdate)):
        assert reason(payload, Limits(max_particles=len(msg.weights) - 1)) == "too_large"
    if isinstance(msg, (MapSummary, FusedMapMessage, MapUpdate)) and len(msg.ids):
        assert reason(payload, Limits(max_landmarks=len(msg.ids) - 1)) == "too_large"
    if isinstance(msg, SensorFrames):
        assert reason(payload, Limits(max_batch=len(msg.steps) - 1)) == "too_large"
    if isinstance(msg, MapUpdate) and len(msg.ids):  # the (L, N, 2) positions it expands to
        assert reason(payload, Limits(max_array_elems=len(msg.ids) * len(msg.weights) * 2 - 1)) == "too_large"


@pytest.mark.parametrize("kind", CORE_KINDS)
def test_wrong_type_missing_or_extra_field(kind):
    msg = next(m for m in EXAMPLES if m.kind == kind)
    fields = raw(msg)
    for name in set(fields) - {"v", "kind"}:
        for wrong in WRONG:
            assert reason(dict(fields, **{name: wrong})) == "schema", (name, wrong)
        if type(msg).model_fields[name].is_required():
            assert reason({k: v for k, v in fields.items() if k != name}) == "schema", name
    assert reason(dict(fields, surprise=1)) == "schema"


@FUZZ
@given(messages(), st.sampled_from(BAD_FLOATS), st.data())
def test_non_finite_anywhere(msg, bad, data):
    fields = raw(msg)
    for name, value in fields.items():
        if isinstance(value, float):
            assert reason(dict(fields, **{name: bad})) == "non_finite", name
        elif isinstance(value, dict) and "dtype" not in value:  # a plain map, e.g. Status.extra
            for sub in [k for k, x in value.items() if isinstance(x, float)]:
                assert reason(dict(fields, **{name: dict(value, **{sub: bad})})) == "non_finite"
        elif isinstance(value, dict) and value["dtype"].startswith("float") and arr(value).size:
            a = arr(value)
            a.flat[data.draw(st.integers(0, a.size - 1))] = bad
            assert reason(dict(fields, **{name: env(a)})) == "non_finite", name


TRACK_SHAPES = [("track_t", 0), ("track_xy", 0), ("track_xy", 1), ("track_cov", 0), ("track_cov", 1),
                ("track_cov", 2)]
SHAPE_CASES = {  # kind -> (field, axis) pairs whose size is tied to other fields
    "sensor_frame": [("z", 0), ("ids", 0), ("control", 0), ("z_robots", 0), ("z_robots", 1)],
    # sensor_frames: robot_counts (B or none) is tied to steps by value (tests/test_frame_batch.py)
    "sensor_frames": [("steps", 0), ("t", 0), ("dt", 0), ("control", 0), ("control", 1), ("observed", 0),
                      ("counts", 0), ("z", 0), ("z", 1), ("ids", 0), ("z_robots", 0), ("z_robots", 1)],
    "map_summary": [("weights", 0), ("ids", 0), ("first_seen", 0), ("positions", 0),
                    ("positions", 1), ("positions", 2), ("covariances", 0), ("covariances", 1),
                    ("pose", 0), ("marginal_ids", 0), ("marginal_mean", 0), ("marginal_mean", 1),
                    ("marginal_info", 1), *TRACK_SHAPES],
    "fused_map": [("ids", 0), ("positions", 0), ("weights", 0), ("weights", 1)],
    "ground_truth": [("landmarks", 0), ("landmarks", 1), ("poses", 0), ("poses", 1)],
    # map_update: N (weights) is tied to counts/runs by value, not shape (tests/test_compact_fuzz.py)
    "map_update": [("ids", 0), ("first_seen", 0), ("cov", 0), ("cov", 1), ("counts", 0),
                   ("runs", 0), ("origin", 0), ("origin", 1), ("scale", 0), ("offsets", 0), ("offsets", 1),
                   ("raw", 0), ("raw", 1), ("pose", 0), *TRACK_SHAPES],
}


@FUZZ
@given(messages(), st.integers(1, 3))
def test_mismatched_shapes_and_dtypes(msg, grow):
    fields = raw(msg)
    for name, axis in SHAPE_CASES.get(msg.kind, []):
        if fields.get(name) is None:  # an optional array the message does not carry (a ddf marginal, a track)
            continue
        a = arr(fields[name])
        shape = list(a.shape)
        shape[axis] += grow
        assert reason(dict(fields, **{name: env(np.zeros(shape, a.dtype))})) == "shape", name
        assert reason(dict(fields, **{name: env(a[..., None])})) == "shape", name
        other = np.float32 if a.dtype != np.float32 else np.float64
        assert reason(dict(fields, **{name: env(a.astype(other))})) == "shape", name


@FUZZ
@given(messages(), st.floats(1e-9, 1e3), st.data())
def test_bad_sightings_and_tracks(msg, eps, data):
    """Value checks a shape cannot make: a sighting's names and ranges, a track's times and covariances."""
    fields = raw(msg)
    if msg.kind == "sensor_frame" and msg.robots_seen:
        i = data.draw(st.integers(0, len(msg.robots_seen) - 1))
        for names_ in ([*msg.robots_seen, msg.robots_seen[i]], [msg.robot]):  # duplicate, itself
            z = np.zeros((len(names_), 2))
            assert reason(dict(fields, robots_seen=names_, z_robots=env(z))) == "schema", names_
        z = arr(fields["z_robots"])
        z[i, 0] = -eps
        assert reason(dict(fields, z_robots=env(z))) == "schema"
    if msg.kind in ("map_summary", "map_update") and msg.track_t is not None:
        for name in ("track_t", "track_xy", "track_cov"):
            assert reason(dict(fields, **{name: None})) == "schema", name
        cov = arr(fields["track_cov"])
        if len(cov):
            j = data.draw(st.integers(0, len(cov) - 1))
            cov[j, 1, 0] += eps * (1 + np.trace(cov[j]))
            assert reason(dict(fields, track_cov=env(cov))) == "schema"
            cov[j, 1, 0] = cov[j, 0, 1]
            cov[j, 0, 0] = -eps
            assert reason(dict(fields, track_cov=env(cov))) == "schema"
        t = arr(fields["track_t"])
        if len(t) >= 2:
            j = data.draw(st.integers(1, len(t) - 1))
            t[j] = t[j - 1] - data.draw(st.sampled_from([0.0, eps]))
            assert reason(dict(fields, track_t=env(t))) == "schema"


@FUZZ
@given(st.integers(1, 8), st.sampled_from(["zero", "negative", "scaled", "empty"]),
       st.floats(1e-5, 0.5), st.data())
def test_bad_particle_weights(n, how, eps, data):
    fields = raw(next(m for m in EXAMPLES if m.kind == "map_summary"))
    w = np.full(n, 1.0 / n)
    i = data.draw(st.integers(0, n - 1))
    if how == "zero":
        w[i] = 0.0
    elif how == "negative":
        w[i] = -eps
    elif how == "scaled":
        w *= data.draw(st.sampled_from([1 + eps, 1 - eps]))
    else:
        w = w[:0]
    none = np.zeros(0, np.int64)
    patch = {"weights": env(w), "positions": env(np.zeros((0, len(w), 2), np.float32)),
             "ids": env(none), "first_seen": env(none),
             "covariances": env(np.zeros((0, 2, 2), np.float32))}
    assert reason(dict(fields, **patch)) == "bad_weights"
    fused = raw(next(m for m in EXAMPLES if m.kind == "fused_map"))
    neg = arr(fused["weights"])
    neg.flat[i % neg.size] = -eps
    assert reason(dict(fused, weights=env(neg))) == "bad_weights"


@FUZZ
@given(messages(), st.one_of(ints.filter(lambda v: v != 1), st.just(1.0), st.just(True),
                             st.text(max_size=3), st.none()))
def test_unknown_version(msg, v):
    fields = raw(msg)
    assert reason(dict(fields, v=v)) == "version"
    assert reason({k: x for k, x in fields.items() if k != "v"}) == "version"
    assert reason(dict(fields, v=v, kind="nonsense", extra=[1])) == "version"  # version wins


@FUZZ
@given(messages(), st.one_of(st.text(max_size=12).filter(lambda k: k not in MESSAGE_TYPES),
                             ints, st.none(), st.binary(max_size=3)))
def test_unknown_kind(msg, kind):
    assert reason(dict(raw(msg), kind=kind)) == "schema"
