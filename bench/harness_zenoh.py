"""Zenoh side of the swarm harness: a client session, a loopback swarm launcher, a monitor.

``Client`` is an in-process Zenoh client session on one endpoint (status queries,
subscriptions, results). ``Swarm`` starts a world and robots as subprocesses with explicit
tcp endpoints and multicast off (via ``bench.harness.spawn``) and kills them in ``close``.
``monitor`` prints JSON lines of maps/fused maps/status seen through an endpoint; it is run
as ``python bench/swarm_service.py monitor --connect EP --swarm S`` (used inside network
namespaces by the partition test).
"""
from __future__ import annotations

import contextlib
import json
import os
import queue
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from bench.harness import LEASE_MS, Node, kill_all, poll, spawn

# ---------------------------------------------------------------- client session


class Client:
    """An in-process Zenoh client session on one endpoint, with helpers to read the swarm."""

    def __init__(self, endpoint: str, swarm: str, open_deadline: float = 60.0) -> None:
        from protocol.transport import TransportError, ZenohOptions, open_session

        self.swarm = swarm
        opts = ZenohOptions(mode="client", connect=(endpoint,), multicast_scouting=False,
                            lease_ms=LEASE_MS)
        deadline = time.monotonic() + open_deadline
        while True:
            self._cm = open_session(opts)
            try:
                self.session = self._cm.__enter__()
                break
            except TransportError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        self._decl: list = []

    def close(self) -> None:
        for d in reversed(self._decl):
            with contextlib.suppress(Exception):
                d.undeclare()
        self._cm.__exit__(None, None, None)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def statuses(self, timeout: float = 1.0):
        """(world Status | None, {robot: Status}) from one status/** query."""
        from protocol import keys
        from protocol.messages import Status
        from swarm.node.collect import query

        world, robots = None, {}
        for st in query(self.session, keys.status_all(self.swarm), Status, timeout=timeout):
            if st.role == "world":
                world = st
            elif st.id not in robots or st.step >= robots[st.id].step:
                robots[st.id] = st
        return world, robots

    def subscribe(self, key: str, out: queue.Queue, tag: str) -> None:
        """Every sample on ``key`` goes to ``out`` as (tag, monotonic time, key, payload)."""
        sub = self.session.declare_subscriber(
            key, lambda s: out.put((tag, time.monotonic(), str(s.key_expr), s.payload.to_bytes())))
        self._decl.append(sub)

    def results(self, timeout: float = 5.0) -> dict:
        from protocol.results import RobotResult, result_all
        from swarm.node.collect import query

        return {r.robot: r for r in query(self.session, result_all(self.swarm), RobotResult, timeout=timeout)}


# ---------------------------------------------------------------- swarm launcher


@dataclass
class Swarm:
    """World + robots on loopback with explicit free ports (multicast off).

    Each robot listens on its own port and connects to the world (gossip completes the
    mesh), as ``cslam up`` does. ``close()`` kills everything that is still running.
    """

    log_dir: Path
    scenario: str
    robots: list[str]
    seed: int = 1
    pace: str = "lockstep"
    steps: int | None = None
    swarm: str = field(default_factory=lambda: f"b{os.getpid()}x{int(time.time() * 1000) % 100000}")
    linger: float = 5.0
    robot_args: list[str] = field(default_factory=list)
    world_args: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        from protocol.transport import DistinctPorts, loopback_endpoint

        self.ports = DistinctPorts()  # also the routers' of bench/scale.py's SiteSwarm
        self.world_ep = loopback_endpoint(self.ports.take())
        self.robot_ep = {r: loopback_endpoint(self.ports.take()) for r in self.robots}
        self.nodes: dict[str, Node] = {}
        self.dead: list[Node] = []  # killed/replaced nodes (kept for their exit codes and logs)

    def common(self) -> list[str]:
        out = ["--scenario", self.scenario, "--seed", str(self.seed), "--swarm", self.swarm,
               "--pace", self.pace, "--no-multicast-scouting", "--lease-ms", str(LEASE_MS)]
        return out + (["--steps", str(self.steps)] if self.steps is not None else [])

    def start(self) -> Swarm:
        self.nodes["world"] = spawn("world", ["world", *self.common(), "-l", self.world_ep,
                                              "--linger", str(self.linger), *self.world_args], self.log_dir)
        for r in self.robots:
            self.start_robot(r)
        return self

    def robot_argv(self, r: str, extra: list[str] = ()) -> list[str]:
        return ["robot", "--id", r, *self.common(), "-l", self.robot_ep[r], "-e", self.world_ep,
                *self.robot_args, *extra]

    def start_robot(self, r: str, extra: list[str] = (), append: bool = False) -> Node:
        node = spawn(r, self.robot_argv(r, list(extra)), self.log_dir, append=append)
        self.nodes[r] = node
        return node

    def check_alive(self) -> None:
        for n in self.nodes.values():
            if not n.alive():
                raise RuntimeError(f"{n.name} exited with {n.proc.returncode}:\n{n.text()[-3000:]}")

    def client(self) -> Client:
        return Client(self.world_ep, self.swarm)

    def wait_running(self, c: Client, min_step: int = 1, timeout: float = 40.0) -> None:
        def ok():
            world, robots = c.statuses()
            return world is not None and set(robots) >= set(self.robots) and \
                all(robots[r].step >= min_step for r in self.robots)
        poll(ok, timeout, f"every robot at step >= {min_step}", 0.1, self.check_alive)

    def wait_done(self, c: Client, timeout: float) -> dict:
        """Poll until the world and every robot report done; returns the robots' Status."""
        last: dict = {}

        def ok():
            nonlocal last
            world, robots = c.statuses()
            last = robots
            return world is not None and world.extra.get("done") and set(robots) >= set(self.robots) \
                and all(robots[r].extra.get("done") for r in self.robots)
        poll(ok, timeout, "the run to finish", 0.2, self.check_alive)
        return last

    def wait_exit(self, timeout: float) -> dict[str, int | None]:
        deadline = time.monotonic() + timeout
        codes = {}
        for name, n in self.nodes.items():
            try:
                codes[name] = n.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                codes[name] = None
        return codes

    def logs(self) -> dict[str, str]:
        return {n.name: n.text() for n in list(self.nodes.values())}

    def close(self) -> None:
        kill_all(list(self.nodes.values()) + self.dead)


# ---------------------------------------------------------------- monitor (used in namespaces)


def monitor(endpoint: str, swarm: str, interval: float, seconds: float) -> None:
    """Print JSON lines: fused maps (mp), maps and status samples seen through ``endpoint``."""
    from protocol import keys
    from protocol.codec import decode
    from protocol.errors import ProtocolError
    from protocol.messages import FusedMapMessage, MapSummary

    q: queue.Queue = queue.Queue()
    out = sys.stdout
    t_end = time.monotonic() + seconds
    with Client(endpoint, swarm) as c:
        c.subscribe(keys.fused_all(swarm), q, "fused")
        c.subscribe(keys.map_all(swarm), q, "map")
        print(json.dumps({"type": "ready"}), file=out, flush=True)
        t_next = 0.0
        while time.monotonic() < t_end:
            try:
                tag, t, key, payload = q.get(timeout=0.05)
                try:
                    if tag == "fused":
                        f = decode(payload, FusedMapMessage)
                        print(json.dumps({"type": "fused", "t": t, "robot": f.robot, "step": f.step,
                                          "method": f.method, "robots": list(f.robots),
                                          "ids": f.ids.tolist(), "xy": f.positions.tolist()}), file=out, flush=True)
                    else:
                        m = decode(payload, MapSummary)
                        print(json.dumps({"type": "map", "t": t, "robot": m.robot, "step": m.step,
                                          "seq": m.seq}), file=out, flush=True)
                except ProtocolError:
                    pass
            except queue.Empty:
                pass
            if time.monotonic() >= t_next:
                t_next = time.monotonic() + interval
                world, robots = c.statuses(timeout=0.5)
                print(json.dumps({"type": "status", "t": time.monotonic(),
                                  "world": None if world is None else world.step,
                                  "robots": {r: {"step": s.step, "peers_alive": list(s.peers_alive),
                                                 "rounds": s.extra.get("fusion_rounds"),
                                                 "rejected": dict(s.rejected)}
                                             for r, s in robots.items()}}), file=out, flush=True)
