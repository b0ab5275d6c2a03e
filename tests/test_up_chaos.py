"""``cslam up`` survives a dropped peer, injects chaos, and stops cleanly on Ctrl-C.

Real ``cslam up`` runs of the ``trio`` scenario (three robots close together, sharing
landmarks at once): a robot killed without ``--respawn`` (by ``--chaos`` and from outside)
leaves the others to finish, the results cover them and say who was lost; a world
restart, a freeze and a robot restart land in chaos.json with the survivors' detection
times and the catch-ups; a killed world ends the run with exit code 1; Ctrl-C stops
every node within 3 s and writes what it has, a second Ctrl-C kills at once.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from protocol.messages import Status
from swarm.node.chaos import Action, Chaos, ChaosError, ChaosSpec, parse_plan, parse_spec
from test_resilience_support import poll, trio

ROOT = Path(__file__).resolve().parents[1]


def _env(tmp: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT), CSLAM_RUNTIME_DIR=str(tmp / "registry"))
    env.pop("RUST_LOG", None)
    return env


def _up(tmp: Path, scenario: Path, *extra: str, pace: str = "lockstep", sigint_ignored: bool = False
        ) -> subprocess.Popen:
    """``cslam up``; ``sigint_ignored``: started with SIGINT ignored, as a script's background job is."""
    ignore = (lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if sigint_ignored else None
    return subprocess.Popen([sys.executable, "-m", "swarm.cli.main", "up", "--scenario", str(scenario),
                             "--pace", pace, "--out", str(tmp / "up"), "--no-plots", "--no-progress",
                             "--timeout", "150", *extra], env=_env(tmp), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True, preexec_fn=ignore)


def _finish(proc: subprocess.Popen, timeout: float = 170) -> tuple[int, str]:
    try:
        _, err = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
    return proc.returncode, err


def _dead(pid: int) -> bool:
    """Gone or a zombie (a killed orphan may wait for a reaper that does not come)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] == "Z"
    except OSError:
        return True


def _json(path: Path):
    return json.loads(path.read_text())


@pytest.mark.slow
def test_robot_killed_by_chaos_the_survivors_finish(tmp_path):
    proc = _up(tmp_path, trio(tmp_path / "trio.json", 250), "--chaos", "kill:r2@100")
    code, err = _finish(proc)
    out = tmp_path / "up"
    assert code == 0, err[-3000:]
    assert "r2 was killed by SIGKILL at world step" in err and "going on with r1, r3" in err
    m = _json(out / "metrics.json")
    assert m["partial"] is True and m["steps"] == 250 and set(m["robots"]) == {"r1", "r3"}
    (lost,) = m["lost_robots"]
    assert lost["id"] == "r2" and lost["step"] >= 100 and lost["wall_s"] > 0 and "SIGKILL" in lost["cause"]
    assert m["honest_robots"] == ["r1", "r3"] and m["never_fused"] == [] and m["isolated_robots"] == []
    assert not (out / "map_r2.csv").exists() and (out / "map_r3.csv").exists()
    (ev,) = _json(out / "chaos.json")["events"]
    assert ev["action"] == "kill" and ev["target"] == "r2" and ev["fired_at_step"] >= 100
    assert set(ev["detected_s"]) == {"r1", "r3"} and all(0 <= v < 2.0 for v in ev["detected_s"].values()), ev
    assert ev["caught_up_s"] is None


@pytest.mark.slow
def test_robot_sigkilled_from_outside_without_respawn(tmp_path):
    """The user's case: no --respawn, ``kill -9`` on a robot: the run still ends with results, rc 0."""
    proc = _up(tmp_path, trio(tmp_path / "trio.json", 300))
    out = tmp_path / "up"
    run = poll(lambda: (out / "run.json").exists() and _json(out / "run.json"), 30, "run.json")
    poll(lambda: (out / "state" / "r3.ckpt").exists(), 90, "r3's first checkpoint", 0.05)
    os.killpg(run["pids"]["r3"], signal.SIGKILL)
    code, err = _finish(proc)
    assert code == 0, err[-3000:]
    lines = err.splitlines()
    at = next(i for i, ln in enumerate(lines) if "r3 was killed by SIGKILL" in ln)
    if "last lines of" in lines[at]:  # never an empty log tail: the log's lines follow
        assert lines[at].endswith(":") and at + 1 < len(lines) and lines[at + 1].strip(), lines[at:at + 3]
    else:
        assert "is empty)" in lines[at], lines[at]
    m = _json(out / "metrics.json")
    assert m["partial"] is True and [e["id"] for e in m["lost_robots"]] == ["r3"] and set(m["robots"]) == {"r1", "r2"}


def _tail(path, n: int = 3000) -> str:
    """The end of a log (what a failed chaos run needs to be diagnosed)."""
    return path.read_text(errors="replace")[-n:] if path.exists() else f"({path} missing)"


@pytest.mark.slow
def test_world_restart_freeze_and_robot_restart_in_chaos_json(tmp_path):
    """Chaos from the scenario's own ``chaos`` list; every event detected by every survivor."""
    sc = trio(tmp_path / "trio.json", 400)
    doc = _json(sc)
    doc["chaos"] = ["restart:world@80", "freeze:r1@160+3", "restart:r2@250"]
    sc.write_text(json.dumps(doc))
    code, err = _finish(_up(tmp_path, sc))
    out = tmp_path / "up"
    assert code == 0, err[-3000:] + "\nworld.log:\n" + _tail(out / "logs" / "world.log")
    world, freeze, restart = _json(out / "chaos.json")["events"]
    print("\n" + "\n".join(json.dumps(e) for e in (world, freeze, restart)))
    assert (world["action"], world["target"]) == ("restart", "world") and set(world["detected_s"]) == {"r1", "r2", "r3"}
    assert all(v is not None and v < 1.5 for v in world["detected_s"].values()) and world["caught_up_s"] is not None
    assert (freeze["action"], freeze["seconds"]) == ("freeze", 3.0) and set(freeze["detected_s"]) == {"r2", "r3"}
    assert all(v is not None and 1.0 < v < 3.5 for v in freeze["detected_s"].values())  # the 2 s lease
    assert freeze["caught_up_s"] is not None
    assert restart["target"] == "r2" and all(v is not None for v in restart["detected_s"].values())
    assert restart["caught_up_s"] is not None
    m = _json(out / "metrics.json")
    assert m["partial"] is False and m["lost_robots"] == [] and set(m["robots"]) == {"r1", "r2", "r3"}


@pytest.mark.slow
def test_world_killed_for_good_ends_the_run_with_code_1(tmp_path):
    code, err = _finish(_up(tmp_path, trio(tmp_path / "trio.json", 300), "--chaos", "kill:world@60"))
    out = tmp_path / "up"
    assert code == 1, err[-3000:]
    assert "the world was killed by SIGKILL" in err and "Traceback" not in err
    assert (out / "status.json").exists() and (out / "chaos.json").exists() and not (out / "metrics.json").exists()
    assert not list((tmp_path / "registry").glob("*.json"))


def _interrupted(tmp_path: Path, second: bool, sigint_ignored: bool = False):
    proc = _up(tmp_path, trio(tmp_path / "trio.json", 40000), pace="1", sigint_ignored=sigint_ignored)
    out = tmp_path / "up"
    run = poll(lambda: (out / "run.json").exists() and _json(out / "run.json"), 30, "run.json")
    poll(lambda: (out / "state" / "r1.ckpt").exists(), 90, "a first checkpoint", 0.05)
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    if second:
        time.sleep(0.3)
        proc.send_signal(signal.SIGINT)
    pids = list(run["pids"].values())
    gone = poll(lambda: all(_dead(p) for p in pids) and time.monotonic() - t0, 20, "every node gone", 0.02)
    code, err = _finish(proc, 20)
    return code, err, gone, out


@pytest.mark.slow
def test_ctrl_c_stops_every_node_within_3_s_and_writes_a_partial_run(tmp_path):
    # started with SIGINT ignored (a script's `cslam up &`): up installs its own handler all the same
    code, err, gone, out = _interrupted(tmp_path, second=False, sigint_ignored=True)
    print(f"\nCtrl-C: every node gone {gone:.2f} s after SIGINT")
    assert code == 130, err[-3000:]
    assert gone < 3.0
    m = _json(out / "metrics.json")
    assert m["partial"] is True and 0 < m["steps"] < 40000 and set(m["robots"]) == {"r1", "r2", "r3"}
    assert "partial run: stopped at step" in err and not list((tmp_path / "registry").glob("*.json"))


@pytest.mark.slow
def test_second_ctrl_c_kills_at_once(tmp_path):
    code, err, gone, _ = _interrupted(tmp_path, second=True)
    assert code == 130 and "interrupted again: killed every node" in err, err[-3000:]
    assert gone < 1.5


def test_chaos_specs_parse_into_typed_plans():
    ids = ["r1", "r2"]
    assert parse_spec("freeze:r1@300+2.5", ids) == ChaosSpec(Action.FREEZE, "r1", 300, 2.5)
    plan = parse_plan(["restart:r2@500", "kill:world@100", "restart:world@100", "kill:r1@50"], ids)
    assert [s.text() for s in plan] == ["kill:r1@50", "kill:world@100", "restart:world@100", "restart:r2@500"]
    for bad in ("kill:r3@5", "kill:r1", "pause:r1@5", "freeze:r1@5", "restart:r1@5+1", "kill:r1@-3"):
        with pytest.raises(ChaosError):
            parse_spec(bad, ids)
    with pytest.raises(ChaosError, match="never reaches"):
        parse_plan(["kill:world@10", "restart:world@20"], ids)
    with pytest.raises(ChaosError, match="the run has 400 steps"):
        parse_plan(["kill:r1@401"], ids, steps=400)


def test_world_loss_is_detected_from_the_robots_own_stamp():
    """Unit: up could not reach the robots while the world was down (its session runs through the
    world); once they answer again, world_alive is true but their ``world_lost_at`` stamp tells when
    they saw it go. A stamp from before the firing (an earlier loss) is not taken."""
    from swarm.node.chaos import Event

    chaos = Chaos((ChaosSpec(Action.RESTART, "world", 10),), t0=0.0)
    t, wall = time.monotonic(), 1_700_000_000.0
    ev = Event(chaos.specs[0], 10, 1.0, t, {"r1": None, "r2": None}, t_fire_wall=wall)
    chaos.events.append(ev)

    def st(rid, lost_at):
        return Status(role="robot", id=rid, pid=1, step=12, extra={"world_alive": True, "world_lost_at": lost_at})
    robots = {"r1": st("r1", wall + 0.07), "r2": st("r2", wall - 30.0)}
    chaos.observe(robots, robots["r1"], 12, t + 4.0)
    assert ev.detected_s["r1"] == pytest.approx(0.07) and ev.detected_s["r2"] is None


def test_chaos_observes_detection_and_catch_up():
    """Unit: detection from the survivors' extra.lost, catch-up from the target's step after the restart."""
    from swarm.node.chaos import Event

    chaos = Chaos((ChaosSpec(Action.RESTART, "r2", 10),), t0=0.0)

    def st(rid, step, lost="", pid=1):
        return Status(role="robot", id=rid, pid=pid, step=step, extra={"lost": lost})

    t = time.monotonic()
    ev = Event(chaos.specs[0], 10, 1.0, t, {"r1": None, "r3": None})
    chaos.events.append(ev)
    chaos.observe({"r1": st("r1", 11)}, st("r1", 11), 11, t + 0.05)
    assert ev.detected_s == {"r1": None, "r3": None} and chaos.watching()
    robots = {"r1": st("r1", 12, "r2"), "r3": st("r3", 12, "r2,r4")}
    chaos.observe(robots, robots["r3"], 12, t + 0.25)
    assert ev.detected_s == {"r1": 0.25, "r3": 0.25}
    ev.t_back, ev.pid = t + 1.0, 7
    chaos.observe(robots, st("r2", 25, pid=6), 20, t + 1.5)  # a late reply of the process before the restart
    chaos.observe(robots, st("r2", 15, pid=7), 20, t + 2.0)
    assert ev.caught_up_s is None and chaos.watching()
    chaos.observe(robots, st("r2", 20, pid=7), 20, t + 3.0)
    assert ev.caught_up_s == pytest.approx(2.0) and not chaos.watching()
