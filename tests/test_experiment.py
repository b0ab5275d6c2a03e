"""``cslam experiment``: parallel seeds, tables, paired statistics, fault factors."""
import json
import subprocess
import sys

import numpy as np

from swarm.report.seeds import interval, paired


def test_interval_and_paired_statistics():
    mean, lo, hi = interval([1.0, 2.0, 3.0, float("nan")])
    assert mean == 2.0 and lo < 2.0 < hi
    recs = [{"seed": s, "a.post": 1.0 + 0.01 * s, "b.post": 2.0 + 0.02 * s} for s in range(10)]
    (row,) = paired(recs, ["a", "b"], "post")
    assert row["a_wins"] == 10 and row["b_wins"] == 0 and row["wilcoxon_p"] < 0.01


def test_experiment_cli_on_byzantine(tmp_path):
    out = tmp_path / "exp"
    res = subprocess.run([sys.executable, "-m", "swarm.cli.main", "experiment", "--scenario", "byzantine-5",
                          "--seeds", "2", "--steps", "900", "--fusion", "mp,robust", "--jobs", "2", "--out", str(out)],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    data = json.loads((out / "experiment.json").read_text())
    assert [r["method"] for r in data["table"]] == ["fastslam2", "mp", "robust", "optimum", "optimum_solo"]
    assert all(r["x_optimum"] > 0 for r in data["table"])  # per-seed RMSE / optimum RMSE, a ratio column
    assert len(data["records"]) == 2 and {r["seed"] for r in data["records"]} == {1, 2}
    for rec in data["records"]:
        assert rec["n.majority"] > 0 and np.isfinite(rec["robust.err.majority"])
    assert set(data["fault_factors"]) == {"mp", "robust"}
    assert all(p["a_wins"] + p["b_wins"] <= p["n"] for p in data["paired"])
    for name in ("table.md", "table.csv", "paired.csv", "records.csv", "experiment.png"):
        assert (out / name).stat().st_size > 0
    assert "| robust |" in (out / "table.md").read_text()


def test_the_ratio_column_reads_unknown_starts_against_their_own_floor():
    from swarm.report.experiment import markdown, method_table

    loop = {"median_nees": 9.0, "pose_rmse": 0.3, "table1_rho": 0.5}
    known = [{"seed": s, "mp.rmse": 0.4 + 0.01 * s, "optimum.rmse": 0.1, **loop} for s in range(3)]
    unknown = [dict(r, **{"optimum_anchored.rmse": 0.2}) for r in known]
    (row,) = method_table(known, ["mp"])
    assert row["floor"] == "optimum" and row["x_optimum"] == np.mean([4.0, 4.1, 4.2])
    (row,) = method_table(unknown, ["mp"])
    assert row["floor"] == "optimum_anchored" and row["x_optimum"] == np.mean([2.0, 2.05, 2.1])
    assert "RMSE / optimum_anchored" in markdown("s", [row], [], None, unknown)
    assert "x_optimum" not in method_table([{"seed": 1, "mp.rmse": 0.4}], ["mp"])[0]
