"""The world process: steps ``sim.world.World`` and publishes each robot's frames over Zenoh.

Frames go out on a reliable, blocking publisher per robot (never dropped, in order) and
are kept in memory for the frame-archive queryable. Pace (``WorldConfig.pace``): ``factor``
times realtime (in bursts of ``burst_s`` of world time, each robot's burst as one ``SensorFrames``;
``swarm.node.burst``), or lockstep (batches of ``lockstep_batch`` steps, batch n+1 sent once every live
robot has acked batch n - 1, and the end only once every frame is acked). Zenoh
callbacks only enqueue typed events (``swarm.node.events``); the main loop steps, and two service
threads answer queries (``swarm.node.world_queries``): one for status and truth, one for the
archive and the truth log, so the world answers its status within a second whatever the archive does.
Log lines go through ``swarm.node.log`` (whole lines; rejected messages rate-limited).

A robot whose liveliness token goes (killed, or frozen past the lease) is no longer
waited for in lockstep; when it comes back the world waits for its acks again, while it
catches up from the archive. With a comm range the world publishes the ``CommGraph``
of the true poses every step, before that step's frames.

Restart (``resume``): the world is deterministic for a scenario and seed, so a new world
re-derives everything by re-simulating. Once the robots are alive it asks their status,
re-simulates (archiving, not publishing) up to the furthest robot's step, counts every
robot as having acked its own step, and goes on from there; robots behind it fetch the
steps they miss from the archive.
"""
from __future__ import annotations

import contextlib
import queue
import threading
import time

import numpy as np
import zenoh

from protocol import keys
from protocol.codec import encode
from protocol.errors import ProtocolError
from protocol.guard import Admission
from protocol.messages import CommGraph, StepDone
from protocol.results import truth_log
from sim.world import World, in_range
from swarm.node.burst import Burst, FrameArchive, frame_payload
from swarm.node.config import WorldConfig
from swarm.node.events import PeerToken, StepDoneIn, WorldEvent, WorldQuery, WorldQueryIn
from swarm.node.log import RejectLog, log
from swarm.node.world_queries import WorldQueries
from swarm.node.world_resume import WorldResume


class WorldNode(WorldQueries, WorldResume):
    """The world on an open ``session``; ``run()`` returns the exit code."""

    def __init__(self, session: zenoh.Session, cfg: WorldConfig) -> None:
        sc = cfg.scenario
        self.session, self.cfg, self.world = session, cfg, cfg.source or World(sc, cfg.seed)
        self.ids = sc.robot_ids()
        self.archive: dict[str, FrameArchive] = {r: FrameArchive() for r in self.ids}
        self.traj = np.zeros((len(self.ids), sc.steps + 1, 3))
        self.traj[:, 0] = [self.world.poses[r] for r in self.ids]
        self.alive: set[str] = set()
        self.acked: dict[str, int] = {r: 0 for r in self.ids}
        self.events: queue.Queue[WorldEvent] = queue.Queue()
        self.stop = threading.Event()
        self.done = False
        self.admission = Admission(cfg.swarm)
        self.reject_log = RejectLog("cslam world")
        self._init_queries()
        self.t_start: float | None = None
        self.resumed_from: int | None = None

    def run(self) -> int:
        """Wait for the robots, step to the end, linger; 1 if the robots never all came.

        Every declaration is held in one ``ExitStack`` (undeclared in reverse order on the way
        out, also when declaring fails partway), after the service threads have stopped."""
        with contextlib.ExitStack() as declared:
            self._declare(declared)
            service = self._start_service()
            try:
                return self._run()
            finally:
                self.stop.set()
                for t in service:
                    t.join(timeout=5)
                self.reject_log.flush(force=True)

    def _run(self) -> int:
        if not self._robots_here():
            self._log(f"robots alive {sorted(self.alive)} of {self.ids} after {self.cfg.wait_robots_s:g} s")
            return 1
        if self.cfg.resume:
            self._fast_forward(self._robot_steps())
        self._run_steps()
        self.done = True
        self._wait(lambda: not self.alive, self.cfg.linger_s)
        return 0

    def _declare(self, declared: contextlib.ExitStack) -> None:
        """Publishers, subscribers, queryables, and the liveliness token last, each undeclared by ``declared``."""
        s, sw, ev, offer = self.session, self.cfg.swarm, self.events, self._offer

        def keep(d):
            declared.callback(d.undeclare)
            return d

        self.pubs = {r: keep(s.declare_publisher(keys.frames(sw, r), reliability=zenoh.Reliability.RELIABLE,
                                                 congestion_control=zenoh.CongestionControl.BLOCK,
                                                 priority=zenoh.Priority.DATA_HIGH)) for r in self.ids}
        keep(s.liveliness().declare_subscriber(keys.alive_all(sw), lambda x: ev.put(
            PeerToken(str(x.key_expr), x.kind == zenoh.SampleKind.PUT)), history=True))
        keep(s.declare_subscriber(keys.step_done_all(sw), lambda x: ev.put(
            StepDoneIn(str(x.key_expr), x.payload.to_bytes()))))
        for r in self.ids:
            keep(s.declare_queryable(keys.frame_archive(sw, r),
                                     lambda x, r=r: offer(WorldQueryIn(WorldQuery.ARCHIVE, r, x))))
        for kind, key in ((WorldQuery.TRUTH, keys.truth(sw)), (WorldQuery.STATUS, keys.world_status(sw)),
                          (WorldQuery.LOG, truth_log(sw))):
            keep(s.declare_queryable(key, lambda x, kind=kind: offer(WorldQueryIn(kind, None, x))))
        if self.cfg.scenario.comm_range is not None:
            self.graph_pub = keep(s.declare_publisher(keys.comm_graph(sw), reliability=zenoh.Reliability.RELIABLE,
                                                      congestion_control=zenoh.CongestionControl.BLOCK,
                                                      priority=zenoh.Priority.DATA_HIGH))
        keep(s.liveliness().declare_token(keys.world_alive(sw)))

    def _advance(self, out: Burst | None) -> int:
        """One world step: truth and frames into the archive; its CommGraph and frames into the burst
        ``out`` (None: archive only). Returns the step. A dataset source gives each robot a list of
        frames per step (possibly empty)."""
        frames = self.world.advance()
        k = self.world.step
        self.traj[:, k] = [self.world.poses[r] for r in self.ids]
        if out is not None and self.cfg.scenario.comm_range is not None:
            out.add_graph(self.graph_pub, encode(self._graph(k)))
        for r in self.ids:
            for frame in frames[r] if isinstance(frames[r], list) else [frames[r]]:
                if out is None:
                    self.archive[r].append(frame_payload(frame))
                else:
                    out.add_frame(r, frame)
        return k

    def _behind(self, floor: dict[str, int] | None = None) -> list[str]:
        """Live robots that have not acked every frame sent to them (frame numbers = archive length),
        or, given ``floor``, the first ``floor[robot]`` frames."""
        return sorted(r for r in self.alive
                      if self.acked[r] < (len(self.archive[r]) if floor is None else floor[r]))

    def _graph(self, k: int) -> CommGraph:
        """Pairs of robots within comm_range of each other at step k (true poses, as in-process)."""
        pairs = in_range(dict(zip(self.ids, self.traj[:, k])), self.cfg.scenario.comm_range)
        return CommGraph(step=k, edges=[[a, b] for a, b in sorted(pairs) if a < b])

    def _run_steps(self) -> None:
        p, steps = self.cfg.scenario.params, self.cfg.scenario.steps
        k0 = self.world.step
        self.t_start = time.monotonic()
        factor = self.cfg.pace.factor
        t0 = self.t_start - (k0 * p.dt / factor if factor else 0.0)
        burst = max(1, round(self.cfg.burst_s / p.dt)) if factor else self.cfg.lockstep_batch  # steps per burst
        out = Burst(self.pubs, self.archive, batch=burst > 1)  # a burst's frames: one message per robot
        while not self.world.done() and not self.stop.is_set():
            k = self._advance(out)
            if (k - k0) % burst and not self.world.done():
                continue  # the burst goes on
            if factor is None:
                self._lockstep_send(out, k)
            else:  # step k is due at the end of step k - 1
                self._wait(lambda: False, t0 + (k - 1) * p.dt / factor - time.monotonic())
                out.send(self._put)  # the burst's first frames (burst - 1) steps late
        self._log(f"published {self.world.step} of {steps} steps in {time.monotonic() - t0:.2f} s")

    def _lockstep_send(self, out: Burst, k: int) -> None:
        """Lockstep: send the burst ending at step ``k``, then wait until every live robot has acked
        the burst before it (the robots filter one burst while the world makes the next), and after
        the last step for every frame."""
        sent_before = {r: len(a) for r, a in self.archive.items()}
        out.send(self._put)
        floor = None if self.world.done() else sent_before
        if not self._wait(lambda: not self._behind(floor), self.cfg.step_timeout_s):
            self._log(f"step {k}: no StepDone from {self._behind(floor)} "
                      f"after {self.cfg.step_timeout_s:g} s, going on")

    @staticmethod
    def _put(pub, payload: bytes) -> None:
        pub.put(payload)

    def _wait(self, cond, timeout: float) -> bool:
        """Process events until ``cond()`` or ``timeout`` [s] (or stop); returns cond()."""
        deadline = time.monotonic() + timeout
        while not cond():
            self.reject_log.flush()
            left = deadline - time.monotonic()
            if left <= 0 or self.stop.is_set():
                return cond()
            try:
                self._event(self.events.get(timeout=min(left, 0.1)))
            except queue.Empty:
                pass
        return True

    def _event(self, ev: WorldEvent) -> None:
        (self._token if isinstance(ev, PeerToken) else self._step_done)(ev)

    def _token(self, ev: PeerToken) -> None:
        """A robot of the run came (waited for again in lockstep) or went (no longer waited for)."""
        try:
            robot = keys.robot_from_key(ev.key, "alive", self.cfg.swarm)
        except keys.BadName:
            return
        if robot in self.acked:
            (self.alive.add if ev.alive else self.alive.discard)(robot)

    def _step_done(self, ev: StepDoneIn) -> None:
        """A robot acknowledged its frames up to ``step`` (admitted by the guard, else logged)."""
        try:
            msg = self.admission.admit(ev.key, ev.payload, StepDone)
        except ProtocolError as exc:
            self.reject_log.rejected(ev.key, exc)
            return
        if msg.robot in self.acked:
            self.acked[msg.robot] = max(self.acked[msg.robot], msg.step)

    def _log(self, text: str) -> None:
        log("cslam world", text)  # one whole line on stderr
