"""``cslam status`` finds the swarm ``cslam up`` runs on this machine and tells the whole truth.

``up`` registers its swarm (``swarm.node.registry``, here in a private ``CSLAM_RUNTIME_DIR``);
a ``cslam status`` with no flag finds it when it is the only one, names the choice when
there are several, and answers complete: 10 cold calls in a row against a running 3-robot
swarm must each list the world and every robot as answering (exit code 0). ``--watch``
redraws in place on a terminal. The registry file goes when ``up`` exits.
"""
from __future__ import annotations

import contextlib
import json
import os
import pty
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from swarm.node import registry
from test_resilience_support import poll, trio

ROOT = Path(__file__).resolve().parents[1]
CALLS = 10


def _env(reg: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT), CSLAM_RUNTIME_DIR=str(reg))
    env.pop("RUST_LOG", None)
    return env


def _status(reg: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "swarm.cli.main", "status", *args], env=_env(reg),
                          capture_output=True, text=True, timeout=60)


def _complete(proc: subprocess.CompletedProcess, robots=("r1", "r2", "r3")) -> bool:
    if proc.returncode != 0:
        return False
    doc = json.loads(proc.stdout)
    answered = {r["id"] for r in doc["robots"] if r["answered"]}
    return doc["complete"] and doc["world"] is not None and answered == set(robots)


def _verified(proc: subprocess.CompletedProcess) -> bool:
    """Complete, and no robot lists a peer unverified (each has seen its peers' summaries)."""
    return _complete(proc) and all(not r["extra"].get("unverified") for r in json.loads(proc.stdout)["robots"])


@pytest.fixture(scope="module")
def swarm(tmp_path_factory):
    """A 3-robot ``cslam up`` at real time, registered in its own registry folder."""
    tmp = tmp_path_factory.mktemp("discovery")
    reg, out = tmp / "registry", tmp / "up"
    scenario = trio(tmp / "trio.json", 40000)
    with open(tmp / "up.err", "w") as err:
        proc = subprocess.Popen([sys.executable, "-m", "swarm.cli.main", "up", "--scenario", str(scenario),
                                 "--pace", "1", "--out", str(out), "--no-plots", "--no-progress"],
                                env=_env(reg), stdout=subprocess.DEVNULL, stderr=err, start_new_session=True)
    try:
        entry = poll(lambda: next(iter(_entries(reg)), None), 30, "the registry entry")
        # robots list each other unverified until their first summaries, and a cold status does not wait
        # for an unverified robot (test_membership_live.py): the calls below need the robots past that
        poll(lambda: _verified(_status(reg, "--json", "--swarm", entry.swarm)), 60, "a complete answer", 0.5)
        yield proc, reg, entry, tmp
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)


def _entries(reg: Path) -> list:
    old = os.environ.get(registry.ENV_DIR)
    os.environ[registry.ENV_DIR] = str(reg)
    try:
        return registry.running()
    finally:
        if old is None:
            os.environ.pop(registry.ENV_DIR)
        else:
            os.environ[registry.ENV_DIR] = old


def test_up_prints_the_swarm_and_how_to_watch_it(swarm):
    _, _, entry, tmp = swarm
    err = (tmp / "up.err").read_text()
    assert f"swarm {entry.swarm}: world + 3 robots" in err and f"cslam status --swarm {entry.swarm}" in err
    assert entry.pid == swarm[0].pid and set(entry.endpoints) == {"world", "r1", "r2", "r3"}


def test_cold_calls_without_flags_are_all_complete(swarm):
    _, reg, entry, _ = swarm
    walls, bad = [], []
    for i in range(CALLS):
        t0 = time.monotonic()
        proc = _status(reg, "--json")
        walls.append(time.monotonic() - t0)
        if not _complete(proc):
            bad.append((i, proc.returncode, proc.stdout[-500:], proc.stderr[-500:]))
    print(f"\n{CALLS - len(bad)} of {CALLS} cold `cslam status --json` calls complete; wall "
          f"{min(walls):.2f}-{max(walls):.2f} s")
    assert not bad, bad


def test_several_swarms_need_a_name(swarm):
    _, reg, entry, _ = swarm
    other = registry.Entry("other1", os.getpid(), "/nowhere", {"world": "tcp/127.0.0.1:9"})
    path = reg / "other1.json"
    path.write_text(json.dumps({"swarm": other.swarm, "pid": other.pid, "out": other.out,
                                "endpoints": other.endpoints}))
    try:
        many = _status(reg, "--json")
        named = _status(reg, "--json", "--swarm", entry.swarm)
    finally:
        path.unlink()
    assert many.returncode == 2 and "2 swarms are running here" in many.stderr, many.stderr
    assert entry.swarm in many.stderr and "other1" in many.stderr
    assert _complete(named), named.stderr[-2000:]


def test_watch_redraws_the_table_in_place(swarm):
    _, reg, entry, _ = swarm
    master, slave = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "swarm.cli.main", "status", "--watch", "--interval", "0.3"],
                            env=dict(_env(reg), COLUMNS="200", LINES="40"), stdin=slave, stdout=slave,
                            stderr=slave, start_new_session=True)
    os.close(slave)
    seen = b""
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and seen.count(b"3 answering") < 3:
            if select.select([master], [], [], 0.2)[0]:
                with contextlib.suppress(OSError):
                    seen += os.read(master, 65536)
        os.kill(proc.pid, signal.SIGINT)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
        os.close(master)
    assert seen.count(b"3 answering") >= 3, seen[-2000:]
    assert f"swarm {entry.swarm}".encode() in seen and b"\x1b[" in seen  # redrawn with cursor moves


def test_registry_ignores_stale_and_unreadable_entries(tmp_path, monkeypatch):
    """Unit: a dead pid or a junk file is not a running swarm; unregister only removes its own."""
    monkeypatch.setenv(registry.ENV_DIR, str(tmp_path))
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    registry.register(registry.Entry("gone", dead.pid, "/x", {"world": "tcp/127.0.0.1:1"}))
    registry.register(registry.Entry("mine", os.getpid(), "/y", {"r1": "tcp/127.0.0.1:3", "world": "tcp/127.0.0.1:2"}))
    (tmp_path / "junk.json").write_text("{not json")
    assert [e.swarm for e in registry.running()] == ["mine"]
    assert registry.lookup("gone") is None and registry.lookup("mine").ordered_endpoints()[0] == "tcp/127.0.0.1:2"
    registry.unregister("mine", os.getpid() + 1)
    assert registry.lookup("mine") is not None
    registry.unregister("mine", os.getpid())
    assert registry.lookup("mine") is None and not (tmp_path / "mine.json").exists()
    assert oct((tmp_path / "gone.json").stat().st_mode & 0o777) == "0o600"


def test_registry_file_goes_when_up_exits(tmp_path):
    """A short ``cslam up`` leaves no registry file behind."""
    reg = tmp_path / "registry"
    proc = subprocess.run([sys.executable, "-m", "swarm.cli.main", "up", "--scenario", "paper-square",
                           "--steps", "40", "--out", str(tmp_path / "up"), "--no-plots", "--no-progress",
                           "--timeout", "120"], env=_env(reg), capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "cslam status --swarm up" in proc.stderr
    assert reg.is_dir() and not list(reg.glob("*.json"))
