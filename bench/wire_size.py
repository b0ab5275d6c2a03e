"""Benchmark part (b) of ``bench/swarm_service.py``: bytes per map summary per landmark.

Real summaries of paper-square's robots (``FastSLAM2.summary`` after running the
scenario's frames in process, N=100 particles) at every fusion round, encoded with
``protocol.codec.encode`` as the full ``MapSummary`` (per-particle float32 positions) and
as ``MapUpdate``s in two modes: ``exact`` (lossless, what ``swarm.node.link`` sends) and
``grid`` (positions on ``protocol.compact``'s grid first: what the wire costs once summaries
are quantised where they are made). Per mode the compact full update and what the robot
sends (``MapEncoder``: a delta on its last full update, or a full one every ``full_every``
summaries). Bytes per landmark = (bytes - the same format's bytes at L=0) / L, the fixed
overhead reported apart. The fused maps of every rule of ``swarm.core.fusion.rules.RULES``
are computed from the full summaries and from each mode's decoded updates (``MapDecoder``);
the largest difference [m] per rule is reported (exact: 0), next to a control: the
difference when the full maps' particles move by at most 1 um (a rule unstable under
that, such as ``gm`` with two robots -- the geometric median of two points is any point
between them -- or ``best``, which breaks ties of equal spreads, flips there too).
``python bench/wire_size.py [--steps S] [--full-every K]`` prints one line per round, then
a JSON summary: medians over the rounds of the last quarter of the run ("end of the run")
and over every round.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Iterator

import numpy as np

_ROOT = str(Path(__file__).resolve().parents[1])
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)

from protocol.codec import decode, encode  # noqa: E402
from protocol.delta import FULL_EVERY, MapDecoder, MapEncoder  # noqa: E402
from protocol.mapupdate import MapUpdate  # noqa: E402
from protocol.messages import MapSummary  # noqa: E402
from swarm.core.fusion.types import FusionParams, RobotMap  # noqa: E402

CONTROL_JITTER_M = 1e-6  # the control: how far the fused maps move when the full maps move by 1 um


def real_maps(scenario: str = "paper-square", steps: int | None = None,
              every: int | None = None) -> Iterator[tuple[int, dict[str, RobotMap], dict[str, np.ndarray]]]:
    """(step, robot -> summary, robot -> pose (3,)) of every robot's FastSLAM2 at each round.

    Rounds every ``every`` steps (default the scenario's ``fuse_every``) and at the last step;
    steps : run length (default the scenario's).
    """
    from sim.builtins import resolve
    from sim.world import World
    from swarm.core.filter import FastSLAM2
    from swarm.core.robot import filter_rng

    sc = resolve(scenario)
    sc = dataclasses.replace(sc, steps=steps or sc.steps)
    every = every or sc.params.fuse_every
    world = World(sc, 1)
    filters = {s.id: FastSLAM2(sc.params, s.start, filter_rng(1, i), capacity=len(sc.landmarks))
               for i, s in enumerate(sc.robots)}
    while not world.done():
        frames = world.advance()
        for rid, f in filters.items():
            f.step(frames[rid])
        if world.step % every == 0 or world.done():
            yield (world.step, {r: f.summary(r) for r, f in filters.items()},
                   {r: np.asarray(f.pose_estimate(), np.float64) for r, f in filters.items()})


def full_summary(m: RobotMap, step: int, seq: int, t: float, pose: np.ndarray) -> MapSummary:
    """The full MapSummary of summary ``m`` (as ``swarm.node.link`` published it before compaction)."""
    return MapSummary(robot=m.robot, step=step, seq=seq, t=t, pose=np.asarray(pose, np.float64),
                      weights=np.asarray(m.weights, np.float64), ids=np.asarray(m.ids, np.int64),
                      first_seen=np.asarray(m.first_seen, np.int64),
                      positions=np.ascontiguousarray(m.positions, np.float32),
                      covariances=np.ascontiguousarray(m.covariances, np.float32))


def robot_map(s: MapSummary) -> RobotMap:
    """The RobotMap a receiver hands its core (``swarm.node.inbox``)."""
    return RobotMap(s.robot, s.weights, s.ids, s.positions, s.covariances, s.first_seen)


def fused_difference(a: dict[str, RobotMap], b: dict[str, RobotMap],
                     params: FusionParams = FusionParams()) -> dict[str, float]:
    """Per rule, the largest distance [m] between the fused landmarks of maps ``a`` and ``b`` (inf: ids differ)."""
    from swarm.core.fusion.rules import RULES, SHARED_FRAME_RULES

    out = {}
    for name, rule in RULES.items():
        if name in SHARED_FRAME_RULES:  # ddf fuses the robots' marginals, which the wire carries whole
            continue
        fa, fb = rule(list(a.values()), params), rule(list(b.values()), params)
        same = np.array_equal(fa.ids, fb.ids)
        out[name] = (float(np.linalg.norm(fa.positions - fb.positions, axis=1).max(initial=0.0)) if same
                     else float("inf"))
    return out


def jittered(maps: dict[str, RobotMap], rng: np.random.Generator, size: float = CONTROL_JITTER_M) -> dict:
    """The maps with every particle position moved by uniform noise in [-size, size] [m] (the control)."""
    return {r: dataclasses.replace(m, positions=(m.positions + rng.uniform(-size, size, m.positions.shape))
                                   .astype(np.float32)) for r, m in maps.items()}


def _worst(acc: dict[str, float], new: dict[str, float]) -> dict[str, float]:
    return {k: max(acc.get(k, 0.0), v) for k, v in new.items()}


MODES = ("exact", "grid")  # MapEncoder(quantise=False) (what swarm.node.link sends), quantise=True
COLUMNS = ("full", "exact", "exact_sent", "grid", "grid_sent")


def _overheads(n: int) -> tuple[int, int]:
    """Bytes of an L=0 MapSummary and of an L=0 MapUpdate with N = ``n`` particles."""
    empty = RobotMap("r1", np.full(n, 1.0 / n), np.zeros(0, np.int64), np.zeros((0, n, 2), np.float32),
                     np.zeros((0, 2, 2), np.float32), np.zeros(0, np.int64))
    return (len(encode(full_summary(empty, 1, 1, 0.0, np.zeros(3)))),
            len(encode(MapEncoder("r1", 1).encode(empty, 1, 1, 0.0, np.zeros(3)).full)))


def _encode_round(step: int, seq: int, maps: dict, poses: dict, enc: dict, dec: dict) -> tuple[list, dict]:
    """Rows (step, robot, L, bytes per COLUMNS..., grid sent kind) and mode -> robot -> decoded map."""
    rows, got = [], {mode: {} for mode in MODES}
    for r, m in maps.items():
        row = [step, r, len(m.ids), len(encode(full_summary(m, step, seq, step * 0.025, poses[r])))]
        for mode in MODES:
            e = enc[mode].setdefault(r, MapEncoder(r, 1 + len(enc[mode]), enc["full_every"], mode == "grid"))
            out = e.encode(m, step, seq, step * 0.025, poses[r])
            sent = encode(out.sent)
            got[mode][r] = robot_map(dec[mode].take(decode(sent, MapUpdate)))
            row += [len(encode(out.full)), len(sent)]
        rows.append((*row, "full" if out.sent.is_full else "delta"))
    return rows, got


def measure(scenario: str = "paper-square", steps: int | None = None, full_every: int = FULL_EVERY,
            out=None) -> dict:
    """Bytes per landmark per round and robot of the full summary and of both modes' full and sent
    updates, and per mode and rule the largest fused-map difference [m] to the full summaries."""
    enc, dec = {"exact": {}, "grid": {}, "full_every": full_every}, {mode: MapDecoder() for mode in MODES}
    rows, worst, control, base, n = [], {mode: {} for mode in MODES}, {}, None, 0
    rng = np.random.default_rng(0)
    for seq, (step, maps, poses) in enumerate(real_maps(scenario, steps)):
        n = next(iter(maps.values())).n_particles
        base = base or _overheads(n)
        new, got = _encode_round(step, seq, maps, poses, enc, dec)
        rows += new
        if any(len(m.ids) for m in maps.values()):
            worst = {mode: _worst(worst[mode], fused_difference(maps, got[mode])) for mode in MODES}
            control = _worst(control, fused_difference(maps, jittered(maps, rng)))
        for row in new if out is not None else ():
            print(_line(row, base), file=out, flush=True)
    return {**_summary(rows, base, full_every, n), "max_fused_difference_m": worst,
            "control_fused_difference_m": control}


def _per(row: tuple, base: tuple[int, int]) -> list[float]:
    """Bytes per landmark of one row, per COLUMNS."""
    return [(b - base[min(i, 1)]) / row[2] for i, b in enumerate(row[3:8])]


def _line(row: tuple, base: tuple[int, int]) -> str:
    if not row[2]:
        return f"step {row[0]:5d} {row[1]}: L=0"
    per = "  ".join(f"{c} {v:5.1f}" for c, v in zip(COLUMNS, _per(row, base)))
    return f"step {row[0]:5d} {row[1]}: L={row[2]:3d}  bytes/landmark {per}  (grid sent a {row[8]})"


def _summary(rows: list, base: tuple[int, int], full_every: int, n: int) -> dict:
    lm = [r for r in rows if r[2] > 0]
    per = np.array([_per(r, base) for r in lm])
    end = slice(3 * len(per) // 4, None)
    med = lambda a: dict(zip(COLUMNS, (round(float(v), 1) for v in np.median(a, axis=0))))  # noqa: E731
    return {"particles": n, "full_every": full_every,
            "overhead_bytes": base[0], "overhead_bytes_update": base[1], "rounds": len(lm),
            "bytes_per_landmark_end": med(per[end]), "bytes_per_landmark_all": med(per),
            "message_bytes_end": med(np.array([r[3:8] for r in lm])[end]),
            "deltas_sent_end": sum(r[8] == "delta" for r in lm[end]), "rounds_end": len(lm[end]),
            # the keys bench/swarm_service.py reads (full MapSummary, as before)
            "bytes_per_landmark": float(np.median(per[:, 0])), "samples": [(r[2], r[3], n) for r in lm]}


def bytes_per_landmark(particles: int = 100, steps: int = 1500) -> dict:
    """Bytes per landmark of paper-square's summaries over ``steps`` steps (``measure``; N is the scenario's)."""
    return measure("paper-square", steps)


def main(argv: list[str] | None = None) -> None:
    """Print one line per round and robot, then the JSON summary."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="paper-square")
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--full-every", type=int, default=FULL_EVERY)
    a = ap.parse_args(argv)
    print(json.dumps(measure(a.scenario, a.steps, a.full_every, out=sys.stdout), default=str))


if __name__ == "__main__":
    main()
