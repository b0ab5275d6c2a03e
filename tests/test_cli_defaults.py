"""The command line's defaults and choices are the configs' and the enums' (written once)."""
from __future__ import annotations

import dataclasses

import pytest

from swarm.cli.main import build_parser
from swarm.cli.robot import config_from_args
from swarm.core.feedback import Feedback
from swarm.core.fusion.association import Association
from swarm.core.robot import CoreConfig
from swarm.node.config import LOCKSTEP, MapWire, RobotConfig, WorldConfig


def defaults(cls) -> dict:
    """Field name -> default of a dataclass (fields without one left out)."""
    return {f.name: f.default for f in dataclasses.fields(cls) if f.default is not dataclasses.MISSING}


def choices(command: str, flag: str) -> list:
    sub = next(a for a in build_parser()._actions if a.dest == "command").choices[command]
    return list(next(a for a in sub._actions if flag in a.option_strings).choices)


def test_a_robot_given_no_flags_runs_with_the_configs_defaults():
    cfg = config_from_args(build_parser().parse_args(["robot", "--id", "r1"]))
    want = defaults(RobotConfig)
    got = {name: getattr(cfg, name) for name in want}
    assert got == want
    assert cfg.pace == LOCKSTEP
    assert cfg.core.peer_ttl_s == defaults(CoreConfig)["peer_ttl_s"]
    assert cfg.core.association is defaults(CoreConfig)["association"]
    assert cfg.core.feedback is defaults(CoreConfig)["feedback"]


def test_the_world_given_no_flags_waits_as_its_config_says():
    args = build_parser().parse_args(["world"])
    want = defaults(WorldConfig)
    flags = {"wait_robots_s": args.wait_robots, "step_timeout_s": args.step_timeout, "linger_s": args.linger,
             "resume_wait_s": args.resume_wait}
    assert flags == {k: want[k] for k in flags}


def test_up_gives_its_robots_the_robot_defaults():
    """``cslam up`` passes each robot --fusion, --checkpoint-every, --peer-ttl, --map-wire, --feedback
    and --trust: given no flags, the values ``cslam robot`` and the configs default to."""
    up = build_parser().parse_args(["up"])
    robot = build_parser().parse_args(["robot", "--id", "r1"])
    flags = ("fusion", "checkpoint_every", "peer_ttl", "map_wire", "feedback", "trust")
    assert {f: getattr(up, f) for f in flags} == {f: getattr(robot, f) for f in flags}
    assert up.checkpoint_every == defaults(RobotConfig)["checkpoint_every"]
    assert up.map_wire == defaults(RobotConfig)["map_wire"].value
    assert up.peer_ttl == defaults(CoreConfig)["peer_ttl_s"]


@pytest.mark.parametrize("command, flag, enum", [
    ("robot", "--association", Association), ("simulate", "--association", Association),
    ("robot", "--map-wire", MapWire), ("up", "--map-wire", MapWire), ("robot", "--feedback", Feedback),
    ("simulate", "--feedback", Feedback), ("up", "--feedback", Feedback), ("record", "--feedback", Feedback),
    ("evaluate", "--feedback", Feedback)])
def test_choices_are_the_enums_values(command, flag, enum):
    assert choices(command, flag) == [m.value for m in enum]
