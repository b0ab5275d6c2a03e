"""``cslam up --record FILE.mcap`` / ``--view`` / ``--view-save FILE.rrd``: the watchers of a run.

Each watcher (``cslam record``, ``cslam view``) is a peer listening on its own port, started
and ready before the world, which connects to it: it is in the mesh before the first frame.
At the end ``up`` stops the watchers before the swarm, so the recorder collects the results
while the robots still answer (docs/recording.md).
"""
from __future__ import annotations

import time
from pathlib import Path

from swarm.cli.errors import UsageError
from swarm.node.launch import Child, spawn, stop_all

READY_TIMEOUT_S = 30.0


def run_flags(args) -> list[str]:
    """The run flags of ``up`` as ``cslam record`` stores them (its ``cslam.run`` metadata), the
    robots' ``--feedback`` / ``--trust`` included."""
    out = ["--scenario", args.scenario, "--seed", str(args.seed), "--feedback", args.feedback, "--trust", args.trust]
    for name in ("steps", "fuse_every", "dataset", "duration", "robots"):
        if getattr(args, name) is not None:
            out += [f"--{name.replace('_', '-')}", str(getattr(args, name))]
    return out + [x for f in args.fault for x in ("--fault", f)]


def view_flags(args) -> list[str]:
    """What ``cslam view`` is told about the run: its ``--fault`` specs (logged as "fault injected"
    events) and ``--particles`` when up has a ``view_particles`` flag set."""
    out = [x for f in args.fault for x in ("--fault", f)]
    return out + (["--particles"] if getattr(args, "view_particles", False) else [])


def start_watchers(args, swarm: str, endpoint, free_port, log_dir: Path) -> tuple[list[Child], list[str]]:
    """Start the watchers ``args`` ask for and wait until each is ready; returns (them, the world's
    extra argv connecting to them). ``endpoint(port)`` makes an endpoint, ``free_port()`` a port."""
    specs = []
    if args.record is not None:
        specs.append(("record", ["--out", str(Path(args.record).resolve()), *run_flags(args)], "recording swarm"))
    if args.view or args.view_save is not None:
        sink = ["--save", str(Path(args.view_save).resolve())] if args.view_save is not None else []
        specs.append(("view", [*sink, *view_flags(args)], "watching swarm"))
    secure = ["--secure", str(Path(args.secure).resolve())] if args.secure is not None else []
    watchers, world_extra = [], []
    for name, argv, _ready in specs:
        ep = endpoint(free_port())
        watchers.append(spawn(name, [name, *argv, "--swarm", swarm, "-m", "peer", "-l", ep,
                                     "--no-multicast-scouting", *secure], log_dir))
        world_extra += ["-e", ep]
    try:
        for child, (_name, _argv, ready) in zip(watchers, specs):
            _wait_for_line(child, ready, READY_TIMEOUT_S)
    except UsageError:
        stop_all(watchers)
        raise
    return watchers, world_extra


def _wait_for_line(child: Child, line: str, timeout: float) -> None:
    """Poll ``child``'s log until it has ``line``; UsageError if the child exits or time runs out."""
    deadline = time.monotonic() + timeout
    while line not in child.log.read_text(errors="replace"):
        if child.exited() is not None or time.monotonic() > deadline:
            raise UsageError(f"cslam {child.name} did not start{child.log_note()}")
        time.sleep(0.05)
