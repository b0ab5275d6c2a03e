"""The robot node's filter thread: frames in strict step order -> the core -> maps, StepDone.

One job: feeding the robot core (``swarm.core.robot.RobotCore``) its frames, in order,
none lost. Frames arrive from the subscriber's unbounded FIFO; a missing step (a gap, or
nothing for IDLE_POLL_S) is fetched from the world's frame archive. A resumed robot
fetches everything after its checkpoint at once (catch-up). What the core returns goes
out through the link (summaries) or to the fusion thread (rounds); a checkpoint is
written every ``checkpoint_every`` steps.
"""
from __future__ import annotations

import queue
import threading
import time
import traceback
from typing import Callable

from protocol.errors import ProtocolError
from protocol.framebatch import SensorFrames
from protocol.guard import Admission
from protocol.messages import SensorFrame
from sim.dataset_world import filter_frame
from swarm.core.robot import FuseDue, MapOut, RobotCore
from swarm.node.config import RobotConfig
from swarm.node.fusion import FusionWorker
from swarm.node.link import RobotLink
from swarm.node.log import log
from swarm.node.rejoin import StallWatch
from swarm.node.state import FrameSequencer
from swarm.node.status import Counters

IDLE_POLL_S = 0.5  # no frame for this long: ask the archive for what may have been missed
FETCH_CHUNK = 2000  # steps per archive query (one query may span < keys.MAX_ARCHIVE_SPAN)
FEEDBACK_MARGIN_S = 5.0  # beyond the peers' wait: the fusion round itself


class FilterLoop:
    """The filter thread. ``catchup`` : resume facts (resumed_from, t0, catchup_s, catchup_steps);
    ``checkpoint()`` writes a checkpoint (None: no state dir)."""

    def __init__(self, cfg: RobotConfig, core: RobotCore, link: RobotLink, fusion: FusionWorker,
                 counters: Counters, stall: StallWatch, stop: threading.Event,
                 checkpoint: Callable[[], None] | None = None) -> None:
        self.cfg, self.core, self.link, self.fusion = cfg, core, link, fusion
        self.counters, self.stall, self.stop, self.checkpoint = counters, stall, stop, checkpoint
        self.sequencer = FrameSequencer()
        self.frames_q: queue.Queue = queue.Queue()
        self.admission = Admission(cfg.swarm)
        self.catchup: dict | None = None
        self.old_frames = 0  # well-formed frames of steps already applied or buffered (Status extra)
        self.gap_pending = False  # waiting for steps the archive has not sent (read by the stall watch)
        self._acked = 0  # lockstep: the last step a StepDone said
        self.failed = False
        self.thread = threading.Thread(target=self._main, name=f"filter-{cfg.robot}", daemon=True)

    def start(self) -> None:
        self.thread.start()

    def _main(self) -> None:
        """A bug in the filter thread stops the node (exit 1, a respawn can resume) instead of a silent hang."""
        try:
            self.run()
        except Exception:
            log(f"cslam robot {self.cfg.robot}",
                f"filter thread failed at step {self.core.recorder.step}:\n{traceback.format_exc()}")
            self.failed = True
            self.stop.set()

    def run(self) -> None:
        """Apply every frame of the run in order, then keep draining the queue until stopped."""
        idle_since = time.monotonic()
        if self.sequencer.next_step == 1:
            self._await_roster()
            self._wait(self._send(self.core.begin()))  # rounds before our first frame (datasets)
        if self.catchup is not None:
            self.fetch(self.sequencer.next_step, self.cfg.steps)
        while not self.stop.is_set() and not self.core.recorder.filter_done:
            try:
                key, payload = self.frames_q.get(timeout=0.1)
            except queue.Empty:
                if time.monotonic() - idle_since > IDLE_POLL_S:
                    self.fetch(self.sequencer.next_step, self.cfg.steps)
                    idle_since = time.monotonic()
                    self.gap_pending = self.sequencer.gap() is not None
                continue
            if self.take(key, payload):
                idle_since = time.monotonic()
            gap = self.sequencer.gap()
            if gap is not None:
                self.fetch(*gap)
                gap = self.sequencer.gap()
            self.gap_pending = gap is not None
        self._drain()

    def _await_roster(self) -> None:
        """Lockstep, a new run: before the first frame, wait (at most ``wait_peers_s``) until every robot
        of the run is alive to us. The world starts once it sees them all, but our own links to them
        may come later, and a round fused before would leave them out, where in-process every robot is
        in it (a lockstep world in batches reaches the first round in milliseconds)."""
        if not self.cfg.lockstep:
            return
        others = set(self.cfg.scenario.robot_ids()) - {self.cfg.robot}
        missing = self.core.peers.wait_alive(others, self.cfg.wait_peers_s, self.stop)
        if missing and not self.stop.is_set():
            log(f"cslam robot {self.cfg.robot}", f"lockstep: {sorted(missing)} not alive to us after "
                                                 f"{self.cfg.wait_peers_s:g} s, starting without them")

    def _drain(self) -> None:
        """After the last step, keep emptying the frame queue (bounded memory), still counting bad messages."""
        while not self.stop.is_set():
            try:
                key, payload = self.frames_q.get(timeout=0.1)
            except queue.Empty:
                continue
            self.take(key, payload)

    def take(self, key: str, payload: bytes) -> bool:
        """Admit one frame payload (a SensorFrame, or a paced world's SensorFrames burst) and apply
        every frame now in order; True if any was applied."""
        self.counters.inbound(len(payload))
        try:
            msg = self.admission.admit(key, payload, (SensorFrame, SensorFrames), time.monotonic())
        except ProtocolError as exc:
            self.counters.reject(key, exc)
            return False
        if msg.robot != self.cfg.robot:
            return False
        for frame in msg.frames() if isinstance(msg, SensorFrames) else (msg.to_frame(),):
            if frame.step > self.cfg.steps:
                break
            if not self.sequencer.push(frame.step, frame):
                self.old_frames += 1  # a step applied or buffered already: a replay or an archive duplicate
        ready = self.sequencer.pop_ready()
        for frame in ready:
            self.apply(frame)
        if ready:
            self._ack(ready[-1].step)  # one StepDone per message, not per frame
        return bool(ready)

    def _ack(self, step: int) -> None:
        """Lockstep: tell the world every frame up to ``step`` is applied (once per step at most)."""
        if self.cfg.lockstep and step > self._acked:
            self.link.put_step_done(step)
            self._acked = step

    def fetch(self, lo: int, hi: int) -> None:
        """Ask the world's archive for steps lo..hi, at most FETCH_CHUNK steps per query.

        Between queries the live frames that arrived meanwhile are taken (buffered), and
        fetching stops where they begin: the robot has caught up with the live stream.
        It also stops at the first query that does not move ``next_step`` on (the world
        has published no further yet). A resumed robot's catch-up ends with the first
        fetch that brought frames.
        """
        got_any = False
        while not self.core.recorder.filter_done and not self.stop.is_set():
            self._take_queued()
            lo = max(lo, self.sequencer.next_step)
            gap = self.sequencer.gap()
            top = min(hi, lo + FETCH_CHUNK - 1)
            live_next = gap is not None and gap[1] < top  # the live frames begin inside this span
            top = gap[1] if live_next else top
            if lo > top:
                break
            before = self.sequencer.next_step
            got_any |= self._fetch_span(lo, top) > 0
            if self.sequencer.next_step <= before or live_next:
                break
            lo = self.sequencer.next_step
        if got_any and self.catchup is not None and "catchup_s" not in self.catchup:
            self._caught_up()

    def _take_queued(self) -> None:
        """Take every frame waiting in the subscriber's queue now (without blocking)."""
        while True:
            try:
                key, payload = self.frames_q.get_nowait()
            except queue.Empty:
                return
            self.take(key, payload)

    def _fetch_span(self, lo: int, hi: int) -> int:
        """One archive query for steps lo..hi; the number of calls that applied frames."""
        got = 0
        for key, payload in self.link.archive(lo, hi):
            if self.stop.is_set():
                break
            got += self.take(key, payload)
        return got

    def _caught_up(self) -> None:
        """End of a resumed robot's catch-up: every archived frame is applied."""
        c = self.catchup
        c["catchup_s"] = round(time.monotonic() - c["t0"], 3)
        c["catchup_steps"] = self.core.recorder.step - c["resumed_from"]
        self.fusion.catching_up.clear()
        log(f"cslam robot {self.cfg.robot}", f"resumed at step {c['resumed_from']}, caught up "
                                             f"{c['catchup_steps']} steps in {c['catchup_s']:.3f} s")

    def apply(self, frame) -> None:
        """One core step (``RobotCore.on_frame``); send what it asks; checkpoint (lockstep: ``take`` acks
        the message's last frame, this the frame before a round the filter waits for).

        Dataset: the wire step is our frame number; the core gets the frame with its tick
        (``sim.dataset_world.filter_frame``).
        """
        cfg, k = self.cfg, frame.step
        self.stall.progress()
        if not cfg.core.schedule.periodic_rounds:
            frame = filter_frame(frame)
        rounds = self._send(self.core.on_frame(frame))
        if rounds and self.core.rounds_change_filter:  # ack before waiting for a round: the world must
            self._ack(k)  # go on to the steps at which the peers reach it (a dataset's, at other ticks)
        self._wait(rounds)
        if self.checkpoint is not None and cfg.checkpoint_every > 0 and k % cfg.checkpoint_every == 0:
            self.checkpoint()

    def _send(self, outputs: list) -> list[int]:
        """Publish the core's summaries; hand its fusion rounds to the fusion thread; the steps of
        the rounds the filter must wait for (``_wait``)."""
        rounds = []
        for o in outputs:
            if isinstance(o, MapOut):
                self.link.put_map(o)
            elif isinstance(o, FuseDue):
                self.fusion.submit(o)
                rounds.append(o.step)
        return rounds

    def _wait(self, rounds: list[int]) -> None:
        """With feedback or robot sightings the round changes the filter: the filter waits for it, so
        its frames after the round meet the same filter as in the in-process run (and no two threads
        write the filter)."""
        if self.core.rounds_change_filter:
            for step in rounds:
                self.fusion.wait_done(step, self.cfg.wait_peers_s + FEEDBACK_MARGIN_S)
