"""``cslam up``'s view of a running swarm: a client session, the children, chaos, lost robots.

The session is a Zenoh client of the world's endpoint with every robot's as fallbacks, so
a killed world does not blind it (Zenoh moves the client to the next endpoint); secured,
of the world's only (robots do not forward a client's queries under the access policy). Statuses
stream in (``StatusPoller``: overlapping ``status/**`` queries, a Zenoh callback only
queues replies with their arrival time); the world's gives the step ``up`` follows and
triggers chaos at, the robots' tell who is done and what the survivors saw.

A robot that dies is started again while ``--respawn`` allows; after that it is *lost*:
recorded (``LostRobot``: id, world step, seconds since the start, why) and the run goes on
with the others. The run ends (``Outcome``) when the world and every robot still there are
done, when the world is lost, when no robot is left, or at the deadline.
"""
from __future__ import annotations

import contextlib
import queue
import sys
import time
from dataclasses import dataclass
from enum import Enum

from protocol import keys
from protocol.codec import decode
from protocol.errors import ProtocolError
from protocol.messages import Status
from protocol.transport import ErrorCause, TransportError, ZenohOptions, open_session, prepare_process
from sim.scenario import Scenario
from swarm.node.chaos import WORLD, Chaos, announce
from swarm.node.checkpoint import path_for
from swarm.node.launch import Child, respawn

OPEN_DEADLINE_S = 20.0
POLL_S = 0.2  # between status queries
SOON_POLL_S = 0.05  # while chaos specs wait for their step
FAST_POLL_S = 0.02  # while a chaos event waits for detections or a catch-up
QUERY_TIMEOUT_S = 1.0
TRUTH_TIMEOUT_S = 3.0  # the truth log asked once the world is done


class Outcome(Enum):
    """How following a run ended."""

    DONE = "done"
    WORLD_LOST = "world lost"
    NO_ROBOTS = "no robot left"
    TIMEOUT = "timed out"
    INTERRUPTED = "interrupted"


@dataclass(frozen=True)
class LostRobot:
    """A robot that left the run for good: at world ``step``, ``wall_s`` after the start."""

    id: str
    step: int
    wall_s: float
    cause: str

    def as_json(self) -> dict:
        """Its entry in metrics.json's ``lost_robots``."""
        return {"id": self.id, "step": self.step, "wall_s": round(self.wall_s, 3), "cause": self.cause}


class StatusPoller:
    """Streams every node's Status: ``ask`` sends a query, ``drain`` decodes what came (arrival times)."""

    def __init__(self, session, swarm: str) -> None:
        self.session, self.swarm = session, swarm
        self._replies: queue.Queue = queue.Queue()

    def ask(self, timeout: float = QUERY_TIMEOUT_S) -> None:
        """Send one ``status/**`` query; its replies are queued as they arrive."""
        import zenoh

        def put(reply) -> None:
            if reply.ok is not None:
                self._replies.put((time.monotonic(), reply.ok.payload.to_bytes()))

        self.session.get(keys.status_all(self.swarm), handler=zenoh.handlers.Callback(put, lambda: None),
                         consolidation=zenoh.ConsolidationMode.NONE, timeout=timeout)

    def drain(self) -> list[tuple[float, Status]]:
        """(arrival time, Status) of every reply queued so far (undecodable ones dropped)."""
        out = []
        while True:
            try:
                t, payload = self._replies.get_nowait()
            except queue.Empty:
                return out
            with contextlib.suppress(ProtocolError):
                out.append((t, decode(payload, Status)))


class Watcher:
    """Follows the children of one ``cslam up`` run (see the module docstring).

    ``endpoints``: node -> endpoint (the world's first); ``secure_dir``: `cslam certs`
    material, the session is then the secured ``cli`` node.
    """

    def __init__(self, stack: contextlib.ExitStack, swarm: str, endpoints: dict[str, str], children: list[Child],
                 sc: Scenario, respawns: int = 0, secure_dir: str | None = None, chaos: Chaos | None = None,
                 t0: float | None = None) -> None:
        self.swarm, self.sc, self.chaos = swarm, sc, chaos
        self.children = {c.name: c for c in children}
        self.respawns_left = respawns
        self.t0 = time.monotonic() if t0 is None else t0
        self.world_step, self.world_done = 0, False
        self.truth = None  # the world's TruthLog, fetched once it is done (it may leave before the robots)
        self._truth_asked = False
        self.robots: dict[str, Status] = {}
        self.done_robots: set[str] = set()
        self.lost: dict[str, LostRobot] = {}
        eps = (endpoints[WORLD], *[ep for name, ep in endpoints.items() if name != WORLD and not secure_dir])
        opts = ZenohOptions(mode="client", connect=eps, multicast_scouting=False,
                            secure_dir=secure_dir, secure_node="cli", secure_swarm=swarm)
        self.session = self._open(stack, opts)
        self.poller = StatusPoller(self.session, swarm)

    def _open(self, stack: contextlib.ExitStack, opts: ZenohOptions):
        deadline = time.monotonic() + OPEN_DEADLINE_S
        prepare_process()
        while True:
            ended = self.check_children()
            if ended is not None:
                raise TransportError(f"{ended.value} before the swarm could be reached", ErrorCause.UNREACHABLE)
            try:
                return stack.enter_context(open_session(opts))
            except TransportError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(POLL_S)

    def live_robots(self) -> list[str]:
        """Robots of the scenario still in the run."""
        return [r for r in self.sc.robot_ids() if r not in self.lost]

    def say(self, text: str) -> None:
        """One line on stderr."""
        print(f"cslam up: {text}", file=sys.stderr, flush=True)

    def check_children(self) -> Outcome | None:
        """Respawn or lose dead robots; WORLD_LOST / NO_ROBOTS when the run cannot go on."""
        for c in self.children.values():
            code = c.exited()
            if code is None or c.name in self.lost or (self.chaos and self.chaos.will_restart(c.name)):
                continue
            if c.name == WORLD:
                if code == 0:  # it exits 0 only after its last step (and its linger)
                    self.world_done = True
                    continue
                self.say(f"the world {c.how(code)} at step {self.world_step}{c.log_note()}")
                return Outcome.WORLD_LOST
            if c.name in self.done_robots or (code == 0 and self.world_done):
                self.done_robots.add(c.name)  # robots exit 0 once the world has left after the end
                continue
            if self.respawns_left > 0:
                self._respawn(c, code)
            else:
                self._lose(c, code)
        return None if self.live_robots() else Outcome.NO_ROBOTS

    def _respawn(self, c: Child, code: int) -> None:
        """Start robot ``c`` again, resuming from its checkpoint when it has one."""
        self.respawns_left -= 1
        state = c.argv[c.argv.index("--state-dir") + 1] if "--state-dir" in c.argv else None
        resume = state is not None and path_for(state, c.name).exists()
        how = "from its checkpoint" if resume else "from scratch"
        self.say(f"{c.name} exited with code {code}; restarting it {how}")
        respawn(c, ["--resume"] if resume else [])

    def _lose(self, c: Child, code: int) -> None:
        lost = LostRobot(c.name, self.world_step, time.monotonic() - self.t0, c.how(code))
        self.lost[c.name] = lost
        self.say(f"{c.name} {lost.cause} at world step {lost.step}, no respawn left; going on with "
                 f"{', '.join(self.live_robots()) or 'no robot'}{c.log_note()}")

    def _poll_s(self) -> float:
        if self.chaos is None or not self.chaos.has_pending():
            return POLL_S
        return FAST_POLL_S if self.chaos.watching() else SOON_POLL_S

    def follow(self, update, deadline: float | None) -> Outcome:
        """Poll until the run ends (``Outcome``); ``update(step)`` reports the world's step."""
        next_ask = 0.0
        while True:
            outcome = self.check_children()
            if outcome is not None:
                return outcome
            now = time.monotonic()
            if deadline is not None and now > deadline:
                self.say("timed out")
                return Outcome.TIMEOUT
            if now >= next_ask:
                self.poller.ask()
                next_ask = now + self._poll_s()
            self._take(self.poller.drain())
            update(self.world_step)
            if self.chaos is not None:
                self.chaos.tick(time.monotonic())
                for ev in self.chaos.fire_due(self.world_step, self.children, self.live_robots(),
                                              time.monotonic(), time.time()):
                    self.say(f"chaos: {ev.spec.text()} at world step {ev.fired_step}")
                    announce(self.session, self.swarm, ev)
            self._keep_truth()
            if self.world_done and set(self.live_robots()) <= self.done_robots:
                return Outcome.DONE
            time.sleep(min(0.05, self._poll_s() / 2))

    def _keep_truth(self) -> None:
        """Once the world is done, fetch its truth log (once): a robot slower than the world's
        linger must not leave the run without truth."""
        if self.world_done and not self._truth_asked:
            from protocol.results import TruthLog, truth_log
            from swarm.node.collect import query

            self._truth_asked = True
            got = [t for t in query(self.session, truth_log(self.swarm), TruthLog, timeout=TRUTH_TIMEOUT_S) if t.done]
            self.truth = got[0] if got else None

    def _take(self, replies: list[tuple[float, Status]]) -> None:
        """Fold streamed statuses into the world's step, the robots' latest, and chaos events."""
        for t, st in replies:
            if st.role == "world":
                self.world_step = max(self.world_step, st.step)
                self.world_done = self.world_done or bool(st.extra.get("done"))
            else:
                self.robots[st.id] = st
                if st.extra.get("done"):
                    self.done_robots.add(st.id)
            if self.chaos is not None:
                self.chaos.observe(self.robots, st, self.world_step, t)

    def statuses(self, timeout: float = QUERY_TIMEOUT_S) -> dict[str, Status]:
        """Every robot's Status now (one query to its end)."""
        self.poller.ask(timeout)
        deadline = time.monotonic() + timeout
        got: dict[str, Status] = {}
        while time.monotonic() < deadline and not set(self.live_robots()) <= set(got):
            got.update({st.id: st for _, st in self.poller.drain() if st.role == "robot"})
            time.sleep(0.01)
        return {r: got[r] for r in sorted(got)}
