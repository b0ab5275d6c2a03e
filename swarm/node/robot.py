"""A robot process of the swarm: FastSLAM 2.0 on its frames, map exchange, fusion, status.

Threads: Zenoh callbacks only enqueue; the filter thread (``swarm.node.frames``) applies
frames in order; the fusion thread (``swarm.node.fusion``) fuses; the main thread
decodes peer maps, tracks liveliness and answers the status/result queryables.
The filter is built exactly as ``swarm.runner.simulate`` builds it, so the local map
equals the in-process run's bit for bit.
"""
from __future__ import annotations

import queue
import sys
import threading
import time

import zenoh

from protocol import keys
from protocol.codec import encode
from protocol.errors import ProtocolError
from protocol.guard import Admission
from protocol.messages import FusedMap as FusedMsg
from protocol.messages import MapSummary
from protocol.results import result as result_key
from sim.world import filter_rng
from swarm.filter import FastSLAM2
from swarm.fusion.types import FusedMap, RobotMap
from swarm.node.config import RobotConfig
from swarm.node.frames import FrameLoop
from swarm.node.fusion import FusionWorker
from swarm.node.record import Recorder
from swarm.node.state import FrameSequencer, PeerMaps
from swarm.node.status import Counters, robot_status

_REL, _BLOCK, _DROP = zenoh.Reliability.RELIABLE, zenoh.CongestionControl.BLOCK, zenoh.CongestionControl.DROP


class RobotNode(FrameLoop):
    """One robot on an open ``session``; ``run()`` returns the exit code."""

    def __init__(self, session: zenoh.Session, cfg: RobotConfig) -> None:
        sc = cfg.scenario
        spec = sc.robots[cfg.index]
        self.session, self.cfg = session, cfg
        self.filter = FastSLAM2(sc.params, spec.start, filter_rng(cfg.seed, cfg.index),
                                capacity=len(sc.landmarks))
        fusing = bool(cfg.methods) and cfg.honest and len(sc.robots) > 1
        self.recorder = Recorder(cfg.robot, cfg.steps, spec.start, cfg.methods if fusing else ())
        self.admission, self.frame_admission = Admission(cfg.swarm), Admission(cfg.swarm)
        self.counters = Counters(f"cslam robot {cfg.robot}")
        self.sequencer, self.peers = FrameSequencer(), PeerMaps(cfg.robot)
        self.stop = threading.Event()
        self.frames_q: queue.Queue = queue.Queue()
        self.control_q: queue.Queue = queue.Queue()
        self.fusion = FusionWorker(cfg, self.peers, self.recorder, self._publish_fused, self.stop)
        self.map_seq = self.fused_seq = self.archive_queries = 0
        self.world_seen = self.world_alive = False
        self._gone: set[str] = set()
        self._decl: list = []

    def is_done(self) -> bool:
        """The last step is filtered and its fusion round (if any) recorded."""
        return self.recorder.done(bool(self.recorder.methods))

    def run(self) -> int:
        """Declare everything, run until the world leaves after the last step or ``stop``."""
        self._declare()
        threads = [threading.Thread(target=self._filter_loop, name=f"filter-{self.cfg.robot}", daemon=True)]
        threads[0].start()
        self.fusion.start()
        code = 0
        try:
            while not self.stop.is_set():
                try:
                    self._handle(self.control_q.get(timeout=0.2))
                except queue.Empty:
                    pass
                if self.world_seen and not self.world_alive:
                    if not self.is_done():
                        self._log(f"world left at step {self.recorder.step} before the end")
                        code = 1
                    break
        finally:
            self.stop.set()
            threads[0].join(timeout=5)
            self.fusion.thread.join(timeout=5)
            for d in reversed(self._decl):
                d.undeclare()
        return code

    def _declare(self) -> None:
        cfg, s, q = self.cfg, self.session, self.control_q
        sw, me = cfg.swarm, cfg.robot
        live = s.liveliness()
        self.map_pub = s.declare_publisher(keys.map_summary(sw, me), reliability=_REL,
                                           congestion_control=_BLOCK if cfg.lockstep else _DROP)
        self.fused_pub = s.declare_publisher(keys.fused(sw, me), congestion_control=_DROP)
        self.done_pub = s.declare_publisher(keys.step_done(sw, me), reliability=_REL,
                                            congestion_control=_BLOCK, priority=zenoh.Priority.DATA_HIGH)
        self._decl += [self.map_pub, self.fused_pub, self.done_pub,
                       s.declare_subscriber(keys.frames(sw, me), lambda x: self.frames_q.put(
                           (str(x.key_expr), x.payload.to_bytes()))),
                       s.declare_subscriber(keys.map_all(sw), lambda x: q.put(
                           ("map", str(x.key_expr), x.payload.to_bytes()))),
                       live.declare_subscriber(keys.alive_all(sw), lambda x: q.put(
                           ("alive", x.kind, str(x.key_expr))), history=True),
                       live.declare_subscriber(keys.world_alive(sw), lambda x: q.put(
                           ("world", x.kind, "")), history=True),
                       s.declare_queryable(keys.status(sw, me), lambda x: q.put(("status", x, ""))),
                       s.declare_queryable(result_key(sw, me), lambda x: q.put(("result", x, "")))]
        self._decl.append(live.declare_token(keys.alive(sw, me)))  # last: the world waits for it

    def _handle(self, event: tuple) -> None:
        kind, a, b = event
        if kind == "map":
            self._take_map(a, b)
        elif kind == "alive":
            self._liveliness(a, b)
        elif kind == "world":
            self.world_alive = a == zenoh.SampleKind.PUT
            self.world_seen |= self.world_alive
        else:
            try:
                self._reply(kind, a)
            except Exception as exc:  # a failed reply costs a log line, never the node
                self._log(f"{kind} query failed: {exc!r}")

    def _reply(self, kind: str, query) -> None:
        """Answer a status or result query with our own concrete key."""
        sw, me = self.cfg.swarm, self.cfg.robot
        with query:
            if kind == "status":
                msg, key = robot_status(self, time.monotonic()), keys.status(sw, me)
            else:
                msg, key = self.recorder.message(self.is_done()), result_key(sw, me)
            payload = encode(msg)
            query.reply(key, payload)
            self.counters.outbound(len(payload))

    def _take_map(self, key: str, payload: bytes) -> None:
        """Admit a peer's MapSummary (own ones ignored) and keep it."""
        if key == keys.map_summary(self.cfg.swarm, self.cfg.robot):
            return
        self.counters.inbound(len(payload))
        try:
            m = self.admission.admit(key, payload, MapSummary, time.monotonic())
        except ProtocolError as exc:
            self.counters.reject(key, exc)
            return
        self.peers.put(m.robot, m.step, RobotMap(m.robot, m.weights, m.ids, m.positions,
                                                 m.covariances, m.first_seen))

    def _liveliness(self, kind, key: str) -> None:
        try:
            robot = keys.robot_from_key(key, "alive", self.cfg.swarm)
        except keys.BadName:
            return
        alive = kind == zenoh.SampleKind.PUT
        if alive and robot in self._gone:
            self._gone.discard(robot)
            self.admission.reset(robot)  # a restarted peer starts its seq over
        elif not alive:
            self._gone.add(robot)
        self.peers.set_alive(robot, alive)

    def _publish_fused(self, step: int, method: str, f: FusedMap, ms: float) -> None:
        """Publish one method's fused map of ``step`` (latest-wins, may be dropped)."""
        msg = FusedMsg(robot=self.cfg.robot, step=step, seq=self.fused_seq, method=method,
                       ids=f.ids.astype("int64"), positions=f.positions.astype("float64"),
                       robots=list(f.robots), weights=f.weights.astype("float64"), round_ms=ms)
        self.fused_seq += 1
        self._put(self.fused_pub, encode(msg))

    def _log(self, text: str) -> None:
        print(f"cslam robot {self.cfg.robot}: {text}", file=sys.stderr, flush=True)
