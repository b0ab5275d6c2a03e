"""Benchmark: how cslam scales (issue 16 item 4). Prints figures only.

    python bench/scale.py [--parts epoch,fusion,wire,realtime] [--window 60] [--counts 2,4,8,16]
                          [--sites 1|2] [--limit 0.5] [--nice 0] [--map-wire summary|compact]

(a) epoch: ms per FastSLAM 2.0 observation epoch (predict + observe incl. resampling) for
    N = 100, 300, 1000 particles and K = 2, 6, 12 observations, on the mature state of
    ``bench/filter_step.py`` (its harness, vectorised filter only);
(b) fusion: ms per fusion round (mp, tmp) for 2-32 robots and 35-2000 landmarks, on the
    random maps of ``bench/fusion.py`` (100 particles);
(c) wire: bytes per landmark of a MapSummary (``bench/wire_size.py``), and the formula;
(d) realtime: a world and n robots of ``sim.designs.swarm(n)`` at ``--pace realtime`` on
    loopback for ``--window`` seconds each, n growing until a robot lags more than ``--limit``
    s: its status ``lag_s`` (frames received, not yet applied) or how far it is behind the
    realtime schedule (``wall_s - step * dt`` of the world: a starved world falls behind while
    every robot keeps up with it, and status lag alone misses that), measured after every robot
    has caught up with the world once (``start_catch_up_s``: robots load their compiled kernels
    at the first frame and start a few seconds behind); also the CPU the world and the busiest
    robot used; a status round (every second, 1 s to answer) counts for the robots that answered it
    (``samples``: rounds the world answered, ``robot_samples_min``: the fewest answers of any robot,
    ``complete_rounds``: rounds every robot answered); ``--nice N``: the robots run at N nice
    levels below the world;
    ``--sites 2``: the robots on two sites, each behind its ``cslam router`` (world: site 0).
Times are medians, wall and CPU of this process (CPU: what the work costs, wall: what it
takes on a shared machine); every table says the load average while it was measured.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench import filter_step as FS  # noqa: E402
from bench import harness as H  # noqa: E402
from bench import harness_zenoh as HZ  # noqa: E402
from bench.fusion import synthetic_maps, time_rule  # noqa: E402

DT = 0.025  # [s] step of the built-in swarms


def load() -> str:
    """The 1-minute load average and core count, as printed next to every table."""
    return f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs"


def timed_median(fn, budget_s: float = 1.0, least: int = 5) -> tuple[float, float]:
    """(wall, CPU) median ms of ``fn()`` over at least ``least`` runs and about ``budget_s`` s of wall."""
    fn()
    wall, cpu, t_end = [], [], time.perf_counter() + budget_s
    while len(wall) < least or time.perf_counter() < t_end:
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return 1e3 * float(np.median(wall)), 1e3 * float(np.median(cpu))


def bench_epoch(ns=(100, 300, 1000), ks=(2, 6, 12)) -> None:
    """(a) ms per epoch, N x K."""
    from swarm.core import fastslam2
    from swarm.core.params import Params
    from swarm.core.particles import draw_epoch

    p = Params()
    print(f"(a) FastSLAM 2.0 epoch, median wall (CPU) ms, {load()}")
    print(f"{'N':>5}" + "".join(f"{f'K={k}':>16}" for k in ks))
    for n in ns:
        FS.N = n  # filter_step's harness is written for its module-level N
        rng = np.random.default_rng(0)
        ps0, u, true, lms, motion = FS.mature_state(p, rng)
        true = motion.move(true[None], np.array([p.speed, 0.0]), p.dt)[0]
        z_all = FS.observe_true(true, lms, p, rng)
        cells = []
        for k in ks:
            sel = np.linspace(0, FS.LANDMARKS - 1, k).round().astype(int)
            draws = draw_epoch(rng, n)
            cells.append(timed_median(lambda: fastslam2.observe(fastslam2.predict(ps0, u, p.dt, motion, p.Q),
                                                                z_all[sel], sel, 28, p.R, 1.0, draws)))
        print(f"{n:>5}" + "".join(f"{f'{w:.2f} ({c:.2f})':>16}" for w, c in cells), flush=True)


def bench_fusion(robots=(2, 4, 8, 16, 32), landmarks=(35, 200, 2000), rules=("mp", "tmp")) -> None:
    """(b) ms per fusion round, robots x landmarks, per rule."""
    from swarm.core.fusion.rules import RULES, FusionParams

    print(f"\n(b) fusion round (random maps, 100 particles), median wall (CPU) ms, {load()}")
    print(f"{'rule':5} {'robots':>6}" + "".join(f"{f'L={n}':>20}" for n in landmarks))
    rng = np.random.default_rng(0)
    for c in robots:
        maps = {n: synthetic_maps(rng, c, n, 100) for n in landmarks}
        for name in rules:
            cells = [time_rule(RULES[name], maps[n], FusionParams(), 3 if c * n > 5000 else 15) for n in landmarks]
            print(f"{name:5} {c:>6}" + "".join(f"{f'{w:.1f} ({cpu:.1f})':>20}" for w, cpu, *_ in cells), flush=True)


def bench_wire() -> None:
    """(c) bytes per landmark of a MapSummary (and of the compact encodings, if wire_size has them)."""
    from bench.wire_size import bytes_per_landmark

    got = bytes_per_landmark()
    n = got["particles"]
    print(f"\n(c) MapSummary, N={n}: {got['bytes_per_landmark']:.0f} bytes per landmark, fixed part "
          f"{got['overhead_bytes']} bytes (full summary: N*8 + 32 = {n * 8 + 32}; N=300: {300 * 8 + 32}, "
          f"N=1000: {1000 * 8 + 32})")
    for label in ("bytes_per_landmark_end", "bytes_per_landmark_all"):
        if label in got:
            print(f"    {label}: " + ", ".join(f"{k} {v:.0f}" for k, v in got[label].items()))


# ---------------------------------------------------------------- (d) realtime capacity


class SiteSwarm(HZ.Swarm):
    """``HZ.Swarm`` split over ``sites`` sites: site i's robots (round robin) and the world (site 0)
    connect to router i only; the routers connect to each other (``cslam router``)."""

    sites: int = 1

    def start(self) -> SiteSwarm:
        from protocol.transport import loopback_endpoint

        self.router_ep = [loopback_endpoint(self.ports.take()) for _ in range(self.sites)]
        for i, ep in enumerate(self.router_ep):
            others = [x for e in self.router_ep if e != ep for x in ("-e", e)]
            self.nodes[f"router{i}"] = H.spawn(f"router{i}", ["router", "--id", f"S{i}", "--swarm", self.swarm,
                                                              "--no-multicast-scouting", "-l", ep, *others],
                                               self.log_dir)
        self.nodes["world"] = H.spawn("world", ["world", *self.common(), "-l", self.world_ep, "-e", self.router_ep[0],
                                                "--linger", str(self.linger), *self.world_args], self.log_dir)
        for r in self.robots:
            self.start_robot(r)
        return self

    def robot_argv(self, r: str, extra: list[str] = ()) -> list[str]:
        site = self.robots.index(r) % self.sites
        return ["robot", "--id", r, *self.common(), "-l", self.robot_ep[r], "-e", self.router_ep[site],
                *self.robot_args, *extra]


def cpu_seconds(pids: list[int]) -> float:
    """utime + stime [s] of ``pids`` and their descendants (the live ones)."""
    tick, total = os.sysconf("SC_CLK_TCK"), 0
    for pid in set(pids + [d for p in pids for d in H.descendants(p)]):
        try:
            total += sum(int(x) for x in Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[11:13])
        except (OSError, ValueError):
            pass
    return total / tick


def catch_up(c, sw, ids: list[str], within_s: float = 0.1, deadline_s: float = 60.0) -> float | None:
    """Seconds until every robot is within ``within_s`` of the world's step, after the first frame
    (robots load their compiled kernels then and catch up from behind); None past the deadline
    (a swarm that never catches up: the window is measured all the same, well before the world's
    last step, which is 120 s after the window's length). The window is measured after it: the
    target is the steady state, the start-up is its own figure."""
    t0 = time.monotonic()
    while time.monotonic() < t0 + deadline_s:
        sw.check_alive()
        world, robots = c.statuses(timeout=1.0)
        if world is not None and set(robots) >= set(ids):
            if max(world.step - st.step for st in robots.values()) * DT <= within_s:
                return round(time.monotonic() - t0, 1)
        time.sleep(0.5)
    return None


def realtime_run(n: int, window_s: float, sites: int, work: Path, nice: int = 0, wire: str = "summary") -> dict:
    """One realtime run of n robots; lags over the window after every robot stepped."""
    from sim import designs

    sc = designs.swarm(n, steps=int((window_s + 120) / DT))  # room for the start and the catch-up
    path = work / f"swarm{n}.json"
    path.write_text(json.dumps(sc))
    ids = [r["id"] for r in sc["robots"]]
    cls = SiteSwarm if sites > 1 else HZ.Swarm
    sw = cls(work / f"logs{n}", str(path), ids, pace="realtime", linger=2, world_args=["--wait-robots", "600"],
             robot_args=["--nice", str(nice), "--map-wire", wire])
    sw.sites = sites
    lag, behind, world_lag, loads, rounds = [], {r: [] for r in ids}, [], [], 0
    try:
        sw.start()
        with HZ.Client(sw.world_ep, sw.swarm, open_deadline=600) as c:
            sw.wait_running(c, 1, timeout=600)
            caught_up = catch_up(c, sw, ids)
            pids = {name: [node.proc.pid] for name, node in sw.nodes.items()}
            t0, cpu0 = time.monotonic(), {name: cpu_seconds(p) for name, p in pids.items()}
            while time.monotonic() < t0 + window_s:
                sw.check_alive()
                world, robots = c.statuses(timeout=1.0)
                if world is not None:  # a round counts for the robots that answered it
                    wall = float(world.extra.get("wall_s") or 0.0)
                    world_lag.append(wall - world.step * DT)
                    lag += [st.lag_s or 0.0 for st in robots.values()]
                    for r, st in robots.items():
                        behind.setdefault(r, []).append(wall - st.step * DT)
                    rounds += set(robots) >= set(ids)
                loads.append(os.getloadavg()[0])
                time.sleep(1.0)
            span = time.monotonic() - t0
            cores = {name: (cpu_seconds(p) - cpu0[name]) / span for name, p in pids.items()}
    finally:
        sw.close()
    worst = max(lag, default=float("inf"))
    per_robot = [max(b, default=float("inf")) for b in behind.values()]  # inf: a robot that never answered
    return {"robots": n, "sites": sites, "map_wire": wire, "samples": len(world_lag), "complete_rounds": rounds,
            "robot_samples_min": min(len(b) for b in behind.values()), "lag_max_s": round(worst, 3),
            "lag_p95_s": round(float(np.percentile(lag, 95)), 3) if lag else None,
            "start_catch_up_s": caught_up,
            "behind_schedule_max_s": round(max(per_robot), 3),
            "world_behind_max_s": round(max(world_lag, default=float("inf")), 3),
            "swarm_cpu_cores": round(sum(cores.values()), 2), "world_cpu_cores": round(cores["world"], 2),
            "busiest_robot_cpu_cores": round(max(v for k, v in cores.items() if k in ids), 2),
            "load_avg": round(float(np.mean(loads)), 1) if loads else None}


def bench_realtime(counts: list[int], window_s: float, sites: int, limit_s: float, nice: int, wire: str) -> None:
    """(d) grow the swarm until a robot's lag passes ``limit_s``."""
    import tempfile

    print(f"\n(d) realtime swarms, {window_s:g} s each, {sites} site(s), robots --nice {nice}, {load()} before")
    work = Path(tempfile.mkdtemp(prefix="cslam-scale-"))
    for n in counts:
        got = realtime_run(n, window_s, sites, work, nice, wire)
        print(json.dumps(got), flush=True)
        if max(got["lag_max_s"], got["behind_schedule_max_s"]) > limit_s:
            print(f"    {n} robots: a robot lags more than {limit_s:g} s (its status lag_s, or behind the realtime "
                  f"schedule), stopping (logs in {work})")
            return
    print(f"    every count kept its lag under {limit_s:g} s (logs in {work})")


def main(argv: list[str] | None = None) -> None:
    """Parse the command line and run the chosen parts."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parts", default="epoch,fusion,wire,realtime")
    ap.add_argument("--window", type=float, default=60.0, help="(d) seconds measured per swarm size")
    ap.add_argument("--counts", default="2,4,6,8,12,16,24,32", help="(d) robot counts, in order")
    ap.add_argument("--sites", type=int, default=1, help="(d) sites, each behind its own router")
    ap.add_argument("--limit", type=float, default=0.5, help="(d) lag [s] that ends the sweep")
    ap.add_argument("--nice", type=int, default=0, help="(d) the robots' --nice (the world keeps its priority)")
    ap.add_argument("--map-wire", default="summary", choices=("summary", "compact"), help="(d) the robots' --map-wire")
    args = ap.parse_args(argv)
    parts = args.parts.split(",")
    for name, part in (("epoch", bench_epoch), ("fusion", bench_fusion), ("wire", bench_wire)):
        if name in parts:
            part()
    if "realtime" in parts:
        bench_realtime([int(x) for x in args.counts.split(",")], args.window, args.sites, args.limit, args.nice,
                       args.map_wire)


if __name__ == "__main__":
    main()
