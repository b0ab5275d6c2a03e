"""PNG plots of a run: the map with trajectories (paper Fig. 3) and error curves (Figs. 4-5).

The ``*_figure`` functions build and return a matplotlib Figure (tests inspect it); the
``plot_*`` functions save it as a PNG and close it.  Legends sit outside the axes
(beside them; the PNG is cropped to include them) so they never hide data.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import NamedTuple

import numpy as np

# tab10 without green (the true landmarks) and grey (generic legend entries)
ROBOT_COLORS = ("tab:blue", "tab:orange", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan")
METHOD_STYLES = ("-", "--", "-.", ":")


class FusedView(NamedTuple):
    """The fused map drawn on map.png: ``robot``'s copy of method ``method`` (rmse [m], nan if unknown)."""

    ids: np.ndarray
    xy: np.ndarray
    method: str
    rmse: float
    robot: str


def pyplot():
    """matplotlib.pyplot on the Agg backend (imported on first use: ~0.35 s)."""
    import matplotlib  # lazy: matplotlib ~1 s, only when plotting (--no-plots skips it)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: matplotlib, after use("Agg")

    return plt


def _finite(x) -> bool:
    return x is not None and math.isfinite(float(x))


def best_fused(metrics: dict, final_fused: dict) -> tuple[str, float] | None:
    """(method, final landmark RMSE [m]) of the fusion method with the lowest RMSE in ``metrics``.

    Only methods with a fused map in ``final_fused`` count; one whose RMSE is unknown is
    taken (rmse nan) only when none is known.  None when no fusion ran.
    """
    named = [(name, m.get("landmark_rmse_m")) for name, m in metrics.get("methods", {}).items()
             if name != "fastslam2" and final_fused.get(name)]
    scored = [(float(r), name) for name, r in named if _finite(r)]
    if scored:
        rmse, name = min(scored)
        return name, rmse
    return (named[0][0], float("nan")) if named else None


def fault_note(fault) -> str:
    """Legend text for a scenario fault, e.g. ``faulty: offset +5.0, +0.0 m``."""
    kind = getattr(fault.kind, "value", fault.kind)
    detail = {"offset": lambda f: f"{f.dx:+.1f}, {f.dy:+.1f} m",
              "noise": lambda f: f"sigma {f.sigma:.1f} m",
              "drift": lambda f: f"{getattr(f, 'vx', 0.0):+.3g}, {getattr(f, 'vy', 0.0):+.3g} m/step",
              "rotate": lambda f: f"{math.degrees(getattr(f, 'angle', 0.0)):+.1f} deg about "
                                  f"({getattr(f, 'cx', 0.0):.0f}, {getattr(f, 'cy', 0.0):.0f}) m"}.get(kind)
    text = f"faulty: {kind}" + (f" {detail(fault)}" if detail else "")
    return text + (f" from step {fault.from_step}" if getattr(fault, "from_step", 0) else "")


def fused_title(fused: FusedView | None) -> str:
    """First title line of map.png: which fused map is drawn and its RMSE."""
    if fused is None:
        return "local maps only (no fusion ran)"
    rmse = f"{fused.rmse:.2f} m RMSE" if _finite(fused.rmse) else "RMSE unknown"
    return f"fused map: {fused.method} ({rmse}, {fused.robot}'s copy)"


def _robot_layers(ax, rid: str, color: str, est, true, xy, note: str | None):
    """Draw one robot (dotted path and triangles when faulty); return its legend handle."""
    from matplotlib.lines import Line2D  # lazy: matplotlib, only when plotting

    style, marker = (":", "v") if note else ("-", ".")
    ax.plot(true[:, 0], true[:, 1], "--", color=color, lw=0.8, alpha=0.6)
    ax.plot(est[:, 0], est[:, 1], style, color=color, lw=1.8 if note else 1.2)
    if xy is not None and len(xy):
        ax.plot(xy[:, 0], xy[:, 1], marker, color=color, ms=5 if note else 6, ls="none")
    label = f"{rid} path estimate + local landmarks" + (f" ({note})" if note else "")
    return Line2D([], [], color=color, ls=style, lw=1.5, marker=marker, ms=7, label=label)


def map_figure(truth: np.ndarray, traj_est: dict, traj_true: dict, maps: dict,
               fused: FusedView | None = None, faults: dict[str, str] | None = None):
    """Map figure: true landmarks, each robot's true/estimated path and local landmarks, the fused map.

    maps : robot -> (ids, xy); faults : robot -> note (``fault_note``) for faulty robots.
    """
    from matplotlib.lines import Line2D  # lazy: matplotlib, only when plotting

    plt, faults = pyplot(), faults or {}
    fig, ax = plt.subplots(figsize=(8, 7))  # no constrained layout: it misplaces fixed-aspect axes
    handles = ax.plot(truth[:, 0], truth[:, 1], "*", color="tab:green", ms=9, ls="none", label="true landmarks")
    handles.append(Line2D([], [], color="grey", ls="--", lw=0.8, label="true paths (dashed, robot's colour)"))
    for i, rid in enumerate(sorted(traj_est)):
        xy = maps[rid][1] if rid in maps else None
        handles.append(_robot_layers(ax, rid, ROBOT_COLORS[i % len(ROBOT_COLORS)], traj_est[rid],
                                     traj_true[rid], xy, faults.get(rid)))
    if fused is not None:
        handles += ax.plot(fused.xy[:, 0], fused.xy[:, 1], "kx", ms=6, ls="none",
                           label=f"fused map ({fused.method}, {fused.robot}'s copy)")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(alpha=0.2)
    ax.set_title(f"{fused_title(fused)}\ntrajectories and landmark estimates", fontsize=11)
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, fontsize=8)
    return fig


def plot_map(path: Path, truth: np.ndarray, traj_est: dict, traj_true: dict, maps: dict,
             fused: FusedView | None = None, faults: dict[str, str] | None = None) -> None:
    """Save ``map_figure(...)`` as a PNG at ``path``."""
    _save(map_figure(truth, traj_est, traj_true, maps, fused, faults), path)


def _series(values) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in values], dtype=float)


def errors_figure(curve: dict, rendezvous: int | None = None):
    """x- and y-error curves of every method against the step (paper Figs. 4-5)."""
    plt = pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True, layout="constrained")
    steps = np.asarray(curve["step"])
    methods = [m for m in curve if m != "step"]
    for i, method in enumerate(methods):
        local = method == "fastslam2"
        style = "-" if local else METHOD_STYLES[(i - 1) % len(METHOD_STYLES)]
        label = "fastslam2 (local maps)" if local else method
        for ax, key in zip(axes, ("x_err_m", "y_err_m")):
            ax.plot(steps, _series(curve[method][key]), style, label=label, lw=2.2 if local else 1.3)
    for ax, name in zip(axes, ("x-error [m]", "y-error [m]")):
        ax.set_ylabel(name)
        if rendezvous is not None:
            ax.axvline(rendezvous, color="grey", ls=":", lw=1.2, label=f"rendezvous (step {rendezvous})")
        ax.grid(alpha=0.3)
    axes[1].set_xlabel("step (0.025 s)")
    fig.suptitle("mean absolute landmark error over the landmarks known at each step", fontsize=11)
    fig.legend(handles=axes[0].get_legend_handles_labels()[0], loc="outside right upper", fontsize=8)
    return fig


def plot_errors(path: Path, curve: dict, rendezvous: int | None = None) -> None:
    """Save ``errors_figure(...)`` as a PNG at ``path``."""
    _save(errors_figure(curve, rendezvous), path)


def _save(fig, path: Path) -> None:
    fig.savefig(path, dpi=110, bbox_inches="tight")  # the PNG includes a legend beside the axes
    pyplot().close(fig)
