"""End-of-run collection messages and keys (additive to ``protocol.messages`` / ``protocol.keys``).

Keys (``S`` swarm, ``R`` robot)::

    cslam/S/result/R     RobotResult   robot R's queryable (ready once its run is done)
    cslam/S/truthlog     TruthLog      world's queryable: full true trajectories

``protocol.codec.MESSAGE_TYPES`` lists both next to the core messages, so
``protocol.codec.decode`` handles them like every other message.
"""
from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import Field, StringConstraints

from protocol import keys
from protocol.base import ArraySpec, Message, fail
from protocol.errors import SCHEMA
from protocol.fields import Name

Uint = Annotated[int, Field(ge=0, le=2**63 - 1)]
EventKey = Annotated[str, StringConstraints(pattern=r"^[a-z_]{1,16}$")]
EventVal = Name | Uint | float | None


def _arr(dtype: str, *dims: str | int):
    return Annotated[np.ndarray, ArraySpec(dtype, dims)]


def result(swarm: str, robot: str) -> str:
    """Key of ``robot``'s RobotResult queryable."""
    return f"{keys.ROOT}/{keys.check_name(swarm, 'swarm')}/result/{keys.check_name(robot, 'robot')}"


def result_all(swarm: str) -> str:
    """Wildcard over every robot's RobotResult queryable."""
    return f"{keys.ROOT}/{keys.check_name(swarm, 'swarm')}/result/*"


def truth_log(swarm: str) -> str:
    """Key of the world's TruthLog queryable."""
    return f"{keys.ROOT}/{keys.check_name(swarm, 'swarm')}/truthlog"


class RobotResult(Message):
    """What one robot recorded during a run (for ``cslam up``'s RunResult).

    traj_est (T, 3) float64 estimated pose per step (row 0 = start) [m, m, rad];
    record_steps (S,) int64 steps of the recorded maps;
    local_counts (S,) int64 landmarks of the local map at each record step, whose ids /
    xy [m] are concatenated in local_ids (X,) / local_xy (X, 2);
    methods (F names); fused_counts (F, S) int64 and fused_ids (Y,) / fused_xy (Y, 2) the
    fused maps, method-major then step;
    final_* : the final LocalMap (ids, xy, cov (L, 2, 2), first_seen);
    final_fused_counts (F,), final_fused_ids / _xy / _iterations (Z,...), final_fused_weights
    (Z, C) over ``final_robots`` (C names).
    """

    kind: Literal["robot_result"] = "robot_result"
    robot: Name
    step: Uint
    done: bool
    duplicates_dropped: Uint = 0
    traj_est: _arr("float64", "T", 3)
    record_steps: _arr("int64", "S")
    local_counts: _arr("int64", "S")
    local_ids: _arr("int64", "X")
    local_xy: _arr("float64", "X", 2)
    methods: list[Name]
    fused_counts: _arr("int64", "F", "S")
    fused_ids: _arr("int64", "Y")
    fused_xy: _arr("float64", "Y", 2)
    final_ids: _arr("int64", "L")
    final_xy: _arr("float64", "L", 2)
    final_cov: _arr("float64", "L", 2, 2)
    final_first_seen: _arr("int64", "L")
    final_robots: list[Name]
    final_fused_counts: _arr("int64", "F")
    final_fused_ids: _arr("int64", "Z")
    final_fused_xy: _arr("float64", "Z", 2)
    final_fused_weights: _arr("float64", "Z", "C")
    final_fused_iterations: _arr("int64", "Z")
    #: peer -> first step at which this robot fused a map of it sharing a landmark with its own
    first_fused: dict[Name, Uint] = Field(default_factory=dict)
    #: the robot's peer-trust changes in order (``swarm.core.fusion.trust.trust_change``: peer, step, from, to, ...)
    trust_events: list[dict[EventKey, EventVal]] = Field(default_factory=list, max_length=100_000)
    #: ``--sightings``: what became of the robot's measurements of its peers (``swarm.core.sightings.OUTCOMES``
    #: -> count, as the in-process run's ``sighting_counts``); empty with sightings off
    sighting_counts: dict[EventKey, Uint] = Field(default_factory=dict, max_length=16)
    #: unknown starts: the robot's ``swarm.core.align_swarm.SwarmAlignment.report()`` as JSON text (its
    #: accepted transforms, events, rounds, cycle failures); None with known starts. Read by
    #: ``swarm.node.collect.alignment_reports``, which drops a document it cannot read.
    alignment: str | None = Field(default=None, max_length=8_000_000)

    def _bound(self) -> dict[str, int]:
        return {"F": len(self.methods), "C": len(self.final_robots)}

    def _check(self) -> None:
        if int(self.local_counts.sum()) != len(self.local_ids) or (self.local_counts < 0).any():
            fail(SCHEMA, "local_counts do not add up to local_ids")
        if int(self.fused_counts.sum()) != len(self.fused_ids) or (self.fused_counts < 0).any():
            fail(SCHEMA, "fused_counts do not add up to fused_ids")
        if int(self.final_fused_counts.sum()) != len(self.final_fused_ids) or (self.final_fused_counts < 0).any():
            fail(SCHEMA, "final_fused_counts do not add up to final_fused_ids")


class TruthLog(Message):
    """The world's true trajectories: traj (R, T, 3) float64 of ``robots`` for steps 0..step,
    landmarks (M, 2) float64 [m] (row i is landmark i); ``done`` once the last step is out."""

    kind: Literal["truth_log"] = "truth_log"
    step: Uint
    done: bool
    robots: list[Name]
    traj: _arr("float64", "R", "T", 3)
    landmarks: _arr("float64", "M", 2)

    def _bound(self) -> dict[str, int]:
        return {"R": len(self.robots)}

