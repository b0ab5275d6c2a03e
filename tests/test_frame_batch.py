"""``SensorFrames`` (protocol.framebatch): a paced world's burst of one robot's frames in one message.

Its frames are bit for bit the frames of the same data sent one ``SensorFrame`` at a time; the
decoder rejects every malformed batch with a ``ProtocolError``; the world's ``Burst`` sends the
comm graphs first, then one batch per robot, and its archive answers the same payloads a
lockstep world sends.
"""
from __future__ import annotations

import dataclasses

import msgpack
import numpy as np
import pytest

from protocol.codec import Limits, decode, encode
from protocol.errors import ProtocolError
from protocol.framebatch import SensorFrames
from protocol.guard import Admission
from protocol.messages import SensorFrame
from swarm.core.frames import Frame
from swarm.node.burst import Burst, FrameArchive, frame_payload


def random_frames(rng: np.random.Generator, n: int, robot: str = "r1", first: int = 1) -> list[Frame]:
    """n consecutive frames: some observation epochs (0-4 landmarks), some robot sightings."""
    out = []
    for i in range(n):
        k = int(rng.integers(0, 5)) if rng.random() < 0.5 else 0
        others = [r for r in ("r1", "r2", "r3", "r4") if r != robot]
        seen = tuple(str(r) for r in rng.choice(others, size=int(rng.integers(0, 3)), replace=False))
        out.append(Frame(robot=robot, step=first + i, t=(first + i) * 0.025, dt=0.025,
                         control=rng.normal(size=2), observed=k > 0 or bool(rng.random() < 0.2),
                         z=np.column_stack([rng.uniform(0, 30, k), rng.uniform(-np.pi, np.pi, k)]).reshape(-1, 2),
                         ids=rng.choice(50, size=k, replace=False).astype(np.int64),
                         robots_seen=seen,
                         z_robots=np.column_stack([rng.uniform(0, 20, len(seen)),
                                                   rng.uniform(-3, 3, len(seen))]).reshape(-1, 2)))
    return out


def same_frame(a: Frame, b: Frame) -> bool:
    """Field by field, arrays by dtype, shape and bytes."""
    for f in dataclasses.fields(Frame):
        u, v = getattr(a, f.name), getattr(b, f.name)
        if isinstance(u, np.ndarray):
            if not (isinstance(v, np.ndarray) and u.dtype == v.dtype and u.shape == v.shape
                    and u.tobytes() == v.tobytes()):
                return False
        elif type(u) is not type(v) or u != v:
            return False
    return True


@pytest.mark.parametrize("seed", range(8))
def test_a_batch_gives_back_the_frames_sent_alone_bit_for_bit(seed):
    frames = random_frames(np.random.default_rng(seed), int(np.random.default_rng(seed).integers(1, 12)))
    batch = decode(encode(SensorFrames.from_frames(frames)), SensorFrames)
    alone = [decode(encode(SensorFrame.from_frame(f)), SensorFrame).to_frame() for f in frames]
    got = batch.frames()
    assert len(got) == len(alone) and all(same_frame(a, b) for a, b in zip(got, alone))
    assert got[0].z.flags.writeable and got[0].control.flags.writeable  # copies, as to_frame gives


def test_a_batch_without_sightings_sends_no_robot_counts():
    frames = [dataclasses.replace(f, robots_seen=(), z_robots=np.zeros((0, 2)))
              for f in random_frames(np.random.default_rng(1), 4)]
    msg = SensorFrames.from_frames(frames)
    assert len(msg.robot_counts) == 0 and msg.robots_seen == []
    assert all(f.robots_seen == () and f.z_robots.shape == (0, 2) for f in decode(encode(msg)).frames())


def test_from_frames_refuses_nothing_and_mixed_robots():
    with pytest.raises(ValueError):
        SensorFrames.from_frames([])
    rng = np.random.default_rng(2)
    with pytest.raises(ValueError):
        SensorFrames.from_frames(random_frames(rng, 1) + random_frames(rng, 1, robot="r2", first=2))


def _fields(frames: list[Frame]) -> dict:
    """The msgpack field map of a valid batch, to break one field at a time."""
    return msgpack.unpackb(encode(SensorFrames.from_frames(frames)), raw=False)


def _arr(a: np.ndarray) -> dict:
    data = np.ascontiguousarray(a).astype(a.dtype.newbyteorder("<")).tobytes()
    return {"dtype": a.dtype.name, "shape": list(a.shape), "data": data}


def _broken(**changes) -> bytes:
    rng = np.random.default_rng(5)
    frames = [dataclasses.replace(f, robots_seen=(), z_robots=np.zeros((0, 2))) for f in random_frames(rng, 5)]
    frames[1] = dataclasses.replace(frames[1], robots_seen=("r2", "r3"), z_robots=np.array([[3.0, 0.1], [4.0, -0.2]]))
    fields = _fields(frames)
    for name, value in changes.items():
        fields[name] = _arr(value) if isinstance(value, np.ndarray) else value
    return msgpack.packb(fields, use_bin_type=True)


@pytest.mark.parametrize("changes, reason", [
    ({"steps": np.array([1, 2, 2, 4, 5])}, "schema"),  # not strictly increasing
    ({"steps": np.array([5, 4, 3, 2, 1])}, "schema"),
    ({"steps": np.array([-1, 0, 1, 2, 3])}, "schema"),
    ({"steps": np.array([1, 2, 3, 4])}, "shape"),  # B disagrees across fields
    ({"dt": np.array([0.025, -0.025, 0.025, 0.025, 0.025])}, "schema"),
    ({"t": np.array([0.0, np.nan, 0.1, 0.2, 0.3])}, "non_finite"),
    ({"counts": np.array([0, 0, 0, 0, 99])}, "schema"),  # do not sum to the rows
    ({"counts": np.array([-1, 0, 0, 0, 0])}, "schema"),
    ({"robot_counts": np.array([0, 1, 0, 0, 0])}, "schema"),  # 1 != 2 robots seen
    ({"robot_counts": np.array([0, 2, 0])}, "schema"),  # not one per frame
    ({"robot_counts": np.zeros(0, dtype=np.int64)}, "schema"),  # robots seen, no counts
    ({"robots_seen": ["r2", "r2"]}, "schema"),  # twice in one frame
    ({"robots_seen": ["r1", "r3"]}, "schema"),  # a robot does not see itself
    ({"z_robots": np.array([[-3.0, 0.1], [4.0, -0.2]])}, "schema"),
    ({"observed": np.array([1, 0, 1, 0, 1], dtype=np.int64)}, "shape"),  # dtype
    ({"kind": "sensor_frames", "extra": 1}, "schema"),
])
def test_the_decoder_rejects_malformed_batches(changes, reason):
    with pytest.raises(ProtocolError) as exc:
        decode(_broken(**changes), SensorFrames)
    assert exc.value.reason == reason, exc.value


def test_an_empty_batch_and_negative_ids_are_rejected():
    f = random_frames(np.random.default_rng(3), 1)[0]
    f = dataclasses.replace(f, z=np.array([[1.0, 0.0]]), ids=np.array([-4]), observed=True)
    with pytest.raises(ProtocolError, match="ids"):
        SensorFrames.from_frames([f])
    empty = {**_fields([dataclasses.replace(f, ids=np.array([4]))])}
    for name in ("steps", "t", "dt", "observed", "counts"):
        empty[name] = _arr(np.zeros(0, dtype=np.dtype(empty[name]["dtype"])))
    empty["control"], empty["z"] = _arr(np.zeros((0, 2))), _arr(np.zeros((0, 2)))
    empty["ids"] = _arr(np.zeros(0, np.int64))
    with pytest.raises(ProtocolError, match="at least one frame"):
        decode(msgpack.packb(empty, use_bin_type=True), SensorFrames)


def test_the_batch_size_is_capped_from_the_header():
    payload = encode(SensorFrames.from_frames(random_frames(np.random.default_rng(4), 6)))
    assert len(decode(payload, limits=Limits(max_batch=6)).steps) == 6
    with pytest.raises(ProtocolError) as exc:
        decode(payload, limits=Limits(max_batch=5))
    assert exc.value.reason == "too_large"


def test_a_batch_is_admitted_on_its_robots_frames_key_only():
    payload = encode(SensorFrames.from_frames(random_frames(np.random.default_rng(6), 3)))
    assert len(Admission("s").admit("cslam/s/frames/r1", payload, SensorFrames).steps) == 3
    for key in ("cslam/s/frames/r2", "cslam/s/archive/r1"):
        with pytest.raises(ProtocolError) as exc:
            Admission("s").admit(key, payload, SensorFrames)
        assert exc.value.reason == "spoofed"


class Pub:
    def __init__(self, name: str) -> None:
        self.name = name


@pytest.mark.parametrize("batch", [True, False])
def test_a_burst_sends_the_graphs_first_then_the_frames_and_archives_them(batch):
    rng = np.random.default_rng(7)
    frames = {r: random_frames(rng, 7, robot=r) for r in ("r1", "r2")}
    pubs = {r: Pub(r) for r in frames}
    archive = {r: FrameArchive() for r in frames}
    burst, sent = Burst(pubs, archive, batch), []
    for i in range(4):
        burst.add_graph(Pub("graph"), b"g%d" % i)
        for r in frames:
            burst.add_frame(r, frames[r][i])
    burst.send(lambda pub, payload: sent.append((pub.name, payload)))
    assert [p for n, p in sent[:4]] == [b"g0", b"g1", b"g2", b"g3"]
    rest = sent[4:]
    assert len(rest) == (2 if batch else 8)
    for r in frames:
        got = [f for n, p in rest if n == r for f in
               (decode(p, SensorFrames).frames() if batch else [decode(p, SensorFrame).to_frame()])]
        assert all(same_frame(a, b) for a, b in zip(got, frames[r])) and len(got) == 4
    burst.send(lambda pub, payload: sent.append((pub.name, payload)))
    assert len(sent) == 4 + len(rest)  # sent once, then forgotten
    for i in range(4, 7):  # a second burst, of 3
        for r in frames:
            burst.add_frame(r, frames[r][i])
    burst.send(lambda pub, payload: sent.append((pub.name, payload)))
    for r in frames:  # what a lockstep world sends, also across the two bursts
        assert len(archive[r]) == 7
        assert archive[r][0:7] == [frame_payload(f) for f in frames[r]]
        assert archive[r][2:6] == [frame_payload(f) for f in frames[r][2:6]]
