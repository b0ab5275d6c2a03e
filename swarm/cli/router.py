"""``cslam router``: a site's Zenoh router, so that several sites form one swarm.

Robots of one site are Zenoh peers of each other (a full mesh, formed by gossip through
their router) and connect to their site's router; the routers of the sites connect to each
other (``--connect`` the other sites' routers, ``--listen`` where they connect) and carry
everything between sites. See docs/multisite.md for the per-site configuration.

The session runs in Zenoh's router mode (zenoh-python routes like ``zenohd``), with the
swarm's usual config: lease, shared memory off, multicast/gossip flags, ``--secure DIR``
(as node ``--id``: the material must list it, ``cslam certs DIR --routers <id>,...``). It
answers its own status on ``cslam/<swarm>/router/status/<id>`` (JSON: its Zenoh id, the
routers, peers and clients linked to it, the members it sees), holds the liveliness token
``cslam/<swarm>/router/alive/<id>`` and stops cleanly on SIGTERM/SIGINT (exit 0).
"""
from __future__ import annotations

import argparse
import dataclasses

from protocol.keys import BadName
from protocol.transport import open_session, prepare_process
from protocol.zruntime import quiet_zenoh
from swarm.cli.common import DEFAULT_SWARM, HelpFormatter, on_signals
from swarm.cli.errors import UsageError
from swarm.cli.zenoh_args import add_zenoh_args, options_from_args


def add_parser(sub) -> argparse.ArgumentParser:
    """Register the subcommand."""
    p = sub.add_parser("router", help="run a site's Zenoh router (multi-site swarms)",
                       description="A site's Zenoh router: the site's robots connect to it, it connects to "
                                   "the other sites' routers and routes between them (docs/multisite.md).",
                       formatter_class=HelpFormatter)
    p.add_argument("--id", default="router",
                   help="router id: the site's name, 1-32 of [A-Za-z0-9_-]; with --secure DIR also the node "
                        "whose key material it uses (one of `cslam certs DIR --routers ...`)")
    p.add_argument("--swarm", default=DEFAULT_SWARM, help="swarm name (key prefix)")
    add_zenoh_args(p)
    p.set_defaults(run=run)
    return p


def options(args):
    """The ZenohOptions of a router: the usual flags, mode router, ``--secure`` as node ``--id``.

    UsageError if ``--secure DIR`` holds no router of that id.
    """
    from protocol.security import SecurityError, check_router  # noqa: PLC0415  lazy: ~10 ms, `router` only

    if args.mode not in (None, "router"):
        raise UsageError(f"cslam router runs in zenoh router mode, not --mode {args.mode}")
    if args.secure is not None:
        try:
            check_router(args.secure, args.id)
        except SecurityError as exc:
            raise UsageError(str(exc)) from None
    return dataclasses.replace(options_from_args(args), mode="router", secure_node=args.id)


def run(args) -> int:
    """Open the router session and serve until SIGTERM/SIGINT; 0 on a clean stop."""
    from swarm.node.router import RouterConfig, RouterNode  # noqa: PLC0415  lazy: ~10 ms, `router` only

    try:
        cfg = RouterConfig(args.id, args.swarm)
    except BadName as exc:
        raise UsageError(str(exc)) from None
    opts = options(args)
    quiet_zenoh()
    prepare_process()
    with open_session(opts) as session:
        node = RouterNode(session, cfg)
        on_signals(node.stop.set)
        return node.run()
