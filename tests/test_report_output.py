"""Output a person reads: the summary table, the outputs line, plain progress lines, the plots."""
import dataclasses
import io
import math

import matplotlib.pyplot as plt
import pytest
from rich.console import Console

from sim.builtins import resolve
from swarm.cli.progress import progress_bar
from swarm.report.experiment import experiment_figure
from swarm.report.plots import best_fused, errors_figure, fault_note, map_figure
from swarm.report.summary import build_metrics
from swarm.report.table import file_groups, outputs_line, print_summary
from swarm.report.write import INLINE, fused_view, write_outputs
from swarm.run.simulate import simulate


@pytest.fixture(scope="module")
def run():
    """byzantine-5 (r3 faulty) for 600 steps with two fusion rules: (RunResult, metrics)."""
    sc = dataclasses.replace(resolve("byzantine-5"), steps=600)
    res = simulate(sc, 1, ["mp", "robust"])
    return res, build_metrics(res, 1.0)


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def _render(metrics, out, written) -> str:
    buf = io.StringIO()
    print_summary(metrics, out, written, console=Console(file=buf, width=120))
    return buf.getvalue()


def test_table_keeps_units_and_brackets():
    metrics = {"scenario": "odd[name]", "seed": 3, "steps": 10, "wall_s": 0.5,
               "methods": {"fastslam2": {"landmark_rmse_m": 0.25}, "mp": {"landmark_rmse_m": float("nan")}},
               "post_rendezvous_mean_err_m": {"fastslam2": 0.125}}
    text = _render(metrics, "o", [])
    assert "landmark RMSE [m]" in text and "post-rendezvous mean err [m]" in text
    assert "odd[name] seed 3" in text and "0.250" in text and "0.125" in text
    assert "mp" in text and "-" in text  # nan shown as "-"


def test_outputs_line_lists_what_was_written(run, tmp_path):
    res, metrics = run
    for plots in (False, True):
        out = tmp_path / f"plots{plots}"
        out.mkdir()
        written = write_outputs(res, metrics, out, INLINE if plots else None)
        assert {p.name for p in written} == {p.name for p in out.iterdir()}
        line = _render(metrics, out, written).strip().splitlines()[-1]
        assert line.startswith(f"outputs in {out}/ (metrics.json, traj_*.tum, map_*.csv, fused_*.csv")
        assert ("map.png" in line) == plots and ("errors.png" in line) == plots
    assert outputs_line("d", []) == "no outputs written in d/"


def test_file_groups_collapse_families_only():
    names = ["metrics.json", "traj_r1_est.tum", "traj_r1_gt.tum", "map_r1.csv", "fused_mp.csv", "map.png"]
    assert file_groups(names) == ["metrics.json", "traj_*.tum", "map_r1.csv", "fused_mp.csv", "map.png"]


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def _drive(stream, clock, enabled=None, total=100, schedule=((1, 10), (5, 50), (6, 60), (10.5, 90), (11, 100))):
    with progress_bar(total, "sim", enabled, unit="step", stream=stream, clock=clock, every_s=5.0) as update:
        for t, done in schedule:
            clock.t = t
            update(done)
        update(total)  # a repeated final update adds nothing


def test_plain_progress_lines_when_not_a_terminal():
    buf, clock = io.StringIO(), FakeClock()
    _drive(buf, clock)
    assert buf.getvalue().splitlines() == ["sim: step 50/100 (50%), 5.0 s elapsed, ~5 s left",
                                           "sim: step 90/100 (90%), 10.5 s elapsed, ~1 s left",
                                           "sim: step 100/100 (100%), 11.0 s elapsed"]


def test_short_run_and_no_progress_print_nothing():
    buf = io.StringIO()
    _drive(buf, FakeClock(), schedule=((1, 50), (2, 100)))
    _drive(buf, FakeClock(), enabled=False)
    assert buf.getvalue() == ""


class FakeTerminal(io.StringIO):
    def isatty(self):
        return True


def test_terminal_gets_the_rich_bar_not_lines():
    buf = FakeTerminal()
    _drive(buf, FakeClock())
    assert buf.getvalue() and "elapsed" not in buf.getvalue()


def _overlap(a, b) -> bool:
    return a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1


def _map(res, metrics):
    maps = {rid: (m.ids, m.xy) for rid, m in res.final_local.items()}
    faults = {f.robot: fault_note(f) for f in res.scenario.faults}
    fig = map_figure(res.scenario.landmarks, res.traj_est, res.traj_true, maps, fused_view(res, metrics), faults)
    fig.canvas.draw()
    return fig, fig.axes[0]


def test_map_title_names_the_best_fused_method(run):
    res, metrics = run
    rmse = {m: b["landmark_rmse_m"] for m, b in metrics["methods"].items() if m != "fastslam2"}
    best = min(rmse, key=rmse.get)
    _, ax = _map(res, metrics)
    assert ax.get_title().startswith(f"fused map: {best} ({rmse[best]:.2f} m RMSE")
    other = "robust" if best == "mp" else "mp"  # make the other rule the best: the title follows the metrics
    tweaked = {**metrics, "methods": {**metrics["methods"], other: {"landmark_rmse_m": 0.01}}}
    assert best_fused(tweaked, res.final_fused) == (other, 0.01)
    assert _map(res, tweaked)[1].get_title().startswith(f"fused map: {other} (0.01 m RMSE")
    no_fusion = {**metrics, "methods": {"fastslam2": metrics["methods"]["fastslam2"]}}
    assert best_fused(no_fusion, res.final_fused) is None


def test_map_legend_outside_with_faulty_robot_and_dots(run):
    res, metrics = run
    _, ax = _map(res, metrics)
    legend = ax.get_legend()
    assert not _overlap(legend.get_window_extent(), ax.get_window_extent())
    texts = [t.get_text() for t in legend.get_texts()]
    faulty = [t for t in texts if "faulty: offset" in t]
    assert len(faulty) == 1 and faulty[0].startswith("r3 ")
    assert sum("local landmarks" in t for t in texts) == len(res.scenario.robots)
    r3 = legend.legend_handles[texts.index(faulty[0])]
    r1 = legend.legend_handles[[t.startswith("r1 ") for t in texts].index(True)]
    assert (r3.get_linestyle(), r3.get_marker()) != (r1.get_linestyle(), r1.get_marker())


def test_errors_legend_outside_names_rendezvous():
    curve = {"step": [0, 10, 20], "fastslam2": {"x_err_m": [1, 0.5, None], "y_err_m": [1, 0.4, 0.3]},
             "mp": {"x_err_m": [1, 0.3, 0.2], "y_err_m": [1, 0.2, 0.1]}}
    fig = errors_figure(curve, rendezvous=10)
    fig.canvas.draw()
    (legend,) = fig.legends
    texts = [t.get_text() for t in legend.get_texts()]
    assert "rendezvous (step 10)" in texts and "mp" in texts and any("fastslam2" in t for t in texts)
    assert not any(_overlap(legend.get_window_extent(), ax.get_window_extent()) for ax in fig.axes)


def test_experiment_plot_explains_marks_and_counts_seeds():
    records = [{"seed": s, "fastslam2.post": 0.1 * s, "fastslam2.rmse": 0.2 * s,
                "mp.post": 0.15 * s, "mp.rmse": math.nan if s == 1 else 0.1} for s in range(1, 5)]
    fig = experiment_figure(records, ["fastslam2", "mp"], "byzantine-5", 700)
    fig.canvas.draw()
    assert fig.get_suptitle() == "byzantine-5: 4 seeds, 700 steps each"
    (legend,) = fig.legends
    texts = " | ".join(t.get_text() for t in legend.get_texts())
    assert "median" in texts and "mean" in texts and "one seed" in texts
    assert not any(_overlap(legend.get_window_extent(), ax.get_window_extent()) for ax in fig.axes)


def test_fault_notes_name_kind_and_size():
    from swarm.core.faults import Fault

    assert fault_note(Fault("r3", "offset", dx=5.0)) == "faulty: offset +5.0, +0.0 m"
    assert fault_note(Fault("r2", "noise", sigma=2.0, from_step=300)) == "faulty: noise sigma 2.0 m from step 300"
