"""metrics.json content from a RunResult (pure: builds dicts, writes nothing)."""
from __future__ import annotations

import dataclasses

import numpy as np

from swarm.core.metrics import first_seen_trend, landmark_errors, map_errors, nanmean, nees, pose_rmse
from swarm.core.motion import UnicycleModel
from swarm.report.alignment import alignment_metrics
from swarm.report.trust import trust_metrics
from swarm.run.optimum import (DATASET_OPTIONS, metrics_block, optimum_anchored, optimum_from_frames,
                               optimum_metrics, per_robot_block, robot_tracks, scenario_problem)
from swarm.run.optimum_solve import batch_map
from swarm.run.optimum_graph import SolveOptions
from swarm.run.simulate import RunResult


def _robot_block(res: RunResult, rid: str) -> dict:
    m = res.final_local[rid]
    truth = res.scenario.landmarks
    errs = map_errors(m.ids, m.xy, truth)
    block = {"landmark_rmse_m": errs["landmark_rmse_m"],
             "pose_rmse_m": pose_rmse(res.traj_est[rid], res.traj_true[rid]),
             "landmarks": errs["n"], "x_err_m": errs["x_err_m"], "y_err_m": errs["y_err_m"]}
    if len(m.ids):
        block["median_nees"] = float(np.median(nees(m.ids, m.xy, m.cov, truth)))
        block["first_seen_vs_error"] = first_seen_trend(m.first_seen, landmark_errors(m.ids, m.xy, truth))
    return block


def _method_block(curves: dict[str, list[dict]]) -> dict:
    """Final errors averaged over robots."""
    out = {}
    for key in ("landmark_rmse_m", "x_err_m", "y_err_m", "mean_err_m"):
        out[key] = nanmean([c[-1][key] for c in curves.values() if c])
    return out


def _curve(curves: dict[str, list[dict]], key: str) -> list[float | None]:
    """Mean over robots at each recorded step (None where no robot knew a landmark)."""
    rows = np.array([[c[key] for c in series] for series in curves.values()], dtype=float)
    ok = np.isfinite(rows)
    count = ok.sum(axis=0)
    total = np.where(ok, rows, 0.0).sum(axis=0)
    return [round(float(t / n), 6) if n else None for t, n in zip(total, count)]


def _post_rendezvous(res: RunResult, curves: dict[str, list[dict]]) -> float:
    if res.rendezvous_step is None:
        return float("nan")
    keep = [i for i, s in enumerate(res.record_steps) if s >= res.rendezvous_step]
    return nanmean([c[i]["mean_err_m"] for c in curves.values() for i in keep])


def _landmarks(res: RunResult) -> list[dict]:
    truth = res.scenario.landmarks
    rows = []
    for lid in range(len(truth)):
        row = {"id": lid, "first_seen_step": {}, "final_err_m": {}, "seen_by": []}
        for rid, m in res.final_local.items():
            hit = np.flatnonzero(m.ids == lid)
            if hit.size:
                i = hit[0]
                row["seen_by"].append(rid)
                row["first_seen_step"][rid] = int(m.first_seen[i])
                row["final_err_m"][rid] = float(np.hypot(*(m.xy[i] - truth[lid])))
        if res.final_fused:
            row["fused_err_m"] = _fused_landmark_errors(res, lid)
        rows.append(row)
    return rows


def _fused_landmark_errors(res: RunResult, lid: int) -> dict:
    out = {}
    for method, per_robot in res.final_fused.items():
        errs = [float(np.hypot(*(f.positions[i] - res.scenario.landmarks[lid])))
                for f in per_robot.values() for i in np.flatnonzero(f.ids == lid)[:1]]
        out[method] = nanmean(errs) if errs else None
    return out


def robot_weights(res: RunResult) -> dict:
    """The paper's Table 2: per method, per landmark seen by >= 2 robots, each robot's weight."""
    out = {}
    for method, per_robot in res.final_fused.items():
        if not per_robot:
            continue
        f = per_robot[sorted(per_robot)[0]]
        rows = {}
        for i, lid in enumerate(f.ids):
            w = f.weights[i]
            if np.count_nonzero(w) >= 2:
                rows[str(int(lid))] = {r: round(float(x), 4) for r, x in zip(f.robots, w) if x > 0}
        out[method] = rows
    return out


def scenario_optimum(sc, seed: int, sightings: bool = False) -> dict:
    """The ``optimum`` / ``optimum_solo`` method blocks of a simulated run (GTSAM; seconds of CPU),
    with unknown starts ``optimum_anchored`` (one solve per robot), with ``sightings``
    ``optimum_sightings`` (``dataset_optimum``)."""
    problem = scenario_problem(sc, seed)
    return _optimum_blocks(problem, sc, SolveOptions()) | (_with_sightings(problem, sc, SolveOptions())
                                                            if sightings else {})


def dataset_optimum(p, sightings: bool = False) -> dict:
    """The same blocks of a dataset plan (``sim.dataset_plan.DatasetPlan``); with ``sightings``
    also ``optimum_sightings``, the joint graph with the robots' measurements of each other."""
    starts = {r.id: r.start for r in p.scenario.robots}
    problem = (p.frames, starts, p.scenario.params, UnicycleModel())
    blocks = _optimum_blocks(problem, p.scenario, DATASET_OPTIONS)
    return blocks | (_with_sightings(problem, p.scenario, DATASET_OPTIONS) if sightings else {})


def _with_sightings(problem: tuple, sc, options: SolveOptions) -> dict:
    """{"optimum_sightings": the joint graph with the robots' measurements of each other} (none for one robot)."""
    frames, starts, params, motion = problem
    if len(frames) < 2:
        return {}
    joint = batch_map(robot_tracks(frames, starts), params, motion, dataclasses.replace(options, sightings=True))
    return {"optimum_sightings": metrics_block(joint, sc.landmarks)}


def _optimum_blocks(problem: tuple, sc, options) -> dict:
    """problem : (frames, starts, params, motion); sc : the scenario (truth, known_starts)."""
    blocks = optimum_metrics(optimum_from_frames(*problem, options), sc.landmarks)
    if not sc.known_starts:
        blocks["optimum_anchored"] = per_robot_block(optimum_anchored(*problem, options), sc.landmarks)
    return blocks


def _fused_with(res: RunResult, rid: str) -> set[str]:
    """The other robots whose maps are in ``rid``'s final fused maps (any method)."""
    return {o for per in res.final_fused.values() if rid in per for o in per[rid].robots} - {rid}


def meetings(res: RunResult) -> dict:
    """Who never met: ``never_fused`` robot pairs (neither fused the other's map: no
    ``first_fused_step`` and not in each other's final fused maps), ``isolated_robots``
    (fused no other robot's map at all: no peer's map was there at any of its fusion rounds; it
    may still have met one after its last round) and one warning line
    each. Pairs and robots are the honest ones of a run with fusion and >= 2 robots."""
    honest = sorted(next(iter(res.fused_curves.values())).keys()) if res.fused_curves else []
    ids = res.scenario.robot_ids()
    if len(ids) < 2 or not honest:
        return {"never_fused": [], "isolated_robots": [], "warnings": []}
    met = {r: _fused_with(res, r) for r in ids}
    pairs = {"-".join(sorted((a, b))): (a, b) for i, a in enumerate(ids) for b in ids[i + 1:]
             if a in honest or b in honest}
    never = sorted(p for p, (a, b) in pairs.items()
                   if p not in res.first_fused_step and b not in met[a] and a not in met[b])
    fused_pairs = [pairs[p] for p in res.first_fused_step if p in pairs]
    isolated = [r for r in honest if not met[r] and all(r not in pair for pair in fused_pairs)]
    warnings = [f"{r} fused no other robot's map in the whole run: no peer's map reached any of its fusion "
                f"rounds" for r in isolated]
    warnings += [f"{pairs[p][0]} and {pairs[p][1]} never fused each other's maps" for p in never
                 if not set(pairs[p]) & set(isolated)]
    return {"never_fused": never, "isolated_robots": isolated, "warnings": warnings}


def build_metrics(res: RunResult, wall_s: float, optimum: dict | None = None) -> dict:
    """The metrics.json object of a run (see README for the fields); ``optimum`` : the blocks of
    ``scenario_optimum`` / ``dataset_optimum``, listed among the methods when given."""
    sc = res.scenario
    methods = {"fastslam2": _method_block(res.local_curves)}
    curve = {"step": list(res.record_steps),
             "fastslam2": {k: _curve(res.local_curves, k) for k in ("x_err_m", "y_err_m", "mean_err_m")}}
    for method, curves in res.fused_curves.items():
        methods[method] = _method_block(curves)
        curve[method] = {k: _curve(curves, k) for k in ("x_err_m", "y_err_m", "mean_err_m")}
    methods.update(optimum or {})
    out = {"scenario": sc.name, "seed": res.seed, "steps": sc.steps, "particles": sc.params.particles,
           "params": dataclasses.asdict(sc.params), "wall_s": round(wall_s, 3),
           "robots": {rid: _robot_block(res, rid) for rid in sc.robot_ids()},
           "methods": methods, "curve": curve, "landmarks": _landmarks(res),
           "rendezvous_step": res.rendezvous_step}
    if res.fused_curves:
        out["post_rendezvous_mean_err_m"] = {"fastslam2": _post_rendezvous(res, res.local_curves)}
        out["post_rendezvous_mean_err_m"].update({m: _post_rendezvous(res, c) for m, c in res.fused_curves.items()})
        out["robot_weights"] = robot_weights(res)
        out["first_fused_step"] = res.first_fused_step
        out["honest_robots"] = sorted(next(iter(res.fused_curves.values())).keys())
    if res.association is not None:
        out["association"] = res.association
    out.update(meetings(res))
    if (trust := trust_metrics(res)) is not None:
        out["trust"] = trust
    out.update(alignment_metrics(res))
    out.update({"partial": False, "lost_robots": []})
    out.update(res.extra)
    out["warnings"] = out.get("warnings", []) + feedback_warnings(out.get("feedback"), "dataset" in res.extra)
    return out


def feedback_warnings(feedback: str | None, dataset: bool) -> list[str]:
    """Where ``--feedback smooth`` measured worse than the alternatives (README, "Feedback into the
    filters"): on MRCLAM."""
    if feedback != "smooth" or not dataset:
        return []
    return ["--feedback smooth on MRCLAM measured worse than ci (fused 0.29-0.31 against 0.23 m over 10 "
            "seeds of run 6); --feedback ci is better there"]
