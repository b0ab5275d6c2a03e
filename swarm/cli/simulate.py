"""``cslam simulate``: one process, deterministic for a seed, the same outputs as ``cslam up``."""
from __future__ import annotations

import argparse
import contextlib
import time

from swarm.cli.common import (HelpFormatter, add_feedback_arg, add_sightings_arg, add_unknown_starts_arg,
                              check_sightings, dataset_plan, parse_methods, run_parent, scenario)
from swarm.cli.progress import progress_bar
from swarm.core.fusion.association import Association
from swarm.report.files import prepare_dir
from swarm.report.table import print_summary


def add_parser(sub) -> argparse.ArgumentParser:
    """Register the subcommand."""
    p = sub.add_parser("simulate", parents=[run_parent()],
                       help="run a scenario in one process and write metrics, trajectories, plots",
                       description="The whole run in one process (the world, one robot core per robot, "
                                   "in-memory delivery): deterministic for a seed, the outputs of `cslam up`.",
                       formatter_class=HelpFormatter)
    p.add_argument("--out", default="out/simulate", help="output directory")
    p.add_argument("--fusion", default="all",
                   help="comma-separated fusion methods (mp,tmp,mean,best,gm,robust,ddf), 'all' (every one "
                        "the run can take: ddf needs known starts) or 'none'")
    p.add_argument("--association", choices=[a.value for a in Association], default=Association.ID.value,
                   help="cross-robot landmark association")
    add_feedback_arg(p)
    add_sightings_arg(p)
    add_unknown_starts_arg(p)
    p.add_argument("--optimum", action="store_true",
                   help="also compute the centralised batch optimum (GTSAM; ~6 s of CPU on paper-square) "
                        "and list it as the methods optimum / optimum_solo (with --sightings also "
                        "optimum_sightings, the robots' measurements of each other in the graph too)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="force the progress bar on/off (default: on a terminal)")
    p.set_defaults(run=run)
    return p


def run(args) -> int:
    """Run the simulation and write DIR/metrics.json, TUM trajectories, CSV maps and plots."""
    from swarm.report.painter import Painters  # noqa: PLC0415  lazy: as build_metrics
    from swarm.report.summary import build_metrics  # noqa: PLC0415  lazy: the report, ~0.1 s, `simulate` only
    from swarm.report.write import write_outputs  # noqa: PLC0415  lazy: as build_metrics
    from swarm.run.simulate import simulate  # noqa: PLC0415  lazy: the in-process run, ~0.1 s

    p = dataset_plan(args) if args.dataset is not None else None
    sc = p.scenario if p is not None else scenario(args)
    methods = parse_methods(args.fusion, sc, args.association)
    check_sightings(args.sightings, sc.known_starts, methods)
    out = prepare_dir(args.out)
    with contextlib.nullcontext() if args.no_plots else Painters() as painter:  # they import matplotlib meanwhile
        t0 = time.perf_counter()
        if p is not None:
            res = run_dataset(args, p, methods)
        else:
            with progress_bar(sc.steps, f"{sc.name} seed {args.seed}", args.progress, unit="step") as update:
                res = simulate(sc, args.seed, methods, association=args.association, progress=update,
                               feedback=args.feedback, trust=args.trust == "on", sightings=args.sightings)
        wall = time.perf_counter() - t0
        metrics = build_metrics(res, wall, optimum_blocks(args, sc, p))
        written = write_outputs(res, metrics, out, painter)
    print_summary(metrics, out, written)
    return 0


def optimum_blocks(args, sc, p) -> dict | None:
    """The optimum blocks when ``--optimum`` asks for them (``p``: the dataset plan or None)."""
    from swarm.report.summary import dataset_optimum, scenario_optimum  # noqa: PLC0415  lazy: as ``run``

    if not args.optimum:
        return None
    return dataset_optimum(p, args.sightings) if p is not None else scenario_optimum(sc, args.seed, args.sightings)


def run_dataset(args, p, methods: list[str]):
    """Replay the dataset plan ``p`` (``sim.dataset_plan.DatasetPlan``); returns the RunResult."""
    from swarm.run.dataset import replay_plan  # noqa: PLC0415  lazy: as ``run``

    with progress_bar(100, f"replay {p.folder}", args.progress) as update:
        return replay_plan(p, methods, seed=args.seed, progress=update, feedback=args.feedback,
                           trust=args.trust == "on", sightings=args.sightings)
