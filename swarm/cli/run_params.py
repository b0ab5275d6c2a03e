"""``--param NAME=VALUE``: set any run parameter (``swarm.core.params.Params``) from the command line.

For a scenario it sets the scenario's ``params`` (the simulated vehicles and sensors and the robots'
filters alike, as the scenario JSON's ``"params"`` would); for a dataset, the filters' parameters
(default ``sim.dataset_plan.MRCLAM_PARAMS``; the data itself is what it is). The values used are in
``metrics.json`` (``params``).
"""
from __future__ import annotations

import dataclasses
import math

from swarm.cli.errors import UsageError
from swarm.core.params import Params

PARAM_HELP = ("set a run parameter NAME=VALUE (repeatable; names: "
              + ", ".join(f.name for f in dataclasses.fields(Params))
              + "): a scenario's params (world and filters), a dataset's filter noise; e.g. --param sigma_g=0.06")


def _value(name: str, text: str, kind: str) -> float | int:
    """``text`` as the field's type (``int`` or ``float``, finite); UsageError otherwise."""
    try:
        value = int(text) if kind == "int" else float(text)
    except ValueError:
        wanted = "an integer" if kind == "int" else "a number"
        raise UsageError(f"--param {name}={text}: {name} takes {wanted}") from None
    if not math.isfinite(value):
        raise UsageError(f"--param {name}={text}: must be finite")
    return value


def parse_params(items: list[str] | None) -> dict[str, float | int]:
    """``["sigma_g=0.06", "particles=300"]`` -> {"sigma_g": 0.06, "particles": 300} (UsageError naming a
    malformed item or an unknown name); a name given twice keeps the last."""
    kinds = {f.name: f.type for f in dataclasses.fields(Params)}
    out: dict[str, float | int] = {}
    for item in items or []:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name or not text.strip():
            raise UsageError(f"--param {item!r}: expected NAME=VALUE, e.g. sigma_g=0.06")
        if name not in kinds:
            raise UsageError(f"--param {item!r}: unknown parameter {name!r} (known: {', '.join(kinds)})")
        out[name] = _value(name, text.strip(), str(kinds[name]))
    return out


def with_params(params: Params, items: list[str] | None) -> Params:
    """``params`` with the ``--param`` items applied and validated (UsageError on a value out of range)."""
    changes = parse_params(items)
    if not changes:
        return params
    try:
        return params.replace(**changes).validate()
    except ValueError as exc:
        raise UsageError(f"--param: {exc}") from None
