"""What ``cslam up`` does once following ends: collect, stop the children, write, and the exit code.

``finish`` takes the ``Watcher`` and the ``Outcome``:

- ``DONE``: every robot still there is collected and evaluated; lost robots are listed in
  metrics.json's ``lost_robots`` and the run is ``"partial": true`` if any; exit code 0;
- ``INTERRUPTED`` (Ctrl-C, SIGTERM) and ``TIMEOUT``: what the robots and the world have
  is collected within ``INTERRUPT_BUDGET_S`` and evaluated up to the last step all of them
  reached (``swarm.node.collect``), ``"partial": true``; exit code 130 / 1;
- ``WORLD_LOST`` / ``NO_ROBOTS``: no truth, or nobody to evaluate: status.json only, exit 1.

The children are stopped (``stop``) as soon as the collection is over, before anything is
written; chaos.json is written whenever chaos ran.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np

from swarm.node.collect import common_step, gather, lost_local, run_result
from swarm.node.upwatch import WORLD, LostRobot, Outcome, Watcher
from swarm.report.files import write_json
from swarm.report.summary import build_metrics
from swarm.report.table import print_summary
from swarm.report.write import INLINE, write_outputs
from swarm.run.result import dataset_result

INTERRUPT_BUDGET_S = 1.0  # collection time after Ctrl-C: the nodes must be stopped within 3 s
EXIT_CODES = {Outcome.DONE: 0, Outcome.INTERRUPTED: 130, Outcome.TIMEOUT: 1, Outcome.WORLD_LOST: 1,
              Outcome.NO_ROBOTS: 1}


@dataclasses.dataclass
class RunFacts:
    """What ``finish`` needs to know about the run besides the watcher."""

    seed: int
    methods: list[str]
    out: Path
    plots: bool
    dataset: object | None = None  # sim.dataset_plan.DatasetPlan
    optimum: Callable[[], dict | None] = lambda: None
    feedback: str = "off"  # the robots' --feedback
    trust: str = "on"  # the robots' --trust
    sightings: str = "off"  # the robots' --sightings: on / off


def finish(watch: Watcher, outcome: Outcome, facts: RunFacts, wall_s: Callable[[], float],
           stop: Callable[[], None]) -> int:
    """Collect, ``stop`` the children, write the outputs; the exit code (see the module docstring)."""
    cut = outcome is not Outcome.DONE
    got = None
    if outcome in (Outcome.DONE, Outcome.INTERRUPTED, Outcome.TIMEOUT):
        budget = INTERRUPT_BUDGET_S if outcome is Outcome.INTERRUPTED else 10.0
        got = gather(watch.session, watch.swarm, watch.live_robots(), budget)
        if got[1] is None and watch.truth is not None:  # the world has left: its log from when it was done
            got = (got[0], watch.truth)
    statuses = {r: s.model_dump(mode="json") for r, s in watch.statuses(0.5 if cut else 1.0).items()}
    stop()
    if watch.chaos is not None:
        write_json(facts.out / "chaos.json", watch.chaos.report())
    write_json(facts.out / "status.json", statuses)
    if got is None or got[1] is None or not (set(got[0]) - set(watch.lost)):
        what = no_truth(watch) if got is not None and got[1] is None else "no robot to evaluate"
        watch.say(f"{outcome.value}: {what}; wrote status.json only" if got is not None else
                  f"{outcome.value}; wrote status.json only")
        return EXIT_CODES[outcome] or 1
    if facts.dataset is not None and cut:
        watch.say(f"{outcome.value}: a dataset replay cut short is not evaluated; wrote status.json only")
        return EXIT_CODES[outcome]
    _evaluate(watch, got, cut, facts, wall_s(), statuses)
    return EXIT_CODES[outcome]


def no_truth(watch: Watcher) -> str:
    """Why there is no result: the world's truth log did not come, and what the world did."""
    world = watch.children.get(WORLD)
    code = world.exited() if world is not None else None
    how = "it was still running" if code is None else f"it {world.how(code)}{world.log_note()}"
    return f"no truth from the world (its truth log did not answer; {how})"


def _evaluate(watch: Watcher, got, cut: bool, facts: RunFacts, wall: float, statuses: dict) -> None:
    """Build the RunResult of the robots that answered, write every output, print the summary."""
    results, truth = got
    for rid in watch.live_robots():
        if rid not in results:
            watch.lost[rid] = LostRobot(rid, watch.world_step, wall, "no result")
    present = {r: v for r, v in results.items() if r not in watch.lost}
    res = run_result(watch.sc, facts.seed, present, truth, facts.methods,
                     common_step(present, truth) if cut else None)
    if facts.dataset is not None:
        p = facts.dataset
        res = dataset_result(dataclasses.replace(p, scenario=dataclasses.replace(
            p.scenario, robots=tuple(r for r in p.scenario.robots if r.id in present))), res)
    lost = []
    for rid, entry in sorted(watch.lost.items()):
        lost.append({**entry.as_json(), **({"local": lost_local(results[rid], truth)} if rid in results else {})})
    res.extra = {**res.extra, "partial": cut or bool(lost), "lost_robots": lost, "feedback": facts.feedback,
                 "peer_trust": facts.trust, "sightings": facts.sightings}
    if facts.sightings == "on":  # as swarm.run.result.sighting_extra: per robot, what became of its sightings
        res.extra["sighting_counts"] = {r: dict(v.sighting_counts) for r, v in present.items() if v.sighting_counts}
    metrics, written = write(res, statuses, wall, facts.out, facts.plots,
                             None if cut else facts.optimum())
    print_summary(metrics, facts.out, written)
    if metrics["partial"]:
        watch.say("partial run: " + ", ".join(
            ([f"stopped at step {res.scenario.steps}"] if cut else [])
            + [f"{e['id']} lost at step {e['step']} ({e['cause']})" for e in lost]))


def write(res, statuses: dict, wall: float, out: Path, plots: bool,
          optimum: dict | None = None) -> tuple[dict, list]:
    """Write the outputs of ``simulate`` plus status.json and maps.npz; returns (metrics, files written)."""
    metrics = build_metrics(res, wall, optimum)
    written = write_outputs(res, metrics, out, INLINE if plots else None)
    write_json(out / "status.json", statuses)
    arrays = {}
    for rid, m in res.final_local.items():
        arrays[f"local_{rid}_ids"], arrays[f"local_{rid}_xy"] = m.ids, m.xy
    for method, per in res.final_fused.items():
        for rid, f in per.items():
            arrays[f"fused_{method}_{rid}_ids"], arrays[f"fused_{method}_{rid}_xy"] = f.ids, f.positions
    np.savez(out / "maps.npz", **arrays)
    return metrics, [*written, out / "status.json", out / "maps.npz"]
