"""The robot node's filter thread: frames in strict step order -> FastSLAM 2.0 -> map, StepDone.

A mixin of ``swarm.node.robot.RobotNode`` (it uses the node's session, queues, filter,
recorder and publishers). Frames arrive from the subscriber's unbounded FIFO; a missing
step (a gap, or nothing for IDLE_POLL_S) is fetched from the world's frame archive.
"""
from __future__ import annotations

import queue
import time

import numpy as np
import zenoh

from protocol import keys
from protocol.codec import encode
from protocol.errors import ProtocolError
from protocol.messages import MapSummary, SensorFrame, StepDone
from swarm.faults import active_fault, corrupt
from swarm.fusion.types import RobotMap

IDLE_POLL_S = 0.5  # no frame for this long: ask the archive for what may have been missed
ARCHIVE_TIMEOUT_S = 2.0


class FrameLoop:
    """Filter-thread methods of the robot node."""

    def _filter_loop(self) -> None:
        idle_since = time.monotonic()
        while not self.stop.is_set() and not self.recorder.filter_done:
            try:
                key, payload = self.frames_q.get(timeout=0.1)
            except queue.Empty:
                if time.monotonic() - idle_since > IDLE_POLL_S:
                    self._fetch(self.sequencer.next_step, self.cfg.steps)
                    idle_since = time.monotonic()
                continue
            if self._take(key, payload):
                idle_since = time.monotonic()
            gap = self.sequencer.gap()
            if gap is not None:
                self._fetch(*gap)

    def _take(self, key: str, payload: bytes) -> bool:
        """Admit one frame payload and apply every frame now in order; True if any was applied."""
        self.counters.inbound(len(payload))
        try:
            msg = self.frame_admission.admit(key, payload, SensorFrame, time.monotonic())
        except ProtocolError as exc:
            self.counters.reject(key, exc)
            return False
        if msg.robot != self.cfg.robot or msg.step > self.cfg.steps:
            return False
        self.sequencer.push(msg.step, msg)
        ready = self.sequencer.pop_ready()
        for m in ready:
            self._apply(m.to_frame())
        return bool(ready)

    def _fetch(self, lo: int, hi: int) -> None:
        """Ask the world's archive for steps lo..hi and take every frame it returns."""
        if lo > hi or self.recorder.filter_done:
            return
        self.archive_queries += 1
        sel = keys.frame_archive_selector(self.cfg.swarm, self.cfg.robot, lo, hi)
        replies = self.session.get(sel, consolidation=zenoh.ConsolidationMode.NONE,
                                   timeout=ARCHIVE_TIMEOUT_S)
        for reply in replies:
            if self.stop.is_set():
                break
            if reply.ok is not None:
                self._take(str(reply.ok.key_expr), reply.ok.payload.to_bytes())

    def _apply(self, frame) -> None:
        """One filter step; publish/record/fuse as the step asks; StepDone in lockstep."""
        cfg, k = self.cfg, frame.step
        self.filter.step(frame)
        pose = self.filter.pose_estimate()
        self.recorder.pose(k, pose)
        record = cfg.is_record_step(k)
        if cfg.is_publish_step(k):
            own = self.filter.summary(cfg.robot)
            self._publish_map(k, frame.t, pose, own)
            if record:
                self.recorder.local_map(k, self.filter.local_map())
                if self.recorder.methods:
                    self.fusion.submit(k, own)
        if k == cfg.steps:
            self.recorder.duplicates_dropped = self.filter.duplicates_dropped
            self.recorder.filter_done = True
        if cfg.lockstep:
            self._put(self.done_pub, encode(StepDone(robot=cfg.robot, step=k)))

    def _publish_map(self, k: int, t: float, pose: np.ndarray, own: RobotMap) -> None:
        """Publish the (faulted, if the scenario says so) summary of step k with the next seq."""
        cfg, sc = self.cfg, self.cfg.scenario
        m = own
        fault = active_fault(sc.faults, cfg.robot, k)
        if fault is not None and len(m.ids):
            m = corrupt(m, fault, sc.landmarks, np.random.default_rng([cfg.seed, 2, cfg.index, k]))
        msg = MapSummary(robot=cfg.robot, step=k, seq=self.map_seq, t=float(t),
                         pose=np.asarray(pose, np.float64), weights=np.asarray(m.weights, np.float64),
                         ids=np.asarray(m.ids, np.int64), first_seen=np.asarray(m.first_seen, np.int64),
                         positions=np.ascontiguousarray(m.positions, np.float32),
                         covariances=np.ascontiguousarray(m.covariances, np.float32))
        self.map_seq += 1
        self._put(self.map_pub, encode(msg))

    def _put(self, publisher, payload: bytes) -> None:
        publisher.put(payload)
        self.counters.outbound(len(payload))
