"""Helpers of the resilience tests (real processes on loopback), plus a check of the helpers.

``Swarm`` starts a world and robots as ``cslam`` processes, each in its own process group,
on free tcp/127.0.0.1 ports with multicast scouting off, logs in a directory; a client
session on a robot's endpoint (peers route for clients) reads statuses; ``close()``
SIGCONTs and SIGKILLs every group. Everything polls to deadlines, never fixed sleeps.
"""
from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from protocol import keys
from protocol.messages import Status
from protocol.transport import (DistinctPorts, TransportError, ZenohOptions, free_tcp_port, loopback_endpoint,
                                open_session)
from sim import designs
from swarm.node.collect import query

CLI = [sys.executable, "-m", "swarm.cli.main"]


def poll(fn, timeout: float, what: str, interval: float = 0.05):
    """Call ``fn`` until it returns something truthy (returned); AssertionError after ``timeout`` [s]."""
    deadline = time.monotonic() + timeout
    while True:
        got = fn()
        if got:
            return got
        assert time.monotonic() < deadline, f"timed out after {timeout:g} s waiting for {what}"
        time.sleep(interval)


@contextlib.contextmanager
def up_lockstep(out: Path, steps: int, seed: int, *extra: str):
    """``cslam up`` of paper-square in lockstep writing to ``out``; yields (proc, run.json).

    stderr is piped (``proc.communicate`` reads it); on exit up, its children and their
    process groups are SIGCONTed and SIGKILLed.
    """
    proc = subprocess.Popen(CLI + ["up", "--scenario", "paper-square", "--seed", str(seed), "--steps", str(steps),
                                   "--pace", "lockstep", "--out", str(out), "--no-plots", "--no-progress",
                                   "--timeout", "120", *extra],
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    pids: list[int] = []
    try:
        run = poll(lambda: (out / "run.json").exists() and json.loads((out / "run.json").read_text()), 20, "run.json")
        pids = list(run["pids"].values())
        yield proc, run
    finally:
        for pid in [proc.pid, *pids]:
            for sig in (signal.SIGCONT, signal.SIGKILL):
                try:
                    os.killpg(pid, sig)
                except (ProcessLookupError, PermissionError):
                    pass
        proc.wait(timeout=10)


def assert_local_maps_equal(out: Path, final_local: dict) -> None:
    """The local maps up wrote (out/maps.npz) equal ``final_local`` (robot -> LocalMap) bit for bit."""
    import numpy as np

    got = np.load(out / "maps.npz")
    for rid, lm in final_local.items():
        assert np.array_equal(got[f"local_{rid}_ids"], lm.ids)
        assert np.array_equal(got[f"local_{rid}_xy"], lm.xy)


@contextlib.contextmanager
def up_client(run: dict, via: str = "r1", timeout: float = 20.0):
    """A client session on robot ``via`` of a ``cslam up`` run (its run.json), opened once it answers."""
    opts = ZenohOptions(mode="client", connect=(run["endpoints"][via],), multicast_scouting=False)
    with contextlib.ExitStack() as stack:
        def try_open():
            try:
                return stack.enter_context(open_session(opts))
            except TransportError:
                return None
        yield poll(try_open, timeout, f"a session on {via}", 0.1)


def status_of(session, run: dict, robot: str) -> Status | None:
    """``robot``'s Status through ``session`` (None if it does not answer within 0.5 s)."""
    got = query(session, keys.status(run["swarm"], robot), Status, timeout=0.5)
    return got[0] if got else None


def trio(path: Path, steps: int, faults: list | None = None, arcs=(0.0, 8.0, 16.0)) -> Path:
    """A scenario JSON of robots close together on the paper-square loop (they share landmarks at once)."""
    robots = []
    for i, arc in enumerate(arcs):
        start, wps = designs.route_from(arc)
        robots.append({"id": f"r{i + 1}", "start": start, "waypoints": wps, "loops": 3})
    sc = {"name": "trio", "landmarks": designs.roadside_landmarks(), "robots": robots, "steps": steps,
          "params": {}}
    if faults:
        sc["faults"] = faults
    path.write_text(json.dumps(sc))
    return path


class Swarm:
    """World + robots as processes. ``common`` are the flags both share (scenario, seed, pace...)."""

    def __init__(self, tmp: Path, common: list[str], robots: list[str], robot_args: list[str] = (),
                 world_args: list[str] = ()) -> None:
        self.tmp, self.common = tmp, list(common) + ["--swarm", f"s{os.getpid()}{free_tcp_port()}",
                                                     "--no-multicast-scouting"]
        self.swarm = self.common[self.common.index("--swarm") + 1]
        ports = DistinctPorts()
        self.world_ep = loopback_endpoint(ports.take())
        self.eps = {r: loopback_endpoint(ports.take()) for r in robots}
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}
        self.robot_args, self.world_args = list(robot_args), list(world_args)
        self._session = None
        self._stack = contextlib.ExitStack()

    def start_world(self, extra: list[str] = ()) -> None:
        self._spawn("world", ["world", *self.common, "-l", self.world_ep, *self.world_args, *extra])

    def start_robot(self, rid: str, extra: list[str] = ()) -> None:
        self._spawn(rid, ["robot", "--id", rid, *self.common, "-l", self.eps[rid], "-e", self.world_ep,
                          *self.robot_args, *extra])

    def _spawn(self, name: str, argv: list[str]) -> None:
        log = self.tmp / f"{name}.log"
        with open(log, "ab") as fh:
            self.procs[name] = subprocess.Popen(CLI + argv, stdin=subprocess.DEVNULL, stdout=fh, stderr=fh,
                                                start_new_session=True)
        self.logs[name] = log

    def session(self, via: str):
        """A client session on robot ``via``'s endpoint (opened once, retried to a deadline)."""
        if self._session is None:
            opts = ZenohOptions(mode="client", connect=(self.eps[via],), multicast_scouting=False)

            def try_open():
                try:
                    return self._stack.enter_context(open_session(opts))
                except Exception:
                    return None
            self._session = poll(try_open, 20, f"a session on {via}", 0.2)
        return self._session

    def status(self, rid: str, via: str) -> Status | None:
        key = keys.world_status(self.swarm) if rid == "world" else keys.status(self.swarm, rid)
        got = query(self.session(via), key, Status, timeout=1.0)
        return got[0] if got else None

    def signal(self, name: str, sig: int) -> float:
        """Send ``sig`` to ``name``'s process group; returns time.monotonic() of the signal."""
        os.killpg(self.procs[name].pid, sig)
        return time.monotonic()

    def log(self, name: str) -> str:
        return self.logs[name].read_text(errors="replace")

    def close(self) -> None:
        self._stack.close()
        for p in self.procs.values():
            for sig in (signal.SIGCONT, signal.SIGKILL):
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(p.pid, sig)
        for p in self.procs.values():
            p.wait(timeout=10)


def test_trio_scenario_and_poll(tmp_path):
    from sim.scenario import load_scenario_file

    sc = load_scenario_file(trio(tmp_path / "t.json", 100))
    assert sc.robot_ids() == ["r1", "r2", "r3"] and sc.steps == 100
    assert poll(lambda: 3, 1, "three") == 3
