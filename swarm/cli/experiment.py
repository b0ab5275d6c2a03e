"""``cslam experiment``: a scenario over many seeds in parallel; tables, paired tests, a plot."""
from __future__ import annotations

import argparse
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from sim.builtins import load
from swarm.cli.common import (SCENARIO_HELP, HelpFormatter, add_feedback_arg, add_sightings_arg, add_unknown_starts_arg,
                              check_sightings, parse_methods, scenario_with_params, with_starts)
from swarm.cli.errors import UsageError
from swarm.cli.progress import progress_bar
from swarm.cli.run_params import PARAM_HELP
from swarm.core.fusion.types import FusionParams
from swarm.report.files import prepare_dir


def add_parser(sub) -> argparse.ArgumentParser:
    """Register the subcommand."""
    p = sub.add_parser("experiment", help="run a scenario over many seeds and compare fusion rules",
                       description="One scenario over many seeds in parallel worker processes: per-method "
                                   "tables with 95% intervals, paired per-seed comparisons (wins, Wilcoxon p), "
                                   "the ratio to the batch optimum, and a plot.",
                       formatter_class=HelpFormatter)
    p.add_argument("--scenario", default="paper-square", help=SCENARIO_HELP)
    p.add_argument("--seeds", type=int, default=20, help="number of seeds")
    p.add_argument("--first-seed", type=int, default=1, help="first seed")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                   help="worker processes (default: the cores, here %(default)s)")
    p.add_argument("--fusion", default="all", help="comma-separated fusion methods or 'all'")
    p.add_argument("--steps", type=int, default=None, help="override the scenario's step count (default: its own)")
    p.add_argument("--fuse-every", type=int, default=None, help="steps between fusion rounds (default: the scenario's)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE", help=PARAM_HELP)
    p.add_argument("--out", default="out/experiment", help="output directory")
    p.add_argument("--optimum", action=argparse.BooleanOptionalAction, default=True,
                   help="also compute the centralised batch optimum per seed (GTSAM) and the ratio to it")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="force the progress bar on/off (default: on a terminal)")
    add_feedback_arg(p)
    add_sightings_arg(p)
    add_unknown_starts_arg(p)
    p.set_defaults(run=run, association="id")
    return p


def _collect(sc, methods, seeds, jobs, progress, optimum: bool = False,
             loop: tuple = ("off", True, False)) -> list[dict]:
    """Every seed's record (``swarm.report.seeds.run_seed``); loop : (feedback, trust, sightings) of the robots."""
    from swarm.report.seeds import run_seed  # noqa: PLC0415  lazy: scipy.stats and the run, ~1 s

    records = []
    ctx = multiprocessing.get_context("spawn")
    with progress_bar(len(seeds), f"{sc.name} x {len(seeds)} seeds", progress) as update, \
            ProcessPoolExecutor(max_workers=max(1, jobs), mp_context=ctx) as pool:
        futures = [pool.submit(run_seed, sc, s, methods, FusionParams(), optimum, *loop) for s in seeds]
        for i, fut in enumerate(as_completed(futures), 1):
            records.append(fut.result())
            update(i)
    return sorted(records, key=lambda r: r["seed"])


def run(args) -> int:
    """Run every seed, then write records.csv, table.md/.csv, paired.csv, experiment.json, experiment.png."""
    from swarm.report.experiment import write_experiment  # noqa: PLC0415  lazy: scipy.stats, ~1 s

    if args.seeds < 1:
        raise UsageError("--seeds must be >= 1")
    sc = with_starts(scenario_with_params(load(args.scenario, args.steps, args.fuse_every), args), args)
    methods = parse_methods(args.fusion, sc, args.association)
    check_sightings(args.sightings, sc.known_starts, methods)
    out = prepare_dir(args.out)
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    records = _collect(sc, methods, seeds, args.jobs, args.progress, args.optimum,
                       (args.feedback, args.trust == "on", args.sightings))
    floors = (["optimum", "optimum_solo"] + ([] if sc.known_starts else ["optimum_anchored"])
              + (["optimum_sightings"] if args.sightings else []))
    reference = floors if args.optimum else []
    summary = write_experiment(Path(out), sc, ["fastslam2"] + methods + reference, records)
    print(summary)
    return 0

