"""``cslam simulate`` end to end in a subprocess: outputs, formats, determinism, bad input."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest


def cslam(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "swarm.cli.main", *args], capture_output=True, text=True,
                          timeout=timeout, env={**os.environ, "PYTHONHASHSEED": "0"})


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim")
    res = cslam("simulate", "--scenario", "paper-square", "--seed", "2", "--steps", "2800", "--out", str(out))
    assert res.returncode == 0, res.stderr
    return out


def test_metrics_json_fields(run_dir):
    m = json.loads((run_dir / "metrics.json").read_text())
    assert m["scenario"] == "paper-square" and m["seed"] == 2 and m["steps"] == 2800 and m["particles"] == 100
    assert set(m["robots"]) == {"r1", "r2"} and m["wall_s"] > 0
    for r in m["robots"].values():
        assert 0 < r["landmark_rmse_m"] < 5 and 0 < r["pose_rmse_m"] < 5
    assert {"fastslam2", "mp", "tmp", "mean", "best", "gm", "robust"} <= set(m["methods"])
    assert len(m["curve"]["step"]) == len(m["curve"]["fastslam2"]["x_err_m"]) == len(m["curve"]["tmp"]["y_err_m"])
    assert 2100 <= m["rendezvous_step"] <= 2700
    seen = [lm for lm in m["landmarks"] if lm["seen_by"]]
    assert seen and all(set(lm["first_seen_step"]) == set(lm["seen_by"]) == set(lm["final_err_m"]) for lm in seen)
    shared = [lm for lm in seen if len(lm["seen_by"]) == 2]
    assert shared and all(lm["fused_err_m"]["mp"] is not None for lm in shared)
    assert set(m["post_rendezvous_mean_err_m"]) >= {"fastslam2", "mp", "tmp"}
    assert any(len(w) == 2 for w in m["robot_weights"]["tmp"].values())


def test_tum_trajectories_and_maps(run_dir):
    for rid in ("r1", "r2"):
        est = np.loadtxt(run_dir / f"traj_{rid}_est.tum")
        gt = np.loadtxt(run_dir / f"traj_{rid}_gt.tum")
        assert est.shape == gt.shape == (2801, 8)
        assert np.allclose(np.linalg.norm(est[:, 4:], axis=1), 1.0) and np.all(est[:, 3] == 0)
        assert np.all(np.diff(est[:, 0]) > 0)
        lm = np.genfromtxt(run_dir / f"map_{rid}.csv", delimiter=",", names=True)
        assert {"id", "x", "y", "first_seen_step"} <= set(lm.dtype.names) and len(lm) > 10
    for name in ("map.png", "errors.png", "fused_tmp.csv"):
        assert (run_dir / name).stat().st_size > 1000 or name.endswith(".csv")


def test_heading_in_tum_is_yaw_about_z(run_dir):
    gt = np.loadtxt(run_dir / "traj_r2_gt.tum")
    yaw = 2 * np.arctan2(gt[:, 6], gt[:, 7])
    assert abs(np.cos(yaw[0]) - (-1.0)) < 1e-6  # r2 starts heading west (phi = pi)


def test_same_seed_same_bytes(tmp_path):
    outs = []
    for name in ("a", "b"):
        res = cslam("simulate", "--steps", "300", "--seed", "5", "--no-plots", "--out", str(tmp_path / name))
        assert res.returncode == 0, res.stderr
        outs.append((tmp_path / name / "traj_r1_est.tum").read_bytes())
    assert outs[0] == outs[1]


@pytest.mark.parametrize("args, word", [
    (["--scenario", "nope"], "unknown scenario"),
    (["--scenario", "{tmp}/bad.json"], "invalid JSON"),
    (["--scenario", "{tmp}/missing.json"], "cannot read"),
    (["--out", "/proc/cslam-cannot-write"], "cannot write"),
    (["--fusion", "mp,zz"], "unknown fusion method"),
])
def test_bad_input_is_one_line_exit_2(tmp_path, args, word):
    (tmp_path / "bad.json").write_text("{")
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    res = cslam("simulate", "--steps", "10", "--out", str(tmp_path / "o"), *args)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and word in lines[0] and "Traceback" not in res.stderr


def test_nn_association_reports_precision_and_recall(tmp_path):
    out = tmp_path / "nn"
    res = cslam("simulate", "--steps", "3200", "--seed", "2", "--association", "nn", "--fusion", "mp,robust",
                "--no-plots", "--out", str(out))
    assert res.returncode == 0, res.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["association"]["mode"] == "nn" and m["association"]["rounds"] > 0
    assert m["association"]["precision"] >= 0.95 and m["association"]["recall"] >= 0.95
    assert m["methods"]["mp"]["landmark_rmse_m"] < 3.0
