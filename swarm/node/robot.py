"""A robot process of the swarm: FastSLAM 2.0 on its frames, map exchange, fusion, status.

Parts with one job each: the core (``swarm.core.robot.RobotCore``) is the robot; the link
(``swarm.node.link``) talks Zenoh, its callbacks only enqueue; the filter thread
(``swarm.node.frames``) feeds the core its frames in order; the fusion thread
(``swarm.node.fusion``) runs its rounds; the main thread hands peers' maps and tokens to
the inbox (``swarm.node.inbox``), follows the world (``swarm.node.rejoin.WorldWatch``),
applies the rejoin policy and answers the queryables.
The core is configured by ``swarm.run.setup`` as ``cslam simulate`` configures it, so in
lockstep the local map equals the in-process run's bit for bit.

Failure policies (docs in ``swarm.cli.robot``):
- peer loss: a peer whose liveliness token goes (SIGKILL: ms; frozen or cut: after the
  2 s lease) is listed in ``extra.lost``, leaves ``peers_alive``, and its last map is still
  fused until ``peer_ttl_s`` after it was received (``swarm.core.peers.PeerMaps``);
- restart: with ``state_dir`` the filter thread checkpoints every ``checkpoint_every``
  steps and on SIGTERM; ``resume`` restores it, replays the missed frames from the world's
  archive and rejoins. Its map seq continues from the checkpoint; peers forget its seq
  history (``Admission.reset``) when its token reappears, so the replayed maps are accepted;
- world loss: the robot keeps its maps and answers status/result queries
  (``extra.world_alive`` false) and goes on when a world comes back; it exits 1 only
  after ``world_timeout_s`` without one (0 after the last step: the normal end);
- comm range: peers' maps of step k are kept only if the world's CommGraph of step k
  links us (else counted in ``rejected.out_of_range``);
- a bug in the filter thread: its traceback is logged and the node stops with exit code 1
  (with a state dir, ``--resume`` goes on from the last checkpoint) rather than hang;
- stuck behind a gap the archive does not fill for ``stall_s``, the world lost that long
  but its token still found by a liveliness query, or SIGUSR1: the node stops
  and leaves ``rejoin_state``, and a new node on a new session goes on from it
  (``swarm.node.rejoin``).
"""
from __future__ import annotations

import queue
import threading
import time

import zenoh

from protocol import keys
from protocol.codec import encode
from protocol.results import result as result_key
from swarm.core.robot import FuseDue
from swarm.node import checkpoint
from swarm.node.config import REALTIME, Pace, RobotConfig
from swarm.node.events import Event, GraphIn, PeerMapIn, PeerToken, QueryIn, QueryKind, WorldProbeReply, WorldToken
from swarm.node.frames import FilterLoop
from swarm.node.fusion import FusionWorker
from swarm.node.inbox import PeerInbox
from swarm.node.link import RobotLink
from swarm.node.log import log
from swarm.node.record import result_message
from swarm.node.rejoin import RejoinPolicy, StallWatch, WorldWatch
from swarm.node.status import Counters, robot_status
from swarm.run.setup import make_core, scenario_core


class RobotNode:
    """One robot on an open ``session`` (None in unit tests); ``run()`` returns the exit code.

    Parts: ``core`` (the robot), ``link`` (Zenoh), ``loop`` (filter thread), ``fusion``
    (fusion thread), ``inbox`` (peers), ``world`` and ``rejoin`` (policies). ``restore`` :
    the ``rejoin_state`` a previous node of this process left (else None).
    """

    def __init__(self, session: zenoh.Session | None, cfg: RobotConfig, restore: dict | None = None) -> None:
        self.cfg, self.name = cfg, f"cslam robot {cfg.robot}"
        self.stop = threading.Event()
        self.counters = Counters(self.name)
        self.link = RobotLink(session, cfg, self.counters)
        self.core = make_core(cfg.core, self.link.truth_landmarks, time.monotonic)
        self.inbox = PeerInbox(cfg, self.core, self.counters)
        self.fusion = FusionWorker(cfg, self.core, self.link.put_fused, self.stop, self.inbox.graphs,
                                   ask=lambda: self.link.ask_peer_maps(self.control_q))
        self._asked_at = -float("inf")  # monotonic [s] of the last ask for silent peers' maps
        stall = StallWatch(cfg.stall_s)
        self.loop = FilterLoop(cfg, self.core, self.link, self.fusion, self.counters, stall, self.stop,
                               self.save_checkpoint if cfg.state_dir else None)
        self.control_q: queue.Queue = queue.Queue()
        self.world = WorldWatch()
        self.rejoin = RejoinPolicy(stall, self.world, lambda: self.link.probe_world(self.control_q), self.stop)
        self.rejoin_state: dict | None = None  # left by run() after a rejoin: the next node restores it
        self.rejoins = 0  # new sessions this process has opened (status extra)
        self.checkpoint_step: int | None = None
        self.checkpoint_ms: float | None = None
        self.checkpoints = (checkpoint.CheckpointWriter(checkpoint.path_for(cfg.state_dir, cfg.robot))
                            if cfg.state_dir else None)  # save_checkpoint runs only with a state dir
        if cfg.resume or restore is not None:
            self._resume(restore)
        if restore is not None:
            self._carry_on(restore["process"])

    def _resume(self, data: dict | None = None) -> None:
        """Restore ``data`` or the checkpoint (CheckpointError if none fits); plan the catch-up."""
        from_file = data is None
        if from_file:
            data = checkpoint.read(checkpoint.path_for(self.cfg.state_dir, self.cfg.robot), self.cfg)
        step = checkpoint.restore(self, data)
        self.loop.catchup = {"resumed_from": step, "t0": time.monotonic()}
        self.checkpoint_step = step
        self.fusion.catching_up.set()
        rec = self.core.recorder
        for k in self.cfg.core.schedule.rounds_after(self.core.frames):
            if rec.methods and k not in rec.fused[rec.methods[0]]:  # its round was cut short
                self.fusion.submit(FuseDue(k, self.core.filter.summary(self.cfg.robot)))
        self._log(f"resumed from {'the checkpoint' if from_file else 'the rejoin state'} of step {step}")

    def is_done(self) -> bool:
        """The last step is filtered and its fusion round (if any) recorded."""
        return self.core.recorder.done()

    def run(self) -> int:
        """Declare everything, run until the world leaves after the last step or ``stop``."""
        self.link.declare(self.loop.frames_q, self.control_q, self.inbox.graphs is not None)
        try:
            if self.loop.catchup is not None:
                for event in self.link.peer_maps():
                    self.inbox.take_map(event)
            self.loop.start()
            self.fusion.start()
            code = self._main_loop()
        finally:
            self.stop.set()
            self.loop.thread.join(timeout=5)
            self.fusion.thread.join(timeout=5)
            self._final_checkpoint()
            self._leave_rejoin_state()
            self.link.close()
        return 1 if self.loop.failed else code

    def _main_loop(self) -> int:
        """Handle events until stopped; 0 at the normal end, 1 after ``world_timeout_s`` without a world."""
        while not self.stop.is_set():
            try:
                self._handle(self.control_q.get(timeout=0.2))
            except queue.Empty:
                pass
            now = time.monotonic()
            self.counters.flush_log(now)
            self.rejoin.check(now, self.loop.gap_pending, self.is_done(), self.core.recorder.step)
            self._ask_if_silent(now)
            if self.world.seen and not self.world.alive:
                if self.is_done():
                    return 0
                if self.world.lost_for(now) > self.cfg.world_timeout_s:
                    self._log(f"no world for {self.cfg.world_timeout_s:g} s at step {self.core.recorder.step}")
                    return 1
        return 0

    def _ask_if_silent(self, now: float) -> None:
        """Not in lockstep (the fusion thread asks there): a verified live peer's map older than
        ``wait_peers_s`` [s] -> ask the peers for their maps, at most once per ``wait_peers_s``."""
        if self.cfg.lockstep or now - self._asked_at < self.cfg.wait_peers_s:
            return
        ages = [self.inbox.admission.age(p, now) for p in self.core.peers.peers() if p in self.inbox.verified]
        if any(a is not None and a > self.cfg.wait_peers_s for a in ages):
            self._asked_at = now
            self.link.ask_peer_maps(self.control_q)

    def _handle(self, event: Event) -> None:
        """Dispatch one event of ``control_q`` (main thread)."""
        if isinstance(event, PeerMapIn):
            self.inbox.take_map(event)
        elif isinstance(event, PeerToken):
            self.inbox.token(event)
            if event.alive:
                self.link.map_encoder.force_full()  # a peer that (re)joins needs a base for our deltas
        elif isinstance(event, GraphIn):
            self.inbox.take_graph(event)
        elif isinstance(event, WorldToken):
            line = self.world.update(event.alive, time.monotonic(), self.is_done(), self.core.recorder.step,
                                     time.time())
            if line:
                self._log(line)
        elif isinstance(event, WorldProbeReply):
            self.rejoin.probe_reply(event.found)
        elif isinstance(event, QueryIn):
            try:
                self._reply(event)
            except Exception as exc:  # a failed reply costs a log line, never the node
                self._log(f"{event.kind.value} query failed: {exc!r}")

    def _reply(self, event: QueryIn) -> None:
        """Answer a map, status or result query with our own concrete key."""
        sw, me, rec = self.cfg.swarm, self.cfg.robot, self.core.recorder
        with event.query as query:
            if event.kind is QueryKind.LATEST:
                if self.link.latest_map is not None:
                    query.reply(keys.map_summary(sw, me), self.link.latest_map)
                return
            if event.kind is QueryKind.STATUS:
                msg, key = robot_status(self, time.monotonic()), keys.status(sw, me)
            else:
                align = self.core.alignment.report() if self.core.alignment is not None else None
                sightings = self.core.sightings.counts if self.core.sightings is not None else None
                msg = result_message(rec.record(), self.cfg.methods, rec.step, self.is_done(), align, sightings)
                key = result_key(sw, me)
            payload = encode(msg)
            query.reply(key, payload)
            self.counters.outbound(len(payload))

    def save_checkpoint(self) -> None:
        """Write this robot's checkpoint atomically (filter thread, or after it stopped)."""
        t0 = time.perf_counter()
        self.checkpoints.save(self)
        self.checkpoint_step, self.checkpoint_ms = self.core.recorder.step, (time.perf_counter() - t0) * 1e3

    def _final_checkpoint(self) -> None:
        """On the way out (SIGTERM), checkpoint the state the stopped filter thread left."""
        if not self.cfg.state_dir or not self.loop.thread.ident:
            return
        if self.loop.thread.is_alive():
            self._log("filter thread still busy: no final checkpoint")
            return
        try:
            self.save_checkpoint()
            self._log(f"checkpoint of step {self.checkpoint_step} written")
        except OSError as exc:
            self._log(f"could not write the checkpoint: {exc}")

    def _leave_rejoin_state(self) -> None:
        """After run()'s threads stopped: the checkpoint snapshot plus what the process counts."""
        if self.rejoin.reason is None or self.loop.failed:
            return
        if self.loop.thread.is_alive():
            self._log("filter thread still busy: cannot rejoin")
            return
        self.rejoin_state = {**checkpoint.snapshot(self), "process": {
            "rejoins": self.rejoins + 1, "counters": self.counters, "archive_queries": self.link.archive_queries,
            "old_frames": self.loop.old_frames, "checkpoint_step": self.checkpoint_step}}

    def _carry_on(self, process: dict) -> None:
        """In a new node restored from a rejoin state: the process' counts go on (not reset)."""
        self.rejoins, self.counters = process["rejoins"], process["counters"]
        self.link.counters = self.loop.counters = self.inbox.counters = self.counters
        self.link.archive_queries, self.loop.old_frames = process["archive_queries"], process["old_frames"]
        self.checkpoint_step = process["checkpoint_step"]

    def _log(self, text: str) -> None:
        log(self.name, text)


def scenario_robot(sc, index: int, seed: int, swarm: str, methods: tuple[str, ...] = (),
                   pace: Pace = REALTIME, **node) -> RobotConfig:
    """The RobotConfig of robot ``index`` of scenario ``sc`` (``sim.scenario.Scenario``), its core
    as ``cslam simulate`` configures it (``node``: RobotConfig's own fields)."""
    return RobotConfig(scenario_core(sc, index, seed, methods), sc, swarm, pace, **node)
