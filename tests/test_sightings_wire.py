"""Robot sightings on the wire: SensorFrame's robots_seen / z_robots and a robot's track (track_t /
track_xy / track_cov) in MapSummary and MapUpdate (full and delta), carried bit for bit through the
codec, the link and the inbox to the core's Frame / RobotMap; the decoder refuses every malformed one."""
from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import msgpack
import numpy as np
import pytest

from protocol import keys
from protocol.codec import decode, encode
from protocol.delta import MapDecoder, track_fields
from protocol.errors import ProtocolError
from protocol.messages import MapSummary, SensorFrame
from swarm.core.frames import Frame
from swarm.core.fusion.types import RobotMap, Track
from swarm.core.robot import MapOut
from swarm.node.config import MapWire
from swarm.node.events import PeerMapIn
from swarm.node.inbox import PeerInbox
from swarm.node.link import RobotLink
from swarm.node.status import Counters
from tests import compact_support as S
from tests.test_protocol_fuzz import env, raw, reason


def track(rng: np.random.Generator, t0: float = 0.0, size: int = 5) -> Track:
    """A random valid track of ``size`` poses after t0 [s]: increasing t, symmetric PSD covariances [m^2]."""
    a = rng.normal(size=(size, 2, 2))
    cov = a @ a.transpose(0, 2, 1)
    return Track(t0 + np.cumsum(rng.uniform(0.01, 0.5, size)), rng.normal(size=(size, 2)) * 10,
                 0.5 * (cov + cov.transpose(0, 2, 1)))


def frame(rng: np.random.Generator, seen: tuple[str, ...] = ("r2", "r4")) -> Frame:
    """r1's observation frame of step 7 with 3 landmarks and sightings of ``seen`` (ranges [m], bearings [rad])."""
    j = len(seen)
    return Frame("r1", 7, 0.7, 0.1, rng.normal(size=2), True, rng.normal(size=(3, 2)), np.array([1, 5, 9]),
                 seen, np.column_stack([rng.uniform(0.0, 9.0, j), rng.uniform(-np.pi, np.pi, j)]))


def same_arrays(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def same_track(a: Track | None, b: Track | None) -> bool:
    if a is None or b is None:
        return a is b
    return all(same_arrays(getattr(a, k), getattr(b, k)) for k in ("t", "xy", "cov"))


# --- SensorFrame: robots_seen (J,) and z_robots (J, 2) ---------------------------------------------------


@pytest.mark.parametrize("seen", [(), ("r2",), ("r2", "r4", "r3")])
def test_a_frame_with_or_without_sightings_round_trips_bit_for_bit(seen):
    f = frame(np.random.default_rng(len(seen)), seen)
    got = decode(encode(SensorFrame.from_frame(f)), SensorFrame).to_frame()
    assert type(got.robots_seen) is tuple and got.robots_seen == seen
    assert all(type(r) is str for r in got.robots_seen)
    for name in ("control", "z", "ids", "z_robots"):
        assert same_arrays(getattr(got, name), getattr(f, name)), name
    assert (got.robot, got.step, got.t, got.dt, got.observed) == (f.robot, f.step, f.t, f.dt, f.observed)
    assert got.z_robots.flags.writeable  # the core's own copy


def test_a_default_frame_has_no_sightings_on_the_wire_and_back():
    msg = SensorFrame.from_frame(Frame("r1", 1, 0.1, 0.1, np.ones(2)))
    assert msg.robots_seen == [] and msg.z_robots.shape == (0, 2) and msg.z_robots.dtype == np.float64
    got = decode(encode(msg)).to_frame()
    assert got.robots_seen == () and same_arrays(got.z_robots, np.zeros((0, 2)))


def test_an_older_senders_frame_decodes_without_sightings():
    fields = raw(SensorFrame.from_frame(frame(np.random.default_rng(3), ())))
    old = {k: v for k, v in fields.items() if k not in ("robots_seen", "z_robots")}
    got = decode(msgpack.packb(old), SensorFrame)
    assert got.robots_seen == [] and same_arrays(got.z_robots, np.zeros((0, 2)))
    assert not got.z_robots.flags.writeable  # the default is as read-only as a decoded array
    assert got.to_frame().robots_seen == ()


def _z(*ranges: float) -> np.ndarray:
    return np.column_stack([np.asarray(ranges, float), np.linspace(-1.0, 1.0, len(ranges))])


@pytest.mark.parametrize("patch, why", [
    ({"z_robots": _z(1.0, 2.0, 3.0)}, "shape"),  # J: 2 names, 3 rows
    ({"z_robots": _z(1.0)}, "shape"),  # J: 2 names, 1 row
    ({"robots_seen": ["r2"]}, "shape"),  # J: 1 name, 2 rows
    ({"z_robots": np.zeros((0, 2))}, "shape"),  # names without measurements
    ({"z_robots": np.ones((2, 3))}, "shape"),  # not (J, 2)
    ({"z_robots": np.ones((2, 2), np.float32)}, "shape"),  # not float64
    ({"robots_seen": ["r2", "r2"]}, "schema"),  # duplicate names
    ({"robots_seen": ["r2", "r1"]}, "schema"),  # r1 sighting itself
    ({"robots_seen": ["r2", "r 4"]}, "schema"),  # not a name
    ({"z_robots": _z(1.0, -1e-9)}, "schema"),  # negative range
    ({"z_robots": _z(1.0, np.nan)}, "non_finite"),
    ({"z_robots": np.array([[1.0, 0.1], [2.0, np.inf]])}, "non_finite"),
])
def test_a_malformed_sighting_is_refused(patch, why):
    fields = raw(SensorFrame.from_frame(frame(np.random.default_rng(4))))
    patched = dict(fields, **{k: env(v) if isinstance(v, np.ndarray) else v for k, v in patch.items()})
    assert reason(patched) == why
    with pytest.raises(ProtocolError) as err:  # the constructor refuses it alike
        SensorFrame.from_frame(frame(np.random.default_rng(4))).replace(**patch)
    assert err.value.reason == why


def test_a_zero_range_sighting_is_valid():
    msg = SensorFrame.from_frame(frame(np.random.default_rng(5))).replace(z_robots=_z(0.0, 2.0))
    assert decode(encode(msg)) == msg


# --- MapSummary / MapUpdate: track_t (T,), track_xy (T, 2), track_cov (T, 2, 2) -----------------------


def test_track_fields_are_empty_without_a_track():
    rng = np.random.default_rng(6)
    m = S.robot_map(rng, 2, 3)
    assert track_fields(m) == {}
    tr = track(rng)
    got = track_fields(dataclasses.replace(m, track=tr))
    assert same_track(Track(got["track_t"], got["track_xy"], got["track_cov"]), tr)


def _ends(robot: str, wire: MapWire) -> tuple[RobotLink, list, PeerInbox, list, Counters]:
    """r1's link (its puts collected in ``sent``) and robot's inbox (the maps it keeps in ``got``)."""
    scenario = SimpleNamespace(comm_range=None, robot_ids=lambda: ["r1", "r2"])
    core_cfg = SimpleNamespace(known_starts=True)
    link = RobotLink(None, SimpleNamespace(robot="r1", swarm="s1", scenario=scenario, map_wire=wire,
                                           core=core_cfg), Counters("r1"))
    sent, got, counters = [], [], Counters(robot)
    link.map_pub = SimpleNamespace(put=sent.append)
    core = SimpleNamespace(on_peer_map=lambda peer, step, m: got.append((peer, step, m)))
    inbox = PeerInbox(SimpleNamespace(robot=robot, swarm="s1", scenario=scenario, core=core_cfg), core, counters)
    return link, sent, inbox, got, counters


@pytest.mark.parametrize("wire", [MapWire.SUMMARY, MapWire.COMPACT])
def test_the_track_goes_through_link_and_inbox_bit_for_bit(wire):
    """Three summaries: a track, another track, none; compact: a full update then two deltas on it."""
    rng = np.random.default_rng(7)
    first = dataclasses.replace(S.robot_map(rng, 4, 5), track=track(rng))
    positions = first.positions.copy()
    positions[1] += 1.0  # one landmark moved: the compact wire sends deltas
    second = dataclasses.replace(first, positions=positions, track=track(rng, t0=10.0, size=3))
    third = dataclasses.replace(second, track=None)
    link, sent, inbox, got, counters = _ends("r2", wire)
    maps = (first, second, third)
    for i, m in enumerate(maps):
        link.put_map(MapOut(40 * (i + 1), (i + 1) * 1.0, np.zeros(3), m, True))
    if wire is MapWire.COMPACT:
        assert [decode(p).is_full for p in sent] == [True, False, False]
    else:
        assert [type(decode(p)) for p in sent] == [MapSummary] * 3
    for payload in sent:
        inbox.take_map(PeerMapIn(keys.map_summary("s1", "r1"), payload))
    assert len(got) == 3 and sum(counters.rejected.values()) == 0, counters.rejected
    for (_, _, m), want in zip(got, maps):
        assert isinstance(m, RobotMap) and same_track(m.track, want.track)
        assert same_arrays(m.positions, np.asarray(want.positions, np.float32))
    assert got[2][2].track is None


def test_a_delta_brings_its_own_track_not_its_bases():
    rng = np.random.default_rng(8)
    m = dataclasses.replace(S.robot_map(rng, 3, 4), track=track(rng))
    full = S.full_update(m, seq=1)
    later = track(rng, t0=5.0, size=2)
    delta = full.replace(seq=2, base=1, **track_fields(dataclasses.replace(m, track=later)))
    dec = MapDecoder()
    base = dec.take(decode(encode(full)))
    got = dec.take(decode(encode(delta)))
    assert same_track(Track(base.track_t, base.track_xy, base.track_cov), m.track)
    assert same_track(Track(got.track_t, got.track_xy, got.track_cov), later)
    assert same_arrays(got.positions, base.positions)
    gone = dec.take(decode(encode(delta.replace(seq=3, track_t=None, track_xy=None, track_cov=None))))
    assert gone.track_t is None and gone.track_xy is None and gone.track_cov is None


def _messages(rng: np.random.Generator) -> dict:
    """A MapSummary, a full MapUpdate and a delta one, each with the same valid track."""
    m = dataclasses.replace(S.robot_map(rng, 3, 4), track=track(rng))
    full = S.full_update(m, seq=1)
    return {"summary": MapDecoder().take(full), "full": full, "delta": full.replace(seq=2, base=1)}


def _asymmetric(tr: Track, rel: float) -> dict:
    cov = tr.cov.copy()
    cov[1, 0, 1] += rel * np.trace(cov[1])
    return {"track_cov": cov}


def _negative_diagonal(tr: Track) -> dict:
    cov = tr.cov.copy()
    cov[2, 1, 1] = -1e-12
    return {"track_cov": cov}


def _t(tr: Track, i: int, value: float) -> dict:
    t = tr.t.copy()
    t[i] = value
    return {"track_t": t}


TRACK_CASES = {
    "no t": (lambda tr: {"track_t": None}, "schema"),
    "no xy": (lambda tr: {"track_xy": None}, "schema"),
    "no cov": (lambda tr: {"track_cov": None}, "schema"),
    "t only": (lambda tr: {"track_xy": None, "track_cov": None}, "schema"),
    "T of xy": (lambda tr: {"track_xy": tr.xy[:-1].copy()}, "shape"),
    "T of cov": (lambda tr: {"track_cov": np.concatenate([tr.cov, tr.cov[:1]])}, "shape"),
    "T of t": (lambda tr: {"track_t": tr.t[1:].copy()}, "shape"),
    "cov not 2 x 2": (lambda tr: {"track_cov": tr.cov[:, :, :1].copy()}, "shape"),
    "t float32": (lambda tr: {"track_t": tr.t.astype(np.float32)}, "shape"),
    "t repeated": (lambda tr: _t(tr, 2, tr.t[1]), "schema"),
    "t decreasing": (lambda tr: {"track_t": tr.t[::-1].copy()}, "schema"),
    "t nan": (lambda tr: _t(tr, 3, np.nan), "non_finite"),
    "t inf": (lambda tr: _t(tr, 4, np.inf), "non_finite"),
    "xy nan": (lambda tr: {"track_xy": np.where(np.arange(2) == 1, np.nan, tr.xy)}, "non_finite"),
    "cov asymmetric": (lambda tr: _asymmetric(tr, 1e-6), "schema"),
    "cov negative diagonal": (_negative_diagonal, "schema"),
}


@pytest.mark.parametrize("kind", ["summary", "full", "delta"])
@pytest.mark.parametrize("case", TRACK_CASES)
def test_a_malformed_track_is_refused(kind, case):
    msg = _messages(np.random.default_rng(9))[kind]
    tr = Track(msg.track_t, msg.track_xy, msg.track_cov)
    change, why = TRACK_CASES[case]
    patch = change(tr)
    assert reason(dict(raw(msg), **{k: None if v is None else env(v) for k, v in patch.items()})) == why
    with pytest.raises(ProtocolError) as err:
        msg.replace(**patch)
    assert err.value.reason == why


@pytest.mark.parametrize("kind", ["summary", "full", "delta"])
def test_edge_tracks_are_valid(kind):
    """Empty (T = 0), rounding-level asymmetry, zero covariance: all decode, bit for bit."""
    msg = _messages(np.random.default_rng(10))[kind]
    tr = Track(msg.track_t, msg.track_xy, msg.track_cov)
    for patch in ({"track_t": np.zeros(0), "track_xy": np.zeros((0, 2)), "track_cov": np.zeros((0, 2, 2))},
                  _asymmetric(tr, 1e-12), {"track_cov": np.zeros_like(tr.cov)}, {}):
        ok = msg.replace(**patch)
        assert decode(encode(ok)) == ok
    without = msg.replace(track_t=None, track_xy=None, track_cov=None)
    old = {k: v for k, v in raw(without).items() if not k.startswith("track_")}  # an older sender
    assert decode(msgpack.packb(old)) == without


def test_the_counts_of_sightings_and_track_frames_have_their_own_caps():
    """J (robots one frame measured) and T (track frames) are refused as too_large over
    ``Limits.max_robots`` / ``max_track``, not only by the per-array element cap."""
    from protocol.codec import Limits

    rng = np.random.default_rng(12)
    f = encode(SensorFrame.from_frame(frame(rng, ("r2", "r3", "r4"))))
    assert decode(f, limits=Limits(max_robots=3)).robots_seen == ["r2", "r3", "r4"]
    with pytest.raises(ProtocolError) as exc:
        decode(f, limits=Limits(max_robots=2))
    assert exc.value.reason == "too_large" and "J=3" in str(exc.value)
    for name, msg in _messages(np.random.default_rng(13)).items():
        data = encode(msg)
        assert decode(data, limits=Limits(max_track=5)).track_t.shape == (5,), name
        with pytest.raises(ProtocolError) as exc:
            decode(data, limits=Limits(max_track=4))
        assert exc.value.reason == "too_large" and "TF=5" in str(exc.value), name
