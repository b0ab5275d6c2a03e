"""The alignment blocks of metrics.json (unknown starts): each robot's transforms against the truth.

From ``RunResult.alignment`` (robot -> ``swarm.core.align_swarm.SwarmAlignment.report()``, the
in-process run) and the scenario's true starts s (known to the evaluation only). The true
transform between the start frames of robots A and B is T_AB = T(s_A)^-1 o T(s_B) (B's frame
into A's; ``swarm.core.align_swarm.robot_start_transform``). Errors of an estimate T'_AB:
error_m = |T'_AB c - T_AB c| at the centre c of the matched landmarks (in B's frame: a
rotation error about a far origin would otherwise count as metres), error_deg = |theta' -
theta| [deg].

- ``alignment``: per ordered pair "A->B" of robots (A aligning B into its frame, A honest):
  ``accepted_step`` (first round A accepted T_AB, None if never), ``error_m`` / ``error_deg``
  of A's final accepted T_AB (None if never accepted), ``rejected`` (rounds A's test rejected);
- ``wrong_alignments``: the (robot, pair) aligners, over every pair each robot aligns (its
  peers' pairs too), that held a **wrong** transform at an acceptance, a switch or the end
  of the run: one whose inlier matches join the same landmark (by the simulation's true
  ids, which the alignment never uses with ``--association nn``) for fewer than
  ``WRONG_SHARE`` (half) of its pairs: a wrong match of the maps;
- ``alignments_beyond_2m_3deg`` / ``alignments_outside_target``: the same count for held
  transforms more than ``FAR_M`` m or ``FAR_DEG`` deg (the search's ``distinct_m`` /
  ``distinct_deg``) / ``TARGET_M`` m or ``TARGET_DEG`` deg (the issue's accuracy target)
  from the truth: right matches of drifted maps can be that far;
- ``alignment_cycle_failures``: per robot, rounds whose chained frames had a cycle not closing;
- ``shape_rmse_m`` (known starts too): per method (``fastslam2``: the local maps), the final
  maps' landmark RMSE after their best rigid fit to the truth, averaged over robots: the
  error of the map's shape without the error of its frame (with unknown starts a fused map
  carries its fusing robot's frame error, which no peer's map can correct).
"""
from __future__ import annotations

import numpy as np

from swarm.core.align_swarm import robot_start_transform
from swarm.core.frame_graph import Rigid2, transform_gap

WRONG_SHARE = 0.5
FAR_M, FAR_DEG = 2.0, 3.0
TARGET_M, TARGET_DEG = 0.5, 1.0


def true_transform(starts: dict[str, np.ndarray], a: str, b: str) -> Rigid2:
    """T_ab between the true start frames: T(s_a)^-1 o T(s_b) (starts : robot -> (3,) [m, m, rad])."""
    return robot_start_transform(starts[a]).inverse().compose(robot_start_transform(starts[b]))


def transform_error(est: Rigid2, truth: Rigid2, centre: np.ndarray) -> tuple[float, float]:
    """(error_m [m] at ``centre`` (2,) of the source frame, error_deg [deg]) of ``est`` against ``truth``."""
    m, rad = transform_gap(est, truth, np.asarray(centre, dtype=float))
    return m, float(np.degrees(rad))


def _oriented(t: list[float], centre: list[float], holder_is_a: bool) -> tuple[Rigid2, np.ndarray]:
    """An aligner's T_ab (its centre in b's frame) as T_(holder side): T_ab, or T_ba with the centre in a's frame."""
    tr = Rigid2.from_array(t)
    return (tr, np.asarray(centre)) if holder_is_a else (tr.inverse(), tr.apply(np.asarray(centre)))


def _pair_block(rep: dict, starts: dict, me: str, peer: str) -> dict:
    a, b = sorted((me, peer))
    p = rep["pairs"].get(f"{a}->{b}")
    if p is None:
        return {"accepted_step": None, "error_m": None, "error_deg": None, "rejected": 0}
    out = {"accepted_step": p["accepted_step"], "error_m": None, "error_deg": None, "rejected": p["rejected"]}
    if p["transform"] is not None:
        est, centre = _oriented(p["transform"], p["centre"], me == a)
        m, deg = transform_error(est, true_transform(starts, me, peer), centre)
        out.update(error_m=round(m, 4), error_deg=round(deg, 4))
    return out


def _held(rep: dict, starts: dict) -> list[tuple[float, float, float]]:
    """Per aligner a robot holds, the worst over its acceptances, switches and final transform of
    (error_m, error_deg, 1 - share of inlier matches joining the same landmark)."""
    worst: dict[str, tuple[float, float, float]] = {}
    fits = [(f"{e['a']}->{e['b']}", e["transform"], e["centre"], e["matched_ids"]) for e in rep["events"]]
    fits += [(k, p["transform"], p["centre"], p["matched_ids"]) for k, p in rep["pairs"].items()
             if p["transform"] is not None]
    for key, t, centre, ids in fits:
        a, b = key.split("->")
        m, deg = transform_error(Rigid2.from_array(t), true_transform(starts, a, b), np.asarray(centre))
        bad = float(np.mean([i != j for i, j in ids])) if ids else 1.0
        old = worst.get(key, (0.0, 0.0, 0.0))
        worst[key] = (max(old[0], m), max(old[1], deg), max(old[2], bad))
    return list(worst.values())


def shape_rmse(ids: np.ndarray, xy: np.ndarray, truth: np.ndarray) -> float:
    """RMSE [m] of estimates xy (L, 2) of landmarks ``ids`` after the best rigid fit to truth[ids]
    (Kabsch: R, t minimising sum |truth - (R xy + t)|^2); NaN below 3 landmarks."""
    if len(ids) < 3:
        return float("nan")
    p, q = np.asarray(xy, dtype=float), truth[np.asarray(ids)]
    pc, qc = p.mean(axis=0), q.mean(axis=0)
    u, _, vt = np.linalg.svd((p - pc).T @ (q - qc))
    r = vt.T @ np.diag([1.0, np.sign(np.linalg.det(vt.T @ u.T))]) @ u.T
    return float(np.sqrt(np.mean(np.sum((q - qc - (p - pc) @ r.T) ** 2, axis=1))))


def shape_metrics(res) -> dict:
    """``shape_rmse_m`` (module doc): method -> mean over robots of ``shape_rmse`` of the final maps."""
    truth = res.scenario.landmarks

    def mean(vals: list[float]) -> float:
        ok = [v for v in vals if np.isfinite(v)]
        return float(np.mean(ok)) if ok else float("nan")

    out = {"fastslam2": mean([shape_rmse(m.ids, m.xy, truth) for m in res.final_local.values()])}
    for method, per in res.final_fused.items():
        out[method] = mean([shape_rmse(f.ids, f.positions, truth) for f in per.values()])
    return out


def alignment_metrics(res) -> dict:
    """The blocks of the module docstring for ``res`` (``swarm.run.result.RunResult``); only
    ``known_starts`` when starts are known, and a note when the run has no alignment reports
    (a ``cslam up`` run whose robots' results carried none that could be read)."""
    sc = res.scenario
    out: dict = {"known_starts": bool(sc.known_starts), "shape_rmse_m": shape_metrics(res)}
    if sc.known_starts:
        return out
    if res.alignment is None:
        out["alignment_note"] = "no robot's alignment report could be read"
        return out
    starts = {s.id: s.start for s in sc.robots}
    ids = sc.robot_ids()
    out["alignment"] = {f"{me}->{peer}": _pair_block(res.alignment[me], starts, me, peer)
                        for me in ids if me in res.alignment for peer in ids if peer != me}
    held = [e for rep in res.alignment.values() for e in _held(rep, starts)]
    out["wrong_alignments"] = sum(bad > 1.0 - WRONG_SHARE for _, _, bad in held)
    out["alignments_beyond_2m_3deg"] = sum(m > FAR_M or deg > FAR_DEG for m, deg, _ in held)
    out["alignments_outside_target"] = sum(m > TARGET_M or deg > TARGET_DEG for m, deg, _ in held)
    out["alignment_cycle_failures"] = {r: rep["cycle_failures"] for r, rep in sorted(res.alignment.items())}
    return out
