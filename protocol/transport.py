"""Zenoh session configuration shared by every cslam process (robots, world, CLI).

One place turns command-line flags into a `zenoh.Config` tuned for a peer swarm
(docs/zenoh-notes.md): gossip scouting so peers form a full mesh from one seed,
fast connect retry, a short link lease so a hung peer is detected in about
`lease_ms`, shared memory off, and a receive limit on message size
(:data:`MAX_MESSAGE_BYTES`, ``transport/link/rx/max_message_size``: Zenoh's defragmenter
drops a message once it grows past it, so no more than that is buffered per link and the
message never reaches Python; the link stays up); Zenoh's logging and RX threads are set in
``protocol.zruntime``.

Precedence when a user config file is given (``--config FILE``):
  1. the file is loaded first;
  2. ``mode`` and non-empty ``connect``/``listen`` endpoints from the options
     always win (like zenoh-python's example flags);
  3. disabling multicast or gossip scouting is always honoured;
  4. shared memory is always turned off (it corrupted payloads under load);
  5. every other tuning key (connect retry, scouting delay, multicast
     interface/address, gossip autoconnect, lease, keep-alive, open timeout,
     receive message size limit)
     keeps the file's value if the file sets it to something other than
     Zenoh's built-in default, and takes ours otherwise.

Errors are ``TransportError`` (``protocol.zerrors``) in plain words: the bad endpoint,
option or file named, Zenoh's Rust source paths stripped, and a cause (bad input or
nothing reachable) the CLI maps to its exit code.
"""

from __future__ import annotations

import contextlib
import json
import re
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import zenoh

from protocol.codec import DEFAULT_LIMITS
from protocol.ports import DistinctPorts, free_tcp_port  # noqa: F401  (re-exported: cslam and tests pick ports here)
from protocol.unlinger import start_sweeper
from protocol.zerrors import ErrorCause, TransportError, check_endpoint, plain_error  # noqa: F401  (re-exported)
from protocol.zruntime import reserve_runtime_threads

MODES = ("peer", "client", "router")
_RETRY = {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2}
_SCOUTING_DELAY_MS = 100
_KEEP_ALIVE_PER_LEASE = 4  # Zenoh sends a keep-alive every lease / keep_alive ms
_GOSSIP_AUTOCONNECT = {"router": [], "peer": ["router", "peer"]}

#: Largest Zenoh message a cslam session accepts [bytes]: the decoder's payload limit
#: (``protocol.codec.Limits.max_bytes``, 8 MiB) plus 1 MiB for key, headers and
#: attachments; payloads between the two still reach ``decode`` and are counted as
#: ``too_large``, bigger ones are dropped by Zenoh (issue 18 item 3a).
MAX_MESSAGE_BYTES = DEFAULT_LIMITS.max_bytes + (1 << 20)


@dataclass(frozen=True)
class ZenohOptions:
    """How one process joins the swarm (see the module docstring for precedence).

    lease_ms : link lease in milliseconds; a frozen peer is declared gone after it.
    open_timeout_ms : client mode only, per-endpoint link open timeout.
    """

    mode: str = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    multicast_scouting: bool = True
    multicast_interface: str = "auto"
    multicast_address: str = "224.0.0.224:7446"
    gossip: bool = True
    lease_ms: int = 2000
    config_file: str | None = None
    open_timeout_ms: int = 1000
    secure_dir: str | None = None  # `cslam certs` directory: TLS + mTLS, user/password, ACL
    secure_node: str = "cli"  # whose material to use there: a robot id, "world" or "cli"
    secure_swarm: str = "cslam"  # swarm the access-control policy is written for

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise TransportError(f"zenoh mode must be one of {MODES}, not {self.mode!r}")
        if self.lease_ms <= 0 or self.open_timeout_ms <= 0:
            raise TransportError(f"--lease-ms must be > 0 ms, not {self.lease_ms}" if self.lease_ms <= 0
                                 else "open_timeout_ms must be > 0")
        object.__setattr__(self, "connect", tuple(self.connect))
        object.__setattr__(self, "listen", tuple(self.listen))


def build_config(opts: ZenohOptions) -> zenoh.Config:
    """Build the `zenoh.Config` for `opts`; raise `TransportError` on a bad file or value."""
    cfg = _load_base(opts.config_file)
    defaults = zenoh.Config()
    force = _Inserter(cfg, None)
    fill = _Inserter(cfg, defaults if opts.config_file else None)
    force("mode", opts.mode)
    for role, endpoints in (("connect", opts.connect), ("listen", opts.listen)):
        for endpoint in endpoints:
            check_endpoint(endpoint, role)
    if opts.connect:
        force("connect/endpoints", list(opts.connect))
    if opts.listen:
        force("listen/endpoints", list(opts.listen))
    force("transport/shared_memory/enabled", False)
    _apply_scouting(opts, force, fill)
    fill("connect/retry", _RETRY)
    fill("transport/link/tx/lease", opts.lease_ms)
    fill("transport/link/tx/keep_alive", _KEEP_ALIVE_PER_LEASE)
    fill("transport/link/rx/max_message_size", MAX_MESSAGE_BYTES)
    if opts.mode == "client":
        fill("transport/unicast/open_timeout", opts.open_timeout_ms)
    if opts.secure_dir is not None:
        _apply_security(opts, force, fill)
    return cfg


def _apply_security(opts: ZenohOptions, force: _Inserter, fill: _Inserter) -> None:
    """`--secure DIR`: the keys of `protocol.security.secure_config` always win.

    A peer given no `--listen` listens on tls/[::]:0 (unless the file sets listen endpoints).
    """
    from protocol.security import (DEFAULT_PEER_LISTEN, SecurityError,  # noqa: PLC0415  lazy: ~10 ms, --secure only
                                   check_endpoints, secure_config)

    try:
        check_endpoints([*opts.connect, *opts.listen])
        insertions = secure_config(opts.secure_dir, opts.secure_node, opts.secure_swarm)
    except SecurityError as exc:
        raise TransportError(str(exc)) from exc
    for key, value in insertions.items():
        force(key, value)
    if not opts.listen and opts.mode != "client":
        fill("listen/endpoints", list(DEFAULT_PEER_LISTEN))  # Zenoh's default is tcp/


def _apply_scouting(opts: ZenohOptions, force: _Inserter, fill: _Inserter) -> None:
    """Multicast and gossip scouting keys: disabling always wins, tuning fills."""
    if opts.multicast_scouting:
        fill("scouting/multicast/enabled", True)
    else:
        force("scouting/multicast/enabled", False)
    fill("scouting/multicast/interface", opts.multicast_interface)
    fill("scouting/multicast/address", opts.multicast_address)
    fill("scouting/delay", _SCOUTING_DELAY_MS)
    if opts.gossip:
        fill("scouting/gossip/enabled", True)
        fill("scouting/gossip/autoconnect", _GOSSIP_AUTOCONNECT)
    else:
        force("scouting/gossip/enabled", False)


def _load_base(path: str | None) -> zenoh.Config:
    """The user's config file (or an empty config), errors naming the file."""
    if path is None:
        return zenoh.Config()
    try:
        return zenoh.Config.from_file(path)
    except zenoh.ZError as exc:
        raise TransportError(f"bad zenoh config file {path}: {plain_error(exc)}") from None


class _Inserter:
    """Insert keys into a config; with `defaults`, skip keys the user's file set."""

    def __init__(self, cfg: zenoh.Config, defaults: zenoh.Config | None) -> None:
        self.cfg, self.defaults = cfg, defaults

    def __call__(self, key: str, value: Any) -> None:
        if self.defaults is not None and self.cfg.get_json(key) != self.defaults.get_json(key):
            return  # the user's file chose this value: keep it
        try:
            self.cfg.insert_json5(key, json.dumps(value))
        except zenoh.ZError as exc:
            raise TransportError(f"zenoh config key {key!r}={value!r} rejected: {plain_error(exc)}") from None


@contextlib.contextmanager
def open_session(opts: ZenohOptions) -> Iterator[zenoh.Session]:
    """Open a Zenoh session for `opts` in a with-block; `TransportError` if it fails.

    Nothing process-wide happens here: a long-running node calls ``prepare_process()``
    once, before its first session.
    """
    config = build_config(opts)
    try:
        session = zenoh.open(config)
    except zenoh.ZError as exc:
        raise _open_error(opts, exc) from None
    with session:
        yield session


def _open_error(opts: ZenohOptions, exc: zenoh.ZError) -> TransportError:
    """The TransportError of a failed ``zenoh.open``: nothing reachable, or which listener failed."""
    text = plain_error(exc)
    if "Unable to connect" in text:
        return TransportError(f"cannot connect to {', '.join(opts.connect) or 'any peer'} (is something "
                              f"listening there?)", ErrorCause.UNREACHABLE)
    if "listener" in text:
        os_error = re.search(r"([A-Z][^:\[\]]*\(os error \d+\))", text)
        return TransportError(f"cannot listen on {', '.join(opts.listen) or 'the default endpoint'}: "
                              f"{os_error[1] if os_error else text}")
    return TransportError(f"cannot open a zenoh {opts.mode} session (connect {list(opts.connect)}, "
                          f"listen {list(opts.listen)}): {text}")


def prepare_process() -> None:
    """Once per node process, before its first session: reserve Zenoh's runtime worker
    threads (``protocol.zruntime``) and start the SO_LINGER sweeper (``protocol.unlinger``),
    so a cut-off peer's closing link neither stalls the live ones nor outlives a new link
    to the same peer. Both are process-wide: the commands that run nodes call this."""
    reserve_runtime_threads()
    start_sweeper()


def loopback_endpoint(port: int) -> str:
    """The Zenoh endpoint string for `port` on loopback: ``tcp/127.0.0.1:<port>``."""
    return f"tcp/127.0.0.1:{port}"
