"""Receive-side admission control: decode, anti-spoofing and anti-replay, with counters.

Pure: no zenoh, no clock reads (pass ``now`` in). One :class:`Admission` per node
(per swarm) holds the state of every peer it hears from.

Sequence rule (MapSummary and FusedMapMessage, per sending robot and message class; a
robot's MapUpdates and MapSummaries are one class here, its map stream). The
*anchor* is the seq ``last`` of the last accepted message and its receive time ``t``.
A message with seq ``s`` received at ``now`` is

1. accepted if there is no anchor yet (first contact, or after :meth:`Admission.reset`);
2. accepted if ``last < s <= last + burst + floor(rate * (now - t))`` -- the sender can
   have sent at most ``burst`` messages at once plus ``rate`` per second since ``t``;
3. otherwise accepted if ``now - t >= reanchor_s`` -- nothing acceptable came for
   ``reanchor_s`` seconds, so the window *re-anchors* on this message (counted in
   ``Admission.reanchored``, not as a rejection);
4. otherwise rejected: ``duplicate`` if ``s == last`` (a second copy, e.g. a map both pulled
   and pushed; harmless, so a node counts it without a log line), ``stale`` if ``s < last``,
   ``implausible_seq`` if above the window.

Accepting a message moves the anchor to ``(s, now)``; a rejected message changes no
state. Without ``now`` the window is ``burst`` wide and never re-anchors.

Bound. A rejected message has no effect, so a forged jump (say ``seq + 10**6`` on a live
robot's key) is rejected and counted and the genuine stream goes on untouched. Any
*single* accepted message (a forgery inside the window, or a replay after ``reanchor_s``
of silence) shuts the genuine robot out for at most ``reanchor_s + P`` seconds, ``P``
being its publish period: its messages are rejected only until ``reanchor_s`` has passed
since that message was accepted, and the next one then re-anchors. A peer forging a
message every few seconds can keep a robot out: only authenticated sessions
(``--secure``) stop that.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TypeVar

from protocol import keys
from protocol.codec import DEFAULT_LIMITS, Limits, decode
from protocol.mapupdate import MapUpdate
from protocol.framebatch import SensorFrames
from protocol.errors import DUPLICATE, IMPLAUSIBLE_SEQ, REASONS, SPOOFED, STALE, ProtocolError
from protocol.messages import (CommGraph, FusedMapMessage, GroundTruth, MapSummary, Message,
                               SensorFrame, Status, StepDone)

M = TypeVar("M", bound=Message)

#: message class -> key topics a robot-sent message of that class may arrive on.
_ROBOT_TOPICS: dict[type[Message], tuple[str, ...]] = {
    SensorFrame: ("frames", "archive"), SensorFrames: ("frames",), MapSummary: ("map",), FusedMapMessage: ("fused",),
    StepDone: ("done",), Status: ("status",), MapUpdate: ("map",),
}
#: message class -> builder of its one swarm-level key (world-sent messages).
_WORLD_KEYS = {CommGraph: keys.comm_graph, GroundTruth: keys.truth, Status: keys.world_status}
#: classes whose ``seq`` must increase per sending robot, inside the window.
SEQUENCED: tuple[type[Message], ...] = (MapSummary, FusedMapMessage, MapUpdate)
#: classes sharing another's seq stream (a robot's maps, whichever form they take).
_STREAM: dict[type[Message], type[Message]] = {MapUpdate: MapSummary}


def _stream(cls: type[Message]) -> str:
    """Name of the seq stream of message class ``cls``."""
    return _STREAM.get(cls, cls).__name__


@dataclass(frozen=True)
class SeqWindow:
    """How far a robot's seq may plausibly advance (the rule is in the module docstring).

    burst : seqs a sender may advance at once (messages lost or dropped in a row).
    rate : messages of one class a robot may send per second, at most.
    reanchor_s : seconds without an acceptable message after which any seq re-anchors.
    """

    burst: int = 64
    rate: float = 1000.0
    reanchor_s: float = 5.0

    def __post_init__(self) -> None:
        if self.burst < 1 or self.rate < 0 or self.reanchor_s <= 0:
            raise ValueError("SeqWindow needs burst >= 1, rate >= 0, reanchor_s > 0")

    def allowance(self, quiet_s: float | None) -> int:
        """Largest plausible advance of seq after ``quiet_s`` seconds (None: no clock given)."""
        return self.burst + (0 if quiet_s is None else int(self.rate * max(0.0, quiet_s)))


DEFAULT_WINDOW = SeqWindow()


@dataclass(frozen=True)
class _Anchor:
    """Seq and receive time (None without a clock) of the last accepted message of a stream."""

    seq: int
    at: float | None


class Admission:
    """Per-node admission state for messages received in swarm ``swarm``.

    ``rejected`` : reason -> count of rejected messages (all REASONS present, from 0).
    ``accepted`` : count of admitted messages. ``last_error`` : str of the last rejection.
    ``reanchored`` : sequenced messages accepted by re-anchoring (rule 3 of the module doc).
    """

    def __init__(self, swarm: str, limits: Limits = DEFAULT_LIMITS,
                 window: SeqWindow = DEFAULT_WINDOW) -> None:
        self.swarm = keys.check_name(swarm, "swarm")
        self.limits, self.window = limits, window
        self.rejected: dict[str, int] = {reason: 0 for reason in REASONS}
        self.accepted = self.reanchored = 0
        self.last_error: str | None = None
        self._anchors: dict[tuple[str, str], _Anchor] = {}  # (kind, robot) -> last accepted
        self._last_seen: dict[str, float] = {}  # robot -> ``now`` of its last admitted message

    def admit(self, key: str, payload: bytes, expected_type: type[M] | tuple[type[Message], ...] | None = None,
              now: float | None = None) -> M:
        """Decode ``payload`` received on ``key`` and check it may be accepted.

        expected_type : message class required, or a tuple of the classes allowed (None: any kind).
        now : receive time [s] on the caller's clock, recorded for :meth:`age` and used by
            the seq window (module docstring) if given.
        Returns the message. Raises ProtocolError ("spoofed" if the sender in the payload
        is not the robot of the key, "duplicate" / "stale" / "implausible_seq" for a seq outside the
        window of that robot, or any codec reason); every rejection is counted in ``rejected``.
        """
        try:
            msg = decode(payload, expected_type, self.limits)
            sender = self._sender(key, msg)
            self._check_seq(msg, sender, now)
        except ProtocolError as exc:
            self.rejected[exc.reason] += 1
            self.last_error = str(exc)
            raise
        self.accepted += 1
        if sender is not None and now is not None:
            self._last_seen[sender] = now
        return msg

    def reset(self, robot: str) -> None:
        """Forget ``robot``'s seq history (and last-seen time).

        Call it when a peer has restarted and legitimately starts its seq over, i.e. when
        its liveliness token (``keys.alive``) reappears after having been dropped. Do not
        call it on a mere stale rejection: that would let replays through.
        """
        self._last_seen.pop(robot, None)
        for slot in [s for s in self._anchors if s[1] == robot]:
            del self._anchors[slot]

    def last_seq(self, robot: str, kind: type[Message] = MapSummary) -> int | None:
        """Last accepted seq of ``robot`` for message class ``kind`` (None if none yet)."""
        anchor = self._anchors.get((_stream(kind), robot))
        return None if anchor is None else anchor.seq

    def age(self, robot: str, now: float) -> float | None:
        """Seconds since ``robot``'s last admitted message (None if never / no ``now`` given)."""
        seen = self._last_seen.get(robot)
        return None if seen is None else now - seen

    def _sender(self, key: str, msg: Message) -> str | None:
        """Robot that sent ``msg`` according to ``key``; "spoofed" if the payload disagrees."""
        if isinstance(msg, Status) and msg.role == "world" or type(msg) in (CommGraph, GroundTruth):
            if key != _WORLD_KEYS[type(msg)](self.swarm):
                raise ProtocolError(SPOOFED, f"{msg.kind} on unexpected key {key!r:.80}")
            return None
        claimed = msg.id if isinstance(msg, Status) else msg.robot
        topics = _ROBOT_TOPICS[type(msg)]
        for topic in topics:
            try:
                robot = keys.robot_from_key(key, topic, self.swarm)
            except keys.BadName:
                continue
            if robot != claimed:
                raise ProtocolError(SPOOFED, f"payload robot {claimed} != key robot {robot}")
            return robot
        raise ProtocolError(SPOOFED, f"{msg.kind} on unexpected key {key!r:.80}")

    def _check_seq(self, msg: Message, sender: str | None, now: float | None) -> None:
        """Apply the seq rule of the module docstring; on acceptance move the anchor."""
        if not isinstance(msg, SEQUENCED) or sender is None:
            return
        slot = (_stream(type(msg)), sender)
        anchor = self._anchors.get(slot)
        if anchor is not None:
            quiet = None if now is None or anchor.at is None else now - anchor.at
            if not anchor.seq < msg.seq <= anchor.seq + self.window.allowance(quiet):
                if quiet is None or quiet < self.window.reanchor_s:
                    raise self._seq_error(msg, sender, anchor, quiet)
                self.reanchored += 1
        self._anchors[slot] = _Anchor(msg.seq, now)

    def _seq_error(self, msg: Message, sender: str, anchor: _Anchor, quiet: float | None) -> ProtocolError:
        """The rejection of a seq outside the window: stale (not above ``last``) or implausible."""
        if msg.seq == anchor.seq:
            return ProtocolError(DUPLICATE, f"{msg.kind} seq {msg.seq} == last from {sender}")
        if msg.seq < anchor.seq:
            return ProtocolError(STALE, f"{msg.kind} seq {msg.seq} <= last {anchor.seq} from {sender}")
        return ProtocolError(IMPLAUSIBLE_SEQ, f"{msg.kind} seq {msg.seq} > last {anchor.seq} + "
                             f"{self.window.allowance(quiet)} from {sender}")
