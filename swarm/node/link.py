"""The robot node's Zenoh side: its declarations, its puts, its queries. One job: talking.

Every publisher, subscriber, queryable and the liveliness token live in one
``contextlib.ExitStack`` (undeclared in reverse order by ``close``). Callbacks only
enqueue typed events (``swarm.node.events``) or frame payloads: nothing runs inside a
Zenoh callback. Puts are counted (``swarm.node.status.Counters``).
"""
from __future__ import annotations

import contextlib
import queue
import secrets
from typing import Callable, Iterator

import numpy as np
import zenoh

from protocol import keys
from protocol.codec import encode
from protocol.delta import MapEncoder, marginal_fields, track_fields
from protocol.errors import ProtocolError
from protocol.guard import Admission
from protocol.messages import FusedMapMessage
from protocol.messages import GroundTruth, MapSummary, StepDone, map_frame
from protocol.results import result as result_key
from swarm.core.fusion.types import FusedMap
from swarm.core.robot import MapOut
from swarm.node.config import MapWire, RobotConfig
from swarm.node.events import GraphIn, PeerMapIn, PeerToken, QueryIn, QueryKind, WorldProbeReply, WorldToken
from swarm.node.log import log
from swarm.node.status import Counters

ARCHIVE_TIMEOUT_S = 2.0
WORLD_PROBE_TIMEOUT_S = 1.0
_REL, _BLOCK, _DROP = zenoh.Reliability.RELIABLE, zenoh.CongestionControl.BLOCK, zenoh.CongestionControl.DROP


class RobotLink:
    """One robot's session: ``declare`` everything, put maps/fused maps/StepDone, ask the world."""

    def __init__(self, session: zenoh.Session | None, cfg: RobotConfig, counters: Counters) -> None:
        self.session, self.cfg, self.counters = session, cfg, counters
        self.map_seq = self.fused_seq = self.archive_queries = self.map_pulls = 0
        self.latest_map: bytes | None = None  # the full MapUpdate of our last summary (answers map queries)
        self.frame = map_frame(cfg.core.known_starts)  # what our summaries say
        self.map_encoder = MapEncoder(cfg.robot, secrets.randbits(63), frame=self.frame)  # force_full() on (re)join
        self._truth: np.ndarray | None = None
        self._admission = Admission(cfg.swarm)
        self._stack = contextlib.ExitStack()

    def declare(self, frames_q: queue.Queue, control_q: queue.Queue, comm_graphs: bool) -> None:
        """Declare publishers, subscribers and queryables; the liveliness token last (the world waits for it)."""
        s, q, sw, me = self.session, control_q, self.cfg.swarm, self.cfg.robot
        live = s.liveliness()
        self.map_pub = self._keep(s.declare_publisher(keys.map_summary(sw, me), reliability=_REL,
                                                      congestion_control=_BLOCK if self.cfg.lockstep else _DROP))
        self.fused_pub = self._keep(s.declare_publisher(keys.fused(sw, me), congestion_control=_DROP))
        self.done_pub = self._keep(s.declare_publisher(keys.step_done(sw, me), reliability=_REL,
                                                       congestion_control=_BLOCK, priority=zenoh.Priority.DATA_HIGH))
        own_map = keys.map_summary(sw, me)
        self._keep(s.declare_subscriber(keys.frames(sw, me), lambda x: frames_q.put(
            (str(x.key_expr), x.payload.to_bytes()))))
        for peer in self.cfg.scenario.robot_ids():  # the run's other robots only: nothing we would ignore arrives
            if peer != me:
                self._keep(s.declare_subscriber(keys.map_summary(sw, peer), lambda x: q.put(
                    PeerMapIn(str(x.key_expr), x.payload.to_bytes()))))
        self._keep(live.declare_subscriber(keys.alive_all(sw), lambda x: q.put(
            PeerToken(str(x.key_expr), x.kind == zenoh.SampleKind.PUT)), history=True))
        self._keep(live.declare_subscriber(keys.world_alive(sw), lambda x: q.put(
            WorldToken(x.kind == zenoh.SampleKind.PUT)), history=True))
        for kind, key in ((QueryKind.LATEST, own_map), (QueryKind.STATUS, keys.status(sw, me)),
                          (QueryKind.RESULT, result_key(sw, me))):
            self._keep(s.declare_queryable(key, lambda x, kind=kind: q.put(QueryIn(kind, x))))
        if comm_graphs:
            self._keep(s.declare_subscriber(keys.comm_graph(sw), lambda x: q.put(
                GraphIn(str(x.key_expr), x.payload.to_bytes()))))
        self._keep(live.declare_token(keys.alive(sw, me)))

    def _keep(self, declared):
        self._stack.callback(declared.undeclare)
        return declared

    def close(self) -> None:
        """Undeclare everything, the token first."""
        self._stack.close()

    def put_map(self, o: MapOut) -> None:
        """Publish the core's summary ``o`` with the next seq (and keep it for map queries): a MapSummary,
        or with ``MapWire.COMPACT`` a MapUpdate, a delta on our last full update or a full one
        (``protocol.delta``; the full update of this seq answers map queries)."""
        if self.cfg.map_wire is MapWire.COMPACT:
            out = self.map_encoder.encode(o.summary, o.step, self.map_seq, o.t, o.pose)
            self.map_seq += 1
            self.latest_map = encode(out.full)
            self._put(self.map_pub, self.latest_map if out.sent is out.full else encode(out.sent))
            return
        m = o.summary
        msg = MapSummary(robot=self.cfg.robot, step=o.step, seq=self.map_seq, t=o.t,
                         pose=np.asarray(o.pose, np.float64), weights=np.asarray(m.weights, np.float64),
                         ids=np.asarray(m.ids, np.int64), first_seen=np.asarray(m.first_seen, np.int64),
                         positions=np.ascontiguousarray(m.positions, np.float32),
                         covariances=np.ascontiguousarray(m.covariances, np.float32), frame=self.frame,
                         **marginal_fields(m), **track_fields(m))
        self.map_seq += 1
        self.latest_map = encode(msg)
        self._put(self.map_pub, self.latest_map)

    def put_fused(self, step: int, method: str, f: FusedMap, ms: float) -> None:
        """Publish one method's fused map of ``step`` (latest-wins, may be dropped); ms : round time."""
        msg = FusedMapMessage(robot=self.cfg.robot, step=step, seq=self.fused_seq, method=method,
                       ids=f.ids.astype("int64"), positions=f.positions.astype("float64"),
                       robots=list(f.robots), weights=f.weights.astype("float64"), round_ms=ms)
        self.fused_seq += 1
        self._put(self.fused_pub, encode(msg))

    def put_step_done(self, step: int) -> None:
        """Lockstep: acknowledge step ``step`` to the world."""
        self._put(self.done_pub, encode(StepDone(robot=self.cfg.robot, step=step)))

    def _put(self, publisher, payload: bytes) -> None:
        publisher.put(payload)
        self.counters.outbound(len(payload))

    def archive(self, lo: int, hi: int) -> Iterator[tuple[str, bytes]]:
        """(key, payload) of the world archive's frames lo..hi (hi - lo < keys.MAX_ARCHIVE_SPAN)."""
        self.archive_queries += 1
        sel = keys.frame_archive_selector(self.cfg.swarm, self.cfg.robot, lo, hi)
        for reply in self.session.get(sel, consolidation=zenoh.ConsolidationMode.NONE, timeout=ARCHIVE_TIMEOUT_S):
            if reply.ok is not None:
                yield str(reply.ok.key_expr), reply.ok.payload.to_bytes()

    def peer_maps(self) -> list[PeerMapIn]:
        """The peers' latest summaries, asked for and waited for (a resumed robot: they may publish no more)."""
        got = (self._peer_map(r) for r in self.session.get(
            keys.map_all(self.cfg.swarm), consolidation=zenoh.ConsolidationMode.NONE, timeout=1.0))
        return [e for e in got if e is not None]

    def ask_peer_maps(self, control_q: queue.Queue) -> None:
        """Ask every robot's map queryable for its latest summary without waiting: each reply comes as
        a PeerMapIn on ``control_q``, as a pushed one does. The pull that mends a push route Zenoh did
        not rebuild (docs/zenoh-notes.md, "Pushes lost after a router restart")."""
        def handler(reply) -> None:  # enqueue only
            if (event := self._peer_map(reply)) is not None:
                control_q.put(event)

        self.map_pulls += 1
        self.session.get(keys.map_all(self.cfg.swarm), handler=handler, consolidation=zenoh.ConsolidationMode.NONE,
                         timeout=ARCHIVE_TIMEOUT_S)

    def _peer_map(self, reply) -> PeerMapIn | None:
        """A map query's reply as a PeerMapIn; None for an error reply or our own map."""
        if reply.ok is None or str(reply.ok.key_expr) == keys.map_summary(self.cfg.swarm, self.cfg.robot):
            return None
        return PeerMapIn(str(reply.ok.key_expr), reply.ok.payload.to_bytes())

    def truth_landmarks(self) -> np.ndarray:
        """True landmarks (M, 2) from the world's truth queryable (cached; a noise fault needs them).

        Until the world answers, the scenario's landmarks stand in (the same array in simulation).
        """
        if self._truth is None:
            for reply in self.session.get(keys.truth(self.cfg.swarm), timeout=ARCHIVE_TIMEOUT_S):
                if reply.ok is None:
                    continue
                key = str(reply.ok.key_expr)
                try:
                    gt = self._admission.admit(key, reply.ok.payload.to_bytes(), GroundTruth)
                except ProtocolError as exc:
                    self.counters.reject(key, exc)
                    continue
                self._truth = np.asarray(gt.landmarks, np.float64)[np.argsort(gt.landmark_ids())]
            if self._truth is None:
                log(f"cslam robot {self.cfg.robot}", "no truth from the world yet; using the scenario's")
                return self.cfg.scenario.landmarks
        return self._truth

    def probe_world(self, control_q: queue.Queue) -> None:
        """Ask liveliness whether the world's token is there; the answer comes as a WorldProbeReply."""
        handler: Callable = lambda reply: control_q.put(WorldProbeReply(reply.ok is not None))  # noqa: E731
        self.session.liveliness().get(keys.world_alive(self.cfg.swarm), timeout=WORLD_PROBE_TIMEOUT_S,
                                      handler=handler)
