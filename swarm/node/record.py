"""A robot's ``RobotRecord`` on the wire: ``protocol.results.RobotResult`` and back."""
from __future__ import annotations

import json

import numpy as np

from protocol.results import RobotResult
from swarm.core.filter import LocalMap
from swarm.core.fusion.types import FusedMap
from swarm.core.record import RobotRecord


def _cat(parts: list[np.ndarray], shape: tuple[int, ...], dtype) -> np.ndarray:
    return np.concatenate(parts).astype(dtype) if parts else np.zeros((0,) + shape, dtype=dtype)


def result_message(rec: RobotRecord, methods: tuple[str, ...], step: int, done: bool,
                   alignment: dict | None = None, sightings: dict[str, int] | None = None) -> RobotResult:
    """The RobotResult of ``rec`` (fused maps of every round of ``methods``; the final fused maps
    that share the robots of the first one, as the message holds one robot list); ``alignment``:
    the robot's ``SwarmAlignment.report()`` (unknown starts), sent as JSON; ``sightings``: its
    sightings' outcome -> count (``swarm.core.sightings.Sightings.counts``), None with sightings off."""
    steps, fl = rec.steps, rec.final_local
    counts, ids, xy = [], [], []
    for m in methods:
        for s in steps:
            f = rec.fused.get(m, {}).get(s)
            counts.append(0 if f is None else len(f[0]))
            if f is not None:
                ids.append(f[0])
                xy.append(f[1])
    last = [rec.final_fused.get(m) for m in methods]
    robots = next((list(f.robots) for f in last if f is not None), [])
    lasts = [f for f in last if f is not None and list(f.robots) == robots]
    return RobotResult(
        robot=rec.robot, step=step, done=done, duplicates_dropped=rec.duplicates_dropped,
        traj_est=rec.traj_est, record_steps=np.array(steps, np.int64),
        local_counts=np.array([len(i) for i, _ in rec.local], np.int64),
        local_ids=_cat([i for i, _ in rec.local], (), np.int64),
        local_xy=_cat([x for _, x in rec.local], (2,), np.float64),
        methods=list(methods),
        fused_counts=np.array(counts, np.int64).reshape(len(methods), len(steps)),
        fused_ids=_cat(ids, (), np.int64), fused_xy=_cat(xy, (2,), np.float64),
        final_ids=np.asarray(fl.ids if fl else np.zeros(0), np.int64),
        final_xy=np.asarray(fl.xy if fl else np.zeros((0, 2)), np.float64),
        final_cov=np.asarray(fl.cov if fl else np.zeros((0, 2, 2)), np.float64),
        final_first_seen=np.asarray(fl.first_seen if fl else np.zeros(0), np.int64),
        final_robots=robots,
        final_fused_counts=np.array([len(f.ids) if any(f is g for g in lasts) else 0 for f in last], np.int64),
        final_fused_ids=_cat([f.ids for f in lasts], (), np.int64),
        final_fused_xy=_cat([f.positions for f in lasts], (2,), np.float64),
        final_fused_weights=_cat([f.weights for f in lasts], (len(robots),), np.float64),
        final_fused_iterations=_cat([f.iterations for f in lasts], (), np.int64),
        first_fused=dict(rec.first_fused), trust_events=[dict(e) for e in rec.trust_events],
        sighting_counts=dict(sightings or {}),
        alignment=None if alignment is None else json.dumps(alignment, separators=(",", ":")))


def unpack_result(r: RobotResult) -> RobotRecord:
    """Inverse of ``result_message``."""
    steps = [int(s) for s in r.record_steps]
    cuts = np.cumsum(r.local_counts)[:-1] if len(steps) else []
    local = list(zip(np.split(r.local_ids, cuts), np.split(r.local_xy, cuts))) if steps else []
    fused: dict[str, dict[int, tuple[np.ndarray, np.ndarray]]] = {}
    fc = r.fused_counts.reshape(-1)
    fcuts = np.cumsum(fc)[:-1] if fc.size else []
    fids, fxy = (np.split(r.fused_ids, fcuts), np.split(r.fused_xy, fcuts)) if fc.size else ([], [])
    for i, m in enumerate(r.methods):
        fused[m] = {s: (fids[i * len(steps) + j], fxy[i * len(steps) + j]) for j, s in enumerate(steps)}
    final_fused = {}
    zcuts = np.cumsum(r.final_fused_counts)[:-1]
    parts = [np.split(a, zcuts) for a in (r.final_fused_ids, r.final_fused_xy, r.final_fused_weights,
                                         r.final_fused_iterations)] if len(r.methods) else []
    for i, m in enumerate(r.methods):
        if r.final_fused_counts[i] or r.final_robots:
            final_fused[m] = FusedMap(parts[0][i], parts[1][i], tuple(r.final_robots), parts[2][i], parts[3][i])
    final = LocalMap(r.final_ids, r.final_xy, r.final_cov, r.final_first_seen)
    return RobotRecord(r.robot, np.asarray(r.traj_est), steps, local, fused, final, final_fused,
                       dict(r.first_fused), r.duplicates_dropped, [dict(e) for e in r.trust_events])
