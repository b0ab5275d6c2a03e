"""Built-in scenarios by name; ``resolve`` also accepts a path to a scenario JSON file."""
from __future__ import annotations

import csv
import dataclasses
from importlib import resources
from pathlib import Path

from sim import designs
from sim.scenario import Scenario, ScenarioError, load_scenario_file, scenario_from_dict

BAILEY_WEBMAP_STEPS = 17400  # two loops of Bailey's route end at step 17382 (tests/test_scenarios.py)


def _csv_points(name: str) -> list[list[float]]:
    text = resources.files("sim").joinpath("data", name).read_text()
    rows = list(csv.reader(text.splitlines()))
    return [[float(x), float(y)] for x, y in rows[1:]]


def bailey_webmap() -> dict:
    """Bailey's example_webmap: 35 landmarks, 17 waypoints, one robot from the origin, two loops."""
    return {"name": "bailey-webmap", "landmarks": _csv_points("webmap_landmarks.csv"),
            "robots": [{"id": "r1", "start": [0.0, 0.0, 0.0],
                        "waypoints": _csv_points("webmap_waypoints.csv"), "loops": 2}],
            "steps": BAILEY_WEBMAP_STEPS, "params": {}}


BUILTINS = {
    "paper-square": designs.paper_square,
    "bailey-webmap": bailey_webmap,
    "swarm-5": lambda: designs.swarm(5),
    "swarm-8": lambda: designs.swarm(8),
    "byzantine-5": designs.byzantine_5,
    "byzantine-2of5": designs.byzantine_2of5,
    "convoy-3": designs.convoy_3,
}


def builtin_names() -> list[str]:
    """Names of every built-in scenario."""
    return list(BUILTINS)


def builtin_dict(name: str) -> dict:
    """The JSON form of built-in scenario ``name`` (ScenarioError listing the names if unknown)."""
    if name not in BUILTINS:
        raise ScenarioError(f"unknown scenario {name!r} (built-ins: {', '.join(BUILTINS)})")
    return BUILTINS[name]()


def builtin(name: str) -> Scenario:
    """The built-in scenario ``name``."""
    return scenario_from_dict(builtin_dict(name))


def resolve(name_or_path: str) -> Scenario:
    """A built-in scenario by name, or a scenario JSON file by path (ends in .json or exists)."""
    if name_or_path.endswith(".json") or Path(name_or_path).exists():
        return load_scenario_file(name_or_path)
    return builtin(name_or_path)


def load(name: str, steps: int | None = None, fuse_every: int | None = None) -> Scenario:
    """Built-in name or JSON file, with ``--steps`` / ``--fuse-every`` overrides (ScenarioError)."""
    sc = resolve(name)
    try:
        if fuse_every is not None:
            sc = dataclasses.replace(sc, params=sc.params.replace(fuse_every=fuse_every).validate())
        if steps is not None:
            if steps < 1:
                raise ValueError("--steps must be >= 1")
            sc = dataclasses.replace(sc, steps=steps)
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None
    return sc
