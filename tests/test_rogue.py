"""A rogue Zenoh peer sprays a live lockstep swarm (world + 3 robots on loopback).

The rogue sends ~3000 bad messages on the robots' map and frames keys (and a few on the
world's done key): random bytes, truncated valid payloads, NaN / inf arrays, wrong
versions, unknown kinds, oversized payloads and array headers, bad weights, unsorted
ids, a valid MapSummary claiming r1's id on r2's key (and other spoofs), and replays of
captured MapSummaries with old seq numbers. Asserted:

- every node is alive until the end of the run, exits 0, and no log has "Traceback";
- per robot, the sum of ``Status.rejected`` equals (and so is at least) the number of
  bad messages sent to keys it listens on: the map keys of the run's other robots (a robot
  subscribes to no other map key: neither its own nor ``map/r9``'s, which the rogue also
  sprays, reach it) plus its own ``frames`` key. Publishers are
  RELIABLE + BLOCK, and before the spray every route is probed (one bad message per key
  per round, until each robot counts exactly one round: a probe sent before a route
  exists is lost), so every message reaches them; the expected count is the probes it
  counted + the spray sent to it. The clean run has 0 rejections. Replayed SensorFrames (already applied steps)
  are dropped by
  the frame sequencer and counted apart (``extra.old_frames``, not in ``rejected``: the
  archive's duplicates land there too), so they are sent but not in the expected count;
- the world's rejections of bad StepDones are not in its Status (no counter there), only
  in its log: checked via the log lines;
- the fused maps (every method, every record step, every robot) and the final fused
  errors equal those of the same seed run without the rogue, within 1e-9 m.
"""
from __future__ import annotations

import queue
import sys
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench import harness as H  # noqa: E402
from bench import harness_zenoh as HZ  # noqa: E402
from protocol import keys  # noqa: E402
from protocol.codec import decode, encode  # noqa: E402
from protocol.messages import MapSummary, SensorFrame, StepDone  # noqa: E402
from protocol.transport import ZenohOptions, open_session  # noqa: E402
from sim.scenario import Scenario  # noqa: E402
from sim.builtins import load as load_scenario  # noqa: E402
from swarm.node.record import unpack_result  # noqa: E402

ROBOTS = ["r1", "r2", "r3"]
SEED = 4
STEPS = 1200
N_BAD = 3000


def _repack(payload: bytes, **changes) -> bytes:
    """A valid payload with top-level fields changed (None deletes), bypassing validation."""
    top = msgpack.unpackb(payload, raw=False)
    for k, v in changes.items():
        if v is None:
            top.pop(k, None)
        else:
            top[k] = v
    return msgpack.packb(top, use_bin_type=True)


def _arr(a: np.ndarray) -> dict:
    le = a.dtype.newbyteorder("<")
    return {"dtype": a.dtype.name, "shape": list(a.shape), "data": np.ascontiguousarray(a, le).tobytes()}


def _summary(robot: str, seq: int, step: int, n: int = 20, lm: int = 3) -> MapSummary:
    rng = np.random.default_rng(seq)
    return MapSummary(robot=robot, step=step, seq=seq, t=step * 0.025, pose=np.zeros(3),
                      weights=np.full(n, 1.0 / n), ids=np.arange(lm, dtype=np.int64),
                      first_seen=np.zeros(lm, np.int64),
                      positions=rng.normal(size=(lm, n, 2)).astype(np.float32),
                      covariances=np.tile(np.eye(2, dtype=np.float32), (lm, 1, 1)))


def _frame(robot: str, step: int) -> SensorFrame:
    return SensorFrame(robot=robot, step=step, t=step * 0.025, dt=0.025, control=np.array([3.0, 0.0]),
                       observed=False, z=np.zeros((0, 2)), ids=np.zeros(0, np.int64))


def bad_payloads(rng: np.random.Generator, kind: str, robot: str, real: bytes | None) -> list[bytes]:
    """One round of bad payloads for a map ('map') or frames ('frame') key of ``robot``."""
    synth = encode(_summary(robot, 10**6, 10) if kind == "map" else _frame(robot, 5))
    good = synth if real is None else real  # a real captured payload when there is one
    n = 20
    out = [
        rng.bytes(int(rng.integers(0, 400))),  # random bytes
        good[: int(rng.integers(1, len(good)))],  # truncated valid payload
        _repack(good, v=0), _repack(good, v=99), _repack(good, v="1"), _repack(good, v=None),
        _repack(good, kind="no_such_kind"),
        encode(StepDone(robot=robot, step=1)),  # valid message, wrong kind for this key
        _repack(good, extra_field=1),
        msgpack.packb([1, 2, 3]),  # top level not a map
        b"\xc1",  # reserved msgpack byte
    ]
    if kind == "map":
        nan_pos = np.full((3, n, 2), np.nan, np.float32)
        inf_cov = np.tile(np.eye(2, dtype=np.float32), (3, 1, 1))
        inf_cov[0, 0, 0] = np.inf
        good = synth  # the array mutations below need its sizes (N=20, L=3)
        out += [
            _repack(good, positions=_arr(nan_pos)),  # NaN arrays
            _repack(good, covariances=_arr(inf_cov)),
            _repack(good, pose=_arr(np.array([np.nan, 0.0, 0.0]))),
            _repack(good, weights=_arr(np.full(n, 0.5))),  # weights not normalised
            _repack(good, ids=_arr(np.array([2, 1, 0], np.int64))),  # unsorted ids
            _repack(good, ids={"dtype": "int64", "shape": [50_000], "data": b""}),  # oversized header
            _repack(good, positions={"dtype": "float64", "shape": [3, n, 2], "data": b"\0" * 8}),
            _repack(good, ids={"dtype": "object", "shape": [3], "data": b"\0" * 24}),
        ]
    else:
        out += [
            _repack(good, control=_arr(np.array([np.nan, 0.0]))),
            _repack(good, z={"dtype": "float64", "shape": [10**7, 2], "data": b""}),
            _repack(good, ids=_arr(np.array([-1], np.int64)), z=_arr(np.zeros((1, 2)))),
            _repack(good, step=-3),
        ]
    return out


class Rogue:
    """A peer session connected to the world; RELIABLE + BLOCK publishers per key."""

    def __init__(self, world_ep: str, swarm: str) -> None:
        self.swarm = swarm
        self._cm = open_session(ZenohOptions(connect=(world_ep,), multicast_scouting=False))
        self.session = self._cm.__enter__()
        self.pubs: dict[str, zenoh.Publisher] = {}
        self.sent: dict[str, int] = {}  # key -> counted bad messages sent
        self.uncounted = 0
        self.base: dict[str, int] = {}  # rejections counted before the spray (probes)

    def put(self, key: str, payload: bytes, counted: bool = True) -> None:
        pub = self.pubs.get(key)
        if pub is None:
            pub = self.pubs[key] = self.session.declare_publisher(
                key, reliability=zenoh.Reliability.RELIABLE, congestion_control=zenoh.CongestionControl.BLOCK)
        pub.put(payload)
        if counted:
            self.sent[key] = self.sent.get(key, 0) + 1
        else:
            self.uncounted += 1

    def expected(self, robot: str) -> int:
        """Bad messages sent to keys ``robot`` admits: other robots' map keys + its frames key."""
        peer_maps = {keys.map_summary(self.swarm, r) for r in ROBOTS if r != robot}
        own_frames = keys.frames(self.swarm, robot)
        return sum(n for k, n in self.sent.items() if k in peer_maps or k == own_frames)

    def close(self) -> None:
        for p in self.pubs.values():
            p.undeclare()
        self._cm.__exit__(None, None, None)


def _rejected(st) -> int:
    return sum(st.rejected.values())


def _spray(sw: HZ.Swarm, c: HZ.Client, captured: dict[str, list[bytes]]) -> Rogue:
    rogue = Rogue(sw.world_ep, sw.swarm)
    sw_name = sw.swarm
    map_keys = [keys.map_summary(sw_name, r) for r in ROBOTS + ["r9"]]
    frame_keys = {r: keys.frames(sw_name, r) for r in ROBOTS}
    # probe every route: one bad message per key per round until each robot counts exactly
    # what a round sends it (routes found late lose probes); the counts then are the base
    def settled() -> dict[str, int]:
        prev = None
        while True:
            _, robots = c.statuses()
            now = {r: _rejected(robots[r]) if r in robots else -1 for r in ROBOTS}
            if now == prev:
                return now
            prev = now
            time.sleep(0.2)

    rogue.base = settled()
    deadline = time.monotonic() + 30
    while True:
        sw.check_alive()
        rogue.sent = {}
        for k in map_keys + list(frame_keys.values()):
            rogue.put(k, b"\xc1probe")
        now = settled()
        ok = all(now[r] - rogue.base[r] == rogue.expected(r) for r in ROBOTS)
        rogue.base = now
        if ok:
            break
        assert time.monotonic() < deadline, "the rogue never reached every robot"
    rogue.sent = {}
    rng = np.random.default_rng(12345)
    done_key = keys.step_done(sw_name, "r1")
    while sum(rogue.sent.values()) < N_BAD:
        for key in map_keys:
            robot = keys.robot_from_key(key, "map", sw_name)
            real = captured[robot][-1] if captured.get(robot) else None
            for p in bad_payloads(rng, "map", robot, real):
                rogue.put(key, p)
        for robot, key in frame_keys.items():
            for p in bad_payloads(rng, "frame", robot, None):
                rogue.put(key, p)
            rogue.put(key, encode(_frame("r2" if robot != "r2" else "r3", 7)))  # spoofed frame
        # spoofs: valid MapSummary claiming r1 on r2's key, r2 on the unknown robot's key
        rogue.put(keys.map_summary(sw_name, "r2"), encode(_summary("r1", 10**7, 10)))
        rogue.put(keys.map_summary(sw_name, "r9"), encode(_summary("r2", 10**7, 10)))
        # replays: real MapSummaries with seqs the receivers have already passed
        for robot in ROBOTS:
            old = captured.get(robot, [])[:-2]
            if old:
                rogue.put(keys.map_summary(sw_name, robot), old[int(rng.integers(len(old)))])
        # bad StepDones for the world (it logs them; its Status has no rejected counter)
        rogue.put(done_key, b"\x93\x01\x02", counted=False)
        rogue.put(done_key, _repack(encode(StepDone(robot="r1", step=1)), v=7), counted=False)
    # a replayed SensorFrame of an applied step: dropped as a duplicate, counted in extra.old_frames
    rogue.put(frame_keys["r1"], encode(_frame("r1", 1)), counted=False)
    # oversized payloads (over the decoder's 8 MiB limit, under Zenoh's 9 MiB), to r2 and r3
    for _ in range(2):
        rogue.put(keys.map_summary(sw_name, "r1"), rng.bytes(8 * 1024 * 1024 + 100))
    return rogue


def _run(tmp: Path, rogue_on: bool) -> dict:
    sc_path = H.scenario_file(tmp / "three.json", "swarm-8", robots=len(ROBOTS), steps=STEPS)
    sw = HZ.Swarm(tmp / ("rogue" if rogue_on else "clean"), str(sc_path), ROBOTS, seed=SEED,
                 pace="lockstep", linger=5, world_args=["--lockstep-batch", "1"])  # a step at a time: the
    # run outlasts the spray (in batches of 20 the 1,200 steps were over before it was)
    out: dict = {}
    captured: dict[str, list[bytes]] = {}
    q: queue.Queue = queue.Queue()
    rogue = None
    try:
        sw.start()
        with sw.client() as c:
            c.subscribe(keys.map_all(sw.swarm), q, "map")
            sw.wait_running(c, 2)
            if rogue_on:
                # capture real maps (for replays) until every robot has published 4
                def four():
                    while not q.empty():
                        _, _, key, payload = q.get()
                        m = decode(payload, MapSummary)
                        captured.setdefault(m.robot, []).append(payload)
                    return all(len(captured.get(r, [])) >= 4 for r in ROBOTS)
                H.poll(four, 60, "4 maps of every robot", 0.05, sw.check_alive)
                rogue = _spray(sw, c, captured)
                out["sent"] = sum(rogue.sent.values()) + rogue.uncounted
                out["expected"] = {r: rogue.expected(r) + rogue.base[r] for r in ROBOTS}
                out["probes"] = dict(rogue.base)
                last = {}

                def counted():
                    nonlocal last
                    _, last = c.statuses()
                    return all(r in last and _rejected(last[r]) >= out["expected"][r] for r in ROBOTS)
                try:
                    H.poll(counted, 60, "the robots to count every bad message", 0.2, sw.check_alive)
                finally:
                    out["rejected"] = {r: dict(last[r].rejected) for r in last}
                world_step_mid = c.statuses()[0].step
                out["sprayed_before_step"] = world_step_mid
            final = sw.wait_done(c, timeout=240)
            out["final_rejected"] = {r: _rejected(s) for r, s in final.items()}
            out["old_frames"] = {r: s.extra.get("old_frames") for r, s in final.items()}
            cold, wall, rc = H.cold_status(sw.world_ep, sw.swarm, timeout=3.0)
            out["cold_status"] = (cold, wall, rc)
            out["results"] = c.results()
            out["alive_at_end"] = {n.name: n.alive() for n in sw.nodes.values()}
        if rogue is not None:
            rogue.close()
            rogue = None
        out["codes"] = sw.wait_exit(60)
        out["logs"] = sw.logs()
    finally:
        if rogue is not None:
            rogue.close()
        sw.close()
    return out


@pytest.mark.slow
def test_rogue_peer_cannot_crash_or_change_the_swarm(tmp_path):
    clean = _run(tmp_path, rogue_on=False)
    dirty = _run(tmp_path, rogue_on=True)
    for run in (clean, dirty):
        assert all(run["alive_at_end"].values()), run["alive_at_end"]
        assert run["codes"] == {"world": 0, **{r: 0 for r in ROBOTS}}, run["codes"]
        for name, text in run["logs"].items():
            assert "Traceback" not in text, f"{name}:\n{text[-3000:]}"
    assert clean["final_rejected"] == {r: 0 for r in ROBOTS}
    print(f"rogue sent {dirty['sent']}; expected per robot {dirty['expected']}; "
          f"rejected {dirty['rejected']}; spray over by world step {dirty['sprayed_before_step']}")
    assert dirty["sent"] >= N_BAD
    # the spray was over before the run was (it was a live swarm under attack)
    assert dirty["sprayed_before_step"] < STEPS, dirty["sprayed_before_step"]
    for r in ROBOTS:
        assert dirty["final_rejected"][r] == dirty["expected"][r], (r, dirty["rejected"], dirty["expected"])
    assert dirty["old_frames"]["r1"] >= 1, dirty["old_frames"]  # the replayed frame of step 1
    reasons = {k for r in dirty["rejected"].values() for k, v in r.items() if v}
    assert {"malformed", "version", "schema", "shape", "non_finite", "too_large", "bad_weights",
            "spoofed", "stale"} <= reasons, reasons
    # `cslam status --json` sees the same counters
    cold, wall, rc = dirty["cold_status"]
    assert rc == 0 and cold is not None
    by_id = {row["id"]: row for row in cold["robots"]}
    for r in ROBOTS:
        assert sum(by_id[r]["rejected"].values()) == dirty["expected"][r]
    assert dirty["logs"]["world"].count("rejected message") >= 2
    # the rogue changed nothing: every fused map of every round, and the final errors
    sc: Scenario = load_scenario(str(tmp_path / "three.json"))
    truth = np.asarray(sc.landmarks, dtype=float)
    assert set(clean["results"]) == set(dirty["results"]) == set(ROBOTS)
    for r in ROBOTS:
        a, b = unpack_result(clean["results"][r]), unpack_result(dirty["results"][r])
        assert a.steps == b.steps and a.fused.keys() == b.fused.keys() and a.fused
        for method in a.fused:
            for step, (ids, xy) in a.fused[method].items():
                ids2, xy2 = b.fused[method][step]
                assert np.array_equal(ids, ids2), (r, method, step)
                np.testing.assert_allclose(xy2, xy, rtol=0, atol=1e-9)
    ea, eb = H.fused_errors(clean["results"], truth), H.fused_errors(dirty["results"], truth)
    assert ea.keys() == eb.keys() and ea
    for method in ea:
        for r in ea[method]:
            assert eb[method][r]["mean_err_m"] == pytest.approx(ea[method][r]["mean_err_m"], rel=0, abs=1e-9)
