"""Admission: spoofing, replay/staleness, counters, reset and receive-time bookkeeping."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import keys
from protocol.codec import Limits, encode
from protocol.errors import REASONS, ProtocolError
from protocol.guard import Admission
from protocol.mapupdate import MapUpdate
from protocol.messages import (CommGraph, FusedMapMessage, GroundTruth, MapSummary, SensorFrame,
                               Status, StepDone)
from tests.compact_support import random_update

SW = "swarm1"


def summary(robot: str = "r1", seq: int = 0) -> MapSummary:
    return MapSummary(robot=robot, step=3, seq=seq, t=0.3, pose=np.zeros(3),
                      weights=np.full(4, 0.25), ids=np.array([2]), first_seen=np.array([1]),
                      positions=np.zeros((1, 4, 2), np.float32),
                      covariances=np.eye(2, dtype=np.float32)[None])


def update(robot: str = "r1", seq: int = 0) -> MapUpdate:
    return random_update(seq % 97, 4, 2, robot, seq=seq)


def fused(robot: str = "r1", seq: int = 0) -> FusedMapMessage:
    return FusedMapMessage(robot=robot, step=3, seq=seq, method="mp", ids=np.array([2]),
                    positions=np.zeros((1, 2)), robots=[robot], weights=np.ones((1, 1)),
                    round_ms=1.0)


def rejects(adm: Admission, key: str, msg, expected=None) -> str:
    with pytest.raises(ProtocolError) as err:
        adm.admit(key, encode(msg) if not isinstance(msg, bytes) else msg, expected)
    return err.value.reason


def test_accepts_matching_sender_and_counts():
    adm = Admission(SW)
    frame = SensorFrame(robot="r2", step=1, t=0.1, dt=0.1, control=np.zeros(2),
                        observed=False, z=np.zeros((0, 2)), ids=np.zeros(0, np.int64))
    assert adm.admit(keys.frames(SW, "r2"), encode(frame), SensorFrame) == frame
    assert adm.admit(keys.frame_archive(SW, "r2"), encode(frame), SensorFrame) == frame
    assert adm.admit(keys.map_summary(SW, "r1"), encode(summary()), MapSummary, now=5.0)
    assert adm.admit(keys.step_done(SW, "r1"), encode(StepDone(robot="r1", step=1)))
    status = Status(role="robot", id="r3", pid=1, step=0)
    assert adm.admit(keys.status(SW, "r3"), encode(status), Status) == status
    assert adm.accepted == 5 and set(adm.rejected) == set(REASONS)
    assert sum(adm.rejected.values()) == 0 and adm.last_error is None
    assert adm.age("r1", now=7.5) == 2.5 and adm.age("r9", now=1.0) is None


@pytest.mark.parametrize("make,key_of", [
    (summary, keys.map_summary), (fused, keys.fused), (update, keys.map_summary),
    (lambda robot, seq=0: StepDone(robot=robot, step=1), keys.step_done),
    (lambda robot, seq=0: Status(role="robot", id=robot, pid=1, step=0), keys.status)])
def test_spoofed_sender(make, key_of):
    adm = Admission(SW)
    assert rejects(adm, key_of(SW, "r2"), make("r1")) == "spoofed"
    assert rejects(adm, key_of("other", "r1"), make("r1")) == "spoofed"
    assert rejects(adm, keys.frames(SW, "r1"), make("r1")) == "spoofed"
    assert rejects(adm, "cslam/swarm1/map/r1/x", make("r1")) == "spoofed"
    assert adm.rejected["spoofed"] == 4 and adm.accepted == 0
    assert "spoofed" in adm.last_error and "\n" not in adm.last_error


def test_world_messages_must_use_world_keys():
    adm = Admission(SW)
    world = Status(role="world", id="world", pid=1, step=0)
    graph = CommGraph(step=1, edges=[["r1", "r2"]])
    truth = GroundTruth(step=1, landmarks=np.zeros((1, 2)), robots=["r1"], poses=np.zeros((1, 3)))
    assert adm.admit(keys.world_status(SW), encode(world)) == world
    assert adm.admit(keys.comm_graph(SW), encode(graph)) == graph
    assert adm.admit(keys.truth(SW), encode(truth)) == truth
    assert rejects(adm, keys.status(SW, "world"), world) == "spoofed"
    robot_status = Status(role="robot", id="r1", pid=1, step=0)
    assert rejects(adm, keys.world_status(SW), robot_status) == "spoofed"
    assert rejects(adm, keys.truth(SW), graph) == "spoofed"
    assert rejects(adm, keys.truth("other"), truth) == "spoofed"


@pytest.mark.parametrize("make,key_of", [(summary, keys.map_summary), (fused, keys.fused),
                                          (update, keys.map_summary)])
def test_replayed_or_older_seq_is_stale(make, key_of):
    adm = Admission(SW)
    key = key_of(SW, "r1")
    adm.admit(key, encode(make("r1", 5)))
    assert rejects(adm, key, make("r1", 5)) == "duplicate"  # the same seq again: a second copy
    assert rejects(adm, key, make("r1", 2)) == "stale"
    adm.admit(key, encode(make("r1", 5).replace(seq=6)))
    adm.admit(key_of(SW, "r2"), encode(make("r2", 0)))  # other robots have their own seq
    assert adm.rejected["stale"] == 1 and adm.rejected["duplicate"] == 1
    assert adm.last_seq("r1", type(make("r1"))) == 6
    adm.reset("r1")
    assert adm.last_seq("r1", type(make("r1"))) is None
    adm.admit(key, encode(make("r1", 0)))  # restarted peer may start over


def test_map_and_fused_seq_are_independent():
    adm = Admission(SW)
    adm.admit(keys.map_summary(SW, "r1"), encode(summary("r1", 9)))
    adm.admit(keys.fused(SW, "r1"), encode(fused("r1", 1)))
    assert adm.last_seq("r1") == 9 and adm.last_seq("r1", FusedMapMessage) == 1


def test_map_updates_and_summaries_share_one_seq_stream():
    adm, key = Admission(SW), keys.map_summary(SW, "r1")
    both = (MapSummary, MapUpdate)
    assert adm.admit(key, encode(update("r1", 4)), both).seq == 4
    assert rejects(adm, key, summary("r1", 4), both) == "duplicate"  # no second copy through the other form
    assert rejects(adm, key, summary("r1", 3), both) == "stale"
    assert adm.admit(key, encode(summary("r1", 5)), both).seq == 5 and adm.last_seq("r1") == 5
    assert rejects(adm, key, update("r1", 5), both) == "duplicate"
    assert adm.last_seq("r1", MapUpdate) == 5 and adm.last_seq("r1", FusedMapMessage) is None
    assert rejects(adm, key, update("r1", 6), (MapSummary, FusedMapMessage)) == "schema"
    assert rejects(adm, keys.fused(SW, "r1"), update("r1", 6)) == "spoofed"  # maps only on map keys
    assert adm.admit(key, encode(update("r1", 6)), MapUpdate).seq == 6


def test_rejected_spoof_or_decode_does_not_advance_seq():
    adm = Admission(SW)
    assert rejects(adm, keys.map_summary(SW, "r2"), summary("r1", 50)) == "spoofed"
    adm.admit(keys.map_summary(SW, "r1"), encode(summary("r1", 1)))
    assert rejects(adm, keys.map_summary(SW, "r1"), b"\x00garbage") == "malformed"
    assert rejects(adm, keys.map_summary(SW, "r1"), summary("r1", 2), FusedMapMessage) == "schema"
    adm.admit(keys.map_summary(SW, "r1"), encode(summary("r1", 2)))
    assert adm.rejected["malformed"] == 1 and adm.rejected["schema"] == 1


def test_limits_are_applied():
    adm = Admission(SW, Limits(max_particles=3))
    assert rejects(adm, keys.map_summary(SW, "r1"), summary()) == "too_large"


def test_bad_swarm_name():
    with pytest.raises(keys.BadName):
        Admission("a/b")


@settings(derandomize=True, max_examples=60, deadline=None)
@given(seqs=st.lists(st.integers(0, 20), min_size=1, max_size=15))
def test_only_strictly_increasing_seq_admitted(seqs):
    adm = Admission(SW)
    key, admitted = keys.map_summary(SW, "r1"), []
    for seq in seqs:
        try:
            admitted.append(adm.admit(key, encode(summary("r1", seq))).seq)
        except ProtocolError as err:
            assert err.reason == ("duplicate" if admitted and seq == admitted[-1] else "stale"), (seq, admitted)
    expected = [s for i, s in enumerate(seqs) if all(s > p for p in seqs[:i])]
    assert admitted == expected
    assert adm.rejected["stale"] + adm.rejected["duplicate"] == len(seqs) - len(expected)


names = st.text("abAB09_-", min_size=1, max_size=32)
SENDERS = [(summary, keys.map_summary), (fused, keys.fused), (update, keys.map_summary), (lambda r, seq=0: StepDone(
    robot=r, step=seq), keys.step_done), (lambda r, seq=0: Status(role="robot", id=r, pid=1,
    step=seq), keys.status)]


@settings(derandomize=True, max_examples=80, deadline=None)
@given(sender=names, other=names, which=st.integers(0, len(SENDERS) - 1),
       first=st.integers(0, 2**63 - 1), second=st.integers(0, 2**63 - 1))
def test_spoof_and_replay_properties(sender, other, which, first, second):
    make, key_of = SENDERS[which]
    adm = Admission(SW)
    if other != sender:
        assert rejects(adm, key_of(SW, other), make(sender, first)) == "spoofed"
    adm.admit(key_of(SW, sender), encode(make(sender, first)))
    if which < 3 and second <= first:
        assert rejects(adm, key_of(SW, sender), make(sender, second)) == ("duplicate" if second == first else "stale")
    elif which < 3 and second > first + adm.window.burst:  # no clock: the window is burst wide
        assert rejects(adm, key_of(SW, sender), make(sender, second)) == "implausible_seq"
    else:  # higher seq inside the window, or a message kind without seq
        assert adm.admit(key_of(SW, sender), encode(make(sender, second)))
