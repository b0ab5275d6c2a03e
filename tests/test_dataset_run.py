"""MRCLAM replay through filters and fusion (on the committed short slice of Dataset6)."""
import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from swarm.core.frames import Frame
from sim.dataset_plan import coalesce, merged_runs
from swarm.run.dataset import simulate_dataset

SLICE = Path(__file__).parent / "data" / "mrclam_slice"


def _frame(step, u, dt=0.02, observed=False):
    return Frame("r1", step, step * dt, dt, np.array(u, dtype=float), observed,
                 np.ones((1, 2)) if observed else np.zeros((0, 2)), np.array([0]) if observed else np.zeros(0, int))


def test_coalesce_merges_held_controls_up_to_an_observation():
    frames = [_frame(1, [0.1, 0]), _frame(2, [0.1, 0]), _frame(3, [0.1, 0], observed=True),
              _frame(4, [0.1, 0]), _frame(5, [0.2, 0]), *[_frame(6 + i, [0.2, 0]) for i in range(8)]]
    out = list(coalesce(frames, max_dt=0.1))
    assert [f.step for f in out] == [3, 4, 9, 13]
    assert out[0].observed and np.isclose(out[0].dt, 0.06) and np.isclose(out[2].dt, 0.1)
    assert np.isclose(sum(f.dt for f in out), sum(f.dt for f in frames))


def test_the_plan_merges_a_replay_as_coalesce_merges_its_frames():
    """The plan merges from the replay's arrays (``_restepped``); the same frames as ``coalesce``
    over the replay's Frame objects, re-stepped, field by field and bit for bit."""
    from sim.dataset_plan import _restepped, tick_of
    from sim.mrclam import load_run
    from sim.replay import mrclam_frames

    run, observed = load_run(SLICE), 0
    for rid in ("r1", "r2", "r3", "r4", "r5"):
        fast = [f for _, _, f in _restepped(rid, mrclam_frames(run, rid))]
        slow = [dataclasses.replace(f, step=tick_of(f.t)) for f in coalesce(mrclam_frames(run, rid))]
        assert len(fast) == len(slow) > 10
        observed += sum(f.observed for f in fast)
        for a, b in zip(fast, slow):
            assert (a.robot, a.step, a.t, a.dt, a.observed) == (b.robot, b.step, b.t, b.dt, b.observed)
            for name in ("control", "z", "ids"):
                assert getattr(a, name).tobytes() == getattr(b, name).tobytes() and getattr(a, name).shape == \
                    getattr(b, name).shape, name
    assert observed > 10  # the slice's measurements are among them


def test_merged_runs_ends_runs_at_observations_control_changes_and_max_dt():
    dt = [0.04, 0.04, 0.04, 0.02, 0.02, 0.05]
    same = np.array([True, True, True, False, True])
    observed = np.array([False, True, False, False, False, False])
    ends, dts = merged_runs(dt, same, observed, max_dt=0.1)  # frame 1 observes, frame 4 has another control
    assert ends == [1, 3, 5] and dts == [0.04 + 0.04, 0.04 + 0.02, 0.02 + 0.05]
    ends, dts = merged_runs(dt, same, np.zeros(6, dtype=bool), max_dt=0.07)  # 0.04 + 0.04 > 0.07
    assert ends == [0, 1, 3, 5] and dts == [0.04, 0.04, 0.04 + 0.02, 0.02 + 0.05]


@pytest.fixture(scope="module")
def replay():
    return simulate_dataset(SLICE, methods=["mp", "tmp", "mean"], fuse_every_s=1.0)


def test_replay_maps_and_trajectories(replay):
    res = replay
    assert set(res.final_local) == {"r1", "r2", "r3", "r4", "r5"}
    for rid, traj in res.traj_est.items():
        t = res.robot_times(rid)
        assert traj.shape == (len(t), 3) and np.all(np.diff(t) > 0)
        ok = np.isfinite(res.traj_true[rid][:, 0])
        err = np.hypot(*(traj[ok, :2] - res.traj_true[rid][ok, :2]).T)
        assert ok.sum() > 50 and np.median(err) < 1.0
    seen = [m for m in res.final_local.values() if len(m.ids)]
    assert seen and all(np.all((m.ids >= 0) & (m.ids < 15)) for m in seen)
    counts = res.extra["dataset"]["replay_counts"]
    assert counts["r2"]["robot_measurements"] > 0 and counts["r1"]["robot_measurements"] == 0
    assert sum(c["landmark_measurements"] for c in counts.values()) > 0
    assert res.extra["dataset"]["dropped_unknown_barcodes"]["r4"] == 3


def test_replay_cli_writes_metrics(tmp_path):
    out = tmp_path / "ds"
    res = subprocess.run([sys.executable, "-m", "swarm.cli.main", "simulate", "--dataset", f"mrclam:{SLICE}",
                          "--fusion", "mp,tmp", "--no-plots", "--out", str(out)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert set(m["robots"]) == {"r1", "r2", "r3", "r4", "r5"} and "dataset" in m
    assert {"fastslam2", "mp", "tmp"} <= set(m["methods"])
    rows = np.loadtxt(out / "traj_r3_est.tum")
    assert rows.shape[1] == 8 and len(rows) > 50


def test_replay_cli_bad_dataset(tmp_path):
    for arg in ("mrclam:/nonexistent", "kitti:/tmp"):
        res = subprocess.run([sys.executable, "-m", "swarm.cli.main", "simulate", "--dataset", arg,
                              "--out", str(tmp_path / "o")], capture_output=True, text=True, timeout=60)
        assert res.returncode == 2 and "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1
