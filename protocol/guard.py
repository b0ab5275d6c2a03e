"""Receive-side admission control: decode, anti-spoofing and anti-replay, with counters.

Pure: no zenoh, no clock reads (pass ``now`` in). One :class:`Admission` per node
(per swarm) holds the state of every peer it hears from.
"""
from __future__ import annotations

from typing import TypeVar

from protocol import keys
from protocol.codec import DEFAULT_LIMITS, Limits, decode
from protocol.errors import REASONS, SPOOFED, STALE, ProtocolError
from protocol.messages import (CommGraph, FusedMap, GroundTruth, MapSummary, Message,
                               SensorFrame, Status, StepDone)

M = TypeVar("M", bound=Message)

#: message class -> key topics a robot-sent message of that class may arrive on.
_ROBOT_TOPICS: dict[type[Message], tuple[str, ...]] = {
    SensorFrame: ("frames", "archive"), MapSummary: ("map",), FusedMap: ("fused",),
    StepDone: ("done",), Status: ("status",),
}
#: message class -> builder of its one swarm-level key (world-sent messages).
_WORLD_KEYS = {CommGraph: keys.comm_graph, GroundTruth: keys.truth, Status: keys.world_status}
#: classes whose ``seq`` must strictly increase per sending robot.
SEQUENCED: tuple[type[Message], ...] = (MapSummary, FusedMap)


class Admission:
    """Per-node admission state for messages received in swarm ``swarm``.

    ``rejected`` : reason -> count of rejected messages (all REASONS present, from 0).
    ``accepted`` : count of admitted messages. ``last_error`` : str of the last rejection.
    """

    def __init__(self, swarm: str, limits: Limits = DEFAULT_LIMITS) -> None:
        self.swarm = keys.check_name(swarm, "swarm")
        self.limits = limits
        self.rejected: dict[str, int] = {reason: 0 for reason in REASONS}
        self.accepted = 0
        self.last_error: str | None = None
        self._last_seq: dict[tuple[str, str], int] = {}  # (kind, robot) -> last accepted seq
        self._last_seen: dict[str, float] = {}  # robot -> ``now`` of its last admitted message

    def admit(self, key: str, payload: bytes, expected_type: type[M] | None = None,
              now: float | None = None) -> M:
        """Decode ``payload`` received on ``key`` and check it may be accepted.

        expected_type : message class required (None: any kind).
        now : receive time [s] on the caller's clock, recorded for :meth:`age` if given.
        Returns the message. Raises ProtocolError ("spoofed" if the sender in the payload
        is not the robot of the key, "stale" for a seq not above the last accepted from
        that robot, or any codec reason); every rejection is counted in ``rejected``.
        """
        try:
            msg = decode(payload, expected_type, self.limits)
            sender = self._sender(key, msg)
            self._check_seq(msg, sender)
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
        for slot in [s for s in self._last_seq if s[1] == robot]:
            del self._last_seq[slot]

    def last_seq(self, robot: str, kind: type[Message] = MapSummary) -> int | None:
        """Last accepted seq of ``robot`` for message class ``kind`` (None if none yet)."""
        return self._last_seq.get((kind.__name__, robot))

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

    def _check_seq(self, msg: Message, sender: str | None) -> None:
        """Stale unless ``msg.seq`` is strictly above the last accepted seq; then record it."""
        if not isinstance(msg, SEQUENCED) or sender is None:
            return
        slot = (type(msg).__name__, sender)
        last = self._last_seq.get(slot)
        if last is not None and msg.seq <= last:
            raise ProtocolError(STALE, f"{msg.kind} seq {msg.seq} <= last {last} from {sender}")
        self._last_seq[slot] = msg.seq
