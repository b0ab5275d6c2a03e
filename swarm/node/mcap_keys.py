"""The key layout of a cslam recording (``swarm.node.mcap_record``): key kinds, origins, entries.

``classify`` splits a Zenoh key ``cslam/<swarm>/<kind>[/robot]/<id>`` into its swarm, kind
(:class:`Kind`) and robot; ``MODEL_OF`` names the wire model each kind carries; an
:class:`Entry` is one recorded message as the readers (``swarm.node.mcap_read``) give it.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass

import msgpack

PROFILE = "cslam"  # the MCAP header profile of every cslam recording
RUN_METADATA = "cslam.run"


class Kind(str, enum.Enum):
    """Key kinds of ``protocol.keys`` / ``protocol.results`` / ``protocol.events`` (the third key chunk)."""

    FRAMES = "frames"
    ARCHIVE = "archive"
    MAP = "map"
    FUSED = "fused"
    STEP_DONE = "done"
    STATUS = "status"
    TRUTH = "truth"
    COMM_GRAPH = "graph"
    ALIVE = "alive"
    RESULT = "result"
    TRUTH_LOG = "truthlog"
    CHAOS = "chaos"
    OTHER = "other"


class Origin(str, enum.Enum):
    """How a recorded message reached the recorder."""

    SAMPLE = "sample"
    REPLY = "reply"
    LIVELINESS = "liveliness"


#: kind -> kind literal of the wire model (``protocol.codec.MESSAGE_TYPES``)
MODEL_OF = {Kind.FRAMES: "sensor_frame", Kind.ARCHIVE: "sensor_frame", Kind.MAP: "map_summary",
            Kind.FUSED: "fused_map", Kind.STEP_DONE: "step_done", Kind.STATUS: "status",
            Kind.TRUTH: "ground_truth", Kind.COMM_GRAPH: "comm_graph", Kind.RESULT: "robot_result",
            Kind.TRUTH_LOG: "truth_log", Kind.CHAOS: "chaos_event"}
_ROBOT_KEYED = {Kind.FRAMES, Kind.ARCHIVE, Kind.MAP, Kind.FUSED, Kind.STEP_DONE, Kind.RESULT}


def payload_kind(payload: bytes) -> str | None:
    """The ``kind`` literal of an encoded message (``protocol.codec``: a msgpack map whose first
    entries are ``v`` and ``kind``), read without decoding the rest; None if it has none."""
    try:
        up = msgpack.Unpacker(raw=False, max_buffer_size=max(len(payload), 1))
        up.feed(payload)
        for _ in range(min(up.read_map_header(), 2)):
            if up.unpack() == "kind":
                kind = up.unpack()
                return kind if isinstance(kind, str) else None
            up.skip()
    except (ValueError, msgpack.UnpackException, msgpack.OutOfData, TypeError):
        return None
    return None


@dataclass(frozen=True)
class KeyInfo:
    """What a key says: swarm, kind, robot id (None for world/swarm-wide keys)."""

    swarm: str
    kind: Kind
    robot: str | None


def classify(key: str) -> KeyInfo:
    """Split ``cslam/<swarm>/<kind>[/robot]/<id>`` into a :class:`KeyInfo` (unknown kinds: OTHER)."""
    parts = str(key).split("/")
    swarm = parts[1] if len(parts) > 1 else ""
    try:
        kind = Kind(parts[2]) if len(parts) > 2 and parts[2] != Kind.OTHER.value else Kind.OTHER
    except ValueError:
        kind = Kind.OTHER
    robot = None
    if kind in _ROBOT_KEYED and len(parts) == 4:
        robot = parts[3]
    elif kind in (Kind.STATUS, Kind.ALIVE) and len(parts) == 5 and parts[3] == "robot":
        robot = parts[4]
    return KeyInfo(swarm, kind, robot)


def rename_swarm(key: str, swarm: str) -> str:
    """``key`` with its swarm chunk (the second) replaced by ``swarm``."""
    parts = str(key).split("/")
    return "/".join([parts[0], swarm, *parts[2:]]) if len(parts) > 2 else key


@dataclass(frozen=True)
class Entry:
    """One recorded message. Times [ns since the UNIX epoch]; payload = the exact bytes."""

    topic: str
    kind: Kind
    origin: Origin
    robot: str | None
    publisher: str
    log_ns: int
    pub_ns: int
    payload: bytes
