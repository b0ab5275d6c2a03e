"""Bad input on every command: exactly one line ``cslam <cmd>: error: ...`` on stderr, exit code 2.

Table-driven over the subcommands (each case a cold ``cslam`` process): a dataset window
too short for a robot (a ``DatasetError`` from ``sim.replay``), malformed endpoints,
listeners that cannot bind, a malformed Zenoh config file, ``--lease-ms 0``, ``--secure``
with a missing folder or ``tcp/`` endpoints, bad ``--chaos`` specs and scenario chaos,
``--fusion ,`` and ``--respawn -1``. No Rust source path, no traceback; a failed
``simulate`` / ``up`` leaves no output directory behind.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from protocol.transport import free_tcp_port

ROOT = Path(__file__).resolve().parents[1]
NO_REGISTRY = str(Path(tempfile.gettempdir()) / "cslam-test-no-registry")  # read, never written
SLICE = ROOT / "tests" / "data" / "mrclam_slice"
SHORT = ["--dataset", f"mrclam:{SLICE}", "--duration", "0.3"]  # the slice's odometry starts at 0.507 s
NO_ROUND = ["--dataset", f"mrclam:{SLICE}", "--duration", "1"]  # odometry, but no 2 s fusion round yet


def _env() -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT), CSLAM_RUNTIME_DIR=NO_REGISTRY)
    env.pop("RUST_LOG", None)
    return env


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A malformed Zenoh config, secure material for r1/r2, a scenario with a bad chaos entry."""
    from protocol.security import make_material
    from sim.builtins import load
    from sim.scenario import scenario_to_dict

    d = tmp_path_factory.mktemp("inputs")
    (d / "bad.json5").write_text("{bad")
    make_material(d / "certs", ["r1", "r2"])
    sc = scenario_to_dict(load("paper-square", 50))
    (d / "chaos.json").write_text(json.dumps({**sc, "chaos": ["kill:r7@10"]}))
    return d


def _tcp() -> str:
    return f"tcp/127.0.0.1:{free_tcp_port()}"


# (command argv, words the error must contain); {d} is the fixture's folder, {out} a fresh output dir
CASES = [
    (["simulate", *SHORT, "--out", "{out}"], "fewer than two odometry samples"),
    (["up", *SHORT, "--out", "{out}"], "fewer than two odometry samples"),
    (["world", *SHORT], "fewer than two odometry samples"),
    (["robot", "--id", "r1", *SHORT], "fewer than two odometry samples"),
    (["simulate", *NO_ROUND, "--out", "{out}"], "before its first fusion round"),
    (["up", *NO_ROUND, "--out", "{out}"], "before its first fusion round"),
    (["world", "--connect", "bogus"], "bad --connect endpoint 'bogus'"),
    (["robot", "--id", "r1", "--connect", "bogus"], "bad --connect endpoint 'bogus'"),
    (["status", "--connect", "bogus"], "bad --connect endpoint 'bogus'"),
    (["world", "--listen", "tcp/1.2.3.4:99999"], "bad --listen endpoint 'tcp/1.2.3.4:99999'"),
    (["robot", "--id", "r1", "--listen", "tcp/1.2.3.4:99999"], "port in 0..65535"),
    (["world", "--listen", "tcp/1.2.3.4:7447"], "cannot listen on tcp/1.2.3.4:7447"),
    (["status", "--mode", "peer", "--listen", "tcp/1.2.3.4:99999"], "bad --listen endpoint"),
    (["world", "--zenoh-config", "{d}/bad.json5"], "bad zenoh config file"),
    (["robot", "--id", "r1", "--zenoh-config", "{d}/bad.json5"], "line 1, column 1"),
    (["status", "--zenoh-config", "{d}/bad.json5"], "bad zenoh config file"),
    (["world", "--lease-ms", "0"], "--lease-ms must be > 0"),
    (["robot", "--id", "r1", "--lease-ms", "0"], "--lease-ms must be > 0"),
    (["status", "--lease-ms", "0"], "--lease-ms must be > 0"),
    (["world", "--secure", "{d}/missing"], "no key material"),
    (["robot", "--id", "r1", "--secure", "{d}/missing"], "no key material"),
    (["status", "--secure", "{d}/missing", "--connect", "tls/127.0.0.1:7447"], "no key material"),
    (["up", "--secure", "{d}/missing", "--out", "{out}"], "no key material"),
    (["world", "--secure", "{d}/certs", "--listen", "TCP"], "--secure needs tls/ endpoints"),
    (["robot", "--id", "r1", "--secure", "{d}/certs", "--connect", "TCP"], "--secure needs tls/ endpoints"),
    (["status", "--secure", "{d}/certs", "--connect", "TCP"], "--secure needs tls/ endpoints"),
    (["up", "--chaos", "bogus", "--out", "{out}"], "is not kill:TARGET@STEP"),
    (["up", "--chaos", "kill:r9@10", "--out", "{out}"], "'r9' is neither world nor a robot"),
    (["up", "--chaos", "freeze:r1@10", "--out", "{out}"], "freeze takes +SECONDS"),
    (["up", "--chaos", "kill:r1@10+2", "--out", "{out}"], "freeze takes +SECONDS"),
    (["up", "--chaos", "kill:world@10", "--chaos", "restart:world@20", "--out", "{out}"], "never reaches step 20"),
    (["up", "--scenario", "{d}/chaos.json", "--out", "{out}"], "chaos[0]"),
    (["up", "--steps", "100", "--chaos", "kill:r1@101", "--out", "{out}"], "the run has 100 steps"),
    (["simulate", "--scenario", "{d}/chaos.json", "--out", "{out}"], "'r7' is neither world nor a robot"),
    (["up", "--fusion", ",", "--out", "{out}"], "names no method"),
    (["simulate", "--fusion", ",", "--out", "{out}"], "names no method"),
    (["robot", "--id", "r1", "--fusion", ","], "names no method"),
    (["up", "--respawn", "-1", "--out", "{out}"], "--respawn"),
    (["robot", "--id", "r1", "--nice", "-5"], "--nice must be 0..19"),
    (["up", "--robot-nice", "20", "--out", "{out}"], "--robot-nice must be 0..19"),
]


@pytest.mark.parametrize("argv,words", CASES, ids=[" ".join(a[:3]) for a, _ in CASES])
def test_bad_input_is_one_line_and_exit_code_2(files, tmp_path, argv, words):
    out = tmp_path / "out"
    argv = [a.replace("{d}", str(files)).replace("{out}", str(out)).replace("TCP", _tcp()) for a in argv]
    proc = subprocess.run([sys.executable, "-m", "swarm.cli.main", *argv], env=_env(), capture_output=True,
                          text=True, timeout=60, stdin=subprocess.DEVNULL)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert len(lines) == 1 and lines[0].startswith(f"cslam {argv[0]}: error: "), proc.stderr[-3000:]
    assert words in lines[0], lines[0]
    assert ".rs:" not in lines[0] and "Traceback" not in proc.stderr
    assert not out.exists(), f"{out} was left behind"


def test_plain_error_strips_rust_paths_and_wrappers():
    """Unit: the Zenoh texts seen in the wild become one plain line."""
    from protocol.transport import plain_error

    json5 = ('Json5Err(Message { msg: "Endpoints must be of the form <protocol>/<address>: bogus at '
             '/root/.cargo/git/checkouts/zenoh-9c599d5ef3e0480e/cc83980/commons/zenoh-protocol/src/core/'
             'endpoint.rs:615.", location: Some(Location { line: 1, column: 2 }) }) at '
             '/root/.cargo/git/checkouts/zenoh-9c599d5ef3e0480e/cc83980/zenoh/src/api/config.rs:86.')
    assert plain_error(Exception(json5)) == "Endpoints must be of the form <protocol>/<address>: bogus"
    pest = " --> 1:1\n  |\n1 | {bad\n  | ^---\n  |\n  = expected array, boolean at /x/zenoh-config/src/lib.rs:1486."
    assert plain_error(Exception(pest)) == "line 1, column 1: expected array, boolean"
    unreachable = "Unable to connect to any of [Single(tcp/127.0.0.1:9)]!  at /r/orchestrator.rs:447."
    assert plain_error(Exception(unreachable)) == "Unable to connect to any of [tcp/127.0.0.1:9"


def test_transport_error_causes():
    """Unit: a malformed endpoint is bad input; a client with nobody at its endpoint is unreachable."""
    from protocol.transport import ErrorCause, TransportError, ZenohOptions, open_session

    with pytest.raises(TransportError) as bad:
        with open_session(ZenohOptions(connect=("tcp/127.0.0.1:x",), multicast_scouting=False)):
            pass
    assert bad.value.cause is ErrorCause.BAD_INPUT and "tcp/127.0.0.1:x" in str(bad.value)
    dead = _tcp()
    with pytest.raises(TransportError) as gone:
        with open_session(ZenohOptions(mode="client", connect=(dead,), multicast_scouting=False,
                                       open_timeout_ms=300)):
            pass
    assert gone.value.cause is ErrorCause.UNREACHABLE and dead in str(gone.value)
