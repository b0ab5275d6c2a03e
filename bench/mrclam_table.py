"""The README's MRCLAM tables over seeds: landmark RMSE per method, heading and map rotation per robot.

    python bench/mrclam_table.py [--dataset DIR] [--seeds 1-10] [--duration SECONDS] [--jobs 2]
                                 [--subsets] [--optimum] [--feedback off|ci|smooth] [--sightings]

Replays the run (default ../shared/data/mrclam/Dataset6, whole run) once per seed with all
five robots and every fusion rule, in ``--jobs`` processes (spawn), and prints Markdown:

* per method (fastslam2 = the local maps, then each fusion rule): the landmark RMSE of a seed
  (mean over the robots' maps) as mean [95% t-interval] over seeds, the worst seed, and the
  worst single robot's map of any seed; with ``--optimum`` also the GTSAM batch optimum of the
  same plan (computed once: it does not depend on the seed) and the seeds within 1.5x of it;
* per robot: local RMSE, the heading error at the end of the run (filter pose estimate against
  ground truth at the last time both exist, degrees), the same at the robot's last landmark
  measurement (run 6: r2 measures nothing after 849.8 s of its 888 s, and dead-reckons the rest)
  and the map's rotation (best-fit rotation of
  the local map onto the true landmarks, degrees), mean |.| and worst over seeds, and the median
  NEES of the final local map (its mixture covariances against the truth; 2 if consistent);
* per seed: the local and fused means and the largest |rotation| of any robot's map;
* ``--sightings``: the robots weigh their particles by their measurements of each other
  (``swarm.core.sightings``); the table then also gives what became of the sightings;
* ``--subsets``: the fused RMSE of r1 sharing with r2, then r2-r3 (robot subsets; more replays).
"""
from __future__ import annotations

import argparse
import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from swarm.core.geometry import wrap_angle
from swarm.core.metrics import map_errors, nanmean, nees, pose_rmse

METHODS = ("mp", "tmp", "mean", "best", "gm", "robust")
FIVE = ("r1", "r2", "r3", "r4", "r5")
SUBSETS = (("r1", "r2"), ("r1", "r2", "r3"))


def map_rotation_deg(ids: np.ndarray, xy: np.ndarray, truth: np.ndarray) -> float:
    """Angle [deg] by which the map xy (L, 2) of landmarks ids (L,) is rotated against truth (M, 2):
    the 2-D Procrustes rotation theta = atan2(sum a x b, sum a . b) of the truth's centred
    points a onto the map's centred points b (positive: the map is turned anticlockwise)."""
    if len(ids) < 2:
        return float("nan")
    a = truth[ids] - truth[ids].mean(axis=0)
    b = xy - xy.mean(axis=0)
    cross = np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
    return float(np.degrees(np.arctan2(cross, np.sum(a * b))))


def last_measured(frames) -> int:
    """1 + the index of the last frame (of a robot's frames, one trajectory row each) with a landmark in view."""
    seen = [i for i, f in enumerate(frames) if len(f.ids)]
    return seen[-1] + 1 if seen else 0


def end_heading_error_deg(est: np.ndarray, true: np.ndarray) -> float:
    """Heading error [deg] est - true at the last row (T, 3) where the ground truth is finite."""
    ok = np.flatnonzero(np.all(np.isfinite(true), axis=1))
    return float(np.degrees(wrap_angle(est[ok[-1], 2] - true[ok[-1], 2]))) if ok.size else float("nan")


def run_seed(job: tuple) -> dict:
    """One replay (dataset, robots, t_end, seed, feedback, sightings): per-robot local figures and fused RMSE
    per method."""
    from swarm.core.feedback import Feedback  # in the worker (spawn)
    from sim.dataset_plan import plan
    from swarm.run.dataset import replay_plan

    folder, robots, t_end, seed, feedback, sightings = job
    t0 = time.perf_counter()
    p = plan(folder, t_end=t_end, robots=list(robots))
    res = replay_plan(p, METHODS, seed=seed, feedback=Feedback(feedback), sightings=sightings)
    truth = res.scenario.landmarks
    local = {}
    for rid, m in res.final_local.items():
        local[rid] = {"rmse": map_errors(m.ids, m.xy, truth)["landmark_rmse_m"],
                      "pose": pose_rmse(res.traj_est[rid], res.traj_true[rid]),
                      "heading": end_heading_error_deg(res.traj_est[rid], res.traj_true[rid]),
                      "heading_seen": end_heading_error_deg(*(x[:last_measured(p.frames[rid])] for x in
                                                              (res.traj_est[rid], res.traj_true[rid]))),
                      "rotation": map_rotation_deg(m.ids, m.xy, truth),
                      "nees": float(np.median(nees(m.ids, m.xy, m.cov, truth))) if len(m.ids) else float("nan")}
    fused = {meth: {rid: map_errors(f.ids, f.positions, truth)["landmark_rmse_m"] for rid, f in per.items()}
             for meth, per in res.final_fused.items()}
    return {"seed": seed, "robots": robots, "local": local, "fused": fused, "wall": time.perf_counter() - t0,
            "sightings": res.extra.get("sighting_counts", {})}


def worst(x) -> float:
    """The finite entry of x with the largest magnitude (NaN if none)."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return float(x[np.argmax(np.abs(x))]) if x.size else float("nan")


def interval(x: list[float]) -> str:
    """'mean [lo, hi]' with the 95% t-interval of the mean ('mean' alone for one value)."""
    from scipy.stats import t as student

    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size < 2:
        return f"{x.mean():.3f}"
    h = student.ppf(0.975, x.size - 1) * x.std(ddof=1) / np.sqrt(x.size)
    return f"{x.mean():.3f} [{x.mean() - h:.3f}, {x.mean() + h:.3f}]"


def per_method(runs: list[dict]) -> dict[str, tuple[list[float], float]]:
    """method -> (per-seed RMSE = mean over robots, worst single robot map over seeds); robots
    without a landmark (NaN) are left out."""
    out = {"fastslam2": ([nanmean([v["rmse"] for v in r["local"].values()]) for r in runs],
                         float(np.nanmax([v["rmse"] for r in runs for v in r["local"].values()])))}
    for meth in METHODS:
        per_seed = [nanmean(list(r["fused"][meth].values())) for r in runs]
        out[meth] = (per_seed, float(np.nanmax([x for r in runs for x in r["fused"][meth].values()])))
    return out


def print_methods(runs: list[dict], optimum: float | None) -> None:
    """The per-method table."""
    head = "| method | landmark RMSE [m], mean [95% CI] | worst seed | worst robot map |"
    head += " within 1.5x optimum |" if optimum is not None else ""
    print(head + "\n|" + " --- |" * (head.count("|") - 1))
    for meth, (per_seed, worst_map) in per_method(runs).items():
        row = f"| {meth} | {interval(per_seed)} | {max(per_seed):.3f} | {worst_map:.3f} |"
        if optimum is not None:
            row += f" {sum(x <= 1.5 * optimum for x in per_seed)}/{len(per_seed)} |" if meth != "fastslam2" else " |"
        print(row)
    if optimum is not None:
        print(f"| optimum (GTSAM, all robots) | {optimum:.3f} | | | |")
    print()


def print_robots(runs: list[dict]) -> None:
    """The per-robot table (local maps)."""
    print("| robot | local RMSE [m] mean (worst) | pose RMSE [m] mean | heading error at end [deg] mean abs "
          "(worst) | at its last landmark measurement | map rotation [deg] mean abs (worst) | "
          "seeds rotated > 5 deg | median NEES of the final map, "
          "median over seeds |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for rid in sorted(runs[0]["local"]):
        keys = ("rmse", "pose", "heading", "heading_seen", "rotation", "nees")
        v = {k: np.array([r["local"][rid][k] for r in runs]) for k in keys}
        if not np.isfinite(v["rmse"]).any():
            print(f"| {rid} | no landmark | | | | | | |")
            continue
        h, hs, rot = v["heading"], v["heading_seen"], v["rotation"]
        print(f"| {rid} | {nanmean(v['rmse']):.3f} ({np.nanmax(v['rmse']):.3f}) | {nanmean(v['pose']):.3f} | "
              f"{nanmean(np.abs(h)):.1f} ({worst(h):+.1f}) | {nanmean(np.abs(hs)):.1f} ({worst(hs):+.1f}) | "
              f"{nanmean(np.abs(rot)):.1f} "
              f"({worst(rot):+.1f}) | {int(np.sum(np.abs(rot) > 5))}/{len(runs)} | {np.nanmedian(v['nees']):.0f} |")
    print()


def print_seeds(runs: list[dict]) -> None:
    """The per-seed table."""
    print("| seed | local mean [m] | " + " | ".join(METHODS) + " | max abs map rotation [deg] | wall [s] |")
    print("| --- |" + " --- |" * (len(METHODS) + 3))
    for r in runs:
        fused = " | ".join(f"{nanmean(list(r['fused'][m].values())):.3f}" for m in METHODS)
        rot = worst([abs(v["rotation"]) for v in r["local"].values()])
        local = nanmean([v["rmse"] for v in r["local"].values()])
        print(f"| {r['seed']} | {local:.3f} | {fused} | {rot:.1f} | {r['wall']:.0f} |")
    print()


def print_subsets(sub: dict[tuple, list[dict]], runs: list[dict]) -> None:
    """Fused RMSE (mean over seeds, worst seed) per robot subset."""
    print("| robots sharing | " + " | ".join(METHODS) + " |\n| --- |" + " --- |" * len(METHODS))
    for subset, rs in {**sub, FIVE: runs}.items():
        cells = " | ".join(f"{nanmean(c):.3f} ({worst(c):.3f})" for c in (per_method(rs)[m][0] for m in METHODS))
        print(f"| {len(subset)} ({', '.join(subset)}) | {cells} |")
    print("\n(mean over seeds, worst seed in brackets)\n")


def print_sightings(runs: list[dict]) -> None:
    """What became of the robots' sightings, summed over robots, mean over seeds."""
    keys = sorted({k for r in runs for c in r["sightings"].values() for k in c})
    print("\n| sightings, per seed (sum over robots) | " + " | ".join(keys) + " |")
    print("| --- | " + " | ".join("---" for _ in keys) + " |")
    tot = {k: np.mean([sum(c[k] for c in r["sightings"].values()) for r in runs]) for k in keys}
    print("| mean | " + " | ".join(f"{tot[k]:.1f}" for k in keys) + " |")


def seeds_of(text: str) -> list[int]:
    """'1-10' or '1,3,5' -> the seeds."""
    if "-" in text:
        lo, hi = (int(x) for x in text.split("-"))
        return list(range(lo, hi + 1))
    return [int(x) for x in text.split(",")]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default = Path(__file__).resolve().parents[2] / "shared" / "data" / "mrclam" / "Dataset6"
    ap.add_argument("--dataset", default=str(default))
    ap.add_argument("--seeds", default="1-10")
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--subsets", action="store_true", help="also r1-r2 and r1-r3 (more replays)")
    ap.add_argument("--optimum", action="store_true", help="also the GTSAM batch optimum (needs gtsam)")
    ap.add_argument("--feedback", choices=("off", "ci", "smooth"), default="off", help="the robots' --feedback")
    ap.add_argument("--sightings", action="store_true", help="the robots' --sightings")
    args = ap.parse_args()
    seeds = seeds_of(args.seeds)
    subsets = (FIVE,) + (SUBSETS if args.subsets else ())
    jobs = [(args.dataset, s, args.duration, seed, args.feedback, args.sightings) for s in subsets for seed in seeds]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        results = list(pool.map(run_seed, jobs))
    optimum = None
    if args.optimum:
        from sim.dataset_plan import plan
        from swarm.report.summary import dataset_optimum

        blocks = dataset_optimum(plan(args.dataset, t_end=args.duration), args.sightings)
        optimum = blocks["optimum"]["landmark_rmse_m"]
        if args.sightings:
            print(f"batch optimum with the sightings (optimum_sightings): "
                  f"{blocks['optimum_sightings']['landmark_rmse_m']:.3f} m\n")
    runs = [r for r in results if r["robots"] == FIVE]
    span = "whole run" if args.duration is None else f"first {args.duration:g} s"
    print(f"MRCLAM {Path(args.dataset).name}, {span}, seeds {args.seeds}, 5 robots, feedback {args.feedback} "
          f"{', sightings' if args.sightings else ''} ({time.perf_counter() - t0:.0f} s)\n")
    print_methods(runs, optimum)
    print_robots(runs)
    print_seeds(runs)
    if args.sightings:
        print_sightings(runs)
    if args.subsets:
        print_subsets({s: [r for r in results if r["robots"] == s] for s in SUBSETS}, runs)


if __name__ == "__main__":
    main()
