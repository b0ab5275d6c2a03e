"""``cslam view``: (a) decoded messages fed to ``SwarmView`` with a file sink give an .rrd whose
entities (trajectories, landmark and fused maps, true landmarks, error / Neff / bytes-per-second
/ fusion-weight time series, particle clouds when asked, joined / lost / rejoined / fault
injected events), read back with Rerun's own reader (``rerun.chunk.RrdReader``), hold what was
fed; (b) a recording played by ``cslam replay`` into a fresh swarm, watched by ``cslam view
--save --particles --fault ...`` and recorded again by ``cslam record`` (real processes,
tcp/127.0.0.1, multicast off), gives the same kind of .rrd, the viewer and recorder stop by
themselves when the replayed world leaves, and the new recording's samples equal the replayed
ones bit for bit; (c) the viewer's derived values (``swarm.node.viewer_derive``) on edge cases.
"""
from __future__ import annotations

import os
import signal
import subprocess
import time

import numpy as np
import pytest

from protocol.codec import encode
from protocol.transport import free_tcp_port, loopback_endpoint
from swarm.node.mcap_record import Origin
from tests.test_record import cslam
from tests.view_support import (BYTES_IN_PER_STEP, BYTES_OUT_PER_STEP, FAULT, OFFSETS, PARTICLES, SEC, STEP_S, TRUTH,
                                columns, compact, record, run, scalars, texts)

rr = pytest.importorskip("rerun")


def _check_rrd(path, live: bool = False, particles: bool = False) -> dict:
    """Check the entities of a view of ``view_support.run``; ``live``: status was polled, so any
    Neff of the run and bytes/s over the poll times."""
    cols = columns(path)
    for r, off in OFFSETS.items():
        strip = cols[f"/robots/{r}/trajectory/estimate"]["LineStrips2D:strips"][-1][0]
        assert np.allclose(strip, [[k, 2.0 * k] for k in range(1, 11)])  # every map summary's pose
        assert cols[f"/robots/{r}/trajectory/estimate"]["step"][-1] == 10
        assert np.allclose(cols[f"/robots/{r}/landmarks"]["Points2D:positions"][-1], TRUTH[:3] + off, atol=1e-6)
        ellipse = np.asarray(cols[f"/robots/{r}/landmarks/covariance"]["LineStrips2D:strips"][-1][0])
        assert np.allclose(ellipse.max(axis=0) - ellipse.min(axis=0), [0.8, 0.4], atol=1e-3)  # 2 sigma
        assert np.allclose(cols[f"/robots/{r}/fused/mp"]["Points2D:positions"][-1], TRUTH[1:3] + 0.5)
        err = scalars(cols, f"/metrics/landmark_err_m/fastslam2/{r}")
        assert np.allclose(err[-1], off * np.sqrt(2), atol=1e-6)
        assert np.allclose(scalars(cols, f"/metrics/landmark_err_m/mp/{r}")[-1], 0.5 * np.sqrt(2))
        neff = scalars(cols, f"/metrics/neff/{r}")
        assert neff[-1] == 50.0 or (live and 41.0 <= neff[-1] <= 50.0)
        true = cols[f"/robots/{r}/trajectory/true"]["LineStrips2D:strips"][-1][0]
        assert np.allclose(true, [[k, 0] for k in range(11)])
        _check_series(cols, r, live)
        _check_particles(cols, r, off, particles)
    assert np.allclose(cols["/world/landmarks"]["Points2D:positions"][-1], TRUTH)
    _check_events(cols)
    return cols


def _check_series(cols: dict, r: str, live: bool) -> None:
    """bytes/s from the Status counters, fusion weights from the fused maps."""
    rate_in, rate_out = BYTES_IN_PER_STEP / STEP_S, BYTES_OUT_PER_STEP / STEP_S  # 10 kB/s, 5 kB/s
    got_in, got_out = (scalars(cols, f"/metrics/bytes_per_s/{d}/{r}") if f"/metrics/bytes_per_s/{d}/{r}" in cols
                       else [] for d in ("in", "out"))
    if live:  # polled once a second from the replay: the rate of whatever steps went by, if two polls fell in
        assert len(got_in) == len(got_out) and all(0.2 * rate_in <= v <= 5 * rate_in for v in got_in)
    else:
        assert len(got_in) >= 3 and np.allclose(got_in, rate_in) and np.allclose(got_out, rate_out)
    assert np.allclose(scalars(cols, f"/metrics/fusion_weight/mp/{r}/r1")[-1], 0.6)
    assert np.allclose(scalars(cols, f"/metrics/fusion_weight/mp/{r}/r2")[-1], 0.4)


def _check_particles(cols: dict, r: str, off: float, particles: bool) -> None:
    entity = f"/robots/{r}/landmarks/particles"
    if not particles:
        assert entity not in cols
        return
    pts = np.asarray(cols[entity]["Points2D:positions"][-1])
    assert pts.shape == (3 * PARTICLES, 2) and np.allclose(pts, np.repeat(TRUTH[:3] + off, PARTICLES, axis=0))
    assert cols[entity]["Points2D:class_ids"][-1] == list(np.repeat(np.arange(3), PARTICLES))


def _check_events(cols: dict) -> None:
    """Joined, lost, rejoined (r1's token back after it was lost), and fault injected (--fault, chaos)."""
    log = texts(cols)
    wall = dict(zip(log, cols["/events"]["wall"]))
    assert "r1 joined" in log and "r2 lost" in log and "world lost" in log
    assert log.count("r1 rejoined") == 1 and wall["r1 joined"] < wall["r1 lost"] < wall["r1 rejoined"]
    assert "fault injected: chaos restart r1 at world step 5 (planned 5)" in log
    assert f"fault injected: r2 runs --fault {FAULT.split('=', 1)[1]}" in log


def _stream(path):
    stream = rr.RecordingStream("cslam-test", recording_id="fed")
    stream.save(path)
    return stream


@pytest.mark.parametrize("wire", ["summary", "compact"])
def test_fed_messages_give_an_rrd_with_every_entity(tmp_path, wire):
    """Particle clouds only when asked (summary: asked; compact: not)."""
    from swarm.node.viewer_log import SwarmView

    path = tmp_path / "view.rrd"
    stream = _stream(path)
    view = SwarmView(stream, particles=wire == "summary")
    entries = run(1_700_000_000 * SEC)
    view.faults([FAULT], entries[0][3])
    for origin, key, msg, t in (compact(entries) if wire == "compact" else entries):
        if origin == "live":
            view.liveliness(key, msg, t)
        else:
            assert view.feed(key, encode(msg), t) == msg.kind
    view.liveliness("cslam/v/alive/robot/r2", False, entries[-1][3] + 1)  # a repeated loss: not logged again
    assert view.feed("cslam/v/map/r1", b"\x00garbage", 1) is None  # logged as an event, not raised
    stream.flush()
    stream.disconnect()
    cols = _check_rrd(path, particles=wire == "summary")
    assert "wall" in cols["/robots/r1/pose"] and texts(cols).count("r2 lost") == 1


def test_a_recording_s_faults_become_events_at_step_0(tmp_path):
    """``view --recording``: the ``cslam.run`` faults of the file (``up --record`` stores them) and
    those given to the viewer, each once, at step 0, before the first message."""
    from swarm.node.viewer_log import SwarmView, feed_recording

    mcap, path = tmp_path / "run.mcap", tmp_path / "view.rrd"
    record(mcap, run(1_700_000_000 * SEC), {"faults": f"{FAULT};r1=noise:0.5"})
    stream = _stream(path)
    n = feed_recording(SwarmView(stream), mcap, [FAULT, "r1=drift:0.1,0"])
    stream.flush()
    stream.disconnect()
    assert n == len(run(0))
    cols = columns(path)
    log, steps = texts(cols), cols["/events"]["step"]
    faults = ["fault injected: r2 runs --fault offset:3,0", "fault injected: r1 runs --fault noise:0.5",
              "fault injected: r1 runs --fault drift:0.1,0"]
    assert log[:3] == faults and steps[:3] == [0, 0, 0] and not set(faults) & set(log[3:])
    _check_events(cols)


def test_derived_values_on_edge_cases():
    """bytes/s restarts on a new pid or a counter reset and skips near-duplicate replies; weights
    of an empty fused map are none; a second put of a live token is no event."""
    from swarm.node.viewer_derive import ByteRates, Membership, Presence, fusion_weights

    rates = ByteRates(min_dt_s=0.2)
    assert rates.update("r1", 7, 0, 100, 50) is None  # the first Status: no rate yet
    assert rates.update("r1", 7, SEC // 10, 200, 60) is None  # 0.1 s later: too close, skipped
    assert np.allclose(rates.update("r1", 7, SEC // 2, 600, 250), (1000.0, 400.0))  # vs t=0: 500 B / 0.5 s
    assert rates.update("r1", 8, SEC, 10, 10) is None  # restarted (new pid): starts over
    assert rates.update("r1", 8, 2 * SEC, 5, 20) is None  # a counter went down: starts over
    assert np.allclose(rates.update("r1", 8, 3 * SEC, 2005, 20), (2000.0, 0.0))
    assert fusion_weights(["r1", "r2"], np.zeros((0, 2))) == {}
    assert fusion_weights(["r1", "r2"], np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]])) == {"r1": 2 / 3, "r2": 1 / 3}
    m = Membership()
    got = [m.change(w, a) for w, a in (("r1", True), ("r1", True), ("r1", False), ("r1", False), ("r1", True),
                                       ("r2", False))]
    assert got == [Presence.JOINED, None, Presence.LOST, None, Presence.REJOINED, Presence.LOST]


def test_up_tells_the_viewer_its_faults_and_the_recorder_its_robots_flags():
    """``cslam up``'s watcher argv: the viewer gets every --fault (and --particles when up has
    view_particles), the recorder the robots' --feedback / --trust."""
    import argparse

    from swarm.cli.up_watchers import run_flags, view_flags

    args = argparse.Namespace(fault=["r2=offset:3,0", "r3=noise:1"], scenario="paper-square", seed=4, steps=None,
                              fuse_every=None, dataset=None, duration=None, robots=None, feedback="ci", trust="off")
    assert view_flags(args) == ["--fault", "r2=offset:3,0", "--fault", "r3=noise:1"]
    assert view_flags(argparse.Namespace(**vars(args), view_particles=True))[-1] == "--particles"
    flags = run_flags(args)
    assert flags[flags.index("--feedback") + 1] == "ci" and flags[flags.index("--trust") + 1] == "off"


def _kill(procs) -> None:
    for p in procs:
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        p.wait(timeout=10)


def _ready(path, line: str, timeout: float = 30) -> None:
    deadline = time.monotonic() + timeout
    while line not in (path.read_text() if path.exists() else ""):
        assert time.monotonic() < deadline, f"no {line!r} in {path.name}: {path.read_text()[-1000:]}"
        time.sleep(0.05)


def test_replayed_recording_watched_by_view_save_and_recorded_again(tmp_path):
    """replay -> (view --save --particles --fault, record) through a recorder peer: the .rrd holds
    the run (up's ChaosEvent and r1's rejoin included), and the recording of the replay holds every
    recorded sample again, bit for bit, in order per key."""
    from swarm.node.mcap_record import read_entries, rename_swarm

    mcap, again, rrd = tmp_path / "run.mcap", tmp_path / "again.mcap", tmp_path / "live.rrd"
    record(mcap, run(1_700_000_000 * SEC))
    swarm, ep = f"view{os.getpid()}{free_tcp_port()}", loopback_endpoint(free_tcp_port())
    flags = ["--swarm", swarm, "--no-multicast-scouting"]
    logs = {name: tmp_path / f"{name}.err" for name in ("record", "view", "replay")}
    procs = []
    try:
        recorder = cslam("record", "--out", str(again), "-m", "peer", "-l", ep, *flags, "--timeout", "40")
        procs.append(subprocess.Popen(recorder, stderr=open(logs["record"], "w"), start_new_session=True))
        viewer = cslam("view", "--save", str(rrd), "--particles", "--fault", FAULT, "-e", ep, *flags, "--timeout", "40")
        procs.append(subprocess.Popen(viewer, stderr=open(logs["view"], "w"), start_new_session=True))
        _ready(logs["record"], "recording swarm")
        _ready(logs["view"], "watching swarm")
        replay = subprocess.Popen(cslam("replay", str(mcap), "-e", ep, *flags, "--linger", "3"),
                                  stderr=open(logs["replay"], "w"), start_new_session=True)
        procs.append(replay)
        assert replay.wait(timeout=40) == 0, logs["replay"].read_text()[-2000:]
        assert "41 messages" in logs["replay"].read_text()  # 2 robots x 10 steps x (map + fused) + 1 chaos
        assert procs[1].wait(timeout=20) == 0, logs["view"].read_text()[-2000:]  # stops: the world left
        assert procs[0].wait(timeout=20) == 1, logs["record"].read_text()[-2000:]  # ends too; no results to collect
    finally:
        _kill(procs)
    _check_rrd(rrd, live=True, particles=True)

    def samples(path):
        out: dict[str, list[bytes]] = {}
        for e in read_entries(path, origins={Origin.SAMPLE}):
            out.setdefault(rename_swarm(e.topic, "x"), []).append(e.payload)
        return out

    assert samples(again) == samples(mcap) and len(samples(mcap)) == 5 and "cslam/x/chaos" in samples(again)
