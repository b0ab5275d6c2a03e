"""Write every output file of a run (the same set for ``simulate`` and ``up``)."""
from __future__ import annotations

from pathlib import Path

from swarm.report.files import write_json, write_map_csv, write_tum
from swarm.report.painter import InlinePainter, Painter, PlotJob
from swarm.report.plots import FusedView, best_fused, fault_note
from swarm.run.simulate import RunResult

INLINE = InlinePainter()


def write_outputs(res: RunResult, metrics: dict, out: Path, painter: Painter | None = INLINE) -> list[Path]:
    """metrics.json, traj_<id>_{est,gt}.tum, map_<id>.csv, fused_<method>.csv, map.png, errors.png.

    painter : draws the PNGs (``swarm.report.painter``: here, or in a child started before the
    run); None writes no PNGs. Returns the paths written, in that order.
    """
    written = [out / "metrics.json"]
    write_json(written[0], metrics)
    for rid in res.scenario.robot_ids():
        for kind, traj in (("est", res.traj_est[rid]), ("gt", res.traj_true[rid])):
            path = out / f"traj_{rid}_{kind}.tum"
            write_tum(path, res.robot_times(rid), traj)
            written.append(path)
        m = res.final_local[rid]
        path = out / f"map_{rid}.csv"
        write_map_csv(path, m.ids, m.xy, {"first_seen_step": m.first_seen})
        written.append(path)
    for method, per_robot in res.final_fused.items():
        if per_robot:
            f = per_robot[min(per_robot)]
            path = out / f"fused_{method}.csv"
            write_map_csv(path, f.ids, f.positions)
            written.append(path)
    if painter is not None:
        written += painter.draw(plot_job(res, metrics, out))
    return written


def fused_view(res: RunResult, metrics: dict) -> FusedView | None:
    """The best fused map by the run's metrics (first honest robot's copy); None without fusion."""
    best = best_fused(metrics, res.final_fused)
    if best is None:
        return None
    method, rmse = best
    per_robot = res.final_fused[method]
    robot = min(per_robot)
    return FusedView(per_robot[robot].ids, per_robot[robot].positions, method, rmse, robot)


def plot_job(res: RunResult, metrics: dict, out: Path) -> PlotJob:
    """What map.png (best fused map, faulty robots marked) and errors.png draw of a run."""
    maps = {rid: (m.ids, m.xy) for rid, m in res.final_local.items()}
    faults: dict[str, str] = {}
    for f in res.scenario.faults:
        faults[f.robot] = "; ".join(filter(None, (faults.get(f.robot), fault_note(f))))
    return PlotJob(out, res.scenario.landmarks, res.traj_est, res.traj_true, maps, fused_view(res, metrics),
                   faults, metrics["curve"], res.rendezvous_step)
