"""``cslam up``: the whole swarm on loopback (world + one process per robot), then the run's outputs.

Each child listens on its own free tcp/127.0.0.1 port and connects to the world's, with
multicast scouting off (gossip completes the mesh). ``up`` prints the swarm's name and how
to watch it, registers it for ``cslam status`` (``swarm.node.registry``), follows the
world's status (``swarm.node.upwatch``), collects every robot's result and the world's
truth and writes what ``cslam simulate`` writes plus status.json, maps.npz, logs/, run.json
(swarm name, endpoints, pids; at the start) and chaos.json (``swarm.node.upresult``).

Robots checkpoint into ``--state-dir`` (default OUT/state, emptied at the start). A robot
that dies is started again while ``--respawn N`` allows (``--resume`` from its checkpoint,
else from scratch: the world's archive has every frame); after that it is lost and the
others finish: the results cover the robots still there, metrics.json lists
``lost_robots`` and says ``"partial": true``. ``--chaos SPEC`` (repeatable; also a
scenario's ``"chaos"``) kills, freezes or restarts robots or the world at world steps
(``swarm.node.chaos``). ``--fault RID=SPEC`` gives robot RID ``cslam robot --fault SPEC``
(the metrics treat RID as faulty). ``--secure DIR`` (``cslam certs DIR`` material naming
every robot): every child speaks mutual TLS, user/password and the access policy on
tls/127.0.0.1, ``up`` follows as the ``cli`` node. ``--dataset mrclam:DIR`` (optionally
``--duration SECONDS``): the world replays the run's frames on the 0.025 s tick clock
(``--pace`` factor = dataset seconds per wall second); outputs as ``cslam simulate
--dataset`` (``sim.dataset_plan``); in lockstep the maps equal the in-process replay's.

Ctrl-C (or SIGTERM) collects what the nodes have, stops every node within 3 s and writes
it (``"partial": true``, exit code 130); a second Ctrl-C kills every node at once. Exit
codes: 0 the run finished (with lost robots or not), 1 the world was lost, no robot was
left or ``--timeout`` passed, 2 bad input, 130 interrupted.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import time
from pathlib import Path

from protocol.transport import DistinctPorts, loopback_endpoint
from swarm.cli import up_args
from swarm.cli.common import check_sightings, dataset_plan, parse_fault, parse_methods, parse_pace, scenario, with_fault
from swarm.cli.errors import UsageError
from swarm.cli.progress import progress_bar
from swarm.cli.simulate import optimum_blocks
from swarm.node import registry
from swarm.report.files import OutputError, prepare_dir, write_json


def add_parser(sub) -> argparse.ArgumentParser:
    """Register the subcommand (its arguments: ``swarm.cli.up_args``)."""
    return up_args.add_parser(sub, run)


def world_linger(timeout: float | None) -> float:
    """Seconds the world stays after its last step while robots are alive [s]: until ``up`` has
    collected and stops it (robots leave when the world does, so it must outlast the slowest
    robot): the run's ``--timeout`` plus a margin, or 600 s without one."""
    return 600.0 if timeout is None else float(timeout) + 30.0


def _argv(args, swarm: str) -> list[str]:
    out = ["--seed", str(args.seed), "--swarm", swarm, "--pace", args.pace, "--no-multicast-scouting"]
    out += [f"--param={item}" for item in args.param]  # world and robots: the same parameters
    if args.dataset is not None:
        out += ["--dataset", args.dataset]
        out += ["--robots", args.robots] if args.robots is not None else []
        return out + (["--duration", repr(args.duration)] if args.duration is not None else [])
    out += ["--scenario", args.scenario]
    return out + (["--steps", str(args.steps)] if args.steps is not None else [])


def _check_secure(directory: str, sc) -> None:
    """UsageError unless ``directory`` holds material for every robot of ``sc``."""
    from protocol.security import SecurityError, load_manifest  # noqa: PLC0415  lazy: ~10 ms, --secure only

    try:
        manifest = load_manifest(directory)
    except SecurityError as exc:
        raise UsageError(f"--secure: {exc}") from None
    if missing := [r for r in sc.robot_ids() if r not in manifest["robots"]]:
        raise UsageError(f"--secure {directory}: no key material for robots {missing} (it has "
                         f"{manifest['robots']}); make it with `cslam certs {directory} --robots "
                         f"{','.join(sc.robot_ids())} --force`")


def _setup(args):
    """Check the flags; (scenario, methods, dataset plan or None, chaos specs)."""
    from swarm.node.chaos import ChaosError, parse_plan  # noqa: PLC0415  lazy: ~7 ms, `up` only

    parse_pace(args.pace)
    if args.respawn < 0 or args.checkpoint_every < 0 or args.peer_ttl < 0:
        raise UsageError("--respawn, --checkpoint-every and --peer-ttl must be >= 0")
    if args.timeout is not None and not args.timeout > 0:
        raise UsageError("--timeout must be > 0 seconds")
    if args.lockstep_batch is not None and args.lockstep_batch < 1:
        raise UsageError(f"--lockstep-batch must be >= 1, got {args.lockstep_batch}")
    if not 0 <= args.robot_nice <= 19:
        raise UsageError(f"--robot-nice must be 0..19 (lower priority only), got {args.robot_nice}")
    if args.dataset is not None and args.steps is not None:
        raise UsageError("--steps does not apply to --dataset (use --duration SECONDS)")
    dataset = dataset_plan(args) if args.dataset is not None else None
    sc = dataset.scenario if dataset is not None else scenario(args)
    for rid, spec in _faults(args.fault, sc).items():
        sc = with_fault(sc, parse_fault(rid, spec))
    methods = parse_methods(args.fusion, sc)
    check_sightings(args.sightings, sc.known_starts, methods)
    if args.secure is not None:
        _check_secure(args.secure, sc)
    try:
        chaos = parse_plan([*sc.chaos, *args.chaos], sc.robot_ids(), sc.steps)
    except ChaosError as exc:
        raise UsageError(str(exc)) from None
    if args.swarm is not None and (running := registry.lookup(args.swarm)) is not None:
        raise UsageError(f"swarm {args.swarm} is already running here (cslam up pid {running.pid})")
    return sc, methods, dataset, chaos


def _faults(specs: list[str], sc) -> dict[str, str]:
    """``RID=SPEC`` flags -> {rid: spec} (UsageError on a bad flag or an unknown robot)."""
    out = {}
    for text in specs:
        rid, sep, spec = text.partition("=")
        if not sep or rid not in sc.robot_ids():
            raise UsageError(f"--fault {text!r}: expected RID=SPEC with RID one of {', '.join(sc.robot_ids())}")
        out[rid] = spec
    return out


def _start(args, sc, methods, swarm: str, out: Path, state: Path):
    """Spawn the world and the robots; (endpoints by node, children)."""
    from protocol.security import tls_endpoint  # noqa: PLC0415  lazy: ~10 ms, `up` only
    from swarm.cli.up_watchers import start_watchers  # noqa: PLC0415  lazy: as swarm.node.launch
    from swarm.node.launch import spawn  # noqa: PLC0415  lazy: ~2 ms, `up` only

    common = _argv(args, swarm)
    endpoint = loopback_endpoint if args.secure is None else tls_endpoint
    if args.secure is not None:
        common += ["--secure", str(Path(args.secure).resolve())]
    ports = DistinctPorts()  # every listener of the launch on its own port
    eps = {"world": endpoint(ports.take())}
    watchers, world_extra = start_watchers(args, swarm, endpoint, ports.take, out / "logs")
    linger = str(world_linger(args.timeout))
    world_extra += ["--lockstep-batch", str(args.lockstep_batch)] if args.lockstep_batch is not None else []
    children = [spawn("world", ["world", *common, "-l", eps["world"], "--linger", linger, *world_extra], out / "logs")]
    for rid in sc.robot_ids():
        eps[rid] = endpoint(ports.take())
        argv = ["robot", "--id", rid, *common, "-l", eps[rid], "-e", eps["world"],
                "--fusion", ",".join(methods) or "none", "--state-dir", str(state),
                "--checkpoint-every", str(args.checkpoint_every), "--peer-ttl", str(args.peer_ttl),
                "--feedback", args.feedback, "--trust", args.trust, "--map-wire", args.map_wire,
                "--nice", str(args.robot_nice)]
        argv += ["--unknown-starts"] if args.unknown_starts else []
        argv += ["--sightings"] if args.sightings else []
        if args.fuse_every is not None:
            argv += ["--fuse-every", str(args.fuse_every)]
        argv += ["--fault", faults[rid]] if rid in (faults := _faults(args.fault, sc)) else []
        children.append(spawn(rid, argv, out / "logs"))
    return eps, children, watchers


def run(args) -> int:
    """Start the children, follow the run, collect, write (exit codes: the module docstring)."""
    from swarm.node.launch import stop_all  # noqa: PLC0415  lazy: ~2 ms, `up` only

    sc, methods, dataset, chaos = _setup(args)
    swarm = args.swarm or f"up{os.getpid()}"
    out = prepare_dir(args.out)
    state = Path(args.state_dir) if args.state_dir else out / "state"
    try:
        state.mkdir(parents=True, exist_ok=True)
        for old in state.glob("*.ckpt*"):  # checkpoints, their journals (r1.ckpt.j<pid>-<n>), torn temp files
            old.unlink()
    except OSError as exc:
        raise OutputError(f"cannot prepare {state}: {exc.strerror or exc}") from None
    for sig in (signal.SIGINT, signal.SIGTERM):  # SIGTERM as Ctrl-C; SIGINT even if it came in ignored
        signal.signal(sig, signal.default_int_handler)  # (a background job of a script): KeyboardInterrupt
    eps, children, watchers = _start(args, sc, methods, swarm, out, state)
    stopped = []

    def stop(timeout: float = 5.0) -> None:
        if not stopped:
            stopped.append(stop_all(watchers, 20.0))  # first: the recorder collects while the robots answer
            stopped.append(stop_all(children, timeout))

    try:
        write_json(out / "run.json", {"swarm": swarm, "endpoints": eps, "state_dir": str(state),
                                      "pids": {c.name: c.proc.pid for c in [*children, *watchers]}})
        registry.register(registry.Entry(swarm, os.getpid(), str(out.resolve()), eps,
                                         str(Path(args.secure).resolve()) if args.secure else None))
        print(f"cslam up: swarm {swarm}: world + {len(sc.robots)} robots ({', '.join(sc.robot_ids())}), outputs "
              f"in {out}/; watch it with `cslam status --swarm {swarm}` (add --watch)", file=sys.stderr, flush=True)
        return _follow(args, sc, methods, dataset, chaos, swarm, eps, children, out, stop)
    except KeyboardInterrupt:
        stop(1.5)
        raise
    finally:
        stop()
        registry.unregister(swarm, os.getpid())


def _second_interrupt(children, swarm: str) -> None:
    """From now on SIGINT/SIGTERM SIGKILL every child and exit 130 at once."""
    from swarm.node.launch import kill_now  # noqa: PLC0415  lazy: ~2 ms, `up` only

    def now(*_):
        kill_now(children)
        registry.unregister(swarm, os.getpid())
        os.write(2, b"cslam up: interrupted again: killed every node\n")
        os._exit(130)

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, now)


def _follow(args, sc, methods, dataset, chaos, swarm, eps, children, out, stop) -> int:
    from swarm.node.chaos import Chaos  # noqa: PLC0415  lazy: as in ``_setup``
    from swarm.node.upresult import RunFacts, finish  # noqa: PLC0415  lazy: the collection and report, ~0.1 s
    from swarm.node.upwatch import Outcome, Watcher  # noqa: PLC0415  lazy: ~10 ms, `up` only

    t0 = time.perf_counter()
    deadline = None if args.timeout is None else time.monotonic() + args.timeout
    state, t_start = str(Path(args.state_dir) if args.state_dir else out / "state"), time.monotonic()
    plan = Chaos(chaos, t_start, state) if chaos else None
    with contextlib.ExitStack() as stack:
        watch = Watcher(stack, swarm, eps, children, sc, args.respawn, args.secure, plan, t_start)
        try:
            with progress_bar(sc.steps, f"{sc.name} seed {args.seed} (swarm)", args.progress, unit="step") as update:
                outcome = watch.follow(update, deadline)
        except KeyboardInterrupt:
            outcome = Outcome.INTERRUPTED
            _second_interrupt(children, swarm)
            watch.say("interrupted: collecting what the nodes have, then stopping them (Ctrl-C again: kill now)")
        facts = RunFacts(args.seed, methods, out, not args.no_plots, dataset, lambda: optimum_blocks(args, sc, dataset),
                     args.feedback, args.trust, "on" if args.sightings else "off")
        return finish(watch, outcome, facts, lambda: time.perf_counter() - t0,
                      lambda: stop(1.2 if outcome is Outcome.INTERRUPTED else 5.0))

