"""Swarm benchmarks (issue 4 targets) and the process harness the swarm tests share.

Run from the repo root: ``python bench/swarm_service.py [--only a,b,c,d,e] [--quick]``.

(a) map-publish -> peer-fused latency, p50/p99. Method (from outside, no node
    instrumentation): a client session connected to the world subscribes to
    ``map/*`` and ``fused/*`` and stamps every sample with its own monotonic clock
    on arrival. For robot A's MapSummary of step s (arrival time tA) and each peer B,
    the latency is the arrival time of B's first FusedMap with step >= s, arriving
    after tA and listing A among its robots, minus tA. Both samples travel
    robot -> world -> client, so the relay hop roughly cancels; the number is the
    time from "A's map is on the wire" to "B has published a fusion that can include it".
    In lockstep B's round at step s waits for A's map of step s, so it includes it
    exactly; at a pace factor it is the first fusion that could have included it.
(b) bytes per MapSummary per landmark: real summaries from the core
    (``FastSLAM2.summary`` after running the paper-square frames in process,
    N=100 particles) encoded with ``protocol.codec.encode``; the fixed overhead
    (an L=0 summary) is reported separately.
(c) world steps per second in lockstep with 2 (paper-square) and 8 (swarm-8) robots,
    ``cslam up --pace lockstep --steps 400``: steps / the world's own publishing time
    ("published N of N steps in X s" in logs/world.log), and up's wall time.
(d) wall time of a cold ``cslam status --json -e <world endpoint>`` against a running
    swarm (a fresh process each time, Python start included), target < 2 s.
(e) swarm-8 at ``--pace realtime``: every robot's ``Status.lag_s`` sampled every
    0.25 s over the run (target < 0.5 s of sim time), max and p95, plus how far the
    world itself fell behind the wall clock (world wall_s - step * dt).

The harness (``Swarm``, ``Client``, ``spawn``, ``cold_status``...) starts ``cslam world``
and ``cslam robot`` as subprocesses with explicit tcp endpoints and multicast off,
optionally inside a network namespace (``ip netns exec``), and kills them in ``close``.
``python bench/swarm_service.py monitor --connect EP --swarm S`` prints JSON lines of
maps/fused maps/status seen through EP (used inside namespaces by the partition test).
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import queue
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

CLI = [sys.executable, "-m", "swarm.cli.main"]
LEASE_MS = 2000


# ---------------------------------------------------------------- processes


def descendants(pid: int) -> list[int]:
    """Every live descendant of ``pid`` (via /proc), children first."""
    parents: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            parents.setdefault(ppid, []).append(int(d.name))
    out, todo = [], [pid]
    while todo:
        kids = parents.get(todo.pop(), [])
        out += kids
        todo += kids
    return out


def cmdline(pid: int) -> list[str]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")
    except OSError:
        return []


def vm_kb(pid: int, field_name: str = "VmHWM") -> int | None:
    """A /proc/<pid>/status memory field in kB (VmHWM = peak RSS), None if gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(field_name + ":"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return None


@dataclass
class Node:
    """One cslam subprocess with its log file."""

    name: str
    proc: subprocess.Popen
    log: Path
    argv: list[str]
    netns: str | None = None

    def alive(self) -> bool:
        return self.proc.poll() is None

    def text(self) -> str:
        try:
            return self.log.read_text(errors="replace")
        except OSError:
            return ""

    def kill(self, sig: int = signal.SIGKILL) -> None:
        for pid in [self.proc.pid] + descendants(self.proc.pid):
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.kill(pid, sig)


def spawn(name: str, argv: list[str], log_dir: Path, netns: str | None = None,
          append: bool = False) -> Node:
    """Start ``python -m swarm.cli.main *argv`` (in ``netns`` if given), output to log_dir/name.log."""
    log_dir.mkdir(parents=True, exist_ok=True)
    log = log_dir / f"{name}.log"
    cmd = CLI + argv
    if netns is not None:
        cmd = ["ip", "netns", "exec", netns] + cmd
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    with open(log, "ab" if append else "wb") as fh:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=fh, stderr=subprocess.STDOUT,
                                cwd=str(REPO), env=env)
    return Node(name, proc, log, argv, netns)


def kill_all(nodes: list[Node]) -> None:
    for n in nodes:
        n.kill()
    for n in nodes:
        with contextlib.suppress(Exception):
            n.proc.wait(timeout=10)


def poll(cond, timeout: float, what: str, interval: float = 0.1, check=None):
    """Call ``cond()`` until it returns a truthy value (returned) or raise TimeoutError."""
    deadline = time.monotonic() + timeout
    while True:
        if check is not None:
            check()
        got = cond()
        if got:
            return got
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(interval)


def scenario_file(path: Path, base: str = "swarm-8", robots: int | None = None,
                  steps: int | None = None) -> Path:
    """Write a JSON scenario: built-in ``base`` with its first ``robots`` robots."""
    from sim.builtins import builtin_dict

    sc = builtin_dict(base)
    if robots is not None:
        sc["robots"] = sc["robots"][:robots]
        kept = {r["id"] for r in sc["robots"]}
        if sc.get("faults"):
            sc["faults"] = [f for f in sc["faults"] if f.get("robot") in kept]
    if steps is not None:
        sc["steps"] = steps
    path.write_text(json.dumps(sc))
    return path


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


def cold_status(endpoint: str, swarm: str, timeout: float = 2.0, netns: str | None = None):
    """Run ``cslam status --json`` as a fresh process; (doc or None, wall seconds, returncode)."""
    cmd = CLI + ["status", "--json", "--swarm", swarm, "--timeout", str(timeout), "-e", endpoint]
    if netns is not None:
        cmd = ["ip", "netns", "exec", netns] + cmd
    t0 = time.monotonic()
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout + 30, cwd=str(REPO))
    wall = time.monotonic() - t0
    try:
        doc = json.loads(p.stdout)
    except ValueError:
        doc = None
    return doc, wall, p.returncode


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
        from protocol.transport import free_tcp_port, loopback_endpoint

        self.world_ep = loopback_endpoint(free_tcp_port())
        self.robot_ep = {r: loopback_endpoint(free_tcp_port()) for r in self.robots}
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


def world_publish_time(log_text: str) -> float | None:
    """Seconds from the world's 'published N of N steps in X s' log line."""
    m = re.search(r"published (\d+) of (\d+) steps in ([0-9.]+) s", log_text)
    return float(m.group(3)) if m else None


def fused_errors(results: dict, truth_landmarks: np.ndarray) -> dict:
    """{method: {robot: mean error [m] of the final fused map}} from RobotResults."""
    from swarm.metrics import map_errors
    from swarm.node.record import unpack_result

    out: dict = {}
    for rid, res in results.items():
        for method, f in unpack_result(res)["final_fused"].items():
            out.setdefault(method, {})[rid] = map_errors(f.ids, f.positions, truth_landmarks)
    return out


# ---------------------------------------------------------------- (b) bytes per landmark


def bytes_per_landmark(particles: int = 100, steps: int = 1500) -> dict:
    """Encode real MapSummaries of the core's filter (paper-square r1) at several steps."""
    import dataclasses

    from protocol.codec import encode
    from protocol.messages import MapSummary
    from sim.builtins import resolve
    from sim.world import World, filter_rng
    from swarm.filter import FastSLAM2

    sc = resolve("paper-square")
    sc = dataclasses.replace(sc, steps=steps)
    if getattr(sc.params, "particles", particles) != particles:
        with contextlib.suppress(Exception):
            sc = dataclasses.replace(sc, params=sc.params.replace(particles=particles).validate())
    world = World(sc, 1)
    spec = sc.robots[0]
    filt = FastSLAM2(sc.params, spec.start, filter_rng(1, 0), capacity=len(sc.landmarks))
    rows = []
    while not world.done():
        frames = world.advance()
        filt.step(frames[spec.id])
        k = world.step
        if k % 100 == 0:
            m = filt.summary(spec.id)
            msg = MapSummary(robot=spec.id, step=k, seq=k, t=k * sc.params.dt,
                             pose=np.asarray(filt.pose_estimate(), np.float64),
                             weights=np.asarray(m.weights, np.float64), ids=np.asarray(m.ids, np.int64),
                             first_seen=np.asarray(m.first_seen, np.int64),
                             positions=np.ascontiguousarray(m.positions, np.float32),
                             covariances=np.ascontiguousarray(m.covariances, np.float32))
            rows.append((len(m.ids), len(encode(msg)), len(m.weights)))
    n = rows[-1][2]
    empty = MapSummary(robot=spec.id, step=1, seq=1, t=0.0, pose=np.zeros(3), weights=np.full(n, 1.0 / n),
                       ids=np.zeros(0, np.int64), first_seen=np.zeros(0, np.int64),
                       positions=np.zeros((0, n, 2), np.float32), covariances=np.zeros((0, 2, 2), np.float32))
    base = len(encode(empty))
    per = [(b - base) / L for L, b, _ in rows if L > 0]
    return {"particles": n, "overhead_bytes": base, "samples": rows,
            "bytes_per_landmark": float(np.median(per)) if per else None,
            "theory": n * 2 * 4 + 4 * 4 + 8 + 8}


# ---------------------------------------------------------------- (a) latency


def latency(workdir: Path, pace: str = "5", steps: int = 2000, scenario: str = "paper-square",
            robots: list[str] | None = None) -> dict:
    from protocol.codec import decode
    from protocol.messages import FusedMap, MapSummary

    robots = robots or ["r1", "r2"]
    sw = Swarm(workdir / f"lat_{pace}", scenario, robots, pace=pace, steps=steps, linger=3)
    q: queue.Queue = queue.Queue()
    maps: list[tuple[float, str, int]] = []
    fused: list[tuple[float, str, int, list[str]]] = []
    try:
        sw.start()
        with sw.client() as c:
            from protocol import keys
            c.subscribe(keys.map_all(sw.swarm), q, "map")
            c.subscribe(keys.fused_all(sw.swarm), q, "fused")
            sw.wait_done(c, timeout=steps * 0.025 / (float(pace) if pace not in ("lockstep", "realtime")
                                                      else 1.0) + 120)
            time.sleep(0.5)
            while True:
                try:
                    tag, t, key, payload = q.get_nowait()
                except queue.Empty:
                    break
                if tag == "map":
                    m = decode(payload, MapSummary)
                    maps.append((t, m.robot, m.step))
                else:
                    f = decode(payload, FusedMap)
                    if f.method == "mp":
                        fused.append((t, f.robot, f.step, list(f.robots)))
    finally:
        sw.close()
    lat = []
    for tA, a, s in maps:
        for b in robots:
            if b == a:
                continue
            cand = [tf for tf, rb, sf, rs in fused if rb == b and sf >= s and tf >= tA and a in rs]
            if cand:
                lat.append(min(cand) - tA)
    lat_ms = np.array(lat) * 1e3
    return {"pace": pace, "pairs": len(lat), "maps": len(maps), "fused": len(fused),
            "p50_ms": float(np.percentile(lat_ms, 50)) if len(lat) else None,
            "p99_ms": float(np.percentile(lat_ms, 99)) if len(lat) else None,
            "max_ms": float(lat_ms.max()) if len(lat) else None}


# ---------------------------------------------------------------- (c) lockstep throughput


def lockstep_rate(workdir: Path, scenario: str, steps: int = 400) -> dict:
    out = workdir / f"up_{scenario}"
    t0 = time.monotonic()
    p = subprocess.run(CLI + ["up", "--scenario", scenario, "--pace", "lockstep", "--steps", str(steps),
                              "--out", str(out), "--no-plots", "--no-progress", "--timeout", "300"],
                       capture_output=True, text=True, cwd=str(REPO), timeout=400)
    wall = time.monotonic() - t0
    pub = world_publish_time((out / "logs" / "world.log").read_text()) if p.returncode == 0 else None
    return {"scenario": scenario, "steps": steps, "rc": p.returncode, "up_wall_s": round(wall, 2),
            "world_s": pub, "steps_per_s": round(steps / pub, 1) if pub else None,
            "err": p.stderr[-500:] if p.returncode else ""}


# ---------------------------------------------------------------- (d) + (e) realtime swarm-8


def realtime_lag(workdir: Path, steps: int = 1200, pace: str = "realtime", scenario: str = "swarm-8",
                 status_samples: int = 5, interval: float = 0.25) -> dict:
    """Run ``scenario`` at ``pace``; sample every robot's lag; time cold `cslam status` calls."""
    from sim.builtins import resolve

    ids = resolve(scenario).robot_ids()
    dt = resolve(scenario).params.dt
    sw = Swarm(workdir / f"rt_{scenario}_{pace}", scenario, ids, pace=pace, steps=steps, linger=3)
    lags: dict[str, list[float]] = {r: [] for r in ids}
    world_behind: list[float] = []
    cold: list[float] = []
    cold_ok = 0
    try:
        sw.start()
        with sw.client() as c:
            sw.wait_running(c, 1, timeout=60)
            t_next_cold = time.monotonic() + 2.0
            while True:
                sw.check_alive()
                world, robots = c.statuses(timeout=1.0)
                for r, st in robots.items():
                    if st.lag_s is not None and not st.extra.get("done"):
                        lags[r].append(st.lag_s)
                if world is not None and world.extra.get("wall_s") and not world.extra.get("done"):
                    world_behind.append(float(world.extra["wall_s"]) - world.step * dt)
                if len(cold) < status_samples and time.monotonic() > t_next_cold:
                    doc, wall, rc = cold_status(sw.world_ep, sw.swarm)
                    cold.append(wall)
                    cold_ok += int(rc == 0 and doc is not None and
                                   sum(1 for r in doc["robots"] if r["answered"]) == len(ids))
                    t_next_cold = time.monotonic() + 1.0
                if world is not None and world.extra.get("done") and \
                        all(robots.get(r) is not None and robots[r].extra.get("done") for r in ids):
                    break
                time.sleep(interval)
    finally:
        sw.close()
    allv = np.array([v for vs in lags.values() for v in vs]) if any(lags.values()) else np.zeros(1)
    per = {r: {"max": round(max(v), 3), "p95": round(float(np.percentile(v, 95)), 3), "n": len(v)}
           for r, v in lags.items() if v}
    return {"scenario": scenario, "pace": pace, "steps": steps, "lag_max_s": round(float(allv.max()), 3),
            "lag_p95_s": round(float(np.percentile(allv, 95)), 3), "per_robot": per,
            "world_behind_wall_max_s": round(max(world_behind), 3) if world_behind else None,
            "cold_status_s": [round(x, 3) for x in cold], "cold_status_complete": f"{cold_ok}/{len(cold)}"}


# ---------------------------------------------------------------- monitor (used in namespaces)


def monitor(endpoint: str, swarm: str, interval: float, seconds: float) -> None:
    """Print JSON lines: fused maps (mp), maps and status samples seen through ``endpoint``."""
    from protocol import keys
    from protocol.codec import decode
    from protocol.errors import ProtocolError
    from protocol.messages import FusedMap, MapSummary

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
                        f = decode(payload, FusedMap)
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


# ---------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd")
    m = sub.add_parser("monitor")
    m.add_argument("--connect", required=True)
    m.add_argument("--swarm", required=True)
    m.add_argument("--interval", type=float, default=0.5)
    m.add_argument("--seconds", type=float, default=600)
    ap.add_argument("--only", default="a,b,c,d,e", help="comma-separated parts (default all)")
    ap.add_argument("--quick", action="store_true", help="shorter runs")
    ap.add_argument("--json", action="store_true", help="print one JSON document at the end")
    args = ap.parse_args(argv)
    if args.cmd == "monitor":
        monitor(args.connect, args.swarm, args.interval, args.seconds)
        return 0
    only = set(args.only.split(","))
    doc: dict = {}
    with tempfile.TemporaryDirectory(prefix="cslam-bench-") as tmp:
        work = Path(tmp)
        if "b" in only:
            doc["b"] = r = bytes_per_landmark()
            print(f"(b) MapSummary N={r['particles']}: {r['bytes_per_landmark']:.1f} bytes/landmark "
                  f"(+{r['overhead_bytes']} bytes fixed; float32 xy per particle alone = "
                  f"{r['particles'] * 8}); samples (L, bytes): {[(L, b) for L, b, _ in r['samples'][::3]]}",
                  flush=True)
        if "a" in only:
            doc["a"] = []
            for pace, steps in (("lockstep", 1200 if args.quick else 2000), ("5", 1200 if args.quick else 2000)):
                r = latency(work, pace, steps)
                doc["a"].append(r)
                print(f"(a) map->peer fused latency, paper-square pace {pace}, {r['pairs']} pairs: "
                      f"p50 {r['p50_ms']:.1f} ms, p99 {r['p99_ms']:.1f} ms, max {r['max_ms']:.1f} ms", flush=True)
        if "c" in only:
            doc["c"] = []
            for sc in ("paper-square", "swarm-8"):
                r = lockstep_rate(work, sc, 400)
                doc["c"].append(r)
                print(f"(c) lockstep {sc} 400 steps: {r['steps_per_s']} world steps/s "
                      f"(world {r['world_s']} s, up wall {r['up_wall_s']} s, rc {r['rc']}) {r['err']}", flush=True)
        if "d" in only or "e" in only:
            steps = 600 if args.quick else 2400
            doc["e"] = r = realtime_lag(work, steps)
            print(f"(d) cold `cslam status --json` against running swarm-8: {r['cold_status_s']} s "
                  f"(complete answers {r['cold_status_complete']}; target < 2 s)", flush=True)
            print(f"(e) swarm-8 realtime {steps} steps: lag max {r['lag_max_s']} s, p95 {r['lag_p95_s']} s "
                  f"(target < 0.5 s); world behind wall clock max {r['world_behind_wall_max_s']} s", flush=True)
            print(f"    per robot: {r['per_robot']}", flush=True)
    if args.json:
        print(json.dumps(doc, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
