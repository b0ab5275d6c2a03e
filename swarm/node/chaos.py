"""Fault injection for ``cslam up``: ``--chaos SPEC`` (repeatable) and a scenario's ``"chaos"`` list.

A SPEC (grammar ``sim.scenario.CHAOS_SPEC``) is ``ACTION:TARGET@STEP[+SECONDS]``, TARGET a
robot of the scenario or ``world``, STEP a world step as ``up`` follows it (the world's
status, polled), so an action fires at the first poll that sees the world at or past STEP:

- ``kill:T@S``: SIGKILL T's process group. A killed robot is then treated like any dead
  child (``--respawn`` may start it again; else it is lost and the run goes on without it);
  a killed world ends the run (exit code 1) unless a ``restart:world@S`` follows it;
- ``freeze:T@S+SECONDS``: SIGSTOP, then SIGCONT after SECONDS;
- ``restart:T@S``: SIGKILL (if it runs) and start it again at once with ``--resume``
  (a robot from its checkpoint if it has one; the world re-simulates up to the robots).
  Restarts never use ``--respawn``'s budget. As a killed world's step no longer moves, a
  ``restart:world`` must have the step of the ``kill:world`` before it.

Every fired action is an ``Event``: when, which robots survived it, after how many seconds
each survivor marked the target lost (its status ``extra.lost``; for the
world ``extra.world_alive``), and after a restart or a thaw how long the target took to
catch up with the world's step. ``report()`` is the content of ``chaos.json``. ``announce``
puts each fired action as a ``protocol.events.ChaosEvent`` for a viewer or recorder.
"""
from __future__ import annotations

import signal
import time
from dataclasses import dataclass, field
from enum import Enum

from sim.scenario import CHAOS_SPEC, ScenarioError, check_chaos
from swarm.node.launch import Child, respawn, signal_group

WORLD = "world"
WATCH_S = 30.0  # give up on a detection or catch-up this long after the action


class Action(Enum):
    """What a chaos spec does to its target."""

    KILL = "kill"
    FREEZE = "freeze"
    RESTART = "restart"


class ChaosError(Exception):
    """A chaos spec that cannot be used (one line naming it)."""


@dataclass(frozen=True)
class ChaosSpec:
    """One planned fault: ``action`` on ``target`` at world step ``step`` (freeze: for ``seconds``)."""

    action: Action
    target: str
    step: int
    seconds: float | None = None

    def text(self) -> str:
        """The spec as written on the command line."""
        return f"{self.action.value}:{self.target}@{self.step}" + (f"+{self.seconds:g}" if self.seconds else "")


def parse_spec(text: str, robot_ids: list[str]) -> ChaosSpec:
    """``kill:r2@300`` -> ChaosSpec (ChaosError naming the spec if it is malformed)."""
    try:
        check_chaos(text, robot_ids, "--chaos")
    except ScenarioError as exc:
        raise ChaosError(str(exc)) from None
    m = CHAOS_SPEC.match(text)
    return ChaosSpec(Action(m["action"]), m["target"], int(m["step"]),
                     float(m["seconds"]) if m["seconds"] else None)


def parse_plan(texts: list[str], robot_ids: list[str], steps: int | None = None) -> tuple[ChaosSpec, ...]:
    """Every spec, in step order (ties in the order given); ChaosError for a step past the
    run's ``steps`` or a world restart that a kill before it makes unreachable."""
    specs = sorted((parse_spec(t, robot_ids) for t in texts), key=lambda s: s.step)
    for s in specs:
        if steps is not None and s.step > steps:
            raise ChaosError(f"--chaos {s.text()}: the run has {steps} steps")
    killed_at = None
    for s in (s for s in specs if s.target == WORLD):
        if s.action is Action.RESTART and killed_at is not None and s.step != killed_at:
            raise ChaosError(f"--chaos {s.text()}: the world killed at step {killed_at} never reaches step "
                             f"{s.step}; restart it at {killed_at}")
        killed_at = s.step if s.action is Action.KILL else None
    return tuple(specs)


@dataclass
class Event:
    """One fired action and what the survivors made of it (times in seconds)."""

    spec: ChaosSpec
    fired_step: int
    wall_s: float
    t_fire: float
    detected_s: dict[str, float | None]
    caught_up_s: float | None = None
    t_back: float | None = None  # when it was restarted or thawed
    t_fire_wall: float | None = None  # the firing instant [s since the epoch] (robots stamp a lost world so)
    back_step: int = 0  # the world's step at the action (what a restarted world must reach again)
    pid: int | None = None  # the restarted process

    def as_json(self) -> dict:
        """The event's entry in chaos.json."""
        return {"action": self.spec.action.value, "target": self.spec.target, "step": self.spec.step,
                "fired_at_step": self.fired_step, "wall_s": round(self.wall_s, 3),
                **({"seconds": self.spec.seconds} if self.spec.seconds else {}),
                "detected_s": {r: None if v is None else round(v, 3) for r, v in sorted(self.detected_s.items())},
                "caught_up_s": None if self.caught_up_s is None else round(self.caught_up_s, 3)}


@dataclass
class Chaos:
    """The plan and its events; ``Watcher`` calls ``fire_due``, ``tick`` and ``observe`` as it polls."""

    specs: tuple[ChaosSpec, ...]
    t0: float
    state_dir: str | None = None
    events: list[Event] = field(default_factory=list)
    _next: int = 0
    _thaw: list[tuple[float, Child, Event]] = field(default_factory=list)

    def has_pending(self) -> bool:
        """Specs not fired yet, children still frozen, or events still being watched."""
        return self._next < len(self.specs) or bool(self._thaw) or self.watching()

    def will_restart(self, name: str) -> bool:
        """A restart of ``name`` is still to come (its death until then is planned)."""
        return any(s.target == name and s.action is Action.RESTART for s in self.specs[self._next:])

    def fire_due(self, world_step: int, children: dict[str, Child], survivors: list[str], now: float,
                 wall: float | None = None) -> list[Event]:
        """Apply every spec due at ``world_step`` (``survivors``: the robots running; ``now`` monotonic,
        ``wall`` the same instant since the epoch [s]); the new events."""
        fired = []
        while self._next < len(self.specs) and self.specs[self._next].step <= world_step:
            spec = self.specs[self._next]
            self._next += 1
            if spec.target not in children:
                continue
            fired.append(self._apply(spec, children[spec.target], world_step, survivors, now, wall))
        return fired

    def _apply(self, spec: ChaosSpec, child: Child, world_step: int, survivors: list[str], now: float,
               wall: float | None) -> Event:
        frozen = {child.name for _, child, _ in self._thaw}
        watchers = [r for r in survivors if r != spec.target and r not in frozen]
        ev = Event(spec, world_step, now - self.t0, now, {r: None for r in watchers}, back_step=world_step,
                   t_fire_wall=wall)
        self.events.append(ev)
        if spec.action is Action.KILL:
            signal_group(child, signal.SIGKILL)
        elif spec.action is Action.FREEZE:
            signal_group(child, signal.SIGSTOP)
            self._thaw.append((now + float(spec.seconds or 0), child, ev))
        else:
            respawn(child, ["--resume"] if self._resumable(child) else [])
            ev.t_back, ev.pid = time.monotonic(), child.proc.pid
        return ev

    def _resumable(self, child: Child) -> bool:
        if child.name == WORLD:
            return True
        from swarm.node.checkpoint import path_for

        return self.state_dir is not None and path_for(self.state_dir, child.name).exists()

    def tick(self, now: float) -> None:
        """SIGCONT the frozen children whose time is up."""
        for item in [t for t in self._thaw if t[0] <= now]:
            self._thaw.remove(item)
            signal_group(item[1], signal.SIGCONT)
            item[2].t_back = time.monotonic()

    def watching(self) -> bool:
        """Some event still waits for a survivor's detection or the target's catch-up."""
        return any(self._open(ev, time.monotonic()) for ev in self.events)

    def _open(self, ev: Event, now: float) -> bool:
        if now - (ev.t_back or ev.t_fire) > WATCH_S:
            return False
        waiting = any(v is None for v in ev.detected_s.values())
        return waiting or (ev.spec.action is not Action.KILL and ev.caught_up_s is None)

    def observe(self, robots: dict, just, world_step: int, now: float) -> None:
        """Update detections and catch-ups: ``robots`` id -> latest robot Status, ``just`` the
        Status (robot's or world's) that arrived at ``now``, ``world_step`` the furthest step seen."""
        for ev in (e for e in self.events if self._open(e, now)):
            for rid in [r for r, v in ev.detected_s.items() if v is None and r in robots]:
                ev.detected_s[rid] = _detected(robots[rid], ev, now)
            if ev.t_back is None or ev.caught_up_s is not None or just.id != ev.spec.target:
                continue
            if ev.pid is not None and just.pid != ev.pid:
                continue  # a late reply of the process before the restart
            goal = ev.back_step if ev.spec.target == WORLD else world_step
            if just.step >= goal or bool(just.extra.get("done")):
                ev.caught_up_s = max(0.0, now - ev.t_back)

    def report(self) -> dict:
        """The content of chaos.json."""
        return {"events": [ev.as_json() for ev in self.events]}


def _detected(st, ev: Event, now: float) -> float | None:
    """Seconds from firing ``ev`` until robot status ``st`` marked its target lost, None if not yet.
    A lost world: the robot's own stamp (``extra.world_lost_at``, since the epoch) when there is one
    from after the firing, so a launcher cut off from the robots while the world is down (its session
    goes through the world) still learns it once they answer again; else the first status showing it."""
    lost_at = st.extra.get("world_lost_at") if ev.spec.target == WORLD else None
    if isinstance(lost_at, float) and ev.t_fire_wall is not None and lost_at >= ev.t_fire_wall:
        return lost_at - ev.t_fire_wall
    return now - ev.t_fire if _sees_lost(st, ev.spec.target) else None


def _sees_lost(st, target: str) -> bool:
    """Robot status ``st`` shows ``target`` gone: the world not alive, a robot in ``extra.lost``."""
    if target == WORLD:
        return st.extra.get("world_alive") is False
    return target in set(filter(None, str(st.extra.get("lost", "")).split(",")))


def announce(session, swarm: str, ev: Event) -> None:
    """Put fired action ``ev`` as a ``protocol.events.ChaosEvent`` on ``cslam/<swarm>/chaos`` (from
    up's loop, never a callback); a Zenoh error only loses the notice, never the run."""
    import zenoh

    from protocol.codec import encode
    from protocol.events import ChaosEvent, chaos

    msg = ChaosEvent(action=ev.spec.action.value, target=ev.spec.target, step=ev.spec.step,
                     fired_step=ev.fired_step, seconds=ev.spec.seconds)
    try:
        session.put(chaos(swarm), encode(msg), congestion_control=zenoh.CongestionControl.DROP)  # never stall up
    except zenoh.ZError:
        pass
