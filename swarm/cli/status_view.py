"""What ``cslam status`` shows: the JSON document and the table built from collected replies.

Robot rows carry the Status fields plus ``extra`` (``swarm.node.status.robot_status``) and a
``state``: ``answered``; ``silent`` (it did not answer, but its liveliness token is there or
an answering node lists it in ``peers_alive``: ``listed_alive_by``); ``lost`` (only
remembered by peers: ``remembered_by``); ``unverified`` (a liveliness token alone: not a robot
of the world's roster, or no valid summary of it seen by the robots that answered; not waited for).
The document says whether the answer is ``complete`` and which expected nodes are ``missing``.
The table shows lost peers in red next to their map ages (untrusted peers marked suspect /
excluded) and a state column with the checkpoint step, a resume and its catch-up, rejoins,
and a lost world; ``render`` is what ``--watch`` redraws.
"""
from __future__ import annotations

def _robot_row(st) -> dict:
    """A robot's Status as a row; ``trust``: peer -> trust state (empty when it judges none)."""
    return {
        "id": st.id, "alive": bool(st.alive), "answered": True, "state": "answered", "step": st.step,
        "lag_s": st.lag_s, "landmarks_local": st.landmarks_local,
        "landmarks_fused": st.landmarks_fused, "neff": st.neff,
        "peers_alive": sorted(st.peers_alive), "peer_map_age_s": dict(sorted(st.peer_map_age_s.items())),
        "rejected": dict(sorted(st.rejected.items())), "pid": st.pid,
        "fusion_round_ms": st.fusion_round_ms, "bytes_in": st.bytes_in, "bytes_out": st.bytes_out,
        "msgs_in": st.msgs_in, "msgs_out": st.msgs_out, "extra": dict(st.extra),
        "trust": trust_states({"extra": st.extra}),
    }


def _silent_row(rid: str, token: bool, remembered_by: list[str], listed_alive_by: list[str]) -> dict:
    """A robot that did not answer: ``silent`` if liveliness or a peer says it is alive, else ``lost``."""
    return {
        "id": rid, "alive": False, "answered": False, "step": None, "lag_s": None,
        "landmarks_local": None, "landmarks_fused": None, "neff": None, "peers_alive": [],
        "peer_map_age_s": {}, "rejected": {}, "pid": None, "liveliness": token,
        "remembered_by": remembered_by, "listed_alive_by": listed_alive_by,
        "state": "silent" if token or listed_alive_by else "lost",
    }


def _unverified_row(rid: str, token: bool, listed_alive_by: list[str]) -> dict:
    """A robot only a liveliness token vouches for (no valid summary seen, no answer): ``unverified``."""
    row = _silent_row(rid, token, [], listed_alive_by)
    row["state"] = "unverified"
    return row


def report(out) -> dict:
    """The JSON document of a ``swarm.cli.status_collect.Collected``:
    {"world": {...} | null, "robots": [...] by id, "complete": bool, "missing": [...],
    "unverified": [...]}."""
    remembered: dict[str, list[str]] = {}
    for st in out.robots.values():
        for other in set(st.peers_alive) | set(st.peer_map_age_s):
            remembered.setdefault(other, []).append(st.id)
    listed, unverified = out.listed_alive(), set(out.unverified())
    rows = []
    for rid in sorted(set(out.robots) | set(remembered) | out.alive_tokens | set(listed)):
        if rid in out.robots:
            row = _robot_row(out.robots[rid])
            row["liveliness"] = rid in out.alive_tokens
        elif rid in unverified:
            row = _unverified_row(rid, rid in out.alive_tokens, listed.get(rid, []))
        else:
            row = _silent_row(rid, rid in out.alive_tokens, sorted(remembered.get(rid, [])), listed.get(rid, []))
        rows.append(row)
    world = None
    if out.world is not None:
        w = out.world
        world = {"id": w.id, "alive": bool(w.alive), "step": w.step, "lag_s": w.lag_s, "pid": w.pid,
                 "rejected": dict(sorted(w.rejected.items())), "bytes_in": w.bytes_in,
                 "bytes_out": w.bytes_out, "msgs_in": w.msgs_in, "msgs_out": w.msgs_out,
                 "extra": dict(w.extra)}
    return {"world": world, "robots": rows, "complete": out.complete(), "missing": out.missing(),
            "unverified": sorted(unverified)}


def _fmt(v, spec: str = "") -> str:
    if v is None:
        return "-"
    return format(v, spec) if spec else str(v)


def trust_states(r: dict) -> dict[str, str]:
    """peer -> trust state from a robot row's ``extra.trust`` ("r2:trusted,r3:excluded")."""
    pairs = [item.split(":", 1) for item in str(r.get("extra", {}).get("trust", "")).split(",") if ":" in item]
    return {p: state for p, state in pairs}


def _peers_cell(r: dict) -> str:
    """Peers with their map ages; lost ones (token gone, map still kept) in red; a peer the robot
    does not trust marked ``suspect`` (yellow) or ``excluded`` (magenta)."""
    ages, lost = r["peer_map_age_s"], set(filter(None, r.get("extra", {}).get("lost", "").split(",")))
    trust = trust_states(r)
    cells = []
    for p in sorted(set(r["peers_alive"]) | set(ages) | lost):
        text = f"{p}:{ages[p]:.1f}s" if p in ages else p
        if trust.get(p) == "excluded":
            text = f"[magenta]{text} excluded[/magenta]"
        elif trust.get(p) == "suspect":
            text = f"[yellow]{text} suspect[/yellow]"
        cells.append(f"[red]{text} lost[/red]" if p in lost else text)
    return " ".join(cells)


def _state_cell(r: dict) -> str:
    """Checkpoint, resume/catch-up, rejoin and world facts of a robot's ``extra``."""
    x, parts = r.get("extra", {}), []
    if x.get("done"):
        parts.append("done")
    if x.get("checkpoint_step") is not None:
        parts.append(f"ckpt {x['checkpoint_step']}")
    if x.get("resumed_from") is not None:
        caught = (f" +{x['catchup_steps']} in {x['catchup_s']:.1f}s" if x.get("catchup_s") is not None
                  else " catching up")
        parts.append(f"resumed {x['resumed_from']}{caught}")
    if x.get("rejoins"):
        parts.append(f"rejoined x{x['rejoins']}")
    if r["answered"] and x.get("world_alive") is False and not x.get("done"):
        parts.append("[red]world lost[/red]")
    return ", ".join(parts)


def render(doc: dict, swarm: str, took_s: float):
    """The header line and the robot table of a status document, as one rich renderable."""
    from rich.console import Group  # lazy: rich ~0.1 s, not for --json
    from rich.table import Table  # lazy: rich
    from rich.text import Text  # lazy: rich

    w, missing = doc["world"], doc.get("missing", [])
    if w is not None:
        head = (f"swarm {swarm}: world {w['id']} step {w['step']} pid {w['pid']}"
                f"{'' if w['alive'] else ' (not alive)'}")
    else:
        head = f"swarm {swarm}: " + ("world alive but not answering" if "world" in missing else "no world answering")
    if missing:
        head += f" [red](incomplete: {', '.join(missing)} did not answer)[/red]"
    answered = sum(1 for r in doc["robots"] if r["answered"])
    table = Table(title=f"{len(doc['robots'])} robots, {answered} answering ({took_s * 1000:.0f} ms)")
    table.add_column("robot", no_wrap=True)
    table.add_column("alive", no_wrap=True)
    for name in ("step", "lag s", "lm local", "lm fused", "neff"):
        table.add_column(name, justify="right")
    table.add_column("peers:map age")
    table.add_column("rejected")
    table.add_column("state")
    table.add_column("pid", justify="right")
    for r in doc["robots"]:
        rejected = ", ".join(f"{k}={v}" for k, v in r["rejected"].items() if v)
        table.add_row(r["id"], _alive_cell(r), _fmt(r["step"]), _fmt(r["lag_s"], ".2f"),
                      _fmt(r["landmarks_local"]), _fmt(r["landmarks_fused"]), _fmt(r["neff"], ".1f"),
                      _peers_cell(r) or "-", rejected or "-", _state_cell(r) or "-", _fmt(r["pid"]))
    return Group(Text.from_markup(head), table if doc["robots"] else Text("no robot answered"))


def _alive_cell(r: dict) -> str:
    if r["answered"]:
        return "yes" if r["alive"] else "[red]no[/red]"
    return {"silent": "[red]silent[/red]", "unverified": "[yellow]unverified[/yellow]"}.get(
        r.get("state"), "[yellow]lost[/yellow]")


def console():
    """A rich Console for the table (wide when piped: rich would squeeze it into 80 columns)."""
    from rich.console import Console  # lazy: rich ~0.1 s, not for --json

    c = Console()
    return c if c.is_terminal else Console(width=max(c.width, 160))


def print_table(doc: dict, swarm: str, took_s: float) -> None:
    """Print ``render``'s header and table once."""
    console().print(render(doc, swarm, took_s))
