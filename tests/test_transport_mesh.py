"""Real Zenoh sessions on loopback: gossip full mesh, liveliness loss, status queries."""

from __future__ import annotations

import contextlib
import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import pytest
import zenoh

from protocol.transport import ZenohOptions, free_tcp_port, loopback_endpoint, open_session

ROOT = Path(__file__).resolve().parents[1]

TOKEN_CHILD = """
import sys, time
from protocol.transport import ZenohOptions, loopback_endpoint, open_session
seed, own, key = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
opts = ZenohOptions(connect=(loopback_endpoint(seed),), listen=(loopback_endpoint(own),),
                    multicast_scouting=False, lease_ms=2000)
with open_session(opts) as session, session.liveliness().declare_token(key):
    print("ready", flush=True)
    while True:
        time.sleep(0.5)
"""

STATUS_CLIENT = """
import json, sys, time, zenoh
from protocol.transport import ZenohOptions, open_session
from protocol.zruntime import quiet_zenoh
if sys.argv[3] == "quiet":
    quiet_zenoh()
else:
    zenoh.init_log_from_env_or("error")  # control: Zenoh's default logging
opts = ZenohOptions(mode="client", connect=(sys.argv[1],), multicast_scouting=False)
with open_session(opts) as session:
    t0 = time.monotonic()
    replies = session.get(sys.argv[2], consolidation=zenoh.ConsolidationMode.NONE, timeout=5.0)
    got = [json.loads(r.ok.payload.to_bytes()) for r in replies if r.ok is not None]
    print(json.dumps({"replies": got, "get_s": time.monotonic() - t0}))
"""


def _until(pred, timeout: float, what: str) -> float:
    """Poll `pred` until true; return the seconds it took, fail at the deadline."""
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout:
            pytest.fail(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.005)
    return time.monotonic() - t0


def _peer(port: int, *seeds: int) -> ZenohOptions:
    return ZenohOptions(listen=(loopback_endpoint(port),), multicast_scouting=False,
                        connect=tuple(loopback_endpoint(s) for s in seeds))


class _Alive:
    """Liveliness view of one session: the callback only enqueues, `poll` applies."""

    def __init__(self, session: zenoh.Session, pattern: str) -> None:
        self.q: queue.Queue = queue.Queue()
        self.alive: set[str] = set()
        self.gone_at: dict[str, float] = {}
        self.sub = session.liveliness().declare_subscriber(
            pattern, lambda s: self.q.put((time.monotonic(), s)), history=True)

    def poll(self) -> set[str]:
        while not self.q.empty():
            t, sample = self.q.get()
            key = str(sample.key_expr)
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(key)
            else:
                self.alive.discard(key)
                self.gone_at[key] = t
        return self.alive


def test_gossip_builds_full_mesh_from_one_seed():
    ports = [free_tcp_port() for _ in range(3)]
    base = f"cslam/test/{uuid.uuid4().hex}"
    with contextlib.ExitStack() as stack:
        t0 = time.monotonic()
        a = stack.enter_context(open_session(_peer(ports[0])))
        b = stack.enter_context(open_session(_peer(ports[1], ports[0])))
        c = stack.enter_context(open_session(_peer(ports[2], ports[0])))
        sessions = {"a": a, "b": b, "c": c}
        _until(lambda: all(len(s.info.peers_zid()) == 2 for s in sessions.values()), 5.0,
               "every peer connected to the other two")
        print(f"\nmesh of 3 formed {time.monotonic() - t0:.3f} s after the first open")
        tokens = {n: s.liveliness().declare_token(f"{base}/alive/{n}") for n, s in sessions.items()}
        views = {n: _Alive(s, f"{base}/alive/*") for n, s in sessions.items()}
        everyone = {f"{base}/alive/{n}" for n in sessions}
        _until(lambda: all(v.poll() == everyone for v in views.values()), 5.0,
               "each session seeing all three tokens")
        tokens["a"].undeclare()
        a.close()
        gone = f"{base}/alive/a"
        _until(lambda: all(gone not in views[n].poll() for n in "bc"), 5.0, "a seen gone")
        assert c.zid() in b.info.peers_zid() and b.zid() in c.info.peers_zid()
        _assert_exchange(b, c, f"{base}/data/c")
        _assert_exchange(c, b, f"{base}/data/b")


def _assert_exchange(src: zenoh.Session, dst: zenoh.Session, key: str) -> None:
    """`src` puts on `key` until `dst`'s subscriber receives it (poll to a deadline)."""
    got: queue.Queue = queue.Queue()
    with dst.declare_subscriber(key, lambda s: got.put(s.payload.to_bytes())):
        deadline = time.monotonic() + 5.0
        while got.empty() and time.monotonic() < deadline:
            src.put(key, b"hello")
            time.sleep(0.05)
        assert not got.empty(), f"no message on {key} after the seed peer closed"
        assert got.get() == b"hello"


@contextlib.contextmanager
def _child(code: str, *args: str):
    """Run `python -c code args` in its own process group; always reap it."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-c", code, *args], env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        yield proc
    finally:
        for sig in (signal.SIGCONT, signal.SIGKILL):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, sig)
        proc.communicate(timeout=10)


@pytest.mark.parametrize("sig, low, high", [
    (signal.SIGKILL, 0.0, 1.0),    # the socket closes: seen at once
    (signal.SIGSTOP, 1.0, 3.5),    # frozen: only the 2 s lease can tell
], ids=["SIGKILL", "SIGSTOP"])
def test_liveliness_loss_of_child_process(sig, low, high, record_property):
    seed, own = free_tcp_port(), free_tcp_port()
    key = f"cslam/test/{uuid.uuid4().hex}/alive/child"
    # start the child first (it retries the connection) so we never fork after zenoh.open
    with _child(TOKEN_CHILD, str(seed), str(own), key) as proc, \
            open_session(_peer(seed)) as session:
        view = _Alive(session, key)
        _until(lambda: key in view.poll(), 15.0, "the child's liveliness token")
        t0 = time.monotonic()
        os.killpg(proc.pid, sig)
        _until(lambda: key not in view.poll() and key in view.gone_at, 10.0,
               f"the token to vanish after {sig.name}")
        took = view.gone_at[key] - t0
        record_property(f"liveliness_{sig.name}_s", round(took, 3))
        print(f"\n{sig.name}: token seen gone after {took:.3f} s (lease 2000 ms)")
        assert low <= took < high, f"{sig.name} detected after {took:.3f} s"


@contextlib.contextmanager
def _status_robot(session: zenoh.Session, key: str, name: str):
    """A status queryable answering twice per query from a worker thread, not the callback."""
    queries: queue.Queue = queue.Queue()
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            try:
                query = queries.get(timeout=0.05)
            except queue.Empty:
                continue
            with query:  # leaving the block finalizes the query: the get ends now
                for seq in (1, 2):
                    query.reply(key, json.dumps({"robot": name, "seq": seq}).encode())

    worker = threading.Thread(target=serve, daemon=True)
    with session.declare_queryable(key, queries.put):
        worker.start()
        try:
            yield
        finally:
            stop.set()
            worker.join(timeout=5)


@pytest.mark.parametrize("logging", ["quiet", "zenoh-default"])
def test_status_get_from_client_process(logging):
    p1, p2 = free_tcp_port(), free_tcp_port()
    base = f"cslam/test/{uuid.uuid4().hex}/status"
    with open_session(_peer(p1)) as r1, open_session(_peer(p2, p1)) as r2, \
            _status_robot(r1, f"{base}/r1", "r1"), _status_robot(r2, f"{base}/r2", "r2"):
        _until(lambda: any(r.ok for r in r1.get(f"{base}/r2", timeout=0.5)), 5.0,
               "r1 routing queries to r2's queryable")
        env = dict(os.environ, PYTHONPATH=str(ROOT), RUST_LOG="info")
        proc = subprocess.run([sys.executable, "-c", STATUS_CLIENT, loopback_endpoint(p1),
                               f"{base}/*", logging], env=env, capture_output=True,
                              text=True, timeout=30)
    assert proc.returncode == 0, proc.stderr[-2000:]
    if logging == "zenoh-default":  # the premise: Zenoh's logger writes to stdout
        assert "zenoh" in proc.stdout and "INFO" in proc.stdout
        return
    out = json.loads(proc.stdout)  # the whole stdout is one JSON document
    assert "zenoh" in proc.stderr  # logs were emitted, on stderr
    got = sorted((r["robot"], r["seq"]) for r in out["replies"])
    assert got == [("r1", 1), ("r1", 2), ("r2", 1), ("r2", 2)]  # NONE keeps duplicates
    assert out["get_s"] < 2.0, f"get took {out['get_s']:.3f} s (queries not finalized?)"
    print(f"\nclient get of 2 robots via 1 endpoint took {out['get_s'] * 1000:.1f} ms")
