"""End of a ``cslam up`` run: query results and truth over Zenoh, build the ``RunResult``.

The RunResult covers the robots that answered (``run_result``): the scenario is cut down
to them, so a lost robot is left out of every evaluation like a faulty robot is left out
of the fused one; a lost robot that still answered has its local map reported in its
``lost_robots`` entry (``lost_local``). A run cut short (Ctrl-C, a timeout) is evaluated
up to the last step every robot that answered and the world's truth reached: the
trajectories are cut there and the fusion rounds are those every robot recorded.
"""
from __future__ import annotations

import dataclasses
import json
import time

import numpy as np
import zenoh

from protocol.codec import decode
from protocol.errors import ProtocolError
from protocol.results import RobotResult, TruthLog, result, result_all, truth_log
from sim.scenario import Scenario
from swarm.core.metrics import map_errors
from swarm.core.record import RobotRecord
from swarm.node.record import unpack_result
from swarm.run.result import RunResult, build_run_result


def query(session: zenoh.Session, key: str, cls, timeout: float = 2.0) -> list:
    """Every reply to ``key`` decoded as ``cls`` (undecodable replies skipped)."""
    out = []
    for reply in session.get(key, consolidation=zenoh.ConsolidationMode.NONE, timeout=timeout):
        if reply.ok is not None:
            try:
                out.append(decode(reply.ok.payload.to_bytes(), cls))
            except ProtocolError:
                pass
    return out


def gather(session: zenoh.Session, swarm: str, robots: list[str], budget_s: float = 10.0):
    """({robot: RobotResult}, TruthLog | None): every result that comes (asked for all, then
    again for each of ``robots`` still missing, until ``budget_s`` seconds) and the truth."""
    deadline = time.monotonic() + budget_s
    left = lambda: max(0.05, min(5.0, deadline - time.monotonic()))  # noqa: E731
    results = {r.robot: r for r in query(session, result_all(swarm), RobotResult, timeout=left())}
    truth = query(session, truth_log(swarm), TruthLog, timeout=left())
    while time.monotonic() < deadline and (set(robots) - set(results) or not truth):
        for rid in sorted(set(robots) - set(results)):
            results.update({r.robot: r for r in query(session, result(swarm, rid), RobotResult, timeout=left())})
        if not truth:
            truth = query(session, truth_log(swarm), TruthLog, timeout=left())
        time.sleep(0.05)
    return dict(sorted(results.items())), (truth[0] if truth else None)


def _trim(rec: RobotRecord, k: int, steps: list[int]) -> RobotRecord:
    """``rec`` up to step ``k`` with the fusion rounds ``steps`` only."""
    keep = [i for i, s in enumerate(rec.steps) if s in set(steps)]
    fused = {m: {s: d[s] for s in steps} for m, d in rec.fused.items()}
    return dataclasses.replace(rec, traj_est=np.asarray(rec.traj_est)[:k + 1], steps=list(steps),
                               local=[rec.local[i] for i in keep], fused=fused)


def common_step(results: dict[str, RobotResult], truth: TruthLog) -> int:
    """The last step every robot of ``results`` and the world's truth reached."""
    return int(min([truth.step, *(r.step for r in results.values())]))


def run_result(sc: Scenario, seed: int, results: dict[str, RobotResult], truth: TruthLog,
               methods: list[str], upto: int | None = None) -> RunResult:
    """The RunResult ``swarm.run.simulate.simulate`` makes, from the records of the robots in
    ``results`` (the scenario's other robots are left out) and the truth; ``upto``: cut the
    run at that step (a partial run; see the module docstring)."""
    ids = [r for r in sc.robot_ids() if r in results]
    records = {r: unpack_result(results[r]) for r in ids}
    if upto is not None and upto < sc.steps:
        steps = [s for s in records[ids[0]].steps if s <= upto and all(s in records[r].steps for r in ids)]
        records = {r: _trim(rec, upto, steps) for r, rec in records.items()}
        sc = dataclasses.replace(sc, steps=upto)
    sc = dataclasses.replace(sc, robots=tuple(r for r in sc.robots if r.id in ids),
                             faults=tuple(f for f in sc.faults if f.robot in ids))
    traj_true = {r: np.asarray(truth.traj[truth.robots.index(r)])[:sc.steps + 1] for r in ids}
    res = build_run_result(sc, seed, records, traj_true, np.asarray(truth.landmarks), methods)
    if not sc.known_starts:
        res.alignment = alignment_reports({r: results[r] for r in ids})
    return res


def alignment_reports(results: dict[str, RobotResult]) -> dict[str, dict] | None:
    """robot -> its ``SwarmAlignment.report()`` from the results' ``alignment`` JSON, as
    ``simulate`` keeps them in ``RunResult.alignment``; a robot whose document is missing or not
    of that shape is left out; None if none is readable."""
    out = {}
    for rid, r in results.items():
        try:
            rep = json.loads(r.alignment) if r.alignment is not None else None
        except ValueError:
            rep = None
        if isinstance(rep, dict) and isinstance(rep.get("pairs"), dict) and isinstance(rep.get("events"), list) \
                and isinstance(rep.get("cycle_failures"), int):
            out[rid] = rep
    return out or None


def lost_local(r: RobotResult, truth: TruthLog) -> dict:
    """The local map facts of a lost robot that answered (its step, landmark RMSE, count)."""
    errs = map_errors(np.asarray(r.final_ids), np.asarray(r.final_xy), np.asarray(truth.landmarks))
    return {"step": int(r.step), "landmark_rmse_m": errs["landmark_rmse_m"], "landmarks": int(errs["n"])}
