"""Attacks of a hostile Zenoh peer on a live swarm (issue 18), with the figures they cost.

World + ``--robots`` lockstep robots of ``--scenario`` as processes on loopback (explicit
ports, multicast off), and a raw Zenoh peer session (Zenoh's default limits) connected to
the world. In turn:

1. forged seq: r2's latest genuine MapSummary with ``seq + 10**6`` on ``map/r2``; per peer,
   its ``implausible_seq`` / ``stale`` counts and how long until it admits r2 again;
2. log flood: 10,000 malformed messages on ``map/<last robot>``; log lines per robot;
3. archive flood: 1,500 archive queries over steps 0..99,999 and 500 with an absurd
   ``to_step``, sent at once, while the world's status is timed every 0.1 s;
4. big payloads: 1, 16 and 64 MB on ``map/r1``; RSS of each robot before, peak, 10 s after;
5. tokens: ``alive/robot/r9`` (not a robot of the run) held 5 s, then withdrawn: r9 in any
   ``peers_alive``, a cold ``cslam status`` (time, rc, ``unverified``), what is left of r9.

Run: ``python bench/attack.py [--robots 3] [--json]`` (about a minute).
"""
from __future__ import annotations

import argparse
import json
import os
import queue
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench import harness as H  # noqa: E402
from bench import harness_zenoh as HZ  # noqa: E402
from protocol import keys  # noqa: E402
from protocol.codec import decode, encode  # noqa: E402
from protocol.errors import ProtocolError  # noqa: E402
from protocol.messages import MapSummary, Status  # noqa: E402
from swarm.node.collect import query  # noqa: E402

MB = 1 << 20


class Rogue:
    """A raw Zenoh peer (Zenoh's defaults: no message size limit of ours) with RELIABLE + BLOCK publishers."""

    def __init__(self, endpoint: str) -> None:
        cfg = zenoh.Config()
        cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
        cfg.insert_json5("scouting/multicast/enabled", "false")
        cfg.insert_json5("transport/shared_memory/enabled", "false")
        self.session = zenoh.open(cfg)
        self.pubs: dict[str, zenoh.Publisher] = {}

    def put(self, key: str, payload: bytes) -> None:
        """Publish ``payload`` on ``key`` (reliable, blocking)."""
        if key not in self.pubs:
            self.pubs[key] = self.session.declare_publisher(
                key, reliability=zenoh.Reliability.RELIABLE, congestion_control=zenoh.CongestionControl.BLOCK)
        self.pubs[key].put(payload)

    def close(self) -> None:
        """Undeclare and close."""
        for p in self.pubs.values():
            p.undeclare()
        self.session.close()


def robots_status(c: HZ.Client) -> dict[str, Status]:
    """Every robot's Status (one query)."""
    return c.statuses(timeout=1.0)[1]


def probe(sw: HZ.Swarm, c: HZ.Client, rogue: Rogue, key: str, robots: list[str]) -> None:
    """Bad bytes on ``key`` until each of ``robots`` has counted one (the routes exist)."""
    def reached():
        rogue.put(key, b"\xc1probe")
        st = robots_status(c)
        return all(r in st and st[r].rejected.get("malformed", 0) >= 1 for r in robots)
    H.poll(reached, 30, f"routes to {robots}", 0.3, sw.check_alive)


def forged_seq(sw: HZ.Swarm, c: HZ.Client, rogue: Rogue) -> dict:
    """Forge r2's seq + 10**6; per peer: counts and seconds until it admits r2's genuine maps again."""
    peers = [r for r in sw.robots if r != "r2"]
    probe(sw, c, rogue, keys.map_summary(sw.swarm, "r2"), peers)
    q: queue.Queue = queue.Queue()
    c.subscribe(keys.map_summary(sw.swarm, "r2"), q, "map")

    def genuine():
        try:
            return decode(q.get(timeout=0.2)[3], MapSummary)
        except (queue.Empty, ProtocolError):
            return None
    m = H.poll(genuine, 30, "a genuine r2 map", 0.0, sw.check_alive)
    t0 = time.monotonic()
    rogue.put(keys.map_summary(sw.swarm, "r2"), encode(m.replace(seq=m.seq + 10**6)))
    out, judged, deadline = {}, {}, t0 + 20
    while len(out) < len(peers) and time.monotonic() < deadline:
        for r, st in robots_status(c).items():
            age, now = st.peer_map_age_s.get("r2"), time.monotonic()
            bad = st.rejected.get("implausible_seq", 0) + st.rejected.get("stale", 0)
            if r in peers and bad and r not in judged:
                judged[r] = now  # the forgery was judged (old guard: the first genuine map was stale)
            if r in judged and r not in out and age is not None and age < now - judged[r]:
                out[r] = {"readmitted_after_s": round(now - age - t0, 3),
                          "implausible_seq": st.rejected.get("implausible_seq", 0),
                          "stale": st.rejected.get("stale", 0)}
        time.sleep(0.1)
    return {r: out.get(r, f"r2 not admitted again within 20 s ({robots_status(c)[r].rejected.get('stale')} stale)")
            for r in peers}


def log_flood(sw: HZ.Swarm, c: HZ.Client, rogue: Rogue, n: int = 10_000) -> dict:
    """``n`` malformed messages on the last robot's map key; log lines and counts per robot."""
    target = sw.robots[-1]
    listeners = [r for r in sw.robots if r != target]
    probe(sw, c, rogue, keys.map_summary(sw.swarm, target), listeners)
    before = {r: robots_status(c)[r].rejected["malformed"] for r in listeners}
    lines0 = {r: len(sw.nodes[r].text().splitlines()) for r in sw.robots}
    t0 = time.monotonic()
    for i in range(n):
        rogue.put(keys.map_summary(sw.swarm, target), b"\xc1flood %d" % i)
    sent_s = time.monotonic() - t0
    H.poll(lambda: all(robots_status(c)[r].rejected["malformed"] - before[r] >= n for r in listeners),
           60, "every flood message counted", 0.5, sw.check_alive)
    time.sleep(5.5)  # let one summary interval pass: the next status query writes the summary
    robots_status(c)
    return {"sent": n, "sent_s": round(sent_s, 2),
            "log_lines_added": {r: len(sw.nodes[r].text().splitlines()) - lines0[r] for r in sw.robots},
            "counted": {r: robots_status(c)[r].rejected["malformed"] - before[r] for r in listeners}}


def archive_flood(sw: HZ.Swarm, c: HZ.Client, rogue: Rogue, wide: int = 1500, absurd: int = 500) -> dict:
    """Archive queries sent at once while the world's status is timed every 0.1 s."""
    got = {"frames": 0, "bytes": 0, "errors": 0, "last": time.monotonic()}
    lock = threading.Lock()

    def on_reply(reply) -> None:
        with lock:
            got["last"] = time.monotonic()
            if reply.ok is not None:
                got["frames"] += 1
                got["bytes"] += len(reply.ok.payload)
            else:
                got["errors"] += 1

    def send() -> None:
        for i in range(wide + absurd):
            base = keys.frame_archive(sw.swarm, sw.robots[i % len(sw.robots)])
            top = 99_999 if i < wide else 10**15
            rogue.session.get(f"{base}?from_step=0;to_step={top}", on_reply,
                              consolidation=zenoh.ConsolidationMode.NONE, timeout=60.0)
    t0 = time.monotonic()
    sender = threading.Thread(target=send)
    sender.start()
    waits = []
    while sender.is_alive() or time.monotonic() - got["last"] < 1.0 and time.monotonic() - t0 < 60:
        t = time.monotonic()
        ok = query(c.session, keys.world_status(sw.swarm), Status, timeout=3.0)
        waits.append(time.monotonic() - t if ok else float("inf"))
        time.sleep(0.1)
    world = query(c.session, keys.world_status(sw.swarm), Status, timeout=3.0)
    return {"queries": wide + absurd, "flood_s": round(got["last"] - t0, 2), "frames_out": got["frames"],
            "mb_out": round(got["bytes"] / MB, 1), "error_replies": got["errors"],
            "status_queries": len(waits), "status_max_s": round(max(waits), 3),
            "status_median_s": round(statistics.median(waits), 3),
            "status_over_1s": sum(w > 1.0 for w in waits),
            "world_counts": {k: v for k, v in (world[0].extra if world else {}).items()
                             if k.startswith(("archive", "queries"))}}


def rss_mib(node: H.Node) -> float | None:
    """Resident set size of a node's process [MiB]."""
    kb = H.vm_kb(node.proc.pid, "VmRSS")
    return None if kb is None else round(kb / 1024, 1)


def big_payloads(sw: HZ.Swarm, c: HZ.Client, rogue: Rogue, sizes=(1, 16, 64), after_s: float = 10.0) -> dict:
    """Payloads of ``sizes`` MB on map/r1; RSS of each robot before / peak / ``after_s`` s after."""
    before = {r: rss_mib(sw.nodes[r]) for r in sw.robots}
    peak = dict(before)
    st0 = robots_status(c)
    for mb in sizes:
        rogue.put(keys.map_summary(sw.swarm, "r1"), os.urandom(mb * MB))
    t_end = time.monotonic() + after_s
    while time.monotonic() < t_end:
        for r in sw.robots:
            now = rss_mib(sw.nodes[r])
            peak[r] = max(peak[r] or 0, now or 0)
        time.sleep(0.05)
    st1 = robots_status(c)
    counted = {r: sum(st1[r].rejected.values()) - sum(st0[r].rejected.values()) for r in sw.robots}
    return {r: {"rss_before_mib": before[r], "rss_peak_mib": peak[r], "rss_after_mib": rss_mib(sw.nodes[r]),
                "rejections_counted": counted[r]} for r in sw.robots}


def tokens(sw: HZ.Swarm, c: HZ.Client, rogue: Rogue, hold_s: float = 5.0) -> dict:
    """A token ``alive/robot/r9`` (not a robot of the run) for ``hold_s``: is r9 ever in a robot's
    ``peers_alive``, how long a cold ``cslam status`` takes and what it says, and what is left
    once the token is withdrawn."""
    token = rogue.session.liveliness().declare_token(keys.alive(sw.swarm, "r9"))
    listed, t_end = 0, time.monotonic() + hold_s
    while time.monotonic() < t_end:
        listed += sum("r9" in st.peers_alive for st in robots_status(c).values())
        time.sleep(0.2)
    doc, wall, rc = H.cold_status(sw.world_ep, sw.swarm, timeout=3.0)
    token.undeclare()
    t0, left = time.monotonic(), None

    def r9_gone() -> bool:  # no robot remembers r9 (lost, map age)
        nonlocal left
        left = sorted(r for r, st in robots_status(c).items()
                      if "r9" in str(st.extra.get("lost", "")) + str(st.peer_map_age_s))
        return not left
    try:
        H.poll(r9_gone, 10, "r9 forgotten", 0.2, sw.check_alive)
        gone_s = round(time.monotonic() - t0, 2)
    except TimeoutError:
        gone_s = None  # still remembered after 10 s: `r9_left_after_withdrawal` names who
    return {"peers_alive_listing_r9": listed, "status_rc": rc, "status_s": round(wall, 2),
            "status_unverified": None if doc is None else doc.get("unverified"),
            "status_complete": None if doc is None else doc.get("complete"),
            "r9_forgotten_after_s": gone_s, "r9_left_after_withdrawal": left}


def run(args: argparse.Namespace, tmp: Path) -> dict:
    """Start the swarm, run the five attacks, return the figures."""
    robots = [f"r{i + 1}" for i in range(args.robots)]
    sc = H.scenario_file(tmp / "scenario.json", args.scenario, robots=args.robots, steps=args.steps)
    sw = HZ.Swarm(tmp / "logs", str(sc), robots, seed=args.seed, pace="lockstep", linger=1)
    rogue = None
    try:
        sw.start()
        with sw.client() as c:
            sw.wait_running(c, 50, timeout=60)
            rogue = Rogue(sw.world_ep)
            out = {"forged_seq": forged_seq(sw, c, rogue), "log_flood": log_flood(sw, c, rogue),
                   "archive_flood": archive_flood(sw, c, rogue), "big_payloads": big_payloads(sw, c, rogue),
                   "tokens": tokens(sw, c, rogue)}
            sw.check_alive()
            world = c.statuses()[0]
            out["world_step_at_end"] = None if world is None else world.step  # None: no answer in 1 s
            out["log_lines_total"] = {n: len(node.text().splitlines()) for n, node in sw.nodes.items()}
        return out
    finally:
        if rogue is not None:
            rogue.close()
        sw.close()


def main(argv: list[str] | None = None) -> None:
    """Parse the flags, run, print the figures (one JSON document with --json)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", type=int, default=3)
    p.add_argument("--scenario", default="swarm-5")
    p.add_argument("--steps", type=int, default=100_000)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="cslam-attack-") as tmp:
        out = run(args, Path(tmp))
    if args.json:
        print(json.dumps(out, indent=1))
        return
    for name, figures in out.items():
        print(f"{name}:")
        for k, v in (figures.items() if isinstance(figures, dict) else [("", figures)]):
            print(f"  {k}: {v}")


if __name__ == "__main__":
    main()
