"""Unknown starts end to end: ``cslam simulate --unknown-starts --association nn`` against known starts.

For each scenario and seed, the same run twice (known starts, unknown starts; nn association,
fusion mp, tmp, robust) and prints: wrong transforms accepted (``swarm.report.alignment``),
the accepted transforms' errors against the truth, the final fused RMSE ratio unknown / known
per method, when each pair was accepted (step, and rounds after the rendezvous), and the
wall times. ``--out FILE.json`` keeps every seed's figures. ``--optimum`` adds the floors: the batch
optimum with known starts and ``optimum_anchored`` (each robot's start alone known, the frame its
fused map is evaluated in; mean over robots), their ratio (what unknown starts cost the data
itself) and the fused maps against each.

    python bench/align_swarm.py --scenarios paper-square,swarm-5 --seeds 20 --jobs 2 [--optimum] [--feedback smooth]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

import numpy as np

METHODS = ("mp", "tmp", "robust")


def one(name: str, seed: int, steps: int | None, optimum: bool = False, feedback: str = "off") -> dict:
    """One seed of scenario ``name``: known and unknown starts (nn); the figures of the module doc."""
    from sim.builtins import load
    from swarm.core.feedback import Feedback
    from swarm.report.summary import build_metrics
    from swarm.run.simulate import simulate

    sc = load(name, steps)
    out = {"scenario": name, "seed": seed, "feedback": feedback}
    for known in (True, False):
        t0 = time.perf_counter()
        res = simulate(dataclasses.replace(sc, known_starts=known), seed, list(METHODS), association="nn",
                       feedback=Feedback(feedback))
        wall = time.perf_counter() - t0
        m = build_metrics(res, wall)
        tag = "known" if known else "unknown"
        out[f"{tag}.wall_s"] = wall
        out[f"{tag}.rmse"] = {k: v["landmark_rmse_m"] for k, v in m["methods"].items()}
        out[f"{tag}.shape"] = m["shape_rmse_m"]
        out["rendezvous_step"] = m["rendezvous_step"]
        if not known:
            out["alignment"] = m["alignment"]
            out["wrong"] = m["wrong_alignments"]
            out["outside_target"] = m["alignments_outside_target"]
            out["beyond_2m_3deg"] = m["alignments_beyond_2m_3deg"]
            out["cycle_failures"] = sum(m["alignment_cycle_failures"].values())
    if optimum:
        out.update(floors(dataclasses.replace(sc, known_starts=False), seed))
    return out


def floors(sc, seed: int) -> dict:
    """The optimum's figures of one seed: known-starts RMSE, anchored RMSE (mean and per robot) and,
    per ordered pair "a->b", the error of b's start in the a-anchored solve: the transform T_ab
    the data allows (error_m at the centroid of the anchor graph's landmarks, error_deg)."""
    from swarm.core.align_swarm import robot_start_transform
    from swarm.core.metrics import map_errors
    from swarm.report.alignment import transform_error, true_transform
    from swarm.run.optimum import optimum_anchored, per_robot_block, robot_tracks, scenario_problem
    from swarm.run.optimum_graph import SolveOptions
    from swarm.run.optimum_solve import batch_map

    frames, starts, params, motion = problem = scenario_problem(sc, seed)  # the world once, for both solves
    anchored = optimum_anchored(*problem)
    block = per_robot_block(anchored, sc.landmarks)
    pairs = {}
    for a, res in anchored.items():
        for b, poses in res.poses.items():
            if b == a:
                continue
            est = dict(starts, **{b: poses[0]})
            centre = sc.landmarks[res.ids].mean(axis=0)  # the graph's landmarks [m], world frame
            c_b = robot_start_transform(starts[b]).inverse().apply(centre)  # ... in b's true frame
            m, deg = transform_error(true_transform(est, a, b), true_transform(starts, a, b), c_b)
            pairs[f"{a}->{b}"] = {"error_m": m, "error_deg": deg}
    known = batch_map(robot_tracks(frames, starts), params, motion, SolveOptions(marginals=False))  # no solos
    return {"optimum.known": map_errors(known.ids, known.xy, sc.landmarks)["landmark_rmse_m"],
            "optimum.anchored": block["landmark_rmse_m"],
            "optimum.anchored_robots": {r: b["landmark_rmse_m"] for r, b in block["robots"].items()},
            "optimum.transforms": pairs}


def summarise_optimum(rs: list[dict]) -> None:
    """The floors' lines of ``summarise`` (rows made with ``--optimum``)."""
    known, anchored = [r["optimum.known"] for r in rs], [r["optimum.anchored"] for r in rs]
    print(f"optimum, known starts: {_stats(known)}")
    print(f"optimum_anchored (unknown starts' floor): {_stats(anchored)}")
    print(f"  floor ratio anchored / known: {_stats([a / k for a, k in zip(anchored, known)])}")
    tr = [p for r in rs for p in r["optimum.transforms"].values()]
    print(f"  transforms the data allows (b's start, a-anchored): error_m {_stats([p['error_m'] for p in tr])}; "
          f"error_deg {_stats([p['error_deg'] for p in tr])}; within 0.5 m and 1 deg "
          f"{sum(p['error_m'] <= 0.5 and p['error_deg'] <= 1.0 for p in tr)}/{len(tr)}")
    for method in ("fastslam2",) + METHODS:
        unknown = [r["unknown.rmse"][method] / a for r, a in zip(rs, anchored)]
        print(f"  {method:9s} unknown / anchored {_stats(unknown)}; "
              f"known / known optimum {_stats([r['known.rmse'][method] / k for r, k in zip(rs, known)])}")


def _stats(xs: list[float]) -> str:
    a = np.asarray([x for x in xs if x is not None], dtype=float)
    if not a.size:
        return "n/a"
    return f"mean {a.mean():.3f}, median {np.median(a):.3f}, worst {a.max():.3f} (n={a.size})"


def summarise(rows: list[dict], fuse_every: int = 40) -> None:
    """Print the figures over seeds, per scenario."""
    for name in sorted({r["scenario"] for r in rows}):
        rs = [r for r in rows if r["scenario"] == name]
        seeds = [r["seed"] for r in rs]
        print(f"\n== {name}: seeds {min(seeds)}-{max(seeds)} ({len(rs)}), feedback {rs[0].get('feedback', 'off')}")
        print(f"wrong transforms held (robot, pair; most matches wrong): {sum(r['wrong'] for r in rs)}; "
              f"beyond 2 m / 3 deg: {sum(r['beyond_2m_3deg'] for r in rs)}; "
              f"outside 0.5 m / 1 deg: {sum(r['outside_target'] for r in rs)}; "
              f"cycle-failure rounds: {sum(r['cycle_failures'] for r in rs)}")
        pairs = [p for r in rs for p in r["alignment"].values()]
        acc = [p for p in pairs if p["accepted_step"] is not None]
        print(f"ordered pairs accepted: {len(acc)}/{len(pairs)}")
        print(f"  error_m:   {_stats([p['error_m'] for p in acc])}")
        print(f"  error_deg: {_stats([p['error_deg'] for p in acc])}")
        print(f"  within 0.5 m and 1 deg: {sum(p['error_m'] <= 0.5 and p['error_deg'] <= 1.0 for p in acc)}/{len(acc)}")
        print(f"  accepted_step: {_stats([p['accepted_step'] for p in acc])}")
        late = [(p["accepted_step"] - r["rendezvous_step"]) / fuse_every for r in rs for p in r["alignment"].values()
                if p["accepted_step"] is not None and r["rendezvous_step"] is not None]
        print(f"  rounds after the rendezvous: {_stats(late)}")
        print(f"  rejected rounds per pair: {_stats([p['rejected'] for p in pairs])}")
        for method in ("fastslam2",) + METHODS:
            ratio = [r["unknown.rmse"][method] / r["known.rmse"][method] for r in rs]
            print(f"RMSE {method:9s} known {_stats([r['known.rmse'][method] for r in rs])}")
            print(f"     {'':9s} unknown {_stats([r['unknown.rmse'][method] for r in rs])}")
            print(f"     {'':9s} ratio {_stats(ratio)}; <= 1.2 on {sum(x <= 1.2 for x in ratio)}/{len(ratio)}")
            if "known.shape" in rs[0]:
                shape = [r["unknown.shape"][method] / r["known.shape"][method] for r in rs]
                print(f"     {'':9s} shape (after a rigid fit to the truth): known "
                      f"{_stats([r['known.shape'][method] for r in rs])}; ratio {_stats(shape)}")
        if "optimum.known" in rs[0]:
            summarise_optimum(rs)
        wk, wu = [r["known.wall_s"] for r in rs], [r["unknown.wall_s"] for r in rs]
        print(f"wall s: known {_stats(wk)}; unknown {_stats(wu)}; ratio {_stats([u / k for u, k in zip(wu, wk)])}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default="paper-square,swarm-5")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--optimum", action="store_true", help="also the batch optimum, known starts and anchored")
    ap.add_argument("--feedback", default="off", choices=("off", "ci", "smooth"), help="both arms' --feedback")
    ap.add_argument("--out", default=None, help="write every seed's figures to this JSON file")
    ap.add_argument("--summarise", default=None, metavar="FILE.json", help="only print the figures of a --out file")
    args = ap.parse_args()
    if args.summarise:
        with open(args.summarise) as fh:
            summarise(json.load(fh))
        return
    work = [(n, s) for s in range(args.first_seed, args.first_seed + args.seeds) for n in args.scenarios.split(",")]
    with ProcessPoolExecutor(max_workers=max(1, min(args.jobs, 2)), mp_context=get_context("spawn")) as pool:
        rows = []
        for r in pool.map(one, *zip(*work), [args.steps] * len(work), [args.optimum] * len(work),
                          [args.feedback] * len(work)):
            rows.append(r)
            print(f"{r['scenario']} seed {r['seed']}: wrong {r['wrong']}, robust ratio "
                  f"{r['unknown.rmse']['robust'] / r['known.rmse']['robust']:.2f}, wall "
                  f"{r['known.wall_s']:.1f} / {r['unknown.wall_s']:.1f} s", flush=True)
            if args.out:
                with open(args.out, "w") as fh:
                    json.dump(rows, fh)
    summarise(rows)


if __name__ == "__main__":
    main()
