"""``cslam certs DIR``: key material for a secured swarm (``--secure DIR`` on every node).

Writes a CA, one certificate + key per node (each robot, ``world``, ``cli`` and each
router of ``--routers``, default one named ``router``; the common name is the node name,
the subject alternative names ``localhost``, ``127.0.0.1`` and any ``--host``), per-node
user/password files, the user/password dictionary and the access-control policy (see
``protocol.security``). Keys,
credentials and the dictionary are mode 0600. Refuses to overwrite existing material
unless ``--force``. Prints one JSON line naming the directory, swarm and nodes.

The robots come from ``--robots r1,r2,...`` or the robots of ``--scenario``
(default the ``cslam world`` default scenario). Then run, for example::

    cslam world --secure DIR -l tls/127.0.0.1:7447 --no-multicast-scouting
    cslam robot --id r1 --secure DIR -e tls/127.0.0.1:7447 -l tls/127.0.0.1:7448 ...
    cslam router --id siteA --secure DIR -l tls/10.0.0.1:7449 ...   # made with --routers siteA,...
"""
from __future__ import annotations

import argparse
import json

from protocol.keys import BadName
from sim.builtins import resolve
from swarm.cli.common import DEFAULT_SWARM, ROBOTS_METAVAR, SCENARIO_HELP, HelpFormatter
from swarm.cli.errors import UsageError

DEFAULT_SCENARIO = "paper-square"


def add_parser(sub) -> argparse.ArgumentParser:
    """Register the subcommand."""
    p = sub.add_parser("certs", help="make TLS certificates, passwords and the access policy for --secure",
                       description="Write the key material of a secured swarm into DIR: a CA, a certificate and "
                                   "key per node (each robot, world, cli and each router), per-node user/password "
                                   "files, the user/password dictionary and the access-control policy (keys and "
                                   "credentials mode 0600). Every node then runs with --secure DIR. Refuses to "
                                   "overwrite existing material unless --force; prints one JSON line.",
                       formatter_class=HelpFormatter)
    p.add_argument("dir", metavar="DIR", help="directory to write the material to")
    who = p.add_mutually_exclusive_group()
    who.add_argument("--robots", default=None, metavar=ROBOTS_METAVAR,
                     help="comma-separated robot ids (default: the scenario's)")
    who.add_argument("--scenario", default=None,
                     help=f"take the robot ids of this scenario: {SCENARIO_HELP} (default: {DEFAULT_SCENARIO})")
    p.add_argument("--routers", default=None, metavar="R1,R2",
                   help="comma-separated router ids, one per site (`cslam router --id R --secure DIR`); "
                        "node names like robot ids (1-32 of [A-Za-z0-9_-]), distinct from the robots and from "
                        "the reserved names world and cli. A router may carry every node's messages "
                        "(docs/multisite.md) (default: one router named `router`)")
    p.add_argument("--swarm", default=DEFAULT_SWARM, help="swarm the access policy is written for")
    p.add_argument("--host", action="append", default=[], metavar="NAME_OR_IP",
                   help="extra subject alternative name for every certificate (repeatable)")
    p.add_argument("--force", action="store_true", help="overwrite existing material")
    p.set_defaults(run=run)
    return p


def robot_ids(args) -> list[str]:
    """Robot ids from ``--robots`` or the scenario's (UsageError on an empty list)."""
    if args.robots is not None:
        ids = [r.strip() for r in args.robots.split(",") if r.strip()]
        if not ids:
            raise UsageError("--robots needs at least one robot id")
        return ids
    return resolve(args.scenario or DEFAULT_SCENARIO).robot_ids()


def router_ids(args) -> list[str]:
    """Router ids from ``--routers`` (default ``["router"]``; UsageError on an empty list)."""
    from protocol.security import DEFAULT_ROUTERS  # noqa: PLC0415  lazy: ~10 ms, `certs` only

    if args.routers is None:
        return list(DEFAULT_ROUTERS)
    ids = [r.strip() for r in args.routers.split(",") if r.strip()]
    if not ids:
        raise UsageError("--routers needs at least one router id")
    return ids


def run(args) -> int:
    """Write the material; 0 on success (bad input raises UsageError: exit code 2)."""
    from protocol.security import SecurityError, make_material  # noqa: PLC0415  lazy: ~10 ms, `certs` only

    try:
        manifest = make_material(args.dir, robot_ids(args), swarm=args.swarm, hosts=args.host,
                                 force=args.force, routers=router_ids(args))
    except (SecurityError, BadName) as exc:
        raise UsageError(str(exc)) from None
    except OSError as exc:
        raise UsageError(f"cannot write {args.dir}: {exc.strerror or exc}") from None
    print(json.dumps({"dir": args.dir, "swarm": manifest["swarm"], "nodes": manifest["nodes"],
                      "routers": manifest["routers"], "hosts": manifest["hosts"]}))
    return 0
