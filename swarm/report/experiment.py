"""Files of ``cslam experiment``: per-seed records, per-method table, paired tests, plot."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from swarm.report.files import write_csv, write_json
from swarm.report.seeds import fault_factors, interval, paired
from swarm.run.optimum import OPTIMUM_METHODS


def ratio_floor(records: list[dict]) -> str | None:
    """The batch optimum the ratio column is read against: ``optimum_anchored`` when every record has it
    (unknown starts: a fused map lives in its robot's frame), else ``optimum_sightings`` (the robots used
    their measurements of each other: so does the floor), else ``optimum``, else None."""
    for floor in ("optimum_anchored", "optimum_sightings", "optimum"):
        if records and all(f"{floor}.rmse" in r for r in records):
            return floor
    return None


def method_table(records: list[dict], methods: list[str]) -> list[dict]:
    """Per method: mean and 95% interval of final landmark RMSE and post-rendezvous error, and
    (when the records hold the batch optimum) of the per-seed ratio RMSE / ``ratio_floor`` RMSE."""
    rows, floor = [], ratio_floor(records)
    for m in methods:
        r_mean, r_lo, r_hi = interval([r[f"{m}.rmse"] for r in records])
        p_mean, p_lo, p_hi = interval([r.get(f"{m}.post", float("nan")) for r in records])
        row = {"method": m, "rmse_mean_m": r_mean, "rmse_lo_m": r_lo, "rmse_hi_m": r_hi,
               "post_mean_m": p_mean, "post_lo_m": p_lo, "post_hi_m": p_hi, "seeds": len(records)}
        if floor is not None:  # paired: ratio per seed, then its mean and interval
            row["floor"] = floor
            row["x_optimum"], row["x_optimum_lo"], row["x_optimum_hi"] = interval(
                [r[f"{m}.rmse"] / r[f"{floor}.rmse"] for r in records])
        rows.append(row)
    return rows


def _fmt(x: float) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x:.3f}"


def markdown(scenario: str, table: list[dict], pairs: list[dict], factors: dict | None,
             records: list[dict]) -> str:
    """The Markdown report: method table, paired comparisons, fault factors."""
    ratio = "x_optimum" in table[0]
    lines = [f"# {scenario}: {table[0]['seeds']} seeds", "",
             "| method | final landmark RMSE [m] (95% CI) | post-rendezvous mean error [m] (95% CI) |"
             + (f" RMSE / {table[0]['floor']}, per seed (95% CI) |" if ratio else ""),
             "| --- | --- | --- |" + (" --- |" if ratio else "")]
    for r in table:
        line = (f"| {r['method']} | {_fmt(r['rmse_mean_m'])} ({_fmt(r['rmse_lo_m'])}-{_fmt(r['rmse_hi_m'])}) "
                f"| {_fmt(r['post_mean_m'])} ({_fmt(r['post_lo_m'])}-{_fmt(r['post_hi_m'])}) |")
        if ratio:
            line += f" {_fmt(r['x_optimum'])} ({_fmt(r['x_optimum_lo'])}-{_fmt(r['x_optimum_hi'])}) |"
        lines.append(line)
    if ratio:
        lines += ["", "`optimum`: the centralised batch MAP (GTSAM, every honest robot's odometry and "
                  "observations, known association and starts); `optimum_solo`: each robot's own, averaged."]
        if table[0]["floor"] == "optimum_sightings":
            lines += ["`optimum_sightings` (`--sightings`): the same graph with the robots' measurements of each "
                      "other, one range-bearing factor between two poses each; the ratio column is read against it."]
        if table[0]["floor"] == "optimum_anchored":
            lines += ["`optimum_anchored` (unknown starts): the same graph with only the fusing robot's start "
                      "known, the best map in the frame its fused map is evaluated in, averaged over robots."]
    lines += ["", "Paired per-seed comparisons (A wins = A has the lower error):", "",
              "| metric | A | B | A wins | B wins | mean(A-B) [m] | Wilcoxon p |",
              "| --- | --- | --- | --- | --- | --- | --- |"]
    for p in pairs:
        lines.append(f"| {p['metric']} | {p['a']} | {p['b']} | {p['a_wins']} | {p['b_wins']} "
                     f"| {p['mean_diff_m']:+.3f} | {_fmt(p['wilcoxon_p'])} |")
    lines += ["", "Per seed, averaged over robots: local-map median NEES (2 = consistent), pose RMSE, and the",
              "Table 1 trend (Spearman rho of first-observation step vs final landmark error):", "",
              "| median NEES | pose RMSE [m] | Table 1 rho |", "| --- | --- | --- |"]
    keys = ("median_nees", "pose_rmse", "table1_rho")
    lines.append("| " + " | ".join(_fmt(interval([r[k] for r in records])[0]) for k in keys)
                 + " |")
    if factors:
        lines += ["", "Fault factor (fused error with the fault / without, mean over seeds):", "",
                  "| method | all | majority (>= 2 honest) | contested (1 honest + faulty) |",
                  "| --- | --- | --- | --- |"]
        for m, f in factors.items():
            lines.append(f"| {m} | {_fmt(f['all'])} | {_fmt(f['majority'])} | {_fmt(f['contested'])} |")
    return "\n".join(lines) + "\n"


def _legend_handles() -> list:
    from matplotlib.lines import Line2D  # lazy: matplotlib ~1 s, only when plotting
    from matplotlib.patches import Patch  # lazy: matplotlib

    return [Line2D([], [], color="tab:orange", lw=2, label="median over seeds"),
            Line2D([], [], ls="none", marker="^", color="tab:green", label="mean over seeds"),
            Patch(facecolor="none", edgecolor="black", label="box: middle 50% of seeds"),
            Line2D([], [], color="black", lw=1, label="whiskers: range within 1.5 IQR"),
            Line2D([], [], ls="none", marker="o", mfc="none", color="black", label="outlier seed"),
            Line2D([], [], ls="none", marker=".", color="grey", alpha=0.6, label="one seed")]


def experiment_figure(records: list[dict], methods: list[str], scenario: str = "", steps: int | None = None):
    """Box plot per method of the post-rendezvous error and the final RMSE, one dot per seed."""
    import matplotlib  # lazy: matplotlib ~1 s, only when plotting

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: matplotlib, after use("Agg")

    fig, axes = plt.subplots(1, 2, figsize=(12, 5), layout="constrained")
    rng = np.random.default_rng(0)  # jitter of the per-seed dots only
    for ax, metric, title in zip(axes, ("post", "rmse"), ("post-rendezvous mean error [m]", "final landmark RMSE [m]")):
        data = [[r[f"{m}.{metric}"] for r in records if np.isfinite(r[f"{m}.{metric}"])] for m in methods]
        ax.boxplot(data, tick_labels=methods, showmeans=True, medianprops={"color": "tab:orange", "lw": 2},
                   meanprops={"marker": "^", "markerfacecolor": "tab:green", "markeredgecolor": "tab:green"})
        for i, values in enumerate(data, 1):
            ax.plot(i + rng.uniform(-0.12, 0.12, len(values)), values, ".", color="grey", alpha=0.6)
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
    where = f"{scenario}: " if scenario else ""
    fig.suptitle(f"{where}{len(records)} seeds" + (f", {steps} steps each" if steps else ""))
    fig.legend(handles=_legend_handles(), loc="outside lower center", ncol=6, fontsize=8)
    return fig


def plot(path: Path, records: list[dict], methods: list[str], scenario: str = "", steps: int | None = None) -> None:
    """Save ``experiment_figure(...)`` as a PNG at ``path``."""
    import matplotlib.pyplot as plt  # lazy: matplotlib, only when plotting

    fig = experiment_figure(records, methods, scenario, steps)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_experiment(out: Path, scenario, methods: list[str], records: list[dict]) -> str:
    """Write every experiment file into ``out``; returns the Markdown report."""
    table = method_table(records, methods)
    with_post = [m for m in methods if any(np.isfinite(r.get(f"{m}.post", np.nan)) for r in records)]
    pairs = paired(records, with_post, "post") + paired(records, methods, "rmse")
    fused = [m for m in methods if m != "fastslam2" and m not in OPTIMUM_METHODS]  # the fusion rules
    factors = fault_factors(records, fused) if scenario.faults else None
    write_csv(out / "records.csv", records)
    write_csv(out / "table.csv", table)
    write_csv(out / "paired.csv", pairs)
    report = markdown(scenario.name, table, pairs, factors, records)
    (out / "table.md").write_text(report)
    write_json(out / "experiment.json", {"scenario": scenario.name, "methods": methods, "table": table,
                                         "paired": pairs, "fault_factors": factors, "records": records})
    plot(out / "experiment.png", records, methods, scenario.name, getattr(scenario, "steps", None))
    return report
