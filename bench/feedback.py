"""Feedback off / ci / smooth, paired over seeds: local and fused landmark RMSE, pose RMSE, NEES.

    python bench/feedback.py --scenario paper-square --seeds 10 [--steps N] [--jobs 2]
                             [--arms off,ci,smooth] [--optimum]

Each seed runs ``cslam simulate``'s in-process run once per arm (``--feedback`` value) with mp,
tmp and robust; prints one row per seed, then per arm the mean over seeds and, against the first
arm, the paired difference with its 95% t-interval and the seeds it wins. ``--optimum`` adds the
GTSAM batch optimum of every seed (all honest robots) and the ratio of each arm's best fused map
to it.
"""
from __future__ import annotations

import argparse
import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import numpy as np
from scipy import stats

KEYS = ("local", "best_fused", "robust", "pose", "nees")


def one(scenario: str, steps: int | None, arms: tuple[str, ...], optimum: bool, seed: int) -> dict:
    """The figures of one seed for every arm (and its batch optimum)."""
    from sim.builtins import load
    from swarm.report.summary import build_metrics
    from swarm.run.simulate import simulate

    sc = load(scenario, steps)
    out: dict = {"seed": seed}
    for fb in arms:
        m = build_metrics(simulate(sc, seed, ["mp", "tmp", "robust"], feedback=fb), 0.0)
        robots = m["robots"].values()
        out[fb] = {"local": m["methods"]["fastslam2"]["landmark_rmse_m"],
                   "best_fused": min(m["methods"][k]["landmark_rmse_m"] for k in ("mp", "tmp", "robust")),
                   "robust": m["methods"]["robust"]["landmark_rmse_m"],
                   "pose": float(np.mean([r["pose_rmse_m"] for r in robots])),
                   "nees": float(np.median([r.get("median_nees", np.nan) for r in robots]))}
    if optimum:
        from swarm.run.optimum import optimum_for_scenario, optimum_metrics

        block = optimum_metrics(optimum_for_scenario(sc, seed), np.asarray(sc.landmarks))
        out["optimum"] = block["optimum"]["landmark_rmse_m"]
    return out


def interval(d: np.ndarray) -> str:
    """mean [95% t-interval] of paired differences d (S,)."""
    if len(d) < 2:
        return f"{d.mean():+.3f}"
    half = stats.t.ppf(0.975, len(d) - 1) * d.std(ddof=1) / np.sqrt(len(d))
    return f"{d.mean():+.3f} [{d.mean() - half:+.3f}, {d.mean() + half:+.3f}]"


def report(rows: list[dict], arms: tuple[str, ...], optimum: bool) -> None:
    """Print the per-seed table and the paired summary (Markdown)."""
    print("| seed | " + " | ".join(f"{k} {a}" for k in KEYS for a in arms)
          + (" | optimum |" if optimum else " |"))
    print("|" + " --- |" * (1 + len(KEYS) * len(arms) + optimum))
    for r in rows:
        cells = [f"{r[a][k]:.3f}" for k in KEYS for a in arms] + ([f"{r['optimum']:.3f}"] if optimum else [])
        print(f"| {r['seed']} | " + " | ".join(cells) + " |")
    base = arms[0]
    print(f"\n| figure | arm | mean | paired difference to {base} [95% CI] | seeds better than {base} |")
    print("| --- | --- | --- | --- | --- |")
    for k in KEYS:
        ref = np.array([r[base][k] for r in rows])
        for a in arms:
            v = np.array([r[a][k] for r in rows])
            diff = interval(v - ref) if a != base else ""
            wins = f"{int(np.sum(v < ref))}/{len(rows)}" if a != base else ""
            print(f"| {k} | {a} | {np.nanmean(v):.3f} | {diff} | {wins} |")
    if optimum:
        opt = np.array([r["optimum"] for r in rows])
        print(f"\noptimum (GTSAM batch, all honest robots): mean {opt.mean():.3f} m")
        for a in arms:
            ratio = np.array([r[a]["best_fused"] for r in rows]) / opt
            print(f"- {a}: best fused / optimum mean {ratio.mean():.1f}x, median {np.median(ratio):.1f}x, "
                  f"seeds within 1.5x {int(np.sum(ratio <= 1.5))}/{len(rows)}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper-square")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--arms", default="off,ci,smooth", help="comma-separated --feedback values; the first is the base")
    ap.add_argument("--optimum", action="store_true", help="also the GTSAM batch optimum of every seed")
    args = ap.parse_args()
    arms = tuple(a.strip() for a in args.arms.split(",") if a.strip())
    from swarm.core.feedback import Feedback

    bad = [a for a in arms if a not in {f.value for f in Feedback}]
    if bad or not arms:
        ap.error(f"--arms: unknown feedback {bad} (choose from {[f.value for f in Feedback]})")
    ctx = multiprocessing.get_context("spawn")
    n = args.seeds
    with ProcessPoolExecutor(args.jobs, mp_context=ctx) as pool:
        rows = list(pool.map(one, [args.scenario] * n, [args.steps] * n, [arms] * n, [args.optimum] * n,
                             range(1, n + 1)))
    print(f"# {args.scenario}, {n} seeds, feedback {' / '.join(arms)}\n")
    report(rows, arms, args.optimum)


if __name__ == "__main__":
    main()
