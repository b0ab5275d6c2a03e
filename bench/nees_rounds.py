"""NEES of the robots' local maps round after round, per feedback arm, paired over seeds.

    python bench/nees_rounds.py --scenario paper-square --seeds 5 [--arms off,ci,smooth] [--windows 5]
    python bench/nees_rounds.py --dataset ../shared/data/mrclam/Dataset6 --seeds 3 ...

Does feedback make the filters overconfident round after round? Every fusion round's local map
of every robot (its particle-mixture covariances, ``LocalMap.cov``) is scored against the true
landmarks: the median NEES (2 if consistent) and the share of landmarks inside the 95% ellipse
(NEES <= 5.99; 0.95 if consistent). The run is cut into ``--windows`` equal spans of rounds;
each cell is the median over seeds of the median over the window's rounds and the robots.

The rounds' maps are read by wrapping ``Recorder.local_map`` in the worker process (the record
keeps only ids and positions per round); the run itself is ``cslam simulate``'s.
"""
from __future__ import annotations

import argparse
import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import numpy as np

CHI2_2_95 = 5.991  # chi-square 95% quantile, 2 degrees of freedom


def run_arm(job: tuple) -> dict:
    """(source, name, seed, arm) -> {"rounds": [(step, median NEES, share inside)], "last": step}."""
    from swarm.core import record
    from swarm.core.feedback import Feedback
    from swarm.core.metrics import nees

    source, name, seed, arm = job
    seen: list[tuple] = []
    original = record.Recorder.local_map

    def local_map(self, step, m):  # the round's map as the core hands it over
        seen.append((step, m.ids.copy(), m.xy.copy(), m.cov.copy()))
        original(self, step, m)

    record.Recorder.local_map = local_map
    try:
        if source == "dataset":
            from swarm.run.dataset import simulate_dataset

            res = simulate_dataset(name, ("mp", "robust"), seed=seed, feedback=Feedback(arm))
        else:
            from sim.builtins import load
            from swarm.run.simulate import simulate

            res = simulate(load(name, None), seed, ["mp", "robust"], feedback=Feedback(arm))
    finally:
        record.Recorder.local_map = original
    truth = np.asarray(res.scenario.landmarks)
    per_step: dict[int, list[np.ndarray]] = {}
    for step, ids, xy, cov in seen:
        if len(ids):
            per_step.setdefault(step, []).append(nees(ids, xy, cov, truth))
    rounds = [(s, float(np.median(np.concatenate(v))), float(np.mean(np.concatenate(v) <= CHI2_2_95)))
              for s, v in sorted(per_step.items())]
    return {"rounds": rounds, "last": max(per_step) if per_step else 0}


def windows(rounds: list[tuple], last: int, n: int) -> list[tuple[float, float]]:
    """(median NEES, median share inside) of each of n equal step spans (NaN where empty)."""
    out = []
    for k in range(n):
        lo, hi = last * k / n, last * (k + 1) / n
        sel = [r for r in rounds if lo < r[0] <= hi]
        out.append((float(np.median([r[1] for r in sel])) if sel else np.nan,
                    float(np.median([r[2] for r in sel])) if sel else np.nan))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--scenario", default="paper-square")
    src.add_argument("--dataset", default=None, help="an MRCLAM run folder instead of a scenario")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--arms", default="off,ci,smooth")
    ap.add_argument("--windows", type=int, default=5)
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    arms = [a.strip() for a in args.arms.split(",") if a.strip()]
    source, name = ("dataset", args.dataset) if args.dataset else ("scenario", args.scenario)
    jobs = [(source, name, seed, arm) for seed in range(1, args.seeds + 1) for arm in arms]
    with ProcessPoolExecutor(args.jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        results = dict(zip(jobs, pool.map(run_arm, jobs)))
    n = args.windows
    print(f"# {name}, seeds 1-{args.seeds}: local maps over the rounds, median over seeds "
          f"(median NEES, 2 if consistent / share inside the 95% ellipse, 0.95 if consistent)\n")
    print("| arm | " + " | ".join(f"rounds {100 * k // n}-{100 * (k + 1) // n}%" for k in range(n)) + " |")
    print("|" + " --- |" * (n + 1))
    for arm in arms:
        cells = np.array([windows(results[(source, name, s, arm)]["rounds"], results[(source, name, s, arm)]["last"], n)
                          for s in range(1, args.seeds + 1)])  # (seeds, n, 2)
        med = np.nanmedian(cells, axis=0)
        print(f"| {arm} | " + " | ".join(f"{a:.0f} / {b:.2f}" for a, b in med) + " |")


if __name__ == "__main__":
    main()
