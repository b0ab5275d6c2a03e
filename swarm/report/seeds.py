"""Many-seed experiments: per-seed runs in worker processes, summary statistics, paired tests.

A worker runs one seed of a scenario (and, for a scenario with faults, the same seed
without them) and returns a flat record of numbers; the parent aggregates.  Workers use
the ``spawn`` start method (never fork after Zenoh or threads).
"""
from __future__ import annotations

import dataclasses
import itertools
from typing import Sequence

import numpy as np
from scipy import stats

from sim.scenario import Scenario
from swarm.core.fusion.types import FusionParams
from swarm.report.summary import build_metrics, scenario_optimum
from swarm.run.simulate import RunResult, simulate


def landmark_subsets(res: RunResult) -> dict[str, np.ndarray]:
    """Landmark ids by who saw them: ``majority`` (>= 2 honest robots, not counting faulty ones),
    ``contested`` (one honest robot and a faulty one only), ``all`` (seen by anyone)."""
    faulty = {f.robot for f in res.scenario.faults}
    seen = {rid: set(m.ids.tolist()) for rid, m in res.final_local.items()}
    every = sorted(set().union(*seen.values()))
    honest_count = {i: sum(i in s for r, s in seen.items() if r not in faulty) for i in every}
    faulty_count = {i: sum(i in s for r, s in seen.items() if r in faulty) for i in every}
    return {"all": np.array(every, dtype=int),
            "majority": np.array([i for i in every if honest_count[i] >= 2], dtype=int),
            "contested": np.array([i for i in every if honest_count[i] == 1 and faulty_count[i] >= 1], dtype=int)}


def fused_errors(res: RunResult, method: str, ids: np.ndarray) -> float:
    """Mean Euclidean error [m] of the final fused maps of honest robots over landmarks ``ids``."""
    truth, errs = res.scenario.landmarks, []
    for f in res.final_fused.get(method, {}).values():
        keep = np.isin(f.ids, ids)
        errs.extend(np.hypot(*(f.positions[keep] - truth[f.ids[keep]]).T))
    return float(np.mean(errs)) if errs else float("nan")


def run_seed(scenario: Scenario, seed: int, methods: Sequence[str], fusion: FusionParams,
             optimum: bool = False, feedback: str = "off", trust: bool = True, sightings: bool = False) -> dict:
    """One seed: final RMSE, post-rendezvous error, NEES, fault factors when faults exist, and
    with ``optimum`` the batch optimum's RMSE (``swarm.run.optimum``); feedback / trust / sightings :
    the robots' (``swarm.run.simulate.simulate``)."""
    res = simulate(scenario, seed, methods, fusion, feedback=feedback, trust=trust, sightings=sightings)
    m = build_metrics(res, 0.0, scenario_optimum(scenario, seed, sightings) if optimum else None)
    robots = m["robots"].values()
    rec = {"seed": seed, "rendezvous_step": m["rendezvous_step"],
           "median_nees": float(np.median([r.get("median_nees", np.nan) for r in robots])),
           "pose_rmse": float(np.mean([r["pose_rmse_m"] for r in robots])),
           "table1_rho": float(np.nanmean([r.get("first_seen_vs_error", {}).get("spearman_rho", np.nan)
                                           for r in robots]))}
    for name, block in m["methods"].items():
        rec[f"{name}.rmse"] = block["landmark_rmse_m"]
        rec[f"{name}.post"] = m.get("post_rendezvous_mean_err_m", {}).get(name, float("nan"))
    if "trust" in m:  # peer trust: false exclusions, and the share of (faulty peer, observer) exclusions
        per = [v for peers in m["trust"]["faulty_peers"].values() for v in peers.values()]
        rec["trust.false_exclusions"] = len(m["trust"]["false_exclusions"])
        rec["trust.faulty_excluded"] = float(np.mean([v is not None for v in per])) if per else float("nan")
        rounds = [v["rounds"] for v in per if v and v["rounds"] is not None]
        rec["trust.rounds_to_exclusion"] = float(max(rounds)) if rounds else float("nan")  # the slowest observer
    if "wrong_alignments" in m:  # unknown starts (swarm.report.alignment)
        acc = [v for v in m["alignment"].values() if v["accepted_step"] is not None]
        rec["align.wrong"] = m["wrong_alignments"]
        rec["align.accepted"] = len(acc) / len(m["alignment"]) if m["alignment"] else float("nan")
        rec["align.error_m_max"] = max((v["error_m"] for v in acc), default=float("nan"))
    if scenario.faults:
        clean = simulate(dataclasses.replace(scenario, faults=()), seed, methods, fusion, feedback=feedback,
                         trust=trust)
        for subset, ids in landmark_subsets(res).items():
            rec[f"n.{subset}"] = len(ids)
            for name in methods:
                rec[f"{name}.err.{subset}"] = fused_errors(res, name, ids)
                rec[f"{name}.clean.{subset}"] = fused_errors(clean, name, ids)
    return rec


def interval(values: Sequence[float]) -> tuple[float, float, float]:
    """Mean and 95% t-interval (lo, hi) of the finite ``values``."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if len(v) < 2:
        mean = float(v.mean()) if len(v) else float("nan")
        return mean, float("nan"), float("nan")
    half = stats.t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / np.sqrt(len(v))
    return float(v.mean()), float(v.mean() - half), float(v.mean() + half)


def paired(records: list[dict], methods: Sequence[str], metric: str) -> list[dict]:
    """Paired comparisons per method pair: wins of A (lower error) over B and a Wilcoxon p-value."""
    out = []
    for a, b in itertools.combinations(methods, 2):
        x = np.array([r[f"{a}.{metric}"] for r in records], dtype=float)
        y = np.array([r[f"{b}.{metric}"] for r in records], dtype=float)
        ok = np.isfinite(x) & np.isfinite(y)
        d = x[ok] - y[ok]
        p = float(stats.wilcoxon(x[ok], y[ok]).pvalue) if np.any(d != 0) and ok.sum() >= 5 else float("nan")
        out.append({"a": a, "b": b, "metric": metric, "n": int(ok.sum()), "a_wins": int(np.sum(d < 0)),
                    "b_wins": int(np.sum(d > 0)), "mean_diff_m": float(d.mean()) if d.size else float("nan"),
                    "wilcoxon_p": p})
    return out


def fault_factors(records: list[dict], methods: Sequence[str]) -> dict:
    """Per method and landmark subset: mean over seeds of (error with fault) / (error without)."""
    out = {}
    for name in methods:
        out[name] = {}
        for subset in ("all", "majority", "contested"):
            ratios = [r[f"{name}.err.{subset}"] / r[f"{name}.clean.{subset}"] for r in records
                      if f"{name}.err.{subset}" in r and r[f"{name}.clean.{subset}"] > 0]
            out[name][subset] = interval(ratios)[0]
    return out
