"""Soak benchmark (issue 5 item 9): a long paced swarm with robot kills/resumes and a rogue.

``python bench/soak.py [--minutes 10] [--robots 8] [--pace 5] [--kill-every 60]``

- world + N robots of swarm-8 on loopback (explicit ports, multicast off), ``--pace``
  times real time, steps = minutes * 60 s / dt * pace (the world publishes for ``minutes``);
- every ``--kill-every`` seconds one robot (round robin) is SIGKILLed and started again
  with ``cslam robot --state-dir DIR --resume`` (each robot checkpoints to its own DIR
  every ``--checkpoint-every`` steps); if the robot CLI has no ``--resume`` it is
  restarted from scratch and the report says so;
- a rogue peer sprays bad payloads (random bytes, truncated real maps, wrong versions)
  on map/* and frames/* at ``--rogue-rate`` messages per second;
- peak RSS per process from /proc/<pid>/status VmHWM (sampled every second, per process
  incarnation), restarts, rejected messages (sum of the robots' Status.rejected over every
  incarnation), and whether anything was lost: after the world's last step every robot
  must reach the world's step (frames are applied strictly in order, so reaching it means
  no gap), waited for at most ``--catch-up`` seconds; each robot's lag is reported.
"""
from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench import harness as H  # noqa: E402
from bench import harness_zenoh as HZ  # noqa: E402


def has_resume() -> bool:
    p = subprocess.run(H.CLI + ["robot", "--help"], capture_output=True, text=True, cwd=str(H.REPO))
    return "--resume" in p.stdout


class Sprayer(threading.Thread):
    def __init__(self, endpoint: str, swarm: str, robots: list[str], rate: float) -> None:
        super().__init__(daemon=True)
        self.endpoint, self.swarm, self.robots, self.rate = endpoint, swarm, robots, rate
        self.stop = threading.Event()
        self.sent = 0

    def run(self) -> None:
        import msgpack
        import zenoh

        from protocol import keys
        from protocol.transport import ZenohOptions, open_session

        rng = np.random.default_rng(7)
        real: dict[str, bytes] = {}
        with open_session(ZenohOptions(connect=(self.endpoint,), multicast_scouting=False)) as s:
            s.declare_subscriber(keys.map_all(self.swarm), lambda x: real.__setitem__(
                str(x.key_expr), x.payload.to_bytes()))
            targets = [keys.map_summary(self.swarm, r) for r in self.robots + ["r99"]] + \
                      [keys.frames(self.swarm, r) for r in self.robots]
            t_next = time.monotonic()
            while not self.stop.is_set():
                key = targets[int(rng.integers(len(targets)))]
                sample = real.get(key) or next(iter(real.values()), b"\x80")
                choice = int(rng.integers(3))
                if choice == 0:
                    payload = rng.bytes(int(rng.integers(1, 300)))
                elif choice == 1:
                    payload = sample[: max(1, int(rng.integers(len(sample))))]
                else:
                    try:
                        top = msgpack.unpackb(sample, raw=False)
                        top["v"] = 999
                        payload = msgpack.packb(top, use_bin_type=True)
                    except Exception:
                        payload = b"\xc1"
                s.put(key, payload, congestion_control=zenoh.CongestionControl.DROP)
                self.sent += 1
                t_next += 1.0 / self.rate
                time.sleep(max(0.0, t_next - time.monotonic()))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--robots", type=int, default=8)
    ap.add_argument("--pace", default="5")
    ap.add_argument("--kill-every", type=float, default=60.0, help="seconds between robot kills")
    ap.add_argument("--checkpoint-every", type=int, default=100)
    ap.add_argument("--rogue-rate", type=float, default=50.0, help="bad messages per second")
    ap.add_argument("--catch-up", type=float, default=180.0, help="seconds to wait for the robots after the world")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--keep", default=None, help="keep logs/state in this directory")
    args = ap.parse_args(argv)

    from sim.builtins import resolve

    dt = resolve("swarm-8").params.dt
    steps = int(round(args.minutes * 60 / dt * float(args.pace)))
    resume = has_resume()
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="cslam-soak-"))
    work.mkdir(parents=True, exist_ok=True)
    sc = H.scenario_file(work / "soak.json", "swarm-8", robots=args.robots, steps=steps)
    ids = [f"r{i + 1}" for i in range(args.robots)]
    sw = HZ.Swarm(work / "logs", str(sc), ids, seed=args.seed, pace=args.pace, linger=args.catch_up,
                 world_args=["--wait-robots", "60"])
    state = {r: work / "state" / r for r in ids}
    extra = {r: (["--state-dir", str(state[r]), "--checkpoint-every", str(args.checkpoint_every)]
                 if resume else []) for r in ids}
    peak: dict[str, int] = {}
    rejected_done: dict[str, int] = {r: 0 for r in ids}  # of killed incarnations
    last_rej: dict[str, int] = {r: 0 for r in ids}
    restarts: list[dict] = []
    lags: dict[str, list[float]] = {r: [] for r in ids}
    sprayer = None
    print(f"soak: {args.robots} robots, pace {args.pace}, {steps} steps ({args.minutes:g} min), "
          f"kill every {args.kill_every:g} s, resume={'yes' if resume else 'NO (cslam robot has no --resume)'}; "
          f"work dir {work}", flush=True)
    t0 = time.monotonic()
    try:
        sw.nodes["world"] = H.spawn("world", ["world", *sw.common(), "-l", sw.world_ep, "--linger",
                                              str(args.catch_up + 60), *sw.world_args], sw.log_dir)
        for r in ids:
            sw.start_robot(r, extra[r])
        seen: dict = {}
        with sw.client() as c:
            sw.wait_running(c, 1, timeout=90)
            sprayer = Sprayer(sw.world_ep, sw.swarm, ids, args.rogue_rate)
            sprayer.start()
            t_kill = time.monotonic() + args.kill_every
            victim = 0
            world_done_at = None
            last_world = None
            last_print = 0.0
            while True:
                for name, n in sw.nodes.items():
                    hwm = H.vm_kb(n.proc.pid)
                    if hwm:
                        key = f"{name}#{n.proc.pid}"
                        peak[key] = max(peak.get(key, 0), hwm)
                world, robots = c.statuses(timeout=1.0)
                world = world if world is not None else last_world  # it may leave (linger over)
                last_world = world
                seen.update(robots)
                robots = dict(seen)  # a robot that finished and exited keeps its last status
                for r, st in robots.items():
                    last_rej[r] = sum(st.rejected.values())
                    if st.lag_s is not None:
                        lags[r].append(st.lag_s)
                if world is not None and world.extra.get("done") and world_done_at is None:
                    world_done_at = time.monotonic()
                    sprayer.stop.set()
                done = world_done_at is not None and all(
                    robots.get(r) is not None and robots[r].step >= world.step and robots[r].extra.get("done")
                    for r in ids)
                if done or (world_done_at is not None and time.monotonic() - world_done_at > args.catch_up):
                    final_world, final = world, robots
                    break
                if world_done_at is None and time.monotonic() > t_kill:
                    r = ids[victim % len(ids)]
                    victim += 1
                    old = sw.nodes[r]
                    st = robots.get(r)
                    rejected_done[r] += last_rej[r]
                    last_rej[r] = 0
                    old.kill(signal.SIGKILL)
                    old.proc.wait(timeout=10)
                    sw.dead.append(old)
                    sw.start_robot(r, extra[r] + (["--resume"] if resume else []), append=True)
                    restarts.append({"robot": r, "at_step": st.step if st else None,
                                     "world_step": world.step if world else None})
                    t_kill = time.monotonic() + args.kill_every
                if time.monotonic() - last_print > 10:
                    last_print = time.monotonic()
                    print(f"  t={time.monotonic() - t0:5.0f} s world {world.step if world else '-'}/{steps} "
                          f"robots {[robots[r].step if r in robots else None for r in ids]}", flush=True)
                for name, n in sw.nodes.items():
                    if not n.alive() and name != "world" and n.proc.returncode != 0:
                        raise RuntimeError(f"{name} exited {n.proc.returncode}:\n{n.text()[-2000:]}")
                time.sleep(1.0)
    finally:
        if sprayer is not None:
            sprayer.stop.set()
        sw.close()
    total_rej = sum(rejected_done[r] + last_rej[r] for r in ids)
    lost = {r: (final[r].step if r in final else None) for r in ids
            if r not in final or final[r].step < final_world.step}
    tracebacks = [n.name for n in list(sw.nodes.values()) + sw.dead if "Traceback" in n.text()]
    report = {
        "robots": args.robots, "pace": args.pace, "steps": steps, "resume": resume,
        "wall_s": round(time.monotonic() - t0, 1),
        "world_done_after_s": round(world_done_at - t0, 1) if world_done_at else None,
        "pace_achieved": round(steps * dt / (world_done_at - t0), 2) if world_done_at else None,
        "restarts": len(restarts), "restart_log": restarts,
        "rogue_sent": sprayer.sent if sprayer else 0, "rejected_total": total_rej,
        "peak_rss_mb": {k: round(v / 1024, 1) for k, v in sorted(peak.items())},
        "world_step": final_world.step if final_world else None,
        "robot_steps": {r: final[r].step if r in final else None for r in ids},
        "lost_or_unfinished": lost,
        "lag_max_s": {r: round(max(v), 2) for r, v in lags.items() if v},
        "tracebacks_in": tracebacks,
    }
    print(json.dumps(report, indent=1), flush=True)
    print(f"soak: {len(restarts)} restarts ({'resume' if resume else 'no resume'}), {report['rogue_sent']} rogue "
          f"messages, {total_rej} rejected, peak RSS max {max(peak.values()) / 1024:.0f} MB, "
          f"{'nothing lost' if not lost else f'NOT finished/lost: {lost}'}", flush=True)
    return 0 if not lost and not tracebacks else 1


if __name__ == "__main__":
    sys.exit(main())
