"""``cslam record`` / ``evaluate``: (a) our MCAP writer round-trips losslessly through the mcap
reader (payload bytes and order per channel), every channel has a schema that describes its
messages, and a file cut short by an exception is still valid; (b) a real lockstep ``cslam up``
recorded by ``cslam record`` beside it (the robots' --feedback / --trust from their Status), then ``cslam
evaluate`` of the recording alone, equals the live metrics.json, feedback and peer_trust
included (wall_s excepted). Processes on tcp/127.0.0.1, multicast off, polled to deadlines,
killed in ``finally``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import time

import msgpack
import numpy as np
import pytest
from mcap.reader import make_reader

from protocol.codec import decode, encode
from protocol.messages import CommGraph, FusedMapMessage, MapSummary, SensorFrame, Status, StepDone
from protocol.transport import free_tcp_port, loopback_endpoint
from swarm.node.mcap_record import RUN_METADATA, Origin, RecordingWriter, read_entries, read_metadata
from swarm.node.mcap_views import SCHEMA_BYTES, views_of

def cslam(*args: str) -> list[str]:
    """argv running ``cslam *args`` in a fresh interpreter."""
    return [sys.executable, "-m", "swarm.cli.main", *args]


def _messages(rng) -> list[tuple[str, bytes]]:
    """(key, payload) of every core kind, several robots, plus bytes of no known kind."""
    out = []
    for k in range(1, 6):
        for r in ("r1", "r2"):
            out.append((f"cslam/t/frames/{r}", encode(SensorFrame(
                robot=r, step=k, t=0.1 * k, dt=0.1, control=rng.normal(size=2), observed=True,
                z=rng.normal(size=(3, 2)), ids=np.arange(3, dtype=np.int64)))))
            out.append((f"cslam/t/done/{r}", encode(StepDone(robot=r, step=k))))
        w = np.full(4, 0.25)
        out.append(("cslam/t/map/r1", encode(MapSummary(
            robot="r1", step=k, seq=k, t=0.1 * k, pose=rng.normal(size=3), weights=w,
            ids=np.arange(2, dtype=np.int64), first_seen=np.ones(2, np.int64),
            positions=rng.normal(size=(2, 4, 2)).astype(np.float32),
            covariances=np.tile(np.eye(2, dtype=np.float32), (2, 1, 1))))))
        out.append(("cslam/t/fused/r2", encode(FusedMapMessage(
            robot="r2", step=k, seq=k, method="mp", ids=np.arange(2, dtype=np.int64),
            positions=rng.normal(size=(2, 2)), robots=["r1", "r2"], weights=np.full((2, 2), 0.5), round_ms=1.5))))
        out.append(("cslam/t/graph", encode(CommGraph(step=k, edges=[["r1", "r2"]]))))
        out.append(("cslam/t/weird/x", bytes(rng.integers(0, 256, 17, dtype=np.uint8))))
    return out


def test_mcap_round_trip_is_lossless_and_every_channel_has_a_schema(tmp_path):
    rng = np.random.default_rng(3)
    msgs = _messages(rng)
    path = tmp_path / "run.mcap"
    with RecordingWriter(path, chunk_bytes=4096) as w:  # small chunks: many chunks, streamed
        w.metadata(RUN_METADATA, {"scenario": "paper-square", "seed": 7, "steps": None})
        w.liveliness("cslam/t/alive/robot/r1", True, 1)
        for i, (key, payload) in enumerate(msgs):
            w.raw(key, payload, 1_000 + i, 500 + i, publisher="abc" if "r2" in key else None)
            if "map" in key or "fused" in key:
                for topic, schema, obj in views_of(decode(payload), 1_000 + i):
                    w.view(topic, schema, SCHEMA_BYTES[schema], obj, 1_000 + i)
        w.raw("cslam/t/status/world", encode(Status(role="world", id="world", pid=1, step=5)), 9_999,
              origin=Origin.REPLY)
        w.liveliness("cslam/t/alive/robot/r1", False, 10_000)

    per_channel: dict[str, list[bytes]] = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary.statistics.chunk_count > 3
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert schema is not None and channel.schema_id == schema.id != 0
            assert schema.encoding == "jsonschema" and json.loads(schema.data)["title"]
            name = channel.topic + "|" + channel.metadata.get("origin", "")
            per_channel.setdefault(name, []).append(message.data)
            if channel.message_encoding == "msgpack" and channel.metadata["kind"] != "other":
                doc, fields = json.loads(schema.data), msgpack.unpackb(message.data)
                assert set(doc["properties"]) == set(fields), channel.topic  # the schema describes it
                for name, prop in doc["properties"].items():
                    if isinstance(fields[name], dict) and "dtype" in fields[name]:
                        assert prop["properties"]["dtype"]["const"] == fields[name]["dtype"]
            elif channel.message_encoding == "json":
                json.loads(message.data)
            else:
                assert channel.metadata["kind"] == "other" and channel.message_encoding == "msgpack"
        assert {c.topic for c in summary.channels.values()} >= {"/view/r1/map", "/view/r1/pose",
                                                                 "/view/r2/fused/mp/points"}
    want: dict[str, list[bytes]] = {}
    for key, payload in msgs:
        want.setdefault(key + "|sample", []).append(payload)
    for key, got in want.items():
        assert per_channel[key] == got, key  # bit-exact, in order, per channel
    entries = list(read_entries(path, origins={Origin.SAMPLE}))
    assert [(e.topic, e.payload) for e in entries] == msgs
    assert [e.pub_ns for e in entries] == [500 + i for i in range(len(msgs))]
    assert {e.publisher for e in entries if e.robot == "r2"} == {"abc"}
    assert {e.publisher for e in entries if e.robot == "r1"} == {"r1"}
    assert read_metadata(path) == {"scenario": "paper-square", "seed": "7"}
    events = [json.loads(e.payload)["event"] for e in read_entries(path, origins={Origin.LIVELINESS})]
    assert events == ["put", "delete"]


def test_a_recording_cut_short_is_still_valid(tmp_path):
    path = tmp_path / "cut.mcap"
    payload = encode(StepDone(robot="r1", step=1))
    with pytest.raises(KeyboardInterrupt):
        with RecordingWriter(path) as w:
            w.raw("cslam/t/done/r1", payload, 1)
            raise KeyboardInterrupt
    with open(path, "rb") as fh:
        assert [m.data for _, _, m in make_reader(fh).iter_messages()] == [payload]


def _kill(procs) -> None:
    for p in procs:
        for sig in (signal.SIGCONT, signal.SIGKILL):
            try:
                os.killpg(p.pid, sig)
            except (ProcessLookupError, PermissionError):
                pass
        p.wait(timeout=10)


def _poll(fn, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while not (got := fn()):
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.02)
    return got


def _same(a, b, path="") -> list[str]:
    """Paths where two metrics documents differ (floats to 1e-9 relative, NaN == NaN)."""
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            return [f"{path}: keys {sorted(set(a) ^ set(b))}"]
        return [d for k in a for d in _same(a[k], b[k], f"{path}/{k}")]
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: lengths {len(a)} != {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _same(x, y, f"{path}[{i}]")]
    if isinstance(a, float) and isinstance(b, float):
        ok = (math.isnan(a) and math.isnan(b)) or math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)
        return [] if ok else [f"{path}: {a} != {b}"]
    return [] if a == b and type(a) is type(b) else [f"{path}: {a!r} != {b!r}"]


def test_recorded_up_run_evaluates_to_its_metrics(tmp_path):
    from swarm.cli import evaluate as evaluate_cli

    swarm, out, mcap = f"rec{os.getpid()}{free_tcp_port()}", tmp_path / "up", tmp_path / "run.mcap"
    up = subprocess.Popen([sys.executable, "-m", "swarm.cli.main", "up", "--scenario", "paper-square", "--steps", "200",
                           "--seed", "1", "--pace", "lockstep", "--trust", "off", "--out", str(out), "--no-plots",
                           "--no-progress", "--swarm", swarm, "--timeout", "60"], stderr=subprocess.PIPE, text=True,
                          start_new_session=True)
    procs = [up]
    try:
        run = _poll(lambda: (out / "run.json").exists() and json.loads((out / "run.json").read_text()), 20, "run.json")
        rec = subprocess.Popen(cslam("record", "--out", str(mcap), "--swarm", swarm, "-e", run["endpoints"]["world"],
                                     "--no-multicast-scouting", "--scenario", "paper-square", "--steps", "200",
                                     "--seed", "1"),  # --feedback / --trust: from the robots' Status
                               stderr=subprocess.PIPE, text=True, start_new_session=True)
        procs.append(rec)
        _, up_err = up.communicate(timeout=60)
        assert up.returncode == 0, up_err[-2000:]
        _, rec_err = rec.communicate(timeout=20)  # ends by itself once the world's token goes
        assert rec.returncode == 0, rec_err[-2000:]
    finally:
        _kill(procs)
    kinds = {(e.kind.value, e.origin.value) for e in read_entries(mcap)}
    assert {("frames", "sample"), ("map", "sample"), ("fused", "sample"), ("done", "sample"),
            ("result", "reply"), ("truthlog", "reply"), ("status", "reply"), ("alive", "liveliness")} <= kinds
    ev = tmp_path / "ev"
    args = argparse.Namespace(recording=str(mcap), out=str(ev), no_plots=True, scenario=None, seed=None, steps=None,
                              fuse_every=None, dataset=None, duration=None, robots=None, fault=[])
    assert evaluate_cli.run(args) == 0
    live, again = json.loads((out / "metrics.json").read_text()), json.loads((ev / "metrics.json").read_text())
    assert live["wall_s"] > 0 and again["wall_s"] > 0
    live.pop("wall_s"), again.pop("wall_s")
    assert _same(live, again) == [] and (again["feedback"], again["peer_trust"]) == ("off", "off")
    assert live["methods"]["mp"]["landmark_rmse_m"] > 0  # a real run, fused
    for name in ("traj_r1_est.tum", "traj_r2_gt.tum", "map_r1.csv", "fused_mp.csv"):
        assert (ev / name).read_text() == (out / name).read_text(), name


def test_record_interrupted_leaves_a_valid_file(tmp_path):
    import queue
    import threading

    mcap, ep = tmp_path / "cut.mcap", loopback_endpoint(free_tcp_port())
    rec = subprocess.Popen(cslam("record", "--out", str(mcap), "--swarm", "nobody", "-m", "peer", "-l", ep,
                                 "--no-multicast-scouting", "--seed", "4"),
                           stderr=subprocess.PIPE, text=True, start_new_session=True)
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(x) for x in rec.stderr], daemon=True).start()
    try:
        deadline = time.monotonic() + 20
        while "recording swarm nobody" not in lines.get(timeout=max(0.01, deadline - time.monotonic())):
            pass
        rec.send_signal(signal.SIGINT)
        assert rec.wait(timeout=15) == 1  # nothing collected: exit 1, the file still finished
    finally:
        _kill([rec])
    with open(mcap, "rb") as fh:
        reader = make_reader(fh)
        assert reader.get_summary() is not None  # the summary section is written by finish()
    assert read_metadata(mcap)["seed"] == "4"


def test_recorder_started_first_keeps_every_frame_and_collects_on_sigterm(tmp_path):
    """The sequence ``cslam up --record`` uses: the recorder listens first, the world connects to
    it, and once the run is done a SIGTERM (before the swarm stops) makes it collect and finish."""
    from protocol import keys
    from protocol.codec import decode
    from protocol.messages import Status
    from protocol.framebatch import SensorFrames
    from swarm.node.collect import query
    from swarm.node.mcap_record import Kind
    from tests.test_resilience_support import Swarm, poll, status_of

    sw = Swarm(tmp_path, ["--scenario", "paper-square", "--steps", "120", "--seed", "2", "--pace", "lockstep"],
               ["r1", "r2"], world_args=["--linger", "30"])
    mcap, rec_ep, err = tmp_path / "run.mcap", loopback_endpoint(free_tcp_port()), tmp_path / "rec.err"
    run_flags = ["--scenario", "paper-square", "--steps", "120", "--seed", "2"]
    rec = subprocess.Popen(cslam("record", "--out", str(mcap), "--swarm", sw.swarm, "-m", "peer", "-l", rec_ep,
                                 "--no-multicast-scouting", *run_flags), stderr=open(err, "w"), start_new_session=True)
    try:
        poll(lambda: "recording swarm" in err.read_text(), 20, "the recorder")
        sw.start_world(["-e", rec_ep])
        sw.start_robot("r1")
        sw.start_robot("r2")
        s = sw.session("r1")
        poll(lambda: (w := query(s, keys.world_status(sw.swarm), Status, 0.5)) and w[0].extra.get("done"), 40, "end")
        poll(lambda: all((st := status_of(s, {"swarm": sw.swarm}, r)) and st.extra.get("done") for r in ("r1", "r2")),
             20, "every robot done")
        rec.send_signal(signal.SIGTERM)
        assert rec.wait(timeout=20) == 0, err.read_text()[-2000:]
    finally:
        sw.close()
        _kill([rec])
    frames: dict[str, list[int]] = {}
    for e in read_entries(mcap, kinds={Kind.FRAMES}):
        m = decode(e.payload)  # a lockstep world's batch or a SensorFrame
        frames.setdefault(e.robot, []).extend(int(k) for k in (m.steps if isinstance(m, SensorFrames) else [m.step]))
    assert frames == {"r1": list(range(1, 121)), "r2": list(range(1, 121))}  # live, in order, none missed
    assert {e.robot for e in read_entries(mcap, kinds={Kind.RESULT})} == {"r1", "r2"}
    assert "collected results of ['r1', 'r2']" in err.read_text()
