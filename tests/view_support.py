"""A short synthetic two-robot run for the ``cslam view`` tests, and Rerun read-back helpers.

``run(t0)``: swarm ``v``, robots r1 and r2, 10 steps 0.1 s apart. Per step and robot a
MapSummary (every particle of landmark i at TRUTH[i] + offset), a FusedMap (weights
``FUSED_WEIGHTS``) and a Status (Neff 40 + k, ``bytes_in`` 1000 k, ``bytes_out`` 500 k); a
GroundTruth, a TruthLog; liveliness: every node joins, r1 is lost after step 5 and back at
step 6, r2 and the world leave at the end; at step 5 a ChaosEvent (up restarting r1).
"""
from __future__ import annotations

import numpy as np
import pyarrow as pa

from protocol.events import ChaosEvent
from protocol.messages import FusedMapMessage, GroundTruth, MapSummary, Status
from protocol.results import TruthLog

TRUTH = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
SEC = 1_000_000_000
OFFSETS = {"r1": 0.3, "r2": 0.6}
PARTICLES = 4
FUSED_WEIGHTS = np.array([[0.8, 0.2], [0.4, 0.6]])  # (L, C) over robots r1, r2: means 0.6, 0.4
BYTES_IN_PER_STEP, BYTES_OUT_PER_STEP, STEP_S = 1000, 500, 0.1
CHAOS = ChaosEvent(action="restart", target="r1", step=5, fired_step=5)
FAULT = "r2=offset:3,0"


def summary(robot: str, k: int, offset: float) -> MapSummary:
    """Robot ``robot``'s MapSummary of step k: landmarks 0..2 at TRUTH + offset, in every particle."""
    pos = np.repeat((TRUTH[:3] + offset)[:, None, :], PARTICLES, axis=1).astype(np.float32)
    return MapSummary(robot=robot, step=k, seq=k, t=0.1 * k, pose=np.array([k, 2.0 * k, 0.1]),
                      weights=np.full(PARTICLES, 1 / PARTICLES), ids=np.arange(3, dtype=np.int64),
                      first_seen=np.zeros(3, np.int64), positions=pos,
                      covariances=np.tile(np.diag([0.04, 0.01]).astype(np.float32), (3, 1, 1)))


def fused(robot: str, k: int) -> FusedMapMessage:
    """Robot ``robot``'s mp fused map of step k: landmarks 1, 2 at TRUTH + 0.5."""
    return FusedMapMessage(robot=robot, step=k, seq=k, method="mp", ids=np.array([1, 2], np.int64),
                           positions=TRUTH[1:3] + 0.5, robots=["r1", "r2"], weights=FUSED_WEIGHTS, round_ms=3.0)


def status(robot: str, k: int) -> Status:
    """Robot ``robot``'s Status at step k (counters growing by a fixed amount per step)."""
    return Status(role="robot", id=robot, pid=1, step=k, neff=40.0 + k, bytes_in=BYTES_IN_PER_STEP * k,
                  bytes_out=BYTES_OUT_PER_STEP * k)


def run(t0: int) -> list[tuple[str, str, object, int]]:
    """(origin, key, message or alive flag, receive ns) of the run starting at t0 (see the module docstring)."""
    gt = GroundTruth(step=0, landmarks=TRUTH, robots=["r1", "r2"], poses=np.zeros((2, 3)))
    out = [("live", "cslam/v/alive/world", True, t0), ("live", "cslam/v/alive/robot/r1", True, t0),
           ("live", "cslam/v/alive/robot/r2", True, t0), ("reply", "cslam/v/truth", gt, t0 + SEC // 10)]
    for k in range(1, 11):
        t = t0 + int(1.5 * SEC) + k * int(STEP_S * SEC)
        if k == 6:
            out.append(("live", "cslam/v/alive/robot/r1", True, t - SEC // 50))
        for r, off in OFFSETS.items():
            out += [("sample", f"cslam/v/map/{r}", summary(r, k, off), t),
                    ("sample", f"cslam/v/fused/{r}", fused(r, k), t),
                    ("reply", f"cslam/v/status/robot/{r}", status(r, k), t)]
        if k == 5:
            out += [("live", "cslam/v/alive/robot/r1", False, t + SEC // 50),
                    ("sample", "cslam/v/chaos", CHAOS, t + SEC // 40)]
    traj = np.stack([np.column_stack([np.arange(11.0), np.zeros(11), np.zeros(11)])] * 2)
    t_end = t0 + int(2.7 * SEC)
    log = TruthLog(step=10, done=True, robots=["r1", "r2"], traj=traj, landmarks=TRUTH)
    out.append(("reply", "cslam/v/truthlog", log, t_end - SEC // 10))
    return out + [("live", "cslam/v/alive/robot/r2", False, t_end), ("live", "cslam/v/alive/world", False, t_end)]


def record(path, entries, meta: dict | None = None, chunk_bytes: int = 1 << 20) -> None:
    """Write ``entries`` (as ``run`` gives them) into a recording at ``path``, metadata ``meta``."""
    from protocol.codec import encode
    from swarm.node.mcap_record import RUN_METADATA, Origin, RecordingWriter

    with RecordingWriter(path, chunk_bytes=chunk_bytes) as w:
        if meta:
            w.metadata(RUN_METADATA, meta)
        for origin, key, msg, t in entries:
            if origin == "live":
                w.liveliness(key, msg, t)
            else:
                w.raw(key, encode(msg), t, origin=Origin.SAMPLE if origin == "sample" else Origin.REPLY)


def compact(entries: list[tuple[str, str, object, int]]) -> list[tuple[str, str, object, int]]:
    """``entries`` with every MapSummary sent as a MapUpdate (``--map-wire compact``: a full one,
    then deltas on it), as ``protocol.delta.MapEncoder`` makes them."""
    from protocol.delta import MapEncoder
    from swarm.core.fusion.types import RobotMap

    enc: dict[str, MapEncoder] = {}
    out = []
    for origin, key, msg, t in entries:
        if isinstance(msg, MapSummary):
            m = RobotMap(msg.robot, msg.weights, msg.ids, msg.positions, msg.covariances, msg.first_seen)
            msg = enc.setdefault(msg.robot, MapEncoder(msg.robot, 7)).encode(m, msg.step, msg.seq, msg.t,
                                                                              msg.pose).sent
        out.append((origin, key, msg, t))
    updates = [m for _, _, m, _ in out if type(m).__name__ == "MapUpdate"]
    assert any(u.base is None for u in updates) and any(u.base is not None for u in updates)  # full and deltas
    return out


def columns(path) -> dict[str, dict[str, list]]:
    """entity path -> component/index column -> values of every row, in row order (Rerun's own reader)."""
    from rerun.chunk import RrdReader

    out: dict[str, dict[str, list]] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        batch = chunk.to_record_batch()
        cols = out.setdefault(chunk.entity_path, {})
        for name in batch.schema.names:
            col = batch.column(name)
            col = col.cast(pa.int64()) if pa.types.is_timestamp(col.type) else col  # ns, not datetimes
            cols.setdefault(name, []).extend(col.to_pylist())
    return out


def texts(cols: dict) -> list[str]:
    """The ``events`` text log entries, in row order."""
    return [t[0] for t in cols["/events"]["TextLog:text"]]


def scalars(cols: dict, entity: str) -> list[float]:
    """The values of a Scalars entity, in row order."""
    return [v[0] for v in cols[entity]["Scalars:scalars"]]
