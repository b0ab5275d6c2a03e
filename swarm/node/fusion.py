"""The robot node's fusion thread: it runs the core's fusion rounds (``RobotCore.fuse``).

Runs apart from the filter thread, so a slow fusion never stalls the filter. In lockstep
it first waits (bounded) until every live peer's summary of step k has arrived (with a
comm range: every live peer in range at step k, from the world's CommGraph), so the
core's inputs are the ones the in-process delivery (``swarm.run.delivery``) gives it.
A resumed robot catching up from the archive does not wait: its peers are far ahead.
While it waits it asks (``ask``, every ``PULL_AFTER_S``) for the maps it lacks: a push that
Zenoh stopped routing must not cost a wait per round (docs/zenoh-notes.md).
"""
from __future__ import annotations

import queue
import threading
import time
from typing import Callable

from swarm.core.fusion.types import FusedMap
from swarm.core.robot import FuseDue, RobotCore
from swarm.node.config import RobotConfig
from swarm.node.log import log
from swarm.node.state import CommGraphs

Publish = Callable[[int, str, FusedMap, float], None]
PULL_AFTER_S = 2.0  # lockstep: a peer's map of the round not pushed within this [s] -> ask for it


class FusionWorker:
    """Thread consuming ``FuseDue`` jobs; publishes the fused maps (the core records them).

    last_round_ms : wall time of the last round [ms]; landmarks : fused landmarks of it.
    """

    def __init__(self, cfg: RobotConfig, core: RobotCore, publish: Publish, stop: threading.Event,
                 graphs: CommGraphs | None = None, ask: Callable[[], None] | None = None) -> None:
        self.cfg, self.core, self.publish, self.stop, self.graphs = cfg, core, publish, stop, graphs
        self.ask = ask  # ask the peers for their latest maps (non-blocking; replies reach the inbox)
        self.catching_up = threading.Event()  # set by the node while it replays archived frames
        self.fused_with: tuple[str, ...] = ()
        self.jobs: queue.Queue = queue.Queue()
        self.last_round_ms: float | None = None
        self.landmarks = 0
        self.rounds = 0
        self.waits_timed_out = 0
        self.done_step = -1  # the last round handled (fused, failed or stopped)
        self._done = threading.Condition()
        self.thread = threading.Thread(target=self._loop, name=f"fusion-{cfg.robot}", daemon=True)

    def start(self) -> None:
        self.thread.start()

    def submit(self, due: FuseDue) -> None:
        """Queue a fusion round (never blocks)."""
        self.jobs.put(due)

    def _loop(self) -> None:
        while not self.stop.is_set():
            try:
                due = self.jobs.get(timeout=0.1)
            except queue.Empty:
                continue
            try:
                self._round(due)
            except Exception as exc:  # a failed round costs one log line, never the node
                log(f"cslam robot {self.cfg.robot}", f"fusion at step {due.step} failed: {exc!r}")
                self.core.recorder.fusion_finished(due.step)
            with self._done:
                self.done_step = max(self.done_step, due.step)
                self._done.notify_all()

    def wait_done(self, step: int, timeout: float) -> bool:
        """Block until the round of ``step`` is handled (``--feedback``: the filter must not run
        ahead of the round that changes it); False on timeout or stop."""
        deadline = time.monotonic() + timeout
        with self._done:
            while self.done_step < step:
                left = deadline - time.monotonic()
                if left <= 0 or self.stop.is_set():
                    return False
                self._done.wait(min(left, 0.1))
            return True

    def _round(self, due: FuseDue) -> None:
        if self.cfg.lockstep and not self.catching_up.is_set():
            self._wait_peers(due.step)
        if self.stop.is_set():
            self.core.recorder.fusion_finished(due.step)
            return
        t0 = time.perf_counter()
        fused = self.core.fuse(due)
        ms = (time.perf_counter() - t0) * 1e3
        for method, f in fused.maps.items():
            self.publish(due.step, method, f, ms)
        self.last_round_ms, self.rounds = ms, self.rounds + 1
        self.landmarks = max((len(f.ids) for f in fused.maps.values()), default=0)
        self.fused_with = next((tuple(f.robots) for f in fused.maps.values()), ())

    def _wait_peers(self, step: int) -> None:
        """Lockstep: wait (bounded) for the maps of step ``step`` of the live peers in range."""
        near = None
        if self.graphs is not None:
            near = self.graphs.wait(step, self.cfg.wait_peers_s, self.stop)
            near = set(near) if near is not None else set()
        if not self._wait_or_ask(step, near):
            if self.stop.is_set():
                return
            self.waits_timed_out += 1
            log(f"cslam robot {self.cfg.robot}",
                f"step {step}: peer maps missing after {self.cfg.wait_peers_s:g} s, fusing what is there")

    def _wait_or_ask(self, step: int, near: set[str] | None) -> bool:
        """``peers.wait_for`` over ``wait_peers_s`` [s] in slices of PULL_AFTER_S, asking after each miss."""
        deadline = time.monotonic() + self.cfg.wait_peers_s
        while True:
            left = deadline - time.monotonic()
            if self.core.peers.wait_for(step, max(0.0, min(PULL_AFTER_S, left)), self.stop, only=near):
                return True
            if left <= PULL_AFTER_S or self.stop.is_set():
                return False
            if self.ask is not None:
                self.ask()
