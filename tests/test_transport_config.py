"""protocol.transport: flags -> options -> zenoh.Config, verified by opening real sessions."""

from __future__ import annotations

import os
import argparse
import json
import socket

import pytest
import zenoh

from protocol.transport import (
    TransportError,
    ZenohOptions,
    build_config,
    free_tcp_port,
    loopback_endpoint,
    open_session,
)
from swarm.cli.zenoh_args import add_zenoh_args, options_from_args


def _get(cfg: zenoh.Config, key: str):
    return json.loads(cfg.get_json(key))


def _loopback(**kw) -> ZenohOptions:
    kw.setdefault("listen", (loopback_endpoint(free_tcp_port()),))
    return ZenohOptions(multicast_scouting=False, multicast_interface="lo", **kw)


def test_peer_config_sets_every_key_and_opens():
    opts = _loopback(multicast_address="224.0.0.224:17446", lease_ms=1500)
    cfg = build_config(opts)
    assert _get(cfg, "mode") == "peer"
    assert _get(cfg, "listen/endpoints") == list(opts.listen)
    assert _get(cfg, "connect/retry") == {
        "period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2.0}
    assert _get(cfg, "scouting/delay") == 100
    assert _get(cfg, "scouting/multicast/enabled") is False
    assert _get(cfg, "scouting/multicast/interface") == "lo"
    assert _get(cfg, "scouting/multicast/address") == "224.0.0.224:17446"
    assert _get(cfg, "scouting/gossip/enabled") is True
    assert _get(cfg, "scouting/gossip/autoconnect")["peer"] == ["router", "peer"]
    assert _get(cfg, "transport/link/tx/lease") == 1500
    assert _get(cfg, "transport/link/tx/keep_alive") == 4
    assert _get(cfg, "transport/shared_memory/enabled") is False
    with open_session(opts) as session:
        assert not session.is_closed()
        assert str(session.zid())


def test_client_config_has_short_open_timeout_and_opens_against_a_peer():
    port = free_tcp_port()
    with open_session(_loopback(listen=(loopback_endpoint(port),))):
        copts = _loopback(mode="client", listen=(), connect=(loopback_endpoint(port),),
                          open_timeout_ms=700)
        assert _get(build_config(copts), "transport/unicast/open_timeout") == 700
        with open_session(copts) as client:
            assert len(client.info.routers_zid()) + len(client.info.peers_zid()) == 1


def test_peer_mode_leaves_open_timeout_at_zenoh_default():
    default = _get(zenoh.Config(), "transport/unicast/open_timeout")
    assert _get(build_config(_loopback()), "transport/unicast/open_timeout") == default


def test_gossip_off_is_honoured():
    cfg = build_config(_loopback(gossip=False))
    assert _get(cfg, "scouting/gossip/enabled") is False


def test_client_with_no_reachable_endpoint_raises_transport_error():
    dead = loopback_endpoint(free_tcp_port())
    with pytest.raises(TransportError, match="cannot connect to " + dead):
        with open_session(_loopback(mode="client", listen=(), connect=(dead,),
                                    open_timeout_ms=300)):
            pass


@pytest.mark.parametrize("text, suffix", [
    ('{ mode: "peer", broken', ".json5"),       # syntax error
    ('{ no_such_key: 1 }', ".json5"),            # unknown key
    ('{ mode: "peer" }', ".txt"),                # unsupported file type
])
def test_bad_config_file_raises_transport_error_naming_it(tmp_path, text, suffix):
    path = tmp_path / f"user{suffix}"
    path.write_text(text)
    with pytest.raises(TransportError, match=str(path)):
        build_config(_loopback(config_file=str(path)))


def test_missing_config_file_raises_transport_error(tmp_path):
    path = tmp_path / "absent.json5"
    with pytest.raises(TransportError, match="absent.json5"):
        build_config(ZenohOptions(config_file=str(path)))


def test_config_file_precedence(tmp_path):
    path = tmp_path / "user.json5"
    path.write_text(
        '{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:9"] },'
        '  scouting: { delay: 300 },'
        '  transport: { link: { tx: { lease: 5000 } }, shared_memory: { enabled: true } } }'
    )
    mine = loopback_endpoint(free_tcp_port())
    cfg = build_config(ZenohOptions(config_file=str(path), connect=(mine,),
                                    multicast_scouting=False))
    assert _get(cfg, "mode") == "peer"                      # options win
    assert _get(cfg, "connect/endpoints") == [mine]          # options win
    assert _get(cfg, "scouting/delay") == 300                # file's tuning kept
    assert _get(cfg, "transport/link/tx/lease") == 5000      # file's tuning kept
    assert _get(cfg, "transport/shared_memory/enabled") is False   # always off
    assert _get(cfg, "scouting/multicast/enabled") is False  # disabling honoured
    assert _get(cfg, "connect/retry")["period_init_ms"] == 100     # filled in


def test_invalid_options_raise_transport_error():
    with pytest.raises(TransportError, match="mode"):
        ZenohOptions(mode="broker")
    with pytest.raises(TransportError):
        ZenohOptions(lease_ms=0)
    with pytest.raises(TransportError, match="bad --listen endpoint 'not-an-endpoint'"):
        build_config(ZenohOptions(listen=("not-an-endpoint",)))


def _parse(argv: list[str]) -> ZenohOptions:
    parser = argparse.ArgumentParser()
    add_zenoh_args(parser)
    return options_from_args(parser.parse_args(argv))


def test_flags_parse_to_options():
    opts = _parse(["-m", "client", "-e", "tcp/127.0.0.1:1", "--connect", "tcp/127.0.0.1:2",
                   "-l", "tcp/127.0.0.1:3", "-c", "my.json5", "--no-multicast-scouting",
                   "--multicast-interface", "lo", "--multicast-address", "224.0.0.224:9999",
                   "--lease-ms", "1234", "--no-gossip-scouting"])
    assert opts == ZenohOptions(
        mode="client", connect=("tcp/127.0.0.1:1", "tcp/127.0.0.1:2"),
        listen=("tcp/127.0.0.1:3",), config_file="my.json5", multicast_scouting=False,
        multicast_interface="lo", multicast_address="224.0.0.224:9999", lease_ms=1234, gossip=False)


def test_no_flags_give_default_options_and_alias_works():
    assert _parse([]) == ZenohOptions()
    assert _parse(["--zenoh-config", "x.json5"]).config_file == "x.json5"
    with pytest.raises(SystemExit):
        _parse(["--mode", "broker"])


def test_free_tcp_port_is_bindable():
    port = free_tcp_port()
    assert 1024 <= port <= 65535
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", port))
    assert loopback_endpoint(port) == f"tcp/127.0.0.1:{port}"


def test_reserve_runtime_threads_sets_zenoh_runtime_unless_the_user_did(monkeypatch):
    """Workers for cut-off peers' lingering closes (protocol.zruntime); a user's ZENOH_RUNTIME wins."""
    from protocol import zruntime

    monkeypatch.delenv("ZENOH_RUNTIME", raising=False)
    want = "(rx: (worker_threads: 16), tx: (worker_threads: 8), net: (worker_threads: 8))"
    assert zruntime.reserve_runtime_threads() == want and os.environ["ZENOH_RUNTIME"] == want
    monkeypatch.delenv("ZENOH_RUNTIME")
    assert zruntime.reserve_runtime_threads({"rx": 9}) == "(rx: (worker_threads: 9))"
    monkeypatch.setenv("ZENOH_RUNTIME", "(rx: (worker_threads: 3))")
    assert zruntime.reserve_runtime_threads() is None
    assert os.environ["ZENOH_RUNTIME"] == "(rx: (worker_threads: 3))"


def test_free_ports_are_outside_the_ephemeral_range(tmp_path):
    """Listener ports no outgoing connection can take between picking and binding (protocol/ports.py)."""
    import random

    from protocol import ports

    first, last = ports.ephemeral_range()
    picked = {free_tcp_port() for _ in range(50)}
    assert all(not first <= p <= last and p >= 1024 for p in picked) and len(picked) > 40
    f = tmp_path / "range"
    f.write_text("40000\t50000\n")
    assert ports.ephemeral_range(str(f)) == (40000, 50000)
    f.write_text("garbage")
    assert ports.ephemeral_range(str(f)) == ports.DEFAULT_RANGE
    assert ports.ephemeral_range(str(tmp_path / "missing")) == ports.DEFAULT_RANGE
    assert ports.candidate_span(32768, 60999) == (ports.FLOOR, 32768)
    assert ports.candidate_span(10500, 60999) == (61000, 65536)  # no room below: above
    assert ports.candidate_span(2000, 65535) == (1024, 65536)
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        taken = held.getsockname()[1]

        class _Always(random.Random):
            def randrange(self, *_):
                return taken
        assert ports.free_tcp_port(rng=_Always()) != taken  # busy every try: the kernel's choice


def test_distinct_ports_never_give_a_port_twice():
    """A launch's listeners each on its own port, even when the random draws repeat (protocol/ports.py)."""
    import random

    from protocol import ports

    a = free_tcp_port()
    b = next(p for p in iter(free_tcp_port, None) if p != a)  # two ports free now
    draws = iter([a, a, a, b])

    class _Draws(random.Random):
        def randrange(self, *_):
            return next(draws, a)

    pool = ports.DistinctPorts(rng=_Draws())
    assert [pool.take(), pool.take()] == [a, b]
    with pytest.raises(OSError, match="not taken"):
        pool.take()  # only a and b are ever drawn, both taken
    many = ports.DistinctPorts()
    assert len({many.take() for _ in range(200)}) == 200
