"""The PNGs drawn by a child process (``swarm.report.painter.Painters``) are the ones drawn here."""
import os
import subprocess
import sys

import numpy as np
import pytest

from swarm.report.files import OutputError
from swarm.report.painter import Figure, InlinePainter, Painters, PlotError, PlotJob


def job(out) -> PlotJob:
    """A small run's figures: two robots, five landmarks, 50 poses each."""
    rng = np.random.default_rng(4)
    truth = rng.uniform(0, 20, size=(5, 2))
    traj = {r: np.cumsum(rng.normal(0, 0.3, size=(50, 3)), axis=0) for r in ("r1", "r2")}
    est = {r: t + rng.normal(0, 0.1, size=t.shape) for r, t in traj.items()}
    maps = {r: (np.arange(4), truth[:4] + rng.normal(0, 0.2, size=(4, 2))) for r in traj}
    steps = list(range(0, 50, 10))
    errors = {"x_err_m": [0.1 * i for i in range(5)], "y_err_m": [None, 0.2, 0.3, 0.2, 0.1]}
    curve = {"step": steps, "fastslam2": errors}
    return PlotJob(out, truth, est, traj, maps, None, {"r2": "shifted 5 m"}, curve, 20)


def test_children_draw_the_same_pngs_as_this_process(tmp_path):
    here, there = tmp_path / "here", tmp_path / "there"
    here.mkdir()
    there.mkdir()
    inline = InlinePainter().draw(job(here))
    with Painters() as painters:
        drawn = painters.draw(job(there))
    assert [p.name for p in drawn] == [p.name for p in inline] == [f.value for f in Figure]
    for a, b in zip(inline, drawn):
        assert a.read_bytes() == b.read_bytes() and a.stat().st_size > 10_000


def test_an_unwritable_directory_is_an_output_error(tmp_path):
    with Painters() as painters:
        with pytest.raises(OutputError, match="cannot write map.png"):
            painters.draw(job(tmp_path / "missing"))


def test_leaving_without_a_job_ends_the_child():
    with Painters() as painters:
        child = painters._child
        assert child.poll() is None  # waiting for its job
    assert child.returncode is not None
    with pytest.raises(ProcessLookupError):
        os.kill(child.pid, 0)


def test_a_child_whose_parent_left_draws_nothing(tmp_path):
    done = subprocess.run([sys.executable, "-m", "swarm.report.painter"], stdin=subprocess.DEVNULL,
                          capture_output=True, cwd=tmp_path, env={**os.environ, "PYTHONPATH": os.getcwd()},
                          timeout=60)
    assert done.returncode == 0 and done.stderr == b""
    assert list(tmp_path.iterdir()) == []


def test_a_figure_that_fails_is_a_plot_error_with_its_traceback(tmp_path):
    bad = job(tmp_path)._replace(curve={"step": [0, 10], "fastslam2": {}})  # no error series to draw
    with Painters() as painters:
        with pytest.raises(PlotError, match="KeyError: 'x_err_m'"):
            painters.draw(bad)
    assert (tmp_path / "map.png").stat().st_size > 10_000  # the other figure was drawn
