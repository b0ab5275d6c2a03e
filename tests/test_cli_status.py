"""``cslam status`` against fake robots: real Zenoh peer sessions in helper processes.

Each fake node listens on its own tcp/127.0.0.1 port (multicast off), holds a liveliness
token and answers an encoded ``Status`` on its status key. ``r9`` is remembered by the
others as lost (in their peer_map_age_s and extra.lost, not peers_alive) but never runs, so
it must be listed with ``"alive": false``, state ``lost``, without making the answer
incomplete. A node some source says is alive that does not answer makes it incomplete
(exit code 3). The CLI is run as a cold subprocess in client mode, with an empty registry.
"""
from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import pytest

from protocol.transport import free_tcp_port, loopback_endpoint

ROOT = Path(__file__).resolve().parents[1]
NO_REGISTRY = str(Path(tempfile.gettempdir()) / "cslam-test-no-registry")  # read, never written
CLI = [sys.executable, "-m", "swarm.cli.main", "status"]

FAKE_NODE = r"""
import os, queue, sys, threading, time
from protocol import keys
from protocol.codec import encode
from protocol.messages import Status
from protocol.transport import ZenohOptions, loopback_endpoint, open_session

swarm, role, name, own = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
seeds = [int(p) for p in sys.argv[5].split(",") if p]
peers = [p for p in sys.argv[6].split(",") if p]
flags = sys.argv[7:]
garbage = "garbage" in flags
mcast = [f.split("=", 1)[1] for f in flags if f.startswith("mcast=")]
lost = [f.split("=", 1)[1] for f in flags if f.startswith("lost=")]
if role == "world":
    key, token = keys.world_status(swarm), keys.world_alive(swarm)
    st = Status(role="world", id=name, pid=os.getpid(), step=120, lag_s=0.0)
else:
    key, token = keys.status(swarm, name), keys.alive(swarm, name)
    st = Status(role="robot", id=name, pid=os.getpid(), step=100 + own % 7, lag_s=0.25,
                landmarks_local=12, landmarks_fused=20, neff=42.5, peers_alive=peers,
                peer_map_age_s={p: 1.5 for p in peers + lost}, rejected={"stale": 3},
                extra={"lost": ",".join(lost)})
payload = b"\xc1not msgpack" if garbage else encode(st)
opts = ZenohOptions(listen=(loopback_endpoint(own),), multicast_scouting=bool(mcast),
                    multicast_interface="lo", multicast_address=(mcast or ["224.0.0.224:7446"])[0],
                    connect=tuple(loopback_endpoint(s) for s in seeds))
queries = queue.Queue()
with open_session(opts) as session, session.liveliness().declare_token(token), \
        session.declare_queryable(key, queries.put):
    print("ready", flush=True)
    while True:
        query = queries.get()
        with query:
            query.reply(key, payload)
        del query
"""


_NODE_PROCS: dict[str, list[subprocess.Popen]] = {}  # swarm -> its running fake nodes


def _env() -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT), CSLAM_RUNTIME_DIR=NO_REGISTRY)
    env.pop("RUST_LOG", None)
    return env


@contextlib.contextmanager
def _nodes(specs: list[tuple]):
    """Start fake nodes (role, name, port, seeds, peers[, "garbage"]); kill them all after."""
    swarm = "t" + uuid.uuid4().hex[:12]
    procs = _NODE_PROCS.setdefault(swarm, [])
    try:
        for role, name, port, seeds, peers, *flag in specs:
            argv = [sys.executable, "-c", FAKE_NODE, swarm, role, name, str(port),
                    ",".join(map(str, seeds)), ",".join(peers), *flag]
            procs.append(subprocess.Popen(argv, env=_env(), stdout=subprocess.PIPE,
                                          stderr=subprocess.PIPE, text=True))
        for p in procs:
            line = p.stdout.readline()
            assert line.strip() == "ready", p.stderr.read()[-2000:] if p.poll() is not None else line
        yield swarm
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            p.wait(timeout=10)
            p.stdout.close()
            p.stderr.close()
        _NODE_PROCS.pop(swarm, None)


def _status(*args: str, timeout: float = 30) -> tuple[subprocess.CompletedProcess, float]:
    t0 = time.monotonic()
    proc = subprocess.run(CLI + list(args), env=_env(), capture_output=True, text=True,
                          timeout=timeout)
    return proc, time.monotonic() - t0


def _until_meshed(port: int, swarm: str, want: set[str]) -> None:
    """Wait until a client via `port` sees every wanted robot (gossip mesh complete)."""
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        proc, _ = _status("--json", "--swarm", swarm, "--connect", loopback_endpoint(port),
                          "--no-multicast-scouting", "--timeout", "1")
        if proc.returncode in (0, 3):  # 3: some node is silent (the tests that want one)
            got = {r["id"] for r in json.loads(proc.stdout)["robots"] if r["answered"]}
            if want <= got:
                return
        time.sleep(0.1)
    pytest.fail(f"robots {want} never all answered via port {port}")


@pytest.fixture(scope="module")
def swarm3():
    """world + r1, r2, r3 in a full mesh seeded by the world; r9 remembered as lost, absent."""
    pw, p1, p2, p3 = (free_tcp_port() for _ in range(4))
    specs = [("world", "world", pw, [], []),
             ("robot", "r1", p1, [pw], ["r2", "r3"], "lost=r9"),
             ("robot", "r2", p2, [pw], ["r1", "r3"]),
             ("robot", "r3", p3, [pw, p1], ["r1", "r2"], "lost=r9")]
    with _nodes(specs) as swarm:
        _until_meshed(p1, swarm, {"r1", "r2", "r3"})
        yield swarm, {"world": pw, "r1": p1, "r2": p2, "r3": p3}


def test_json_lists_every_robot_and_the_world(swarm3):
    swarm, ports = swarm3
    proc, wall = _status("--json", "--swarm", swarm, "--connect", loopback_endpoint(ports["r2"]),
                         "--no-multicast-scouting", "--timeout", "4")
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = json.loads(proc.stdout)  # the whole stdout is exactly one JSON object
    assert set(doc) == {"world", "robots", "complete", "missing", "unverified"}
    assert doc["complete"] is True and doc["missing"] == []
    assert doc["world"]["id"] == "world" and doc["world"]["step"] == 120
    ids = [r["id"] for r in doc["robots"]]
    assert ids == ["r1", "r2", "r3", "r9"]  # sorted by id
    by = {r["id"]: r for r in doc["robots"]}
    for rid in ("r1", "r2", "r3"):
        r = by[rid]
        assert r["alive"] is True and r["answered"] is True and r["liveliness"] is True
        assert r["step"] == 100 + ports[rid] % 7
        assert r["lag_s"] == 0.25 and r["landmarks_local"] == 12 and r["landmarks_fused"] == 20
        assert r["neff"] == 42.5 and r["rejected"] == {"stale": 3}
        assert isinstance(r["pid"], int) and r["pid"] > 0
    assert by["r1"]["peers_alive"] == ["r2", "r3"]
    assert by["r1"]["peer_map_age_s"] == {"r2": 1.5, "r3": 1.5, "r9": 1.5}
    silent = by["r9"]
    assert silent["alive"] is False and silent["answered"] is False and silent["state"] == "lost"
    assert silent["liveliness"] is False and silent["remembered_by"] == ["r1", "r3"]
    assert silent["listed_alive_by"] == [] and silent["step"] is None and silent["pid"] is None
    # every node alive answered, so the command stops early instead of waiting --timeout 4 s
    assert wall < 3.5, f"took {wall:.2f} s"


def test_cold_wall_time(swarm3, record_property):
    swarm, ports = swarm3
    walls = []
    for _ in range(3):
        proc, wall = _status("--json", "--swarm", swarm, "--connect",
                             loopback_endpoint(ports["r1"]), "--no-multicast-scouting")
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert len(json.loads(proc.stdout)["robots"]) == 4
        walls.append(wall)
    record_property("cslam_status_cold_wall_s", round(min(walls), 3))
    print(f"\ncold `cslam status --json` wall time: {', '.join(f'{w:.3f}' for w in walls)} s")
    assert max(walls) < 5.0


def test_table_prints_every_id(swarm3):
    swarm, ports = swarm3
    proc, _ = _status("--swarm", swarm, "--connect", loopback_endpoint(ports["world"]),
                      "--no-multicast-scouting")
    assert proc.returncode == 0, proc.stderr[-2000:]
    for rid in ("r1", "r2", "r3", "r9"):
        assert rid in proc.stdout
    assert "world" in proc.stdout and "lost" in proc.stdout


def test_dead_endpoint_first_then_a_live_one(swarm3):
    """Endpoints are tried one at a time: a dead one first costs little."""
    swarm, ports = swarm3
    dead = loopback_endpoint(free_tcp_port())
    proc, wall = _status("--json", "--swarm", swarm, "--connect", dead, "--connect",
                         loopback_endpoint(ports["r3"]), "--no-multicast-scouting")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert {r["id"] for r in json.loads(proc.stdout)["robots"]} == {"r1", "r2", "r3", "r9"}
    assert dead in proc.stderr
    assert wall < 5.0


def test_other_swarm_sees_nothing(swarm3):
    _, ports = swarm3
    proc, _ = _status("--json", "--swarm", "nobody" + uuid.uuid4().hex[:8], "--connect",
                      loopback_endpoint(ports["r1"]), "--no-multicast-scouting", "--timeout", "0.5")
    assert proc.returncode == 1
    assert json.loads(proc.stdout) == NOTHING


NOTHING = {"world": None, "robots": [], "complete": False, "missing": [], "unverified": []}


def test_nothing_running_exits_1():
    proc, wall = _status("--json", "--connect", loopback_endpoint(free_tcp_port()),
                         "--no-multicast-scouting")
    assert proc.returncode == 1
    assert json.loads(proc.stdout) == NOTHING
    assert "nothing answered" in proc.stderr
    assert wall < 5.0


def test_nothing_running_table_exits_1():
    proc, _ = _status("--connect", loopback_endpoint(free_tcp_port()), "--no-multicast-scouting",
                      "--timeout", "0.5")
    assert proc.returncode == 1
    assert "nothing answered" in proc.stderr


def test_undecodable_reply_is_skipped_and_counted():
    p1, p2 = free_tcp_port(), free_tcp_port()
    with _nodes([("robot", "r1", p1, [], ["r2"]),
                 ("robot", "r2", p2, [p1], ["r1"], "garbage")]) as swarm:
        _until_meshed(p1, swarm, {"r1"})
        deadline = time.monotonic() + 10
        while True:  # until r2's garbage reply is routed to the client too
            proc, _ = _status("--json", "--swarm", swarm, "--connect", loopback_endpoint(p1),
                              "--no-multicast-scouting", "--timeout", "1")
            if "skipped" in proc.stderr or time.monotonic() > deadline:
                break
    assert proc.returncode == 3, proc.stderr[-2000:]  # r2 is alive but never answered properly
    doc = json.loads(proc.stdout)
    by = {r["id"]: r for r in doc["robots"]}
    assert by["r1"]["alive"] is True
    assert by["r2"]["answered"] is False and by["r2"]["alive"] is False and by["r2"]["state"] == "silent"
    assert by["r2"]["liveliness"] is True  # its token is there, its reply was junk
    assert doc["missing"] == ["r2"] and doc["complete"] is False
    assert "skipped 1 status reply" in proc.stderr and "incomplete: r2 did not answer" in proc.stderr


def test_a_peer_listed_alive_but_silent_makes_the_answer_incomplete():
    """r1 lists r5 in peers_alive; r5 never answers: it is shown silent, exit code 3, after --timeout."""
    p1 = free_tcp_port()
    with _nodes([("robot", "r1", p1, [], ["r5"])]) as swarm:
        _until_meshed(p1, swarm, {"r1"})
        proc, wall = _status("--json", "--swarm", swarm, "--connect", loopback_endpoint(p1),
                             "--no-multicast-scouting", "--timeout", "1")
    assert proc.returncode == 3, proc.stderr[-2000:]
    doc = json.loads(proc.stdout)
    ghost = {r["id"]: r for r in doc["robots"]}["r5"]
    assert ghost["state"] == "silent" and ghost["listed_alive_by"] == ["r1"] and ghost["liveliness"] is False
    assert doc["missing"] == ["r5"] and "incomplete: r5 did not answer" in proc.stderr
    assert wall >= 1.0  # it waited for r5 until the timeout


def test_bad_swarm_name_is_usage_error():
    proc, _ = _status("--swarm", "no/slash", "--no-multicast-scouting")
    assert proc.returncode == 2
    assert "invalid swarm" in proc.stderr


def test_frozen_robot_does_not_stall_the_command():
    """A SIGSTOPped robot listed first: its endpoint times out, the next one answers."""
    p1, p2 = free_tcp_port(), free_tcp_port()
    with _nodes([("robot", "r1", p1, [], ["r2"]), ("robot", "r2", p2, [p1], ["r1"])]) as swarm:
        _until_meshed(p1, swarm, {"r1", "r2"})
        frozen = _NODE_PROCS[swarm][-1]
        os.kill(frozen.pid, signal.SIGSTOP)
        try:
            proc, wall = _status("--json", "--swarm", swarm, "--connect", loopback_endpoint(p2),
                                 "--connect", loopback_endpoint(p1), "--no-multicast-scouting")
        finally:
            os.kill(frozen.pid, signal.SIGCONT)
    assert proc.returncode == 3, proc.stderr[-2000:]  # r2 is alive (token, r1's peers_alive), silent
    by = {r["id"]: r for r in json.loads(proc.stdout)["robots"]}
    assert by["r1"]["alive"] is True
    assert by["r2"]["alive"] is False and by["r2"]["answered"] is False and by["r2"]["state"] == "silent"
    assert by["r2"]["remembered_by"] == ["r1"] and by["r2"]["listed_alive_by"] == ["r1"]
    assert loopback_endpoint(p2) in proc.stderr  # the frozen endpoint was given up on
    print(f"\nwith a frozen robot first: {wall:.2f} s")
    assert wall < 5.0


def test_peer_mode_with_multicast_scouting():
    """No endpoints: a peer session finds the robots by multicast on lo."""
    mcast = f"mcast=224.0.0.224:{free_tcp_port()}"
    p1, p2 = free_tcp_port(), free_tcp_port()
    with _nodes([("robot", "r1", p1, [], ["r2"], mcast),
                 ("robot", "r2", p2, [], ["r1"], mcast)]) as swarm:
        _until_meshed(p1, swarm, {"r1", "r2"})
        proc, wall = _status("--json", "--swarm", swarm, "--multicast-interface", "lo",
                             "--multicast-address", mcast.split("=", 1)[1])
    assert proc.returncode == 0, proc.stderr[-2000:]
    by = {r["id"]: r for r in json.loads(proc.stdout)["robots"]}
    assert by["r1"]["alive"] is True and by["r2"]["alive"] is True
    print(f"\npeer mode via multicast: {wall:.2f} s")
    assert wall < 5.0


def test_table_shows_lost_peers_checkpoint_resume_and_a_lost_world(capsys, monkeypatch):
    """Unit: the table's peers and state cells from a robot row's extra (swarm.node.status)."""
    from swarm.cli.status_view import print_table

    monkeypatch.setenv("COLUMNS", "200")  # one line per robot

    row = {"id": "r1", "alive": True, "answered": True, "step": 700, "lag_s": 0.0, "landmarks_local": 30,
           "landmarks_fused": 41, "neff": 55.0, "peers_alive": ["r2"], "peer_map_age_s": {"r2": 0.4, "r3": 7.25},
           "rejected": {"stale": 2}, "pid": 42,
           "extra": {"lost": "r3", "checkpoint_step": 700, "resumed_from": 300, "catchup_steps": 400,
                     "catchup_s": 1.52, "world_alive": False, "done": False, "rejoins": 2}}
    quiet = dict(row, id="r2", peers_alive=["r1"], peer_map_age_s={"r1": 0.3},
                 extra={"lost": "", "checkpoint_step": None, "world_alive": True, "done": True, "rejoins": 0})
    print_table({"world": None, "robots": [row, quiet]}, "sw", 0.5)
    lines = {ln.split()[1]: ln for ln in capsys.readouterr().out.splitlines() if ln.split()[1:2] in (["r1"], ["r2"])}
    assert "r2:0.4s r3:7.2s lost" in lines["r1"] and "stale=2" in lines["r1"]
    assert "ckpt 700, resumed 300 +400 in 1.5s, rejoined x2, world lost" in lines["r1"]
    assert "lost" not in lines["r2"] and " done " in lines["r2"] and "ckpt" not in lines["r2"]



def test_table_and_json_show_each_peers_trust(capsys, monkeypatch):
    """Unit: a robot's ``extra.trust`` (swarm.node.status.trust_text) marks untrusted peers in the
    table and is a peer -> state object in the JSON row."""
    from swarm.cli.status_view import _robot_row, print_table
    from swarm.core.fusion.trust import PeerTrust, TrustState
    from swarm.node.status import trust_text
    from protocol.messages import Status

    monkeypatch.setenv("COLUMNS", "200")
    trust = PeerTrust("r1")
    trust.load_state_dict({"robot": "r1", "peers": {
        "r2": {"state": "trusted", "bad": 0, "good": 3, "judged": True},
        "r3": {"state": "excluded", "bad": 4, "good": 0, "judged": True},
        "r4": {"state": "suspect", "bad": 0, "good": 0, "judged": False}}})
    text = trust_text(trust)
    assert text == "r2:trusted,r3:excluded,r4:suspect" and trust_text(None) == ""
    st = Status(role="robot", id="r1", pid=1, step=5, peers_alive=["r2", "r3", "r4"], extra={"trust": text})
    row = _robot_row(st)
    assert row["trust"] == {"r2": "trusted", "r3": "excluded", "r4": "suspect"}
    assert trust.states["r3"] is TrustState.EXCLUDED
    row.update(answered=True, state="answered", peer_map_age_s={})
    print_table({"world": None, "robots": [row]}, "sw", 0.1)
    line = next(ln for ln in capsys.readouterr().out.splitlines() if ln.split()[1:2] == ["r1"])
    assert "r3 excluded" in line and "r4 suspect" in line and "r2 " in line and "r2 excluded" not in line

def test_cli_start_up_does_not_import_scipy_optimize():
    """Every ``cslam`` process builds the whole parser; scipy.optimize alone took ~0.45 s of a
    cold ``cslam status`` (0.78 -> 0.30 s with nothing to ask). Association imports it lazily;
    the metrics' Spearman trend does without scipy.stats (~0.9 s of every ``cslam simulate``); the
    ddf rule imports scipy.linalg when it solves (~0.17 s of every world, status, record and view:
    a robot loads it with numba's kernels anyway)."""
    code = ("import sys; from swarm.cli.main import build_parser; build_parser(); "
            "import swarm.core.fusion, swarm.node.config, swarm.node.world, swarm.cli.status; "
            "from swarm.core.metrics import first_seen_trend; first_seen_trend([1, 2, 3, 4], [0.1, 0.3, 0.2, 0.5]); "
            "assert not {'scipy.optimize', 'scipy.stats', 'scipy.linalg', 'numba'} & set(sys.modules), "
            "sorted(m for m in sys.modules if m.startswith('scipy'))")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60, env=_env())


def test_a_command_imports_only_its_own_module():
    """``cslam simulate ...`` builds only simulate's parser: no Zenoh, no pydantic (~0.25 s of
    every start); the full parser (``cslam --help``, an unknown command) still lists them all."""
    code = ("import sys; from swarm.cli.main import COMMANDS, build_parser; build_parser('simulate'); "
            "assert not {'zenoh', 'protocol.transport', 'pydantic', 'swarm.cli.status'} & set(sys.modules); "
            "full = build_parser(); sub = next(a for a in full._actions if a.dest == 'command'); "
            "assert list(sub.choices) == list(COMMANDS)")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60, env=_env())
