"""PNG plots of a run: the map with trajectories (paper Fig. 3) and error curves (Figs. 4-5)."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_map(path: Path, truth: np.ndarray, traj_est: dict, traj_true: dict, maps: dict, fused=None) -> None:
    """Map figure: true landmarks, each robot's true/estimated path and landmark estimates.

    maps : robot -> (ids, xy); fused : optional (ids, xy, label) drawn on top.
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 7))
    ax.plot(truth[:, 0], truth[:, 1], "g*", ms=9, label="true landmarks")
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, rid in enumerate(sorted(traj_est)):
        c = colors[i % len(colors)]
        ax.plot(traj_true[rid][:, 0], traj_true[rid][:, 1], "--", color=c, lw=0.8, alpha=0.6)
        ax.plot(traj_est[rid][:, 0], traj_est[rid][:, 1], "-", color=c, lw=1.2, label=f"{rid} estimate")
        ids, xy = maps[rid]
        ax.plot(xy[:, 0], xy[:, 1], ".", color=c, ms=6)
    if fused is not None:
        ax.plot(fused[1][:, 0], fused[1][:, 1], "kx", ms=6, label=fused[2])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="best", fontsize=8)
    ax.set_title("trajectories (dashed: truth) and landmark estimates")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_errors(path: Path, curve: dict, rendezvous: int | None = None) -> None:
    """x- and y-error curves of every method against the step (paper Figs. 4-5)."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    steps = np.asarray(curve["step"])
    for method, series in curve.items():
        if method == "step":
            continue
        for ax, key in zip(axes, ("x_err_m", "y_err_m")):
            y = np.array([np.nan if v is None else v for v in series[key]], dtype=float)
            ax.plot(steps, y, label=method, lw=1.8 if method == "fastslam2" else 1.2)
    for ax, key in zip(axes, ("x-error [m]", "y-error [m]")):
        ax.set_ylabel(key)
        if rendezvous is not None:
            ax.axvline(rendezvous, color="grey", ls=":", lw=1)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, ncol=4)
    axes[1].set_xlabel("step (0.025 s)")
    axes[0].set_title("mean absolute landmark error over the landmarks known at each step")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
