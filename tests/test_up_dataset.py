"""``cslam up --dataset mrclam:DIR``: the world replays the committed MRCLAM slice to five robot processes.

(a) the replay plan matches ``simulate_dataset`` (rounds, frames published once each, in
order, ticks restored on the robot); (b) lockstep ``up`` equals ``simulate_dataset`` (local
maps bit for bit, fused within 1e-6 m, same metrics and TUM trajectories); (c) a paced run
(dataset seconds per wall second) keeps the local maps and takes its time; (d) a robot
killed mid-run is respawned from its checkpoint and still ends with the same local map.
Every process is killed in ``finally``.
"""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bench.harness import cmdline, descendants
from swarm.run.dataset import simulate_dataset
from sim.dataset_plan import plan
from sim.dataset_world import DatasetWorld, filter_frame
from swarm.report.summary import build_metrics

SLICE = Path(__file__).parent / "data" / "mrclam_slice"
CLI = [sys.executable, "-m", "swarm.cli.main"]
ROBOTS = ["r1", "r2", "r3", "r4", "r5"]


def _kill_all(proc: subprocess.Popen) -> None:
    for pid in [proc.pid] + descendants(proc.pid):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    proc.wait(timeout=10)


def _up(out: Path, *extra: str, timeout: float = 90) -> str:
    proc = subprocess.Popen(CLI + ["up", "--dataset", f"mrclam:{SLICE}", "--out", str(out), "--no-plots",
                                   "--no-progress", "--timeout", "80", *extra], stderr=subprocess.PIPE, text=True)
    try:
        _, err = proc.communicate(timeout=timeout)
    finally:
        _kill_all(proc)
    assert proc.returncode == 0, err
    return err


@pytest.fixture(scope="module")
def reference():
    return simulate_dataset(SLICE, methods=["mp", "tmp"])


def _same_local_maps(out: Path, res) -> None:
    got = np.load(out / "maps.npz")
    for rid, m in res.final_local.items():
        assert np.array_equal(got[f"local_{rid}_ids"], m.ids), rid
        assert np.array_equal(got[f"local_{rid}_xy"], m.xy), rid  # bit for bit


def test_plan_matches_the_in_process_replay(reference):
    p = plan(SLICE)
    assert p.rounds == reference.record_steps and p.result_scenario().steps == reference.scenario.steps
    assert len(p.order) == reference.extra["dataset"]["frames"]
    world, seen = DatasetWorld(p), {r: [] for r in ROBOTS}
    while not world.done():
        for r, frames in world.advance().items():
            for f in frames:
                assert filter_frame(f).step == world.step  # the robot re-derives the tick from t
                seen[r].append(f.step)
    for r in ROBOTS:
        assert seen[r] == list(range(1, p.robot[r].frames + 1))  # every frame once, in order
        assert len(reference.traj_est[r]) == p.robot[r].frames
        assert sum(len(v) for v in p.robot[r].rounds_after.values()) == len(p.rounds)


def test_up_dataset_lockstep_equals_simulate_dataset(tmp_path, reference):
    out = tmp_path / "up"
    _up(out, "--pace", "lockstep", "--fusion", "mp,tmp")
    _same_local_maps(out, reference)
    got = np.load(out / "maps.npz")
    for method, per in reference.final_fused.items():
        assert per
        for rid, f in per.items():
            assert np.array_equal(got[f"fused_{method}_{rid}_ids"], f.ids)
            np.testing.assert_allclose(got[f"fused_{method}_{rid}_xy"], f.positions, rtol=0, atol=1e-6)
    metrics = json.loads((out / "metrics.json").read_text())
    want = json.loads(json.dumps(build_metrics(reference, metrics["wall_s"])))
    assert metrics["steps"] == want["steps"] and metrics["curve"]["step"] == reference.record_steps
    assert set(metrics["robots"]) == set(ROBOTS) and metrics["dataset"] == want["dataset"]
    for rid in ROBOTS:
        for key in ("landmark_rmse_m", "landmarks"):
            a, b = metrics["robots"][rid].get(key), want["robots"][rid].get(key)
            assert a == b or (a is None and b != b), (rid, key, a, b)
    for method in ("mp", "tmp"):
        np.testing.assert_allclose(metrics["methods"][method]["landmark_rmse_m"],
                                   want["methods"][method]["landmark_rmse_m"], rtol=0, atol=1e-6)
    for rid in ROBOTS:
        est, gt = np.loadtxt(out / f"traj_{rid}_est.tum"), np.loadtxt(out / f"traj_{rid}_gt.tum")
        assert len(est) == len(reference.traj_est[rid]) and len(gt) > 0
    assert json.loads((out / "status.json").read_text()).keys() == set(ROBOTS)


def test_up_dataset_subset_of_robots_equals_simulate_dataset(tmp_path):
    """``--robots r3,r1``: only those robot processes run, in that order, as the in-process replay."""
    robots = ["r3", "r1"]
    ref = simulate_dataset(SLICE, methods=["mp"], robots=robots)
    out = tmp_path / "up"
    _up(out, "--pace", "lockstep", "--fusion", "mp", "--robots", ",".join(robots))
    assert set(ref.final_local) == set(robots)
    _same_local_maps(out, ref)
    got = np.load(out / "maps.npz")
    assert not any(k.startswith(("local_r2", "local_r4", "local_r5")) for k in got.files), got.files
    for rid, f in ref.final_fused["mp"].items():
        np.testing.assert_allclose(got[f"fused_mp_{rid}_xy"], f.positions, rtol=0, atol=1e-6)
    assert json.loads((out / "status.json").read_text()).keys() == set(robots)
    assert sorted(p.name for p in (out / "logs").iterdir()) == ["r1.log", "r3.log", "world.log"]


def test_up_dataset_paced(tmp_path):
    out = tmp_path / "paced"
    _up(out, "--pace", "4", "--duration", "6", "--fusion", "mp")
    _same_local_maps(out, simulate_dataset(SLICE, methods=["mp"], t_end=6))
    wall = float(re.search(r"published \d+ of \d+ steps in ([\d.]+) s", (out / "logs" / "world.log").read_text())[1])
    assert wall >= 6 / 4 - 0.2  # 4 dataset seconds per wall second
    assert json.loads((out / "metrics.json").read_text())["steps"] == 160  # rounds at 2 s and 4 s


def test_up_dataset_respawns_a_killed_robot(tmp_path, reference):
    out = tmp_path / "respawn"
    proc = subprocess.Popen(CLI + ["up", "--dataset", f"mrclam:{SLICE}", "--pace", "3", "--respawn", "1",
                                   "--checkpoint-every", "50", "--out", str(out), "--no-plots", "--no-progress",
                                   "--timeout", "80"], stderr=subprocess.PIPE, text=True)
    try:
        deadline, victim = time.monotonic() + 30, None
        while victim is None:
            assert time.monotonic() < deadline and proc.poll() is None, "robot r3 never started"
            victim = next((p for p in descendants(proc.pid) if "r3" in cmdline(p)[-40:] and
                           "robot" in cmdline(p)), None)
            time.sleep(0.1)
        while not (out / "state" / "r3.ckpt").exists():
            assert time.monotonic() < deadline and proc.poll() is None, "r3 never checkpointed"
            time.sleep(0.05)
        os.kill(victim, signal.SIGKILL)
        _, err = proc.communicate(timeout=90)
    finally:
        _kill_all(proc)
    assert proc.returncode == 0, err
    assert "restarting it from its checkpoint" in err
    _same_local_maps(out, reference)


def test_up_dataset_bad_arguments(tmp_path):
    for extra in (["--dataset", "kitti:/tmp"], ["--dataset", f"mrclam:{SLICE}", "--steps", "10"],
                  ["--dataset", f"mrclam:{SLICE}", "--robots", "r1,r9"],
                  ["--dataset", f"mrclam:{SLICE}", "--robots", "r1,r1"],
                  ["--dataset", f"mrclam:{SLICE}", "--robots", ","]):
        res = subprocess.run(CLI + ["up", *extra, "--out", str(tmp_path / "o")], capture_output=True,
                             text=True, timeout=60)
        assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
    o = str(tmp_path / "o")
    for cmd in (["up", "--out", o], ["simulate", "--out", o], ["world"], ["robot", "--id", "r1"]):
        res = subprocess.run(CLI + [*cmd, "--robots", "r1"], capture_output=True, text=True, timeout=60)
        assert res.returncode == 2 and "--robots applies to --dataset runs only" in res.stderr, (cmd, res.stderr)
        # (--robots is for datasets: a scenario lists its robots)
    assert not (tmp_path / "o").exists()


def test_up_dataset_param_reaches_every_robot(tmp_path):
    """``--param``: the robot processes filter with the given noise and particle count, as the in-process
    replay with those parameters does (bit for bit), unlike the default's; metrics.json says which."""
    from sim.dataset_plan import MRCLAM_PARAMS

    robots = ["r3", "r2"]
    params = MRCLAM_PARAMS.replace(sigma_g=0.06, particles=40)
    ref = simulate_dataset(SLICE, methods=["mp"], robots=robots, params=params)
    default = simulate_dataset(SLICE, methods=["mp"], robots=robots)
    out = tmp_path / "up"
    _up(out, "--pace", "lockstep", "--fusion", "mp", "--robots", ",".join(robots),
        "--param", "sigma_g=0.06", "--param=particles=40")
    _same_local_maps(out, ref)
    assert not all(np.array_equal(ref.final_local[r].xy, default.final_local[r].xy) for r in robots)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["params"]["sigma_g"] == 0.06 and metrics["particles"] == 40
