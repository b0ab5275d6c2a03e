"""``cslam`` entry point: builds the parser, runs a subcommand, maps errors to exit codes.

Exit codes: 0 success; 1 a command's own negative answer (nothing answered ``status``;
``up`` lost its world or every robot, or timed out; a Zenoh peer that cannot be reached);
2 bad input (scenario, dataset, arguments, output directory, a malformed endpoint or Zenoh
config file, a listener that cannot bind, missing ``--secure`` material); 3 ``status``
got an incomplete answer (a node that liveliness lists, or a peer remembers, did not
answer); 130 interrupted. Every error is one line ``cslam <cmd>: error: ...`` on stderr.

Zenoh failures arrive as ``protocol.transport.TransportError``; ``main`` maps them here, for
every command: cause ``BAD_INPUT`` -> 2, ``UNREACHABLE`` -> 1.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from types import ModuleType

from sim.mrclam import DatasetError
from sim.scenario import ScenarioError
from swarm.cli.errors import UsageError
from swarm.report.files import OutputError

COMMANDS = ("simulate", "experiment", "up", "status", "world", "robot", "certs", "data", "record", "replay",
            "evaluate", "view", "router")  # each is the module swarm.cli.<name>, imported when it is needed


def command_module(name: str) -> ModuleType:
    """The module of subcommand ``name`` (``swarm.cli.<name>``: ``add_parser`` and its ``run``)."""
    return importlib.import_module(f"swarm.cli.{name}")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The ``cslam`` parser: every subcommand, or only ``only`` (a command's run imports just its
    own module: ``cslam simulate`` never loads Zenoh, ``cslam status`` never loads the filter)."""
    parser = argparse.ArgumentParser(prog="cslam", description="Cooperative SLAM swarm (FastSLAM 2.0 + MP/TMP-CSLAM).")
    sub = parser.add_subparsers(dest="command", required=True)
    for name in (only,) if only is not None else COMMANDS:
        command_module(name).add_parser(sub)
    return parser


def input_errors() -> tuple[type[BaseException], ...]:
    """Exception types that mean bad user input (exit code 2, one line, no traceback)."""
    return (ScenarioError, DatasetError, OutputError, UsageError)


def transport_code(exc: BaseException) -> int | None:
    """Exit code of a ``TransportError`` (2 bad input, 1 unreachable); None for anything else.

    ``protocol.zerrors`` (where ``protocol.transport``'s errors live) is only looked at when it
    is already loaded: an exception cannot be one of its errors otherwise.
    """
    zerrors = sys.modules.get("protocol.zerrors")
    if zerrors is None or not isinstance(exc, zerrors.TransportError):
        return None
    return 2 if exc.cause is zerrors.ErrorCause.BAD_INPUT else 1


def main(argv: list[str] | None = None) -> int:
    """Run ``cslam`` with ``argv``; returns the exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    named = argv[0] if argv and argv[0] in COMMANDS else None  # else the full parser answers (help, errors)
    args = build_parser(named).parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except input_errors() as exc:
        print(f"cslam {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:
        code = transport_code(exc)
        if code is None:
            raise
        print(f"cslam {args.command}: error: {exc}", file=sys.stderr)
        return code
    except KeyboardInterrupt:
        print(f"cslam {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
