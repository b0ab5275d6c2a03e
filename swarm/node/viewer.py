"""``cslam view``'s Zenoh loop: a running swarm's maps, truth and status into a ``SwarmView``.

Subscribes to every robot's MapSummary and FusedMap (``keys.map_all`` / ``keys.fused_all``;
frames are not needed and not pulled), to ``cslam up``'s ChaosEvents (``protocol.events.chaos``)
and to the swarm's liveliness tokens, and asks,
every ``truth_poll_s``, the world's GroundTruth (true landmarks, true poses), every
``status_poll_s`` every Status (Neff, fusion round time), and every ``truth_log_poll_s``
the world's TruthLog (whole true trajectories). Callbacks only enqueue (key, payload,
receive time); this thread decodes and logs (``swarm.node.viewer_log``). It stops when
``stop`` is set or after ``timeout_s`` (asking a last truth log then), or
(``exit_with_world``) once the world's token went and a last truth log and status were asked. The
subscribers live in one ``contextlib.ExitStack``, undeclared in reverse order on the way out.
"""
from __future__ import annotations

import contextlib
import queue
import sys
import threading
import time
from dataclasses import dataclass

import zenoh

from protocol import keys
from protocol.events import chaos
from protocol.results import truth_log
from swarm.node.viewer_log import SwarmView


_LAST = frozenset({"truthlog", "status"})  # asked once more when the world leaves


@dataclass(frozen=True)
class ViewConfig:
    """Polling periods [s]; ``timeout_s`` None: no limit."""

    swarm: str
    truth_poll_s: float = 1.0
    status_poll_s: float = 0.5  # a lockstep run of a few hundred steps lasts ~1.5 s: >= 3 samples
    truth_log_poll_s: float = 5.0
    timeout_s: float | None = None
    exit_with_world: bool = True


class LiveViewer:
    """Feeds ``view`` from ``session`` until the end (see the module docstring)."""

    def __init__(self, session, view: SwarmView, cfg: ViewConfig, stop: threading.Event) -> None:
        self.session, self.view, self.cfg, self.stop = session, view, cfg, stop
        self.q: queue.Queue = queue.Queue()
        self.next = {"truth": 0.0, "status": 0.0, "truthlog": 0.0}
        self.world_seen = False
        self.world_gone = False
        self.asked_last_log = False
        self.in_flight: set[str] = set()

    def _declare(self, declared: contextlib.ExitStack) -> None:
        """The maps, fused maps, chaos events and liveliness tokens, each subscriber undeclared by ``declared``."""
        sw, q = self.cfg.swarm, self.q
        for k in (keys.map_all(sw), keys.fused_all(sw), chaos(sw)):
            declared.callback(self.session.declare_subscriber(k, lambda s: q.put(
                ("msg", str(s.key_expr), s.payload.to_bytes(), time.time_ns()))).undeclare)
        declared.callback(self.session.liveliness().declare_subscriber(f"cslam/{sw}/alive/**", lambda s: q.put(
            ("alive", str(s.key_expr), s.kind == zenoh.SampleKind.PUT, time.time_ns())), history=True).undeclare)

    def _ask(self, tag: str, key: str) -> None:
        def on_reply(r) -> None:
            if r.ok is not None:
                self.q.put(("msg", str(r.ok.key_expr), r.ok.payload.to_bytes(), time.time_ns()))

        self.in_flight.add(tag)
        self.session.get(key, handler=zenoh.handlers.Callback(on_reply, lambda: self.q.put(("end", tag, None, 0))),
                         consolidation=zenoh.ConsolidationMode.NONE, timeout=2.0)

    def run(self) -> int:
        """Log until the end; returns the number of messages logged."""
        t0 = time.monotonic()
        n = 0
        with contextlib.ExitStack() as declared:
            self._declare(declared)
            print(f"cslam view: watching swarm {self.cfg.swarm}", file=sys.stderr, flush=True)
            while not self.stop.is_set() and not self._over(time.monotonic() - t0):
                try:
                    n += self._handle(*self.q.get(timeout=0.05))
                except queue.Empty:
                    pass
                self._tick(time.monotonic())
            if not self.asked_last_log:
                n += self._last_truth_log()
        return n

    def _last_truth_log(self, wait_s: float = 2.0) -> int:
        """Stopped early (Ctrl-C, SIGTERM, timeout): one last truth log, so the true trajectories are whole."""
        self.in_flight.discard("truthlog")
        self._ask("truthlog", truth_log(self.cfg.swarm))
        n, deadline = 0, time.monotonic() + wait_s
        while "truthlog" in self.in_flight and time.monotonic() < deadline:
            try:
                n += self._handle(*self.q.get(timeout=0.05))
            except queue.Empty:
                pass
        return n

    def _over(self, elapsed: float) -> bool:
        if self.cfg.timeout_s is not None and elapsed > self.cfg.timeout_s:
            return True
        return self.cfg.exit_with_world and self.asked_last_log and not _LAST & self.in_flight

    def _tick(self, now: float) -> None:
        sw = self.cfg.swarm
        for tag, key, period in (("truth", keys.truth(sw), self.cfg.truth_poll_s),
                                 ("status", keys.status_all(sw), self.cfg.status_poll_s),
                                 ("truthlog", truth_log(sw), self.cfg.truth_log_poll_s)):
            if now >= self.next[tag] and tag not in self.in_flight:
                self.next[tag] = now + period
                self._ask(tag, key)
        if self.world_gone and not self.asked_last_log and not _LAST & self.in_flight:
            self.asked_last_log = True  # the world may linger a little: one last look at its truth, and
            self._ask("truthlog", truth_log(sw))  # at the robots' status (a short run's last traffic figures)
            self._ask("status", keys.status_all(sw))

    def _handle(self, tag: str, key, payload, wall_ns: int) -> int:
        if tag == "end":
            self.in_flight.discard(key)
            return 0
        if tag == "alive":
            self.view.liveliness(key, payload, wall_ns)
            if key == keys.world_alive(self.cfg.swarm):
                self.world_seen = self.world_seen or payload
                self.world_gone = self.world_seen and not payload
            return 1
        return int(self.view.feed(key, payload, wall_ns) is not None)
