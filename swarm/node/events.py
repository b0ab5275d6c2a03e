"""Typed events the nodes' Zenoh callbacks hand to their main threads (they only enqueue).

The robot node's: ``Event``; the world node's: ``WorldEvent`` (its main loop) and
``WorldQueryIn`` (its two service threads, ``swarm.node.world_queries``).
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum


class QueryKind(Enum):
    """The robot's queryables."""

    LATEST = "latest"  # our last published map summary
    STATUS = "status"
    RESULT = "result"


@dataclass(frozen=True)
class PeerMapIn:
    """A sample on ``map/*`` (not yet decoded)."""

    key: str
    payload: bytes


@dataclass(frozen=True)
class GraphIn:
    """A CommGraph sample of the world (not yet decoded)."""

    key: str
    payload: bytes


@dataclass(frozen=True)
class PeerToken:
    """A robot's liveliness token appeared (alive) or went (robot node: a peer's; world: any robot's)."""

    key: str
    alive: bool


@dataclass(frozen=True)
class WorldToken:
    """The world's liveliness token appeared (alive) or went."""

    alive: bool


@dataclass(frozen=True)
class WorldProbeReply:
    """A reply to the liveliness probe of a world we think is lost (``swarm.node.rejoin``)."""

    found: bool


@dataclass(frozen=True)
class QueryIn:
    """A query on one of our queryables (answered on the main thread)."""

    kind: QueryKind
    query: object


Event = PeerMapIn | GraphIn | PeerToken | WorldToken | WorldProbeReply | QueryIn


@dataclass(frozen=True)
class StepDoneIn:
    """A StepDone sample of a robot, for the world (not yet decoded)."""

    key: str
    payload: bytes


WorldEvent = PeerToken | StepDoneIn


class WorldQuery(Enum):
    """The world's queryables."""

    ARCHIVE = "archive"  # a robot's frames for a step span
    TRUTH = "truth"  # the ground truth of the current step
    STATUS = "status"
    LOG = "log"  # the truth log (trajectories so far)

    @property
    def on_status_thread(self) -> bool:
        """Answered by the status thread (never behind the archive), else by the archive thread."""
        return self in (WorldQuery.STATUS, WorldQuery.TRUTH)


@dataclass(frozen=True)
class WorldQueryIn:
    """A query on one of the world's queryables; robot : the archive's robot (None for the others)."""

    kind: WorldQuery
    robot: str | None
    query: object
