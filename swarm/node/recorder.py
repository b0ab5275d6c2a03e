"""``cslam record``'s loop: every message of a swarm into an MCAP file (``swarm.node.mcap_record``).

It subscribes to ``cslam/<swarm>/**`` (every published sample: frames, maps, fused maps,
StepDone, CommGraph) and to every liveliness token of the swarm, and asks, itself: the
world's Status every ``world_poll_s``, every Status and the world's GroundTruth every
``status_poll_s`` (the replies are recorded too: steps, Neff, fusion round times, true
landmarks and poses for viewers). Once the run is over (the world's Status says done, or
every robot's frame of the last step went by) it asks the robots' result queryables and the
world's truth log every ``collect_poll_s`` (after ``collect_fast_s``, every
``collect_slow_s``) until every robot of the truth log answers ``done``, and records that
one set of replies (what ``swarm.node.collect`` turns into the run's RunResult); it also
asks the world's frame archive once for the frames sent before it joined (recorded as
``archive`` replies, so the file holds every frame; maps published before it joined are
not kept). It stops ``drain_s`` after the world's liveliness token goes, after
``timeout_s``, or when ``stop`` is set (SIGINT, SIGTERM); on the way out, if nothing was
collected yet, it asks once more and records whatever answers (``swarm.node.recorder_collect``).
Zenoh callbacks only enqueue; this thread writes.
"""
from __future__ import annotations

import contextlib
import queue
import threading
import time
from dataclasses import dataclass, field

import zenoh

from protocol import keys
from protocol.delta import MapDecoder
from protocol.errors import ProtocolError
from protocol.results import result_all, truth_log
from swarm.node.mcap_record import Kind, Origin, RecordingWriter, classify
from swarm.node.mcap_views import SCHEMA_BYTES, views_of
from swarm.node.recorder_collect import EndOfRun, decode_or_none as _decode, log as _log, origin_of as _origin_of


@dataclass(frozen=True)
class RecordConfig:
    """Polling periods and limits [s]; ``views`` adds the JSON view channels."""

    swarm: str
    views: bool = True
    world_poll_s: float = 0.25
    status_poll_s: float = 1.0
    collect_poll_s: float = 0.1
    collect_fast_s: float = 3.0  # ask every collect_poll_s this long after the end showed, then every collect_slow_s
    collect_slow_s: float = 1.0
    query_timeout_s: float = 2.0  # status / truth queries
    collect_timeout_s: float = 10.0  # result and truth-log queries (big replies; a loaded machine)
    final_timeout_s: float = 5.0  # the last-chance query on the way out
    drain_s: float = 0.3
    timeout_s: float | None = None


@dataclass
class RecordSummary:
    """What a recording holds: message count, bytes of data, the collected run (if any)."""

    messages: int = 0
    payload_bytes: int = 0
    collected: bool = False
    robots: list[str] = field(default_factory=list)
    wall_s: float = 0.0


class RunRecorder(EndOfRun):
    """Records swarm ``cfg.swarm`` through ``session`` into ``writer`` until the run ends or ``stop``."""

    def __init__(self, session, writer: RecordingWriter, cfg: RecordConfig, stop: threading.Event) -> None:
        self.session, self.writer, self.cfg, self.stop = session, writer, cfg, stop
        self.q: queue.Queue = queue.Queue()  # published samples
        self.cq: queue.Queue = queue.Queue()  # liveliness, replies, query ends: handled first
        self.steps: int | None = None
        self.first_frame: dict[str, int] = {}  # robot -> first frame step received (scenario runs: from 1)
        self.last_frame: dict[str, int] = {}
        self.backfilled = False
        self.finishing = self.collected = False
        self.finishing_since: float | None = None
        self.world_seen = False
        self.world_gone_at: float | None = None
        self.in_flight: set[str] = set()
        self.replies: dict[str, tuple] = {}  # "result/<robot>" | "truthlog" -> (msg, key, payload, times...)
        self.next = {"world": 0.0, "status": 0.0, "collect": 0.0}
        self.maps = MapDecoder()  # robots' full MapUpdates: their deltas' bases, for the views

    # ---------------------------------------------------------------- Zenoh side (enqueue only)

    def _declare(self, declared: contextlib.ExitStack) -> None:
        """The swarm's samples and its liveliness tokens, each subscriber undeclared by ``declared``."""
        sw, q, cq = self.cfg.swarm, self.q, self.cq
        declared.callback(self.session.declare_subscriber(f"cslam/{sw}/**", lambda s: q.put(
            ("sample", str(s.key_expr), s.payload.to_bytes(), time.time_ns(), *_origin_of(s)))).undeclare)
        declared.callback(self.session.liveliness().declare_subscriber(f"cslam/{sw}/alive/**", lambda s: cq.put(
            ("alive", str(s.key_expr), s.kind == zenoh.SampleKind.PUT, time.time_ns())), history=True).undeclare)

    def _ask(self, tag: str, key: str, timeout: float = 2.0) -> None:
        def on_reply(r) -> None:
            ok = r.ok
            self.cq.put(("reply", tag, None, None, time.time_ns(), None, None) if ok is None else
                       ("reply", tag, str(ok.key_expr), ok.payload.to_bytes(), time.time_ns(), *_origin_of(ok)))

        self.in_flight.add(tag)
        self.session.get(key, handler=zenoh.handlers.Callback(on_reply, lambda: self.cq.put(("end", tag))),
                         consolidation=zenoh.ConsolidationMode.NONE, timeout=timeout)

    # ---------------------------------------------------------------- main thread

    def run(self) -> RecordSummary:
        """Record until the end of the run (see the module docstring); returns the summary.

        The subscribers live in one ``ExitStack``: on the way out they are undeclared (in
        reverse order), then what they queued is written (``_drain``)."""
        t0 = time.monotonic()
        with contextlib.ExitStack() as declared:
            declared.callback(self._drain)
            self._declare(declared)
            _log(f"recording swarm {self.cfg.swarm} to {self.writer.path}")
            while not self.stop.is_set() and not self._over(time.monotonic(), t0):
                self._step()
                self._tick(time.monotonic())
            if not self.collected and (self.world_seen or self.writer.messages):
                self._final_collect()  # (nothing of the swarm ever seen: nobody to ask)
        return RecordSummary(self.writer.messages, self.writer.payload_bytes, self.collected,
                             sorted(k.split("/", 1)[1] for k in self.replies if k.startswith("result/")),
                             time.monotonic() - t0)

    def _step(self, batch: int = 200) -> None:
        """Handle every control item, then up to ``batch`` samples; wait a little if there was nothing.

        Control first: with a backlog of samples (a loaded machine) the end of the run is still
        seen, and results asked for, at once; the samples are all written in the end anyway.
        """
        if not self._take(self.cq) + self._take(self.q, batch):
            try:
                self._handle(self.cq.get(timeout=0.02))
            except queue.Empty:
                pass

    def _take(self, q: queue.Queue, limit: int | None = None) -> int:
        """Handle what ``q`` holds now (at most ``limit`` items); returns how many."""
        n = 0
        while limit is None or n < limit:
            try:
                item = q.get_nowait()
            except queue.Empty:
                break
            self._handle(item)
            n += 1
        return n

    def _over(self, now: float, t0: float) -> bool:
        if self.cfg.timeout_s is not None and now - t0 > self.cfg.timeout_s:
            return True
        return self.world_gone_at is not None and now - self.world_gone_at > self.cfg.drain_s

    def _tick(self, now: float) -> None:
        sw = self.cfg.swarm
        if self.finishing and self.finishing_since is None:  # the end showed: every Status once more, now (a
            self.next["status"] = 0.0  # short run may end between two polls, and evaluate reads --feedback there)
        if now >= self.next["world"] and "world" not in self.in_flight:
            self.next["world"] = now + self.cfg.world_poll_s
            self._ask("world", keys.world_status(sw), timeout=self.cfg.query_timeout_s)
        if now >= self.next["status"] and "status" not in self.in_flight:
            self.next["status"] = now + self.cfg.status_poll_s
            self._ask("status", keys.status_all(sw), timeout=self.cfg.query_timeout_s)
            self._ask("truth", keys.truth(sw), timeout=self.cfg.query_timeout_s)
        if self.finishing and not self.backfilled:
            self._backfill()
        if self.finishing and self.finishing_since is None:
            self.finishing_since = now
        if self.finishing and not self.collected and now >= self.next["collect"] \
                and not self.in_flight & {"results", "truthlog"}:
            slow = now - self.finishing_since > self.cfg.collect_fast_s  # not done yet: ask less often
            self.next["collect"] = now + (self.cfg.collect_slow_s if slow else self.cfg.collect_poll_s)
            self._ask("results", result_all(sw), timeout=self.cfg.collect_timeout_s)
            self._ask("truthlog", truth_log(sw), timeout=self.cfg.collect_timeout_s)

    def _handle(self, item: tuple) -> None:
        tag = item[0]
        if tag == "sample":
            self._sample(*item[1:])
        elif tag == "alive":
            self._alive(*item[1:])
        elif tag == "reply":
            self._reply(*item[1:])
        else:  # a query ended
            self.in_flight.discard(item[1])
            if item[1] in ("results", "truthlog") and not self.in_flight & {"results", "truthlog"}:
                self._maybe_collected()

    def _sample(self, key: str, payload: bytes, recv_ns: int, pub_ns, publisher) -> None:
        self.writer.raw(key, payload, recv_ns, pub_ns, publisher, Origin.SAMPLE)
        info = classify(key)
        if info.kind is Kind.FRAMES or (self.cfg.views and info.kind in (Kind.MAP, Kind.FUSED)):
            msg = _decode(payload)
            if msg is None:
                return
            if info.kind is Kind.FRAMES:
                self._frame(msg)
            elif (msg := self._as_summary(msg)) is not None:
                for topic, schema, obj in views_of(msg, recv_ns):
                    self.writer.view(topic, schema, SCHEMA_BYTES[schema], obj, recv_ns)

    def _as_summary(self, msg):
        """``msg``, or for a MapUpdate the MapSummary it stands for (None: its base is not held)."""
        if msg.kind != "map_update":
            return msg
        try:
            return self.maps.take(msg)
        except ProtocolError:
            return None

    def _frame(self, msg) -> None:
        """Note a robot's frames (a SensorFrame or a SensorFrames burst): its first and last step."""
        first, last = (int(msg.steps[0]), int(msg.steps[-1])) if msg.kind == "sensor_frames" else (msg.step, msg.step)
        self.first_frame.setdefault(msg.robot, first)
        self.last_frame[msg.robot] = max(last, self.last_frame.get(msg.robot, 0))
        if self.steps is not None and all(k >= self.steps for k in self.last_frame.values()):
            self.finishing = True

    def _alive(self, key: str, put: bool, recv_ns: int) -> None:
        self.writer.liveliness(key, put, recv_ns)
        if key == keys.world_alive(self.cfg.swarm):
            self.world_seen = self.world_seen or put
            self.world_gone_at = None if put else (time.monotonic() if self.world_seen else None)

    def _reply(self, tag: str, key, payload, recv_ns: int, pub_ns, publisher) -> None:
        if key is None:
            return
        msg = _decode(payload)
        if msg is None:
            return
        if tag.startswith("archive/"):
            self.writer.raw(key, payload, recv_ns, pub_ns, publisher, Origin.REPLY)
        elif tag in ("world", "status", "truth"):
            self.writer.raw(key, payload, recv_ns, pub_ns, publisher, Origin.REPLY)
            if msg.kind == "status" and msg.role == "world":
                steps = msg.extra.get("steps")
                self.steps = steps if isinstance(steps, int) else self.steps
                self.finishing = self.finishing or bool(msg.extra.get("done"))
        elif msg.kind == "robot_result":
            self.replies[f"result/{msg.robot}"] = (msg, key, payload, recv_ns, pub_ns, publisher)
        elif msg.kind == "truth_log":
            self.replies["truthlog"] = (msg, key, payload, recv_ns, pub_ns, publisher)

    def _drain(self) -> None:
        """Write what is still queued (what arrived before the subscribers went)."""
        self._take(self.cq)
        self._take(self.q)
