"""Every subcommand's ``--help`` is complete: a description, the built-in scenarios, every default.

In-process over ``swarm.cli.main.COMMANDS`` (and the nested ``data mrclam``): ``format_help()``
of each subparser, rendered wide (``COLUMNS``) so that each option's help is one unwrapped
entry. An option shows its default when its entry names the value after the word "default"
(``str`` or ``:g`` of a number; a ``--flag/--no-flag`` pair the flag it defaults to); options without a value to
show are exempt: defaults ``None``, ``False``, an empty list (``append`` options), and
flags that take no value (``store_true``).
"""
from __future__ import annotations

import argparse
import re

import pytest

from sim.builtins import builtin_names
from swarm.cli.common import run_parent
from swarm.cli.main import COMMANDS, build_parser


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    actions = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(actions[0].choices) if actions else {}


def _parsers(command: str) -> list[tuple[str, argparse.ArgumentParser]]:
    """(name, parser) of ``command`` and of its nested subcommands (``data mrclam``)."""
    out, todo = [], [(command, _subparsers(build_parser())[command])]
    while todo:
        name, p = todo.pop()
        out.append((name, p))
        todo += [(f"{name} {n}", sp) for n, sp in _subparsers(p).items()]
    return out


def _entries(text: str) -> dict[str, str]:
    """Option string -> its whole help entry (invocation and help, whitespace collapsed)."""
    entries: dict[str, str] = {}
    block: list[str] = []

    def close() -> None:
        if block:
            invocation = re.split(r"\s{2,}", block[0].strip())[0]  # "--connect ENDPOINT, -e ENDPOINT"
            for part in invocation.split(", "):
                entries.setdefault(part.split()[0], " ".join(" ".join(block).split()))
        block.clear()

    for line in text.splitlines():
        if re.match(r"^  -", line):
            close()
            block.append(line)
        elif block and line.startswith("   "):
            block.append(line)
        else:
            close()
    close()
    return entries


def _shows_default(action: argparse.Action) -> bool:
    """Whether ``action`` has a default value its help must show."""
    d = action.default
    if not action.option_strings or d is None or d is False or d is argparse.SUPPRESS:
        return False
    if isinstance(d, (list, tuple)) and not d:
        return False
    return not (action.nargs == 0 and not isinstance(action, argparse.BooleanOptionalAction))


def _renderings(action: argparse.Action) -> list[str]:
    d = action.default
    if isinstance(action, argparse.BooleanOptionalAction):
        return [action.option_strings[0] if d else next(o for o in action.option_strings if o.startswith("--no-"))]
    out = [str(d)]
    if isinstance(d, float):
        out.append(f"{d:g}")
    return out


ROBOTS_METAVAR = next(a.metavar for a in run_parent()._actions if a.dest == "robots")  # the run flags'


@pytest.fixture
def wide(monkeypatch):
    monkeypatch.setenv("COLUMNS", "10000")  # argparse's width: no wrapping inside an entry


@pytest.mark.parametrize("command", list(COMMANDS))
def test_help_has_a_description_the_scenarios_and_every_default(command, wide):
    problems = []
    for name, p in _parsers(command):
        text = p.format_help()
        if not (p.description or "").strip() or " ".join(p.description.split()) not in " ".join(text.split()):
            problems.append(f"cslam {name} --help has no description")
        entries = _entries(text)
        options = [a for a in p._actions if a.option_strings and a.help is not argparse.SUPPRESS]
        problems += [f"cslam {name} --help: no entry for {a.option_strings[0]}" for a in options
                     if a.option_strings[0] not in entries]
        if "--scenario" in entries:
            if missing := [s for s in builtin_names() if s not in entries["--scenario"]]:
                problems.append(f"cslam {name} --scenario does not list the built-in scenarios {missing}")
        for a in options:
            entry = entries.get(a.option_strings[0], "")
            shown = entry[entry.find("default"):] if "default" in entry else ""  # the value, after "default"
            if _shows_default(a) and not any(r in shown for r in _renderings(a)):
                problems.append(f"cslam {name} {a.option_strings[0]} does not show its default {a.default!r}")
        if "--robots" in entries and f"--robots {ROBOTS_METAVAR}" not in entries["--robots"]:
            problems.append(f"cslam {name} --robots has another metavar than {ROBOTS_METAVAR}")
    assert not problems, "\n".join(problems)


def test_robots_has_one_metavar_across_commands():
    metavars = {name: a.metavar for command in COMMANDS for name, p in _parsers(command)
                for a in p._actions if "--robots" in a.option_strings}
    assert len(metavars) >= 2
    assert set(metavars.values()) == {ROBOTS_METAVAR}, metavars
