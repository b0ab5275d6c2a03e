"""Flags and parsers that ``simulate``, ``up``, ``world`` and ``robot`` share (one parent parser), and the
node commands' stop on SIGTERM/SIGINT."""
from __future__ import annotations

import argparse
import dataclasses
import math
import signal
from pathlib import Path

from sim.builtins import builtin_names, load
from swarm.cli.errors import UsageError
from swarm.cli.run_params import PARAM_HELP, with_params
from swarm.core.faults import Fault, FaultKind
from swarm.core.feedback import Feedback
from swarm.core.fusion.rules import RULES, shared_frame_conflict
from swarm.node.config import LOCKSTEP, REALTIME, Pace

PACES = "realtime | <factor> | lockstep"
DEFAULT_SWARM = "cslam"  # the swarm (key prefix) of every command given no --swarm
SCENARIO_HELP = f"built-in name ({', '.join(builtin_names())}) or JSON file"  # what --scenario takes
ROBOTS_METAVAR = "R1,R2,..."  # --robots of every command
NODE_FUSION = "mp,tmp"  # --fusion of `cslam robot` and `cslam up`: the paper's two rules


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Every default in --help, once: not for None, False, an empty list (``append``), a flag
    that takes no value, or a help text that already says it; a ``--x/--no-x`` pair's as the
    flag it defaults to."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        d = action.default
        if "default" in text or not action.option_strings or d is None or d is False or d is argparse.SUPPRESS:
            return text
        if isinstance(action, argparse.BooleanOptionalAction):
            flag = next((o for o in action.option_strings if o.startswith("--no-") != bool(d)), None)
            return text + f" (default: {flag})" if flag else text
        if action.nargs == 0 or (isinstance(d, (list, tuple)) and not d):
            return text
        return text + " (default: %(default)s)"


def run_parent() -> argparse.ArgumentParser:
    """The parent parser of every command that runs a scenario or a dataset."""
    p = argparse.ArgumentParser(add_help=False)
    g = p.add_argument_group("run")
    g.add_argument("--scenario", default="paper-square", help=SCENARIO_HELP)
    g.add_argument("--seed", type=int, default=1, help="random seed")
    g.add_argument("--steps", type=int, default=None,
                   help="override the scenario's step count (default: the scenario's)")
    g.add_argument("--fuse-every", type=int, default=None,
                   help="steps between fusion rounds (default: the scenario's, 40; datasets: 0.025 s ticks, 80 = 2 s)")
    g.add_argument("--dataset", default=None, metavar="mrclam:DIR",
                   help="replay a real dataset (UTIAS MRCLAM run folder, see `cslam data`) instead of a scenario")
    g.add_argument("--duration", type=float, default=None, help="dataset: replay only the first SECONDS (default: all)")
    g.add_argument("--param", action="append", default=[], metavar="NAME=VALUE", help=PARAM_HELP)
    g.add_argument("--robots", default=None, metavar=ROBOTS_METAVAR,
                   help="dataset: replay only these robots (default: all; every node of a run needs the same list)")
    return p


def add_feedback_arg(p: argparse.ArgumentParser) -> None:
    """``--feedback``: whether robots fold the fused map back into their filters; ``--trust``:
    whether ``robust`` judges the peers."""
    p.add_argument("--feedback", choices=[f.value for f in Feedback], default=Feedback.OFF.value,
                   help="fold each round's fused map back into the robots' filters: ci, by covariance "
                        "intersection of the landmarks a peer also has; smooth, by smoothing the whole map and "
                        "the pose along the robot's path with the peers' estimates as loop closures "
                        "(docs/design.md, feedback; off: the paper's rules, cooperation ends at the map)")
    p.add_argument("--trust", choices=("on", "off"), default="on",
                   help="robust fuses only what peers it trusts vouch for, judging each peer by its whole map "
                        "(docs/trust.md); off: robust landmark by landmark. "
                        "The paper's rules never use it")


def add_sightings_arg(p: argparse.ArgumentParser) -> None:
    """``--sightings``: robots weigh their particles by their measurements of each other (``check_sightings``)."""
    p.add_argument("--sightings", action="store_true",
                   help="each robot's range-bearing measurements of the other robots (MRCLAM's robot barcodes; "
                        "in a simulated world, the robots in its sensor's view) weigh its particles against the "
                        "measured robot's own track, sent with its summaries (docs/design.md, robot sightings); "
                        "needs fusion and known starts")


def check_sightings(on: bool, known_starts: bool, methods: list[str]) -> None:
    """UsageError where ``--sightings`` cannot work: with unknown starts (a peer's track is in its
    own frame) or without fusion (the tracks come with the round summaries)."""
    if not on:
        return
    if not known_starts:
        raise UsageError("--sightings needs known starts: a peer's track is in its own frame with --unknown-starts")
    if not methods:
        raise UsageError("--sightings needs a fusion rule: the peers' tracks come with their round summaries")


def add_unknown_starts_arg(p: argparse.ArgumentParser) -> None:
    """``--unknown-starts``: robots start at the origins of their own frames (scenario ``"known_starts": false``)."""
    p.add_argument("--unknown-starts", action="store_true",
                   help="every robot's filter starts at the origin of its own frame; robots fuse a peer's map "
                        "only once they have found the transform between their frames from their maps "
                        "(docs/alignment.md; same as \"known_starts\": false in the scenario)")


def with_starts(sc, args):
    """``sc`` with ``known_starts`` False if ``--unknown-starts`` is given (else unchanged)."""
    return dataclasses.replace(sc, known_starts=False) if getattr(args, "unknown_starts", False) else sc


def add_swarm_args(p: argparse.ArgumentParser, default_swarm: str | None = DEFAULT_SWARM) -> None:
    """``--swarm`` and ``--pace`` of the networked commands."""
    shown = default_swarm or "up<pid>"
    p.add_argument("--swarm", default=default_swarm, help=f"swarm name (key prefix; default: {shown})")
    p.add_argument("--pace", default=str(LOCKSTEP), help=f"{PACES}")


def parse_pace(text: str) -> Pace:
    """``lockstep`` -> LOCKSTEP (Pace(None)); ``realtime`` -> REALTIME (Pace(1.0)); a number -> Pace(factor > 0)."""
    if text == str(LOCKSTEP):
        return LOCKSTEP
    if text == str(REALTIME):
        return REALTIME
    try:
        factor = float(text)
    except ValueError:
        raise UsageError(f"--pace must be {PACES}, not {text!r}") from None
    if not factor > 0 or factor != factor or factor == float("inf"):
        raise UsageError("--pace factor must be a finite number > 0")
    return Pace(factor)


FAULT_FORMS = "offset:DX,DY, noise:SIGMA, drift:VX,VY or rotate:ANGLE,CX,CY [@FROM_STEP]"


def parse_fault(robot: str, text: str):
    """``offset:DX,DY`` [m], ``noise:SIGMA`` [m], ``drift:VX,VY`` [m/step] or ``rotate:ANGLE,CX,CY``
    [rad, m, m], each with an optional ``@FROM_STEP`` -> ``swarm.core.faults.Fault`` of ``robot``."""
    kind, _, rest = text.partition(":")
    rest, _, start = rest.partition("@")
    try:
        values = [float(v) for v in rest.split(",")]
        from_step = int(start) if start else 0
    except ValueError:
        raise UsageError(f"bad --fault {text!r}: expected {FAULT_FORMS}") from None
    if from_step < 0 or not all(map(math.isfinite, values)):
        raise UsageError(f"bad --fault {text!r}: values must be finite and FROM_STEP >= 0")
    if kind == "offset" and len(values) == 2:
        return Fault(robot, FaultKind.OFFSET, dx=values[0], dy=values[1], from_step=from_step)
    if kind == "noise" and len(values) == 1 and values[0] >= 0:
        return Fault(robot, FaultKind.NOISE, sigma=values[0], from_step=from_step)
    if kind == "drift" and len(values) == 2:
        return Fault(robot, FaultKind.DRIFT, vx=values[0], vy=values[1], from_step=from_step)
    if kind == "rotate" and len(values) == 3:
        return Fault(robot, FaultKind.ROTATE, angle=values[0], cx=values[1], cy=values[2], from_step=from_step)
    raise UsageError(f"bad --fault {text!r}: expected {FAULT_FORMS}")


def with_fault(sc, fault):
    """``sc`` with ``fault`` replacing every scenario fault of ``fault.robot``."""
    faults = tuple(f for f in sc.faults if f.robot != fault.robot) + (fault,)
    return dataclasses.replace(sc, faults=faults)


def parse_dataset(text: str) -> str:
    """The folder of ``--dataset mrclam:DIR`` (UsageError for another kind or a missing folder)."""
    kind, _, folder = text.partition(":")
    if kind != "mrclam" or not folder:
        raise UsageError(f"--dataset must be mrclam:DIR, got {text!r}")
    if not Path(folder).is_dir():
        raise UsageError(f"dataset folder {folder} does not exist (get one with `cslam data mrclam 6 DIR`)")
    return folder


def robot_list(text: str | None, dataset: str | None = "given") -> list[str] | None:
    """``--robots r1,r3`` -> ["r1", "r3"] (None if not given); UsageError if it names nobody,
    or if there is no ``dataset`` (scenarios fix their robots)."""
    if text is None:
        return None
    if dataset is None:
        raise UsageError("--robots applies to --dataset runs only (a scenario lists its robots)")
    robots = [r.strip() for r in text.split(",") if r.strip()]
    if not robots:
        raise UsageError(f"--robots {text!r} names no robot")
    return robots


def fuse_every_s(fuse_every: int | None) -> float:
    """``--fuse-every`` ticks -> seconds (default 2 s = 80 ticks); UsageError below 1."""
    from sim.dataset_plan import FUSE_EVERY_S, TICK  # noqa: PLC0415  lazy: ~10 ms (+ sim.replay), --dataset only

    if fuse_every is not None and fuse_every < 1:
        raise UsageError("--fuse-every must be >= 1")
    return FUSE_EVERY_S if fuse_every is None else fuse_every * TICK


def dataset_plan(args):
    """The ``sim.dataset_plan.DatasetPlan`` of ``--dataset`` / ``--duration`` / ``--robots`` / ``--fuse-every``;
    with ``--unknown-starts`` the filters start at the origins of their own frames (the ground-truth
    starts stay the truth's)."""
    from sim.dataset_plan import plan  # noqa: PLC0415  lazy: ~10 ms (+ sim.replay), --dataset only

    if args.duration is not None and not args.duration > 0:
        raise UsageError("--duration must be > 0 seconds")
    robots = robot_list(args.robots, args.dataset)
    every = fuse_every_s(args.fuse_every)
    from sim.dataset_plan import MRCLAM_PARAMS  # noqa: PLC0415  lazy: as ``plan``

    p = plan(parse_dataset(args.dataset), args.duration, every, robots,
             params=with_params(MRCLAM_PARAMS, getattr(args, "param", None)))
    if not p.rounds:
        raise UsageError(f"the dataset window (--duration {args.duration:g} s) ends before its first fusion round "
                         f"(every {every:g} s): nothing to run; give a longer --duration")
    return p.with_known_starts(False) if getattr(args, "unknown_starts", False) else p


def scenario(args):
    """The scenario of ``--scenario`` / ``--steps`` / ``--fuse-every`` (``--robots`` is dataset-only)."""
    robot_list(args.robots, None)
    return with_starts(scenario_with_params(load(args.scenario, args.steps, args.fuse_every), args), args)


def scenario_with_params(sc, args):
    """Scenario ``sc`` with the ``--param`` overrides of ``args`` (``swarm.cli.run_params``)."""
    params = with_params(sc.params, getattr(args, "param", None))
    return sc if params is sc.params else dataclasses.replace(sc, params=params)


def parse_methods(text: str, sc, association: str = "id") -> list[str]:
    """Fusion methods from ``--fusion`` for scenario ``sc`` (UsageError naming an unknown one, or an
    empty list for one robot). 'all' is every rule the run can take: ``SHARED_FRAME_RULES`` (ddf) need
    known starts and id association; named where they cannot run, they are a UsageError."""
    if text == "none" or len(sc.robots) < 2:
        return []
    by_id = association == "id"
    if text == "all":
        return [m for m in RULES if shared_frame_conflict([m], sc.known_starts, by_id) is None]
    methods = [m.strip() for m in text.split(",") if m.strip()]
    if not methods:
        raise UsageError(f"--fusion {text!r} names no method (use 'none' to fuse nothing)")
    for m in methods:
        if m not in RULES:
            raise UsageError(f"unknown fusion method {m!r} (known: {', '.join(RULES)}, all, none)")
    why = shared_frame_conflict(methods, sc.known_starts, by_id)
    if why is not None:
        raise UsageError(why)
    return methods


def on_signals(handler) -> None:
    """Call ``handler()`` on SIGTERM and SIGINT (a node's clean stop)."""
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: handler())
