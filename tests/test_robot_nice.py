"""``cslam robot --nice N`` lowers the priority of every thread of the robot, the Zenoh runtime's
and the node's, which all start after it (a real robot process on loopback, no world: it waits
for one; its threads' nice values read from /proc)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from protocol.transport import free_tcp_port

ROOT = Path(__file__).resolve().parents[1]


def thread_nice(pid: int) -> dict[int, int]:
    """tid -> nice value (field 19 of /proc/PID/task/TID/stat) of every live thread of ``pid``."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            fields = Path(f"/proc/{pid}/task/{tid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        out[int(tid)] = int(fields[16])  # after "pid (comm)": state is field 3, nice field 19
    return out


def test_every_robot_thread_runs_at_the_nice_value_asked(tmp_path):
    base = os.nice(0)
    argv = [sys.executable, "-m", "swarm.cli.main", "robot", "--id", "r1", "--scenario", "paper-square",
            "--swarm", f"nice{os.getpid()}", "--no-multicast-scouting", "-l", f"tcp/127.0.0.1:{free_tcp_port()}",
            "--nice", "7", "--world-timeout", "60"]
    proc = subprocess.Popen(argv, cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline, nice = time.monotonic() + 30, {}
        while time.monotonic() < deadline and proc.poll() is None:
            nice = thread_nice(proc.pid)
            if len(nice) >= 8:  # the Zenoh runtime and the node's threads are up
                break
            time.sleep(0.2)
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        assert len(nice) >= 8, nice
        assert set(nice.values()) == {min(base + 7, 19)}, nice
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=20)


def test_up_starts_its_robots_at_robot_nice_and_the_world_at_ours(tmp_path):
    """``cslam up --robot-nice 6``: every robot process runs 6 nice levels below us, the world not."""
    import json

    out = tmp_path / "up"
    argv = [sys.executable, "-m", "swarm.cli.main", "up", "--scenario", "paper-square", "--steps", "400",
            "--pace", "realtime", "--robot-nice", "6", "--fusion", "mp", "--no-plots", "--out", str(out)]
    base = os.nice(0)
    proc = subprocess.Popen(argv, cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline, seen = time.monotonic() + 60, {}
        while time.monotonic() < deadline and proc.poll() is None and len(seen) < 3:
            try:
                pids = json.loads((out / "run.json").read_text())["pids"]
                seen = {name: set(thread_nice(pid).values()) for name, pid in pids.items()
                        if len(thread_nice(pid)) >= 8}  # the node's threads are up
            except (OSError, ValueError, KeyError):
                pass
            time.sleep(0.2)
        assert seen == {"world": {base}, "r1": {min(base + 6, 19)}, "r2": {min(base + 6, 19)}}, seen
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
