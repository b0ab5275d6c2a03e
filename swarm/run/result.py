"""What a run recorded (``RunResult``), built the same way from the robots' records in every path.

``build_run_result`` takes each robot's ``swarm.core.record.RobotRecord`` (straight from the
cores in one process; decoded from ``protocol.results.RobotResult`` after ``cslam up``) and
the world's truth; ``dataset_result`` turns it into a dataset run's shape.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from sim.replay import groundtruth_at
from sim.scenario import Scenario
from swarm.core.filter import LocalMap
from swarm.core.fusion.types import FusedMap
from swarm.core.metrics import map_errors
from swarm.core.record import RobotRecord
from swarm.run.truth_frame import truth_record


@dataclass
class RunResult:
    """Everything a run recorded (turned into files by ``swarm.report``).

    times : (T,) [s]; traj_est / traj_true : robot -> (T, 3); record_steps : (S,) steps of
    the error curves; local_curves / fused_curves[method] : robot -> list of map_errors dicts;
    final_local : robot -> LocalMap; final_fused : method -> robot -> FusedMap.
    """

    scenario: Scenario
    seed: int
    times: np.ndarray
    traj_est: dict[str, np.ndarray]
    traj_true: dict[str, np.ndarray]
    record_steps: list[int]
    local_curves: dict[str, list[dict]]
    fused_curves: dict[str, dict[str, list[dict]]]
    final_local: dict[str, LocalMap]
    final_fused: dict[str, dict[str, FusedMap]]
    rendezvous_step: int | None
    first_fused_step: dict[str, int] = field(default_factory=dict)
    association: dict | None = None
    duplicates_dropped: int = 0
    traj_times: dict[str, np.ndarray] | None = None  # per-robot times (datasets); else ``times``
    extra: dict = field(default_factory=dict)  # source-specific facts copied into metrics.json
    trust_events: dict[str, list[dict]] = field(default_factory=dict)  # honest robot -> its trust changes
    alignment: dict[str, dict] | None = None  # unknown starts, in one process: robot -> SwarmAlignment.report()

    def robot_times(self, rid: str) -> np.ndarray:
        """Times (T,) [s] of robot ``rid``'s trajectory rows."""
        return self.traj_times[rid] if self.traj_times is not None else self.times


def rendezvous_step(final: dict[str, LocalMap]) -> int | None:
    """First step at which two robots had a landmark in common: min over landmarks seen by two
    robots of the later of their first-observation steps."""
    best = None
    ids = sorted(final)
    for i, a in enumerate(ids):
        for b in ids[i + 1:]:
            common, ia, ib = np.intersect1d(final[a].ids, final[b].ids, return_indices=True)
            if common.size:
                k = int(np.min(np.maximum(final[a].first_seen[ia], final[b].first_seen[ib])))
                best = k if best is None else min(best, k)
    return best


def first_fused(records: dict[str, RobotRecord], honest: list[str]) -> dict[str, int]:
    """Per robot pair "a-b", the first step an honest robot of it fused the other's map."""
    out: dict[str, int] = {}
    for a in honest:
        for b, k in records[a].first_fused.items():
            pair = "-".join(sorted((a, b)))
            out[pair] = min(k, out.get(pair, k))
    return dict(sorted(out.items(), key=lambda kv: kv[1]))


def build_run_result(sc: Scenario, seed: int, records: dict[str, RobotRecord], traj_true: dict[str, np.ndarray],
                     landmarks: np.ndarray, methods: list[str]) -> RunResult:
    """The run's RunResult from every robot's record and the truth (landmarks (M, 2) [m]).

    Unknown starts (``sc.known_starts`` False): each record is evaluated in the truth frame through
    its robot's true start (``swarm.run.truth_frame``: local and fused maps, trajectory)."""
    ids = sc.robot_ids()
    honest = [r for r in ids if not any(f.robot == r for f in sc.faults)]
    rec = {r: records[r] for r in ids}
    if not sc.known_starts:
        starts = {s.id: s.start for s in sc.robots}
        rec = {r: truth_record(m, starts[r]) for r, m in rec.items()}
    steps = rec[ids[0]].steps
    local_curves = {r: [map_errors(i, xy, landmarks) for i, xy in rec[r].local] for r in ids}
    fused_curves = {m: {r: [map_errors(*rec[r].fused[m][s], landmarks) for s in steps] for r in honest}
                    for m in methods}
    final_local = {r: rec[r].final_local for r in ids}
    final_fused = {m: {r: rec[r].final_fused[m] for r in honest if m in rec[r].final_fused} for m in methods}
    return RunResult(sc, seed, np.arange(sc.steps + 1) * sc.params.dt, {r: rec[r].traj_est for r in ids},
                     traj_true, steps, local_curves, fused_curves, final_local, final_fused,
                     rendezvous_step(final_local), first_fused(rec, honest) if methods else {}, None,
                     sum(rec[r].duplicates_dropped for r in ids),
                     trust_events={r: list(rec[r].trust_events) for r in honest if rec[r].trust_events})


def dataset_result(p, res: RunResult) -> RunResult:
    """A dataset run's shape: per-robot frame times, no start row, truth at the frame times
    (``p`` : ``sim.dataset_plan.DatasetPlan``)."""
    ids = p.scenario.robot_ids()
    est = {r: np.asarray(res.traj_est[r])[1:].reshape(-1, 3) for r in ids}  # row 0: the start pose
    true = {r: groundtruth_at(p.run, r, p.times[r]) for r in ids}
    out = dataclasses.replace(res, scenario=p.result_scenario(), times=np.zeros(0), traj_est=est,
                              traj_true=true, traj_times=dict(p.times))
    out.extra = {**res.extra, "dataset": p.extra()}
    return out


def sighting_extra(cores: dict, sightings: bool) -> dict:
    """metrics.json's ``sightings`` (on / off) and, when on, ``sighting_counts``: per fusing robot
    what became of its sightings (``swarm.core.sightings.OUTCOMES``)."""
    if not sightings:
        return {"sightings": "off"}
    return {"sightings": "on", "sighting_counts": {rid: c.sightings.counts for rid, c in cores.items()
                                                   if c.sightings is not None and c.sightings.counts}}
