"""The ``trust`` block of metrics.json: what each honest robot's peer trust did in a run.

From ``RunResult.trust_events`` (``swarm.core.fusion.trust.trust_change`` records per honest robot)
and the scenario's faults (the truth of who is faulty, known to the evaluation only):

- ``events``: observer -> its trust changes in order (peer, step, from, to, votes, evidence);
- ``faulty_peers``: faulty peer -> observer -> ``{"excluded_step", "rounds"}``, the first step
  the observer excluded it and how many fusion rounds that was after the pair first fused
  (``first_fused_step``), or None if it never was;
- ``false_exclusions``: every (observer, peer, step) at which an honest peer was excluded.
"""
from __future__ import annotations

EXCLUDED = "excluded"


def _first_excluded(events: list[dict], peer: str) -> int | None:
    return next((e["step"] for e in events if e["peer"] == peer and e["to"] == EXCLUDED), None)


def _rounds_between(steps: list[int], lo: int | None, hi: int) -> int | None:
    """Fusion rounds in (lo, hi] (None without a first fused step)."""
    return None if lo is None else sum(1 for s in steps if lo < s <= hi)


def trust_metrics(res) -> dict | None:
    """The block (see the module docstring) of ``res`` (a ``swarm.run.result.RunResult``);
    None when no robot judged its peers (no fusion, or ``robust`` not run)."""
    if not res.trust_events:
        return None
    faulty = sorted({f.robot for f in res.scenario.faults})
    observers = sorted(res.trust_events)
    out = {"events": {r: res.trust_events[r] for r in observers}, "faulty_peers": {}, "false_exclusions": []}
    for peer in faulty:
        per = {}
        for obs in observers:
            step = _first_excluded(res.trust_events[obs], peer)
            first = res.first_fused_step.get("-".join(sorted((obs, peer))))
            per[obs] = None if step is None else {"excluded_step": step,
                                                  "rounds": _rounds_between(res.record_steps, first, step)}
        out["faulty_peers"][peer] = per
    for obs in observers:
        for e in res.trust_events[obs]:
            if e["to"] == EXCLUDED and e["peer"] not in faulty:
                out["false_exclusions"].append({"observer": obs, "peer": e["peer"], "step": e["step"]})
    return out


def trust_lines(block: dict | None) -> list[str]:
    """One line per faulty peer (who excluded it, when) and one for false exclusions."""
    if block is None:
        return []
    lines = []
    for peer, per in block["faulty_peers"].items():
        got = {o: v for o, v in per.items() if v is not None}
        when = ", ".join(f"{o} at step {v['excluded_step']}" for o, v in got.items())
        head = f"trust: faulty {peer} excluded by {len(got)}/{len(per)} honest robots"
        lines.append(head + (f" ({when})" if when else ""))
    n = len(block["false_exclusions"])
    lines.append("trust: no honest peer was excluded" if n == 0 else
                 f"trust: {n} exclusions of honest peers: " + ", ".join(
                     f"{e['observer']} excluded {e['peer']} at step {e['step']}" for e in block["false_exclusions"]))
    return lines
