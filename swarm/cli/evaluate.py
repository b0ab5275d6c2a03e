"""``cslam evaluate FILE.mcap --out DIR``: a recorded run's metrics and plots from the recording alone.

The run is described by the recording's ``cslam.run`` metadata (the flags ``cslam record``
was given; ``cslam up --record`` gives them all); a flag given here wins. The step count
comes from the recorded truth, the fusion methods and faulty robots (those that fused
nothing) from the recorded results. Writes what ``cslam up`` writes except status.json,
maps.npz and logs/ (``swarm.node.evaluate``); ``wall_s`` is the recording's span.
metrics.json's ``feedback`` / ``peer_trust`` are the robots' ``--feedback`` / ``--trust``:
this command's flags, else the metadata, else the robots' recorded Status ``extra`` (keys
``feedback`` / ``peer_trust``, when the robots publish them); unknown: left out, with a note.
A damaged recording (``swarm.node.mcap_read``) is one line and exit code 2.
"""
from __future__ import annotations

import argparse
import sys

from swarm.cli.common import (ROBOTS_METAVAR, SCENARIO_HELP, HelpFormatter, dataset_plan, parse_fault, scenario,
                              with_fault)
from swarm.cli.errors import UsageError
from swarm.core.faults import Fault, FaultKind
from swarm.core.feedback import Feedback
from swarm.report.files import prepare_dir
from swarm.report.table import print_summary

DEFAULT_SEED = 1  # cslam up's, world's and robot's default
_RUN_FLAGS = ("scenario", "seed", "steps", "fuse_every", "dataset", "duration", "robots")
_FEEDBACK = tuple(f.value for f in Feedback)  # the robots' --feedback choices
_TRUST = ("on", "off")  # the robots' --trust choices


def add_parser(sub) -> argparse.ArgumentParser:
    """Register the subcommand."""
    p = sub.add_parser("evaluate", help="metrics and plots of a recorded run (cslam record) from the recording alone",
                       description="A recorded run's metrics.json, TUM trajectories, CSV maps and plots (what "
                                   "`cslam up` writes except status.json, maps.npz, logs/) from the recording "
                                   "alone: the run is the one its cslam.run metadata describes (the flags `cslam "
                                   "record` was given; `cslam up --record` gives them all), a flag given here "
                                   "wins; the step count comes from the recorded truth, the fusion methods from "
                                   "the recorded results.",
                       formatter_class=HelpFormatter)
    p.add_argument("recording", metavar="FILE.mcap", help="a recording made by cslam record")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    g = p.add_argument_group("run (default: the recording's metadata)")
    g.add_argument("--scenario", default=None,
                   help=f"{SCENARIO_HELP} (default: the recording's, else the world's recorded Status)")
    g.add_argument("--seed", type=int, default=None,
                   help=f"random seed (default: the recording's, else the world's recorded Status, "
                        f"else {DEFAULT_SEED})")
    g.add_argument("--steps", type=int, default=None,
                   help="step count override (default: the recording's; scenario runs take the recorded "
                        "truth's step count)")
    g.add_argument("--fuse-every", type=int, default=None,
                   help="steps between fusion rounds (default: the recording's, else the scenario's)")
    g.add_argument("--dataset", default=None, metavar="mrclam:DIR",
                   help="the dataset of a dataset run (default: the recording's, else none: a scenario run)")
    g.add_argument("--duration", type=float, default=None,
                   help="dataset: seconds replayed (default: the recording's, else all)")
    g.add_argument("--robots", default=None, metavar=ROBOTS_METAVAR,
                   help="dataset: robots run (default: the recording's, else all)")
    g.add_argument("--fault", action="append", default=[], metavar="RID=SPEC",
                   help="as cslam up --fault, added to the recording's; repeatable (default: the recording's)")
    g.add_argument("--feedback", choices=_FEEDBACK, default=None,
                   help="the robots' --feedback, for metrics.json (default: the recording's, else the robots' "
                        "recorded Status)")
    g.add_argument("--trust", choices=_TRUST, default=None,
                   help="the robots' --trust, for metrics.json (default: the recording's, else the robots' "
                        "recorded Status)")
    p.set_defaults(run=run)
    return p


def _convert(name: str, text: str):
    return int(text) if name in ("seed", "steps", "fuse_every") else float(text) if name == "duration" else text


def run_namespace(args, rec) -> argparse.Namespace:
    """The run's flags: this command's, else the recording's metadata, else the world's Status."""
    ns = argparse.Namespace()
    for name in _RUN_FLAGS:
        value = getattr(args, name)
        if value is None and rec.meta.get(name) not in (None, ""):
            try:
                value = _convert(name, rec.meta[name])
            except ValueError:
                raise UsageError(f"the recording's metadata has a bad {name} {rec.meta[name]!r}") from None
        if value is None and name in ("scenario", "seed"):
            value = rec.world_fact(name)
        setattr(ns, name, value)
    if ns.dataset is None and ns.scenario is None:
        raise UsageError("the recording does not name its scenario (record with --scenario): pass --scenario")
    if ns.seed is None:
        ns.seed = DEFAULT_SEED
        print(f"cslam evaluate: the recording does not name its seed: assuming {DEFAULT_SEED} (cslam up's default; "
              f"--seed to change)", file=sys.stderr)
    ns.fault = [f for f in rec.meta.get("faults", "").split(";") if f] + list(args.fault)
    return ns


def robot_flags(args, rec, statuses: dict[str, str]) -> dict[str, str]:
    """metrics.json's ``feedback`` / ``peer_trust``: this command's ``--feedback`` / ``--trust``,
    else the recording's metadata, else ``statuses`` (what the robots' Status said); unknown
    ones are left out, with a note on stderr. ``sightings`` from ``statuses`` alone."""
    out = {}
    for flag, field, choices in (("feedback", "feedback", _FEEDBACK), ("trust", "peer_trust", _TRUST)):
        value = getattr(args, flag, None) or rec.meta.get(flag) or statuses.get(field)
        if value is None:
            print(f"cslam evaluate: the recording does not say the robots' --{flag} (record with --{flag}, or "
                  f"pass it here): metrics.json has no {field}", file=sys.stderr)
        elif value not in choices:
            raise UsageError(f"the recording gives the robots' --{flag} as {value!r:.40}: not one of {choices}")
        else:
            out[field] = value
    if statuses.get("sightings") in ("on", "off"):  # the robots' --sightings, as their Status says it
        out["sightings"] = statuses["sightings"]
    return out


def _scenario(ns):
    """(scenario, dataset plan or None) of the run flags, faults applied."""
    plan = dataset_plan(ns) if ns.dataset is not None else None
    sc = plan.scenario if plan is not None else scenario(ns)
    for text in ns.fault:
        rid, sep, spec = text.partition("=")
        if not sep or rid not in sc.robot_ids():
            raise UsageError(f"fault {text!r}: expected RID=SPEC with RID one of {', '.join(sc.robot_ids())}")
        sc = with_fault(sc, parse_fault(rid, spec))
    return sc, plan


def _placeholder_fault(robot: str):
    return Fault(robot, FaultKind.OFFSET, dx=0.0, dy=0.0)


def run(args) -> int:
    """Load the recording, rebuild the RunResult, write the outputs, print the summary."""
    from swarm.node.evaluate import RecordingError, fit_scenario, load  # noqa: PLC0415  lazy: ~0.1 s, `evaluate` only
    from swarm.node.mcap_read import RecordingReadError, check  # noqa: PLC0415  lazy: the MCAP reader, ~25 ms

    try:
        check(args.recording)
        rec = load(args.recording)
    except RecordingReadError as exc:  # missing, not MCAP, cut short, corrupt: the text names the file
        raise UsageError(str(exc)) from None
    except (OSError, ValueError, KeyError) as exc:  # not one of ours
        raise UsageError(f"cannot read recording {args.recording}: {exc}") from None
    ns = run_namespace(args, rec)
    flags = robot_flags(args, rec, rec.status_flags())
    sc, plan = _scenario(ns)
    try:
        sc = fit_scenario(sc, rec, _placeholder_fault, fit_steps=plan is None)
    except RecordingError as exc:
        raise UsageError(str(exc)) from None
    out = prepare_dir(args.out)
    if not all(r.done for r in rec.results.values()) or not rec.truth.done:
        print("cslam evaluate: the recorded run had not finished: metrics of what was recorded",
              file=sys.stderr)
    metrics, written = _write(rec, sc, ns.seed, out, not args.no_plots, plan, flags)
    print_summary(metrics, out, written)
    return 0


def _write(rec, sc, seed: int, out, plots: bool, plan, flags: dict[str, str]):
    """``swarm.node.evaluate.evaluate`` with the robots' flags in the result's extra (metrics.json's
    ``feedback`` / ``peer_trust``, as ``cslam up`` writes them); (metrics, files written)."""
    from swarm.node.evaluate import run_result  # noqa: PLC0415  lazy: as in ``run``
    from swarm.report.summary import build_metrics  # noqa: PLC0415  lazy: the report, ~0.1 s
    from swarm.report.write import INLINE, write_outputs  # noqa: PLC0415  lazy: as build_metrics

    res = run_result(rec, sc, seed, plan)
    res.extra = {**res.extra, **flags}
    metrics = build_metrics(res, rec.wall_s)
    return metrics, write_outputs(res, metrics, out, INLINE if plots else None)
