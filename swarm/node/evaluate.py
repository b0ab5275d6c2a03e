"""``cslam evaluate``'s core: a run's RunResult, metrics and plots from its recording alone.

The recording (``cslam record``) holds the robots' RobotResult replies and the world's
TruthLog reply collected at the end of the run; they go through the same
``swarm.node.collect.run_result`` as ``cslam up``'s own collection, then
``swarm.report.summary.build_metrics`` and ``swarm.report.write.write_outputs``. So on a
recorded ``cslam up`` run the metrics equal that run's metrics.json, except ``wall_s``:
here the span of the recording (first to last message received) [s], there up's own
follow-and-collect time.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from protocol.codec import decode
from protocol.errors import ProtocolError
from swarm.node.collect import run_result as collect_run_result
from swarm.node.mcap_record import Kind, Origin, read_entries, read_metadata, span_s
from swarm.report.summary import build_metrics
from swarm.report.write import INLINE, write_outputs
from swarm.run.result import dataset_result


class RecordingError(ValueError):
    """The recording lacks what a RunResult needs (results, truth) or does not fit the scenario."""


@dataclass
class Recorded:
    """What ``load`` found: robot -> RobotResult, the TruthLog, the world's last Status, the
    ``cslam.run`` metadata, and the recording's span ``wall_s`` [s]."""

    results: dict = field(default_factory=dict)
    truth: object | None = None
    world: object | None = None
    meta: dict[str, str] = field(default_factory=dict)
    wall_s: float = 0.0
    flags_seen: dict[str, set[str]] = field(default_factory=dict)  # feedback / peer_trust / sightings -> values

    def status_flags(self) -> dict[str, str]:
        """``feedback`` / ``peer_trust`` / ``sightings`` as every recorded robot Status ``extra`` says them (a key the
        robots do not publish, or disagree on, is left out)."""
        return {name: next(iter(values)) for name, values in self.flags_seen.items() if len(values) == 1}

    def methods(self) -> list[str]:
        """The fusion methods of the run (every honest robot reports the same list; faulty ones none)."""
        return next((list(r.methods) for _, r in sorted(self.results.items()) if r.methods), [])

    def world_fact(self, name: str):
        """A value of the world's last Status ``extra`` (None if absent)."""
        return None if self.world is None else self.world.extra.get(name)


def _newer(old, new) -> bool:
    """Keep done over not done, then the later step."""
    return old is None or (new.done, new.step) >= (old.done, old.step)


def load(path: str | Path) -> Recorded:
    """Read the result, truth-log and status replies (the world's last; the robots' flags) and the
    metadata of a recording."""
    out = Recorded(meta=read_metadata(path), wall_s=span_s(path))
    for e in read_entries(path, {Origin.REPLY}, {Kind.RESULT, Kind.TRUTH_LOG, Kind.STATUS}, log_time_order=False):
        try:
            msg = decode(e.payload)
        except ProtocolError:
            continue
        if msg.kind == "robot_result" and _newer(out.results.get(msg.robot), msg):
            out.results[msg.robot] = msg
        elif msg.kind == "truth_log" and _newer(out.truth, msg):
            out.truth = msg
        elif msg.kind == "status" and msg.role == "world" and (out.world is None or msg.step >= out.world.step):
            out.world = msg
        elif msg.kind == "status" and msg.role == "robot":
            for name in ("feedback", "peer_trust", "sightings"):
                if isinstance(msg.extra.get(name), str):
                    out.flags_seen.setdefault(name, set()).add(msg.extra[name])
    return out


def fit_scenario(sc, rec: Recorded, fault_of=None, fit_steps: bool = True):
    """``sc`` made to fit the recording: its step count if the truth says otherwise (``fit_steps``;
    not for datasets, whose steps are ticks), and the
    robots that fused nothing while others did marked faulty (``fault_of(robot)`` makes the
    Fault; only honesty matters to the metrics). RecordingError if the robots differ."""
    if rec.truth is None:
        raise RecordingError("the recording has no truth log reply (was it stopped before the run's end?)")
    missing = sorted(set(sc.robot_ids()) - set(rec.results))
    if missing or sorted(rec.truth.robots) != sorted(sc.robot_ids()):
        raise RecordingError(f"the recording has results of {sorted(rec.results)} and truth of "
                             f"{sorted(rec.truth.robots)}; scenario {sc.name} has robots {sc.robot_ids()}"
                             + (f" (missing {missing})" if missing else ""))
    steps = rec.truth.traj.shape[1] - 1
    if fit_steps and steps != sc.steps:
        sc = dataclasses.replace(sc, steps=steps)
    methods = rec.methods()
    faulty = {f.robot for f in sc.faults}
    if methods and fault_of is not None:
        for r in sc.robot_ids():
            if r not in faulty and not rec.results[r].methods:
                sc = dataclasses.replace(sc, faults=tuple(sc.faults) + (fault_of(r),))
    return sc


def run_result(rec: Recorded, sc, seed: int, plan=None):
    """The RunResult of the recorded run (``plan``: ``sim.dataset_plan.DatasetPlan`` of a dataset run)."""
    res = collect_run_result(sc, seed, rec.results, rec.truth, rec.methods())
    if plan is not None:
        res = dataset_result(plan, res)
    return res


def evaluate(rec: Recorded, sc, seed: int, out: Path, plots: bool = True, plan=None) -> tuple[dict, list[Path]]:
    """Write metrics.json and the other outputs of the recorded run into ``out``; (metrics, files written)."""
    res = run_result(rec, sc, seed, plan)
    metrics = build_metrics(res, rec.wall_s)
    return metrics, write_outputs(res, metrics, out, INLINE if plots else None)
