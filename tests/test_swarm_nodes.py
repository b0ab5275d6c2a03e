"""Real processes on loopback (explicit free ports, multicast off), polled to deadlines.

(a) ``cslam up`` in lockstep equals ``cslam simulate``'s maps (local bit for bit, fused
within 1e-6 m); (b) a robot survives malformed frames/maps and counts them; (c) ``up``
reports a child that dies and exits non-zero. Every process is killed in ``finally``.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np

from bench.harness import cmdline, descendants
from protocol import keys
from protocol.messages import Status
from protocol.transport import ZenohOptions, free_tcp_port, loopback_endpoint, open_session
from sim.builtins import builtin_dict
from swarm.node.collect import query
from sim.builtins import load as load_scenario
from swarm.run.simulate import simulate

CLI = [sys.executable, "-m", "swarm.cli.main"]


def _kill_all(procs: list[subprocess.Popen]) -> None:
    pids = [p.pid for p in procs] + [d for p in procs for d in descendants(p.pid)]
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    for p in procs:
        p.wait(timeout=10)


def test_up_lockstep_equals_simulate(tmp_path):
    out = tmp_path / "up"
    proc = subprocess.Popen(CLI + ["up", "--scenario", "paper-square", "--seed", "3", "--pace", "lockstep",
                                   "--steps", "600", "--out", str(out), "--no-plots", "--no-progress",
                                   "--fusion", "mp,tmp,ddf", "--timeout", "60"], stderr=subprocess.PIPE, text=True)
    try:
        _, err = proc.communicate(timeout=90)
    finally:
        _kill_all([proc])
    assert proc.returncode == 0, err
    res = simulate(load_scenario("paper-square", 600), 3, ["mp", "tmp", "ddf"])  # ddf: the marginals on the wire
    got = np.load(out / "maps.npz")
    for rid, m in res.final_local.items():
        assert np.array_equal(got[f"local_{rid}_ids"], m.ids)
        assert np.array_equal(got[f"local_{rid}_xy"], m.xy)  # bit for bit
    for method, per in res.final_fused.items():
        assert per
        for rid, f in per.items():
            assert np.array_equal(got[f"fused_{method}_{rid}_ids"], f.ids)
            np.testing.assert_allclose(got[f"fused_{method}_{rid}_xy"], f.positions, rtol=0, atol=1e-6)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["steps"] == 600 and metrics["curve"]["step"] == res.record_steps
    status = json.loads((out / "status.json").read_text())
    assert set(status) == {"r1", "r2"} and all(s["step"] == 600 for s in status.values())
    assert (out / "logs" / "world.log").exists() and (out / "map_r1.csv").exists()


def test_paced_bursts_give_the_local_maps_of_simulate(tmp_path):
    """A paced world sends each robot's burst as one SensorFrames (the default 0.1 s of world time: 4
    steps); the filters get the same frames in the same order, so the local maps equal simulate's
    bit for bit."""
    out = tmp_path / "up"
    proc = subprocess.run(CLI + ["up", "--scenario", "paper-square", "--seed", "5", "--pace", "8",
                                 "--steps", "600", "--out", str(out), "--no-plots", "--no-progress",
                                 "--fusion", "mp", "--timeout", "60"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = simulate(load_scenario("paper-square", 600), 5, ["mp"])
    got = np.load(out / "maps.npz")
    for rid, m in res.final_local.items():
        assert np.array_equal(got[f"local_{rid}_ids"], m.ids)
        assert np.array_equal(got[f"local_{rid}_xy"], m.xy)  # bit for bit
    status = json.loads((out / "status.json").read_text())
    assert all(s["step"] == 600 and sum(s["rejected"].values()) == 0 for s in status.values()), status


def _robot_status(session, swarm: str, robot: str) -> Status | None:
    got = query(session, keys.status(swarm, robot), Status, timeout=1.0)
    return got[0] if got else None


def test_robot_survives_malformed_messages(tmp_path):
    sc = builtin_dict("paper-square")
    sc["robots"] = sc["robots"][:1]
    sc["steps"] = 100_000
    path = tmp_path / "one.json"
    path.write_text(json.dumps(sc))
    swarm, wp, rp = f"t{os.getpid()}", free_tcp_port(), free_tcp_port()
    common = ["--scenario", str(path), "--seed", "2", "--swarm", swarm, "--no-multicast-scouting"]
    log = open(tmp_path / "procs.log", "wb")
    procs = [subprocess.Popen(CLI + ["world", *common, "-l", loopback_endpoint(wp)], stderr=log),
             subprocess.Popen(CLI + ["robot", "--id", "r1", *common, "-l", loopback_endpoint(rp),
                                     "-e", loopback_endpoint(wp)], stderr=log)]
    try:
        opts = ZenohOptions(mode="client", connect=(loopback_endpoint(wp),), multicast_scouting=False)
        deadline = time.monotonic() + 20
        session = None
        while session is None:
            try:
                ctx = open_session(opts)
                session = ctx.__enter__()
            except Exception:
                assert time.monotonic() < deadline, "world never came up"
                time.sleep(0.2)
        try:
            before = None
            while before is None or before.step < 5:
                assert time.monotonic() < deadline, "robot never stepped"
                before = _robot_status(session, swarm, "r1")
                time.sleep(0.1)
            session.put(keys.map_summary(swarm, "r9"), b"\x93\x01\x02")  # not a robot of the run: not received
            session.put(keys.frames(swarm, "r1"), b"\xc1 not msgpack")
            session.put(keys.frames(swarm, "r1"), b"\x93\x01\x02")
            while True:
                st = _robot_status(session, swarm, "r1")
                if st is not None and st.rejected.get("malformed", 0) >= 2 and st.step > before.step:
                    break
                assert time.monotonic() < deadline + 10, f"no rejection counted: {st}"
                time.sleep(0.1)
            assert sum(st.rejected.values()) == 2, st.rejected  # the two frames; r1 has no subscriber for map/r9
            assert all(p.poll() is None for p in procs)
        finally:
            ctx.__exit__(None, None, None)
    finally:
        _kill_all(procs)
        log.close()
    assert "rejected message" in (tmp_path / "procs.log").read_text()


def test_up_reports_a_child_that_dies(tmp_path):
    """A robot SIGKILLed without --respawn is reported and lost, and the run goes on with the
    other; once no robot is left, ``up`` ends with exit code 1 and leaves no process behind."""
    out, err_path = tmp_path / "up", tmp_path / "up.err"

    def robot(rid):
        return next((p for p in descendants(proc.pid) if rid in cmdline(p)[-40:] and "robot" in cmdline(p)), None)

    with open(err_path, "w") as err_file:
        proc = subprocess.Popen(CLI + ["up", "--seed", "1", "--steps", "100000", "--out", str(out),
                                       "--no-plots", "--no-progress"], stderr=err_file, text=True,
                                env=dict(os.environ, CSLAM_RUNTIME_DIR=str(tmp_path / "registry")))
    try:
        deadline, victim = time.monotonic() + 30, None
        while victim is None:
            assert time.monotonic() < deadline and proc.poll() is None, "robot r2 never started"
            victim = robot("r2")
            time.sleep(0.1)
        deadline = time.monotonic() + 60
        while not (out / "state" / "r2.ckpt").exists():  # let the run get going (step 100)
            assert time.monotonic() < deadline and proc.poll() is None, err_path.read_text()[-2000:]
            time.sleep(0.05)
        last = robot("r1")
        os.kill(victim, signal.SIGKILL)
        deadline = time.monotonic() + 30
        while "going on with r1" not in err_path.read_text():
            assert time.monotonic() < deadline and proc.poll() is None, err_path.read_text()[-2000:]
            time.sleep(0.1)
        os.kill(last, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        _kill_all([proc])
    err = err_path.read_text()
    assert proc.returncode == 1, err[-2000:]
    assert "r2 was killed by SIGKILL at world step" in err and "no robot left" in err
    assert not [p for p in descendants(proc.pid)]
