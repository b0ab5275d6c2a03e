"""Key expressions: name validation, layout invariants, parsing back, swarm isolation."""
from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import keys
from protocol.errors import ProtocolError

ROBOT_KEYS = {"frames": keys.frames, "archive": keys.frame_archive, "map": keys.map_summary,
              "fused": keys.fused, "done": keys.step_done, "status": keys.status,
              "alive": keys.alive}
WILDCARDS = [keys.frames_all, keys.map_all, keys.fused_all, keys.status_all,
             keys.step_done_all, keys.alive_all]
SWARM_KEYS = [keys.world_status, keys.truth, keys.comm_graph, keys.world_alive]
BAD_NAMES = ["", "a" * 33, "a*", "**", "a/b", "$x", "a$*", "#", "x?y", "@a", "a b", "é",
             "a\n", "a.b", None, 3]
names = st.text("abcAB019_-", min_size=1, max_size=32)


def concrete_keys(swarm: str, robot: str) -> list[str]:
    return [f(swarm, robot) for f in ROBOT_KEYS.values()] + [f(swarm) for f in SWARM_KEYS]


def wildcards(swarm: str) -> list[str]:
    return [f(swarm) for f in WILDCARDS]


def _match(p: list[str], k: list[str]) -> bool:
    """Does chunk pattern ``p`` (with '*' and '**') intersect chunk pattern ``k``?"""
    if not p or not k:
        return all(c == "**" for c in p + k)
    if p[0] == "**":
        return _match(p[1:], k) or _match(p, k[1:])
    if k[0] == "**":
        return _match(k, p)
    return (p[0] == k[0] or "*" in (p[0], k[0])) and _match(p[1:], k[1:])


def intersects(a: str, b: str) -> bool:
    return _match(a.split("/"), b.split("/"))


def test_matcher_itself():
    assert intersects("a/*/c", "a/b/c") and intersects("a/**", "a/b/c") and intersects("a/**", "a")
    assert not intersects("a/*", "a/b/c") and not intersects("a/*/c", "a/b/d")
    assert intersects("a/*/c", "a/**") and not intersects("a/b", "c/**")


def test_layout_of_concrete_keys():
    for key in concrete_keys("sw1", "r-1_A"):
        assert key.startswith("cslam/sw1/") and "@" not in key
        assert not set("*$#? ") & set(key) and "//" not in key and not key.endswith("/")
    assert len(set(concrete_keys("s", "r"))) == len(concrete_keys("s", "r"))


@pytest.mark.parametrize("bad", BAD_NAMES)
def test_bad_names_rejected_everywhere(bad):
    for builder in ROBOT_KEYS.values():
        with pytest.raises(keys.BadName):
            builder("s", bad)
        with pytest.raises(keys.BadName):
            builder(bad, "r")
    for builder in SWARM_KEYS + WILDCARDS:
        with pytest.raises(keys.BadName):
            builder(bad)
    assert issubclass(keys.BadName, ValueError)


def test_each_key_matches_only_its_own_wildcard():
    own = {"frames": keys.frames_all, "map": keys.map_all, "fused": keys.fused_all,
           "done": keys.step_done_all, "status": keys.status_all, "alive": keys.alive_all}
    for topic, builder in ROBOT_KEYS.items():
        key = builder("s", "r7")
        hits = [w for w in wildcards("s") if intersects(w, key)]
        assert hits == ([own[topic]("s")] if topic in own else []), topic
    assert intersects(keys.status_all("s"), keys.world_status("s"))
    assert not intersects(keys.alive_all("s"), keys.world_alive("s"))
    assert not any(intersects(w, keys.truth("s")) for w in wildcards("s"))


@pytest.mark.parametrize("topic", sorted(ROBOT_KEYS))
def test_robot_from_key_round_trip(topic):
    key = ROBOT_KEYS[topic]("swarm_1", "robot-9")
    assert keys.robot_from_key(key, topic) == "robot-9"
    assert keys.robot_from_key(key, topic, swarm="swarm_1") == "robot-9"
    with pytest.raises(keys.BadName):
        keys.robot_from_key(key, topic, swarm="other")
    other = "map" if topic != "map" else "fused"
    with pytest.raises(keys.BadName):
        keys.robot_from_key(key, other)


@pytest.mark.parametrize("key", [
    "cslam/s/map/r/x", "cslam/s/map", "cslam/s/map/*", "cslam/s/map/**", "cslam/s/map/a$*",
    "cslam/s/map/", "xslam/s/map/r", "cslam/*/map/r", "cslam/s/status/r",
    "cslam/s/status/world", "cslam/s/alive/world", "/cslam/s/map/r", "", "cslam/s/map/r@x"])
def test_robot_from_key_rejects(key):
    kind = key.split("/")[2] if key.count("/") >= 2 and not key.startswith("/") else "map"
    with pytest.raises(keys.BadName):
        keys.robot_from_key(key, kind if kind in keys.ROBOT_TOPICS else "map")
    with pytest.raises(keys.BadName):
        keys.robot_from_key("cslam/s/map/r", "bogus")


@settings(derandomize=True, max_examples=150, deadline=None)
@given(a=names, b=names, robot=names)
def test_two_swarms_never_overlap(a, b, robot):
    if a == b:
        return
    for key in concrete_keys(a, robot) + wildcards(a):
        assert not any(intersects(w, key) for w in wildcards(b) + concrete_keys(b, robot))


@settings(derandomize=True, max_examples=100, deadline=None)
@given(robot=names, lo=st.integers(0, 10**6), span=st.integers(0, keys.MAX_ARCHIVE_SPAN - 1))
def test_archive_selector_round_trip(robot, lo, span):
    selector = keys.frame_archive_selector("s", robot, lo, lo + span)
    key, _, params = selector.partition("?")
    assert key == keys.frame_archive("s", robot) and keys.robot_from_key(key, "archive") == robot
    assert keys.parse_archive_parameters(params) == (lo, lo + span)


@pytest.mark.parametrize("params", [
    "", "from_step=1", "to_step=2", "from_step=3;to_step=2", "from_step=-1;to_step=2",
    "from_step=a;to_step=2", "from_step=1;to_step=2;x=3", "from_step=1;from_step=1;to_step=2",
    f"from_step=0;to_step={keys.MAX_ARCHIVE_SPAN}"])
def test_archive_parameters_rejected(params):
    with pytest.raises(ProtocolError) as err:
        keys.parse_archive_parameters(params)
    assert err.value.reason == "schema"


def test_archive_selector_rejects_bad_range():
    assert keys.parse_archive_parameters("from_step=1&to_step=4") == (1, 4)
    for lo, hi in [(-1, 2), (3, 2), (0, keys.MAX_ARCHIVE_SPAN), (1.0, 2)]:
        with pytest.raises(keys.BadName):
            keys.frame_archive_selector("s", "r", lo, hi)
