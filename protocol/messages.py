"""Wire messages: frozen, strict pydantic v2 models with validated, read-only numpy fields.

Every model has ``v`` (schema version, must equal :data:`PROTOCOL_VERSION`) and a
``kind`` literal. Construction or validation failures raise
:class:`protocol.errors.ProtocolError` (never pydantic's ``ValidationError``).
Array fields need ``np.ndarray`` of the exact dtype (no implicit casting); they are
checked for ndim, fixed sizes, finiteness (floats) and size consistency across
fields (symbolic dims such as ``N``/``L``), then stored as read-only C arrays.
"""
from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import Field, StringConstraints, field_validator

from protocol.base import PROTOCOL_VERSION, Message, check_marginal, check_track, fail
from protocol.errors import BAD_WEIGHTS, SCHEMA
from protocol.fields import (WEIGHT_SUM_TOL, ExtraKey, ExtraVal, Name, NonNeg, Pair, Uint, array_field,
                             require_unique)
from protocol.frames import SensorFrame

__all__ = [
    "PROTOCOL_VERSION", "Message", "SensorFrame", "MapSummary", "FusedMapMessage", "StepDone",
    "CommGraph", "Status", "GroundTruth", "MESSAGE_TYPES",
]

#: a map's frame: "shared" the swarm's common start frame (known starts), "local" the robot's own
#: start frame (``--unknown-starts``: its filter started at the origin; docs/alignment.md)
MapFrame = Literal["shared", "local"]


def map_frame(known_starts: bool) -> MapFrame:
    """The ``MapFrame`` of a robot's maps: "shared" with known starts, else "local"."""
    return "shared" if known_starts else "local"


class MapSummary(Message):
    """A robot's particle summary (published each fusion round).

    pose (3,) float64 [m, m, rad]; weights (N,) float64 normalised, all > 0;
    ids (L,) int64 sorted unique >= 0; first_seen (L,) int64 step, 0 <= first_seen <= step;
    positions (L, N, 2) float32 per-particle landmark xy [m];
    covariances (L, 2, 2) float32 particle-weighted mean covariance [m^2]. L may be 0.
    seq >= 0 strictly increasing per robot (checked by ``protocol.guard``); frame : ``MapFrame``.
    marginal_ids / marginal_mean / marginal_info : the ddf rule's condensed marginal of the robot's
    own data (``swarm.core.fusion.types.Condensed``; ``check_marginal``), None without ddf.
    track_t (TF,) float64 [s] / track_xy (TF, 2) float64 [m] / track_cov (TF, 2, 2) float64 [m^2] : the
    robot's poses since its last summary, for robot sightings (``swarm.core.fusion.types.Track``;
    ``check_track``), None without them.
    """

    kind: Literal["map_summary"] = "map_summary"
    robot: Name
    step: Uint
    seq: Uint
    t: float
    pose: array_field("float64", 3)
    weights: array_field("float64", "N")
    ids: array_field("int64", "L")
    first_seen: array_field("int64", "L")
    positions: array_field("float32", "L", "N", 2)
    covariances: array_field("float32", "L", 2, 2)
    frame: MapFrame = "shared"
    marginal_ids: array_field("int64", "M", nullable=True) = None
    marginal_mean: array_field("float64", "M", 2, nullable=True) = None
    marginal_info: array_field("float64", "K", "K", nullable=True) = None
    track_t: array_field("float64", "TF", nullable=True) = None
    track_xy: array_field("float64", "TF", 2, nullable=True) = None
    track_cov: array_field("float64", "TF", 2, 2, nullable=True) = None

    def _check(self) -> None:
        check_marginal(self)
        check_track(self)
        w = self.weights
        if w.size == 0 or (w <= 0).any() or abs(float(w.sum()) - 1.0) > WEIGHT_SUM_TOL:
            fail(BAD_WEIGHTS, "particle weights must be > 0 and sum to 1")
        if (self.ids < 0).any() or (np.diff(self.ids) <= 0).any():
            fail(SCHEMA, "ids must be sorted, unique and >= 0")
        if (self.first_seen < 0).any() or (self.first_seen > self.step).any():
            fail(SCHEMA, "first_seen must be in [0, step]")


class FusedMapMessage(Message):
    """A robot's fused map after a fusion round.

    ids (L,) int64 unique >= 0; positions (L, 2) float64 [m]; robots: C unique ids that
    took part; weights (L, C) float64 >= 0 per-landmark robot weights; round_ms >= 0 [ms].
    """

    kind: Literal["fused_map"] = "fused_map"
    robot: Name
    step: Uint
    seq: Uint
    method: Name
    ids: array_field("int64", "L")
    positions: array_field("float64", "L", 2)
    robots: list[Name]
    weights: array_field("float64", "L", "C")
    round_ms: NonNeg

    def _bound(self) -> dict[str, int]:
        return {"C": len(self.robots)}

    def _check(self) -> None:
        require_unique(self.robots, "robots")
        if (self.ids < 0).any() or len(np.unique(self.ids)) != len(self.ids):
            fail(SCHEMA, "ids must be unique and >= 0")
        if (self.weights < 0).any():
            fail(BAD_WEIGHTS, "fusion weights must be >= 0")


class StepDone(Message):
    """A robot's lockstep acknowledgement: it finished ``step``."""

    kind: Literal["step_done"] = "step_done"
    robot: Name
    step: Uint


class CommGraph(Message):
    """Who can talk to whom at ``step``: undirected edges [robot_a, robot_b], a != b."""

    kind: Literal["comm_graph"] = "comm_graph"
    step: Uint
    edges: list[Pair]

    @field_validator("edges")
    @classmethod
    def _no_loops(cls, edges: list[list[str]]) -> list[list[str]]:
        if any(a == b for a, b in edges):
            fail(SCHEMA, "self-loop edge")
        return edges


class Status(Message):
    """Periodic health/metrics of a robot or the world node (times [s], round time [ms]).

    ``rejected`` maps a reason code to a count; ``extra`` holds flat role-specific values.
    """

    kind: Literal["status"] = "status"
    role: Literal["robot", "world"]
    id: Name
    pid: Uint
    step: Uint
    alive: bool = True
    lag_s: float | None = None
    landmarks_local: Uint = 0
    landmarks_fused: Uint = 0
    neff: NonNeg | None = None
    peers_alive: list[Name] = Field(default_factory=list)
    peer_map_age_s: dict[Name, float] = Field(default_factory=dict)
    fusion_round_ms: NonNeg | None = None
    bytes_in: Uint = 0
    bytes_out: Uint = 0
    msgs_in: Uint = 0
    msgs_out: Uint = 0
    rejected: dict[Annotated[str, StringConstraints(pattern=r"^[a-z_]{1,32}$")], Uint] = Field(
        default_factory=dict)
    extra: dict[ExtraKey, ExtraVal] = Field(default_factory=dict)


class GroundTruth(Message):
    """World truth at ``step``: landmarks (M, 2) float64 [m] with optional ids (M,) int64
    (None: row i is landmark i), and poses (R, 3) float64 [m, m, rad] of ``robots`` (R ids)."""

    kind: Literal["ground_truth"] = "ground_truth"
    step: Uint
    landmarks: array_field("float64", "M", 2)
    ids: array_field("int64", "M", nullable=True) = None
    robots: list[Name]
    poses: array_field("float64", "R", 3)

    def _bound(self) -> dict[str, int]:
        return {"R": len(self.robots)}

    def _check(self) -> None:
        require_unique(self.robots, "robots")

    def landmark_ids(self) -> np.ndarray:
        """(M,) int64 landmark ids (``ids`` or 0..M-1)."""
        return self.ids if self.ids is not None else np.arange(len(self.landmarks), dtype=np.int64)

    def pose(self, robot: str) -> np.ndarray:
        """(3,) float64 true pose of ``robot``; KeyError if absent."""
        if robot not in self.robots:
            raise KeyError(robot)
        return self.poses[self.robots.index(robot)]


#: kind literal -> model class of the core messages (``protocol.codec.MESSAGE_TYPES`` adds
#: the end-of-run collection messages of ``protocol.results``).
MESSAGE_TYPES: dict[str, type[Message]] = {
    "sensor_frame": SensorFrame, "map_summary": MapSummary, "fused_map": FusedMapMessage,
    "step_done": StepDone, "comm_graph": CommGraph, "status": Status, "ground_truth": GroundTruth,
}
