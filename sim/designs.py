"""Built-in scenario designs, generated deterministically (fixed seeds) as scenario dicts.

``paper-square``: two robots on one square loop (side 100 m), half a loop apart, both
counter-clockwise; each first sees the other's early landmarks after ~180 m of driving,
so the first common landmark is observed near step 2400 (the paper's rendezvous).
``swarm-N``: N robots on the same loop, evenly phased.  Landmarks line both sides of the
route so that 3-8 are in range at a time (checked in tests/test_scenarios.py).
``byzantine-5`` / ``byzantine-2of5``: swarm-5 with one / two robots publishing corrupted maps.
``convoy-3``: three robots one behind the other on the loop, 12 m apart, each in the view of the
one behind it (robot sightings, ``--sightings``).
"""
from __future__ import annotations

import numpy as np

SIDE = 115.0  # [m] side of the square loop
SPACING = 7.0  # [m] between landmarks along the route
LATERAL = (6.0, 16.0)  # [m] range of a landmark's distance from the route


def square_corners(side: float = SIDE) -> np.ndarray:
    """Corners (4, 2) of the loop, counter-clockwise from the origin."""
    return np.array([[0.0, 0.0], [side, 0.0], [side, side], [0.0, side]])


def route_from(arc: float, side: float = SIDE) -> tuple[list[float], list[list[float]]]:
    """Start pose and one loop of waypoints for a robot starting ``arc`` metres along the loop.

    Returns (start [x, y, phi], waypoints [[x, y], ...]) ending back at the start point.
    """
    corners = square_corners(side)
    edge = int(arc // side) % 4
    frac = (arc % side) / side
    a, b = corners[edge], corners[(edge + 1) % 4]
    start = a + frac * (b - a)
    heading = float(np.arctan2(*(b - a)[::-1]))
    nxt = [corners[(edge + 1 + i) % 4].tolist() for i in range(4)]
    return [float(start[0]), float(start[1]), heading], nxt + [start.tolist()]


def roadside_landmarks(seed: int = 7, side: float = SIDE) -> list[list[float]]:
    """Landmarks every ~SPACING m on alternating sides of the loop, jittered (fixed seed)."""
    rng = np.random.default_rng(seed)
    corners = square_corners(side)
    out = []
    for e in range(4):
        a, b = corners[e], corners[(e + 1) % 4]
        along = (b - a) / side
        normal = np.array([-along[1], along[0]])
        for i, s in enumerate(np.arange(0.0, side, SPACING)):
            sign = 1.0 if i % 2 == 0 else -1.0
            offset = sign * rng.uniform(*LATERAL)
            p = a + along * (s + rng.uniform(-2.0, 2.0)) + normal * offset
            out.append([round(float(p[0]), 3), round(float(p[1]), 3)])
    return out


def paper_square() -> dict:
    """Two robots half a loop apart (paper-square)."""
    robots = []
    for rid, arc in (("r1", 0.0), ("r2", 2 * SIDE)):
        start, wps = route_from(arc)
        robots.append({"id": rid, "start": start, "waypoints": wps, "loops": 1})
    return {"name": "paper-square", "landmarks": roadside_landmarks(), "robots": robots,
            "steps": 4500, "params": {}}


def swarm(n: int, steps: int = 4500) -> dict:
    """``n`` robots evenly phased on the loop (swarm-n)."""
    robots = []
    for i in range(n):
        start, wps = route_from(i * 4 * SIDE / n)
        robots.append({"id": f"r{i + 1}", "start": start, "waypoints": wps, "loops": 2})
    return {"name": f"swarm-{n}", "landmarks": roadside_landmarks(), "robots": robots,
            "steps": steps, "params": {}}


CONVOY_GAP = 12.0  # [m] between the robots of convoy-3, well inside the sensor's 30 m


def convoy_3() -> dict:
    """Three robots one behind the other (r1 last), CONVOY_GAP apart, one loop each (convoy-3)."""
    robots = []
    for i in range(3):
        start, wps = route_from(i * CONVOY_GAP)
        robots.append({"id": f"r{i + 1}", "start": start, "waypoints": wps, "loops": 1})
    return {"name": "convoy-3", "landmarks": roadside_landmarks(), "robots": robots, "steps": 4500, "params": {}}


def byzantine_5() -> dict:
    """swarm-5 with robot r3 publishing a map shifted 5 m in x (an ``offset`` fault)."""
    sc = swarm(5)
    sc["name"] = "byzantine-5"
    sc["faults"] = [{"robot": "r3", "kind": "offset", "dx": 5.0, "dy": 0.0, "from_step": 0}]
    return sc


def byzantine_2of5() -> dict:
    """swarm-5 with two faulty robots: r3 shifted 5 m in x, r5 rotated 0.05 rad about the centre.

    The rotation moves the landmarks 2.1-4.4 m (they lie 42-88 m from the loop's centre).
    r4, between the two, first shares landmarks with faulty robots only.
    """
    sc = byzantine_5()
    sc["name"] = "byzantine-2of5"
    sc["faults"].append({"robot": "r5", "kind": "rotate", "angle": 0.05, "cx": SIDE / 2,
                         "cy": SIDE / 2, "from_step": 0})
    return sc
