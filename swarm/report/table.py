"""The run summary a person reads: the method table (units kept) and the outputs line."""
from __future__ import annotations

import math
import re
from pathlib import Path

from swarm.report.trust import trust_lines


def _cell(x) -> str:
    return "-" if x is None or not math.isfinite(float(x)) else f"{float(x):.3f}"


def summary_table(metrics: dict):
    """A rich Table: every method's final landmark RMSE [m] and post-rendezvous mean error [m].

    Every string is a ``rich.text.Text`` so brackets (the units, odd scenario names) are
    shown as written, never read as markup.
    """
    from rich.table import Table  # lazy: rich ~0.1 s, only when a table is printed
    from rich.text import Text  # lazy: rich

    title = f"{metrics['scenario']} seed {metrics['seed']}: {metrics['steps']} steps in {metrics['wall_s']:.1f} s"
    table = Table(title=Text(title))
    table.add_column(Text("method"))
    table.add_column(Text("landmark RMSE [m]"), justify="right")
    table.add_column(Text("post-rendezvous mean err [m]"), justify="right")
    post = metrics.get("post_rendezvous_mean_err_m", {})
    for name, m in metrics["methods"].items():
        table.add_row(Text(name), Text(_cell(m["landmark_rmse_m"])), Text(_cell(post.get(name))))
    return table


def file_groups(paths: list[Path]) -> list[str]:
    """Names of ``paths`` in order, a family of two or more collapsed: ``traj_*.tum``, ``map_*.csv``."""
    names = [Path(p).name for p in paths]
    pattern = {n: re.sub(r"^([^_.]+)_.*?(\.[^.]+)$", r"\1_*\2", n) for n in names}
    count: dict[str, int] = {}
    for n in names:
        count[pattern[n]] = count.get(pattern[n], 0) + 1
    shown = [pattern[n] if count[pattern[n]] > 1 else n for n in names]
    return list(dict.fromkeys(shown))


def outputs_line(out, written: list[Path]) -> str:
    """``outputs in DIR/ (metrics.json, traj_*.tum, ...)`` naming only the files in ``written``."""
    if not written:
        return f"no outputs written in {out}/"
    return f"outputs in {out}/ ({', '.join(file_groups(written))})"


def print_summary(metrics: dict, out, written: list[Path], console=None) -> None:
    """Print the method table and the outputs line (``written``: what ``write_outputs`` returned)."""
    from rich.console import Console  # lazy: rich ~0.1 s, only when a table is printed
    from rich.text import Text  # lazy: rich

    console = console or Console()
    console.print(summary_table(metrics))
    for warning in metrics.get("warnings", []):  # robots that never met, pairs that never fused
        console.print(Text(f"warning: {warning}"), soft_wrap=True)
    for line in trust_lines(metrics.get("trust")) + sighting_lines(metrics.get("sighting_counts")):
        console.print(Text(line), soft_wrap=True)
    console.print(Text(outputs_line(out, written)), soft_wrap=True)


def sighting_lines(counts: dict | None) -> list[str]:
    """One line: what became of the robots' sightings, summed over robots (none without ``--sightings``)."""
    if not counts:
        return []
    total = {k: sum(c.get(k, 0) for c in counts.values()) for k in next(iter(counts.values()))}
    total["still waiting at the end"] = total.get("held", 0) - sum(v for k, v in total.items() if k != "held")
    left = ", ".join(f"{v} {k}" for k, v in total.items() if k not in ("held", "applied") and v)
    return [f"sightings: {total.get('applied', 0)} of {total.get('held', 0)} applied" + (f" ({left})" if left else "")]
