"""The paced world publishes its frames in bursts of ``--burst`` seconds of world time (a live world
on loopback, one realtime robot, a second session timing the frames of r1 as they arrive): with
--burst 0.2 the frames come 8 at a time (dt 0.025 s) in one ``SensorFrames`` message about 0.2 s
apart, every step once and in order; with --burst 0 one ``SensorFrame`` at a time."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from bench import harness as H
from bench import harness_zenoh as HZ
from protocol import keys
from protocol.codec import decode
from protocol.framebatch import SensorFrames
from protocol.messages import SensorFrame
from protocol.transport import ZenohOptions, open_session


def bursts(arrivals: list[tuple[float, int]], gap_s: float = 0.0125) -> list[list[int]]:
    """The steps of the frames, split where two arrivals are more than ``gap_s`` (dt / 2) apart."""
    out: list[list[int]] = []
    last = None
    for t, step in arrivals:
        if last is None or t - last > gap_s:
            out.append([])
        out[-1].append(step)
        last = t
    return out


@pytest.mark.parametrize("burst_s, size", [(0.2, 8), (0.0, 1)])
def test_frames_leave_in_bursts_of_world_time(tmp_path, burst_s, size):
    sc = H.scenario_file(tmp_path / "one.json", "swarm-8", robots=1, steps=240)
    sw = HZ.Swarm(tmp_path / "logs", str(sc), ["r1"], seed=3, pace="realtime", linger=1,
                  world_args=["--burst", str(burst_s)])
    arrivals: list[tuple[float, bytes]] = []
    lock = threading.Lock()

    def on_frame(sample) -> None:  # only keeps the time and the bytes
        with lock:
            arrivals.append((time.monotonic(), bytes(sample.payload.to_bytes())))
    try:
        sw.start()
        with open_session(ZenohOptions(connect=(sw.world_ep,), multicast_scouting=False)) as s, \
                s.declare_subscriber(keys.frames(sw.swarm, "r1"), on_frame):
            H.poll(lambda: len(arrivals) >= 200 // size, 60, "200 frames of r1", 0.1, sw.check_alive)
        sw.check_alive()
    finally:
        sw.close()
    with lock:
        msgs = [(t, decode(b, (SensorFrame, SensorFrames))) for t, b in arrivals]
    kinds = {type(m) for _, m in msgs}
    assert kinds == {SensorFrames if size > 1 else SensorFrame}, kinds
    got = [(t, int(k)) for t, m in msgs for k in (m.steps if size > 1 else [m.step])]
    steps = [k for _, k in got]
    assert steps == list(range(steps[0], steps[0] + len(steps)))  # every step once, in order
    groups = bursts(got)[1:-1]  # the first and last may be cut by the subscription
    assert np.median([len(g) for g in groups]) == size, [len(g) for g in groups]
    if size > 1:
        assert np.median([len(m.steps) for _, m in msgs]) == size  # a burst is one message
        starts = [t for t, k in got if any(k == g[0] for g in groups)]
        assert 0.15 < float(np.median(np.diff(starts))) < 0.25  # one burst per 0.2 s of (real)time


def test_lockstep_sends_batches_and_the_robot_acks_once_a_message(tmp_path):
    """``cslam world --lockstep-batch 8``: r1's frames come as SensorFrames of 8 steps, every step
    once and in order, and r1 sends one StepDone per message, for its last step (no feedback)."""
    from protocol.messages import StepDone

    sc = H.scenario_file(tmp_path / "one.json", "swarm-8", robots=1, steps=240)
    sw = HZ.Swarm(tmp_path / "logs", str(sc), ["r1"], seed=3, pace="lockstep", linger=1,
                  world_args=["--lockstep-batch", "8"])
    frames: list[bytes] = []
    acks: list[bytes] = []
    lock = threading.Lock()

    def keep(into: list[bytes]):
        def on(sample) -> None:  # only keeps the bytes
            with lock:
                into.append(bytes(sample.payload.to_bytes()))
        return on
    try:
        sw.start()
        with open_session(ZenohOptions(connect=(sw.world_ep,), multicast_scouting=False)) as s, \
                s.declare_subscriber(keys.frames(sw.swarm, "r1"), keep(frames)), \
                s.declare_subscriber(keys.step_done(sw.swarm, "r1"), keep(acks)):
            H.poll(lambda: sw.nodes["world"].proc.poll() is not None, 120, "the world's end", 0.2)
    finally:
        sw.close()
    with lock:
        batches = [decode(b, SensorFrames) for b in frames]
        done = [decode(b, StepDone).step for b in acks]
    steps = [int(k) for m in batches for k in m.steps]
    assert steps == list(range(steps[0], 241)) and steps[0] <= 9  # subscribed within the first batch
    assert all(len(m.steps) == 8 for m in batches)  # 240 = 30 x 8
    ends = [int(m.steps[-1]) for m in batches]
    assert done[-len(ends):] == ends and len(done) <= len(ends) + 1  # one ack per message, its last step


def test_lockstep_batch_below_one_is_a_usage_error(tmp_path):
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "swarm.cli.main", "world", "--lockstep-batch", "0"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--lockstep-batch must be >= 1" in proc.stderr
