"""``cslam up --record FILE.mcap --view-save FILE.rrd``: the recording alone gives the run's metrics
(the robots' ``--feedback`` / ``--trust`` included; only ``wall_s`` differs, by design), with full
map summaries on the wire and with compact ones (``--map-wire compact``); the viewer's .rrd of
the real run holds trajectories, Neff, bytes/s, fusion weights and the "fault injected" events
of up's ``--fault`` (summary run) and ``--chaos`` (compact run: r2 restarted, then rejoined).
Plus ``cslam evaluate``'s sources of the robots' flags on a synthetic recording.
"""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

CLI = [sys.executable, "-m", "swarm.cli.main"]
RUNS = {"summary": ["--fault", "r2=offset:3,0"], "compact": ["--trust", "off", "--chaos", "restart:r2@100"]}


def _channels(path) -> dict[str, set[str]]:
    """topic -> schema names of the recording's channels."""
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    out: dict[str, set[str]] = {}
    for ch in summary.channels.values():
        out.setdefault(ch.topic, set()).add(summary.schemas[ch.schema_id].name)
    return out


def _check_rrd(path, wire: str) -> None:
    """What the viewer beside the real run logged (read back with Rerun's own reader)."""
    from tests.view_support import columns, scalars, texts

    cols = columns(path)
    for r in ("r1", "r2"):
        assert len(cols[f"/robots/{r}/trajectory/estimate"]["LineStrips2D:strips"][-1][0]) >= 4  # a map per round
        assert 0 < scalars(cols, f"/metrics/neff/{r}")[-1]
    # a rate needs two statuses of one process: with compact, r2 restarts at step 100, and its lives around
    # the restart (100 steps, then a catch-up from the archive) may each span fewer than two polls
    for r in ("r1", "r2") if wire == "summary" else ("r1",):
        out = scalars(cols, f"/metrics/bytes_per_s/out/{r}")
        assert out and all(v >= 0 for v in out) and max(out) > 100  # robots send maps and status
    weights = [scalars(cols, f"/metrics/fusion_weight/mp/r1/{c}") for c in ("r1", "r2")]
    assert len(weights[0]) == len(weights[1]) > 0 and np.allclose(np.sum(weights, axis=0), 1.0)
    log = texts(cols)
    if wire == "summary":
        assert log[0] == "fault injected: r2 runs --fault offset:3,0", log
    else:
        chaos = [t for t in log if t.startswith("fault injected: chaos restart r2 at world step ")]
        assert len(chaos) == 1 and "r2 rejoined" in log[log.index(chaos[0]) - 1:], log


@pytest.mark.parametrize("wire", ["summary", "compact"])
def test_up_records_and_the_recording_evaluates_to_the_same_metrics(tmp_path, wire):
    from swarm.node.mcap_record import read_metadata

    mcap, rrd, out, again = tmp_path / "run.mcap", tmp_path / "run.rrd", tmp_path / "up", tmp_path / "again"
    # 800 steps a step at a time (--lockstep-batch 1, 1.2 s): the viewer polls statuses every 0.5 s and a
    # rate needs two polls of one process; with the kernels loaded before the run, 200 lockstep steps could
    # end within one poll, 400 within two (~1 s), and the default batches of 20 take 800 in 0.3 s
    up = subprocess.run(CLI + ["up", "--steps", "800", "--lockstep-batch", "1", "--seed", "2", "--record", str(mcap),
                               "--view-save", str(rrd),
                               "--map-wire", wire, "--out", str(out), "--no-plots", "--no-progress",
                               "--timeout", "120", *RUNS[wire]], capture_output=True, text=True, timeout=180)
    assert up.returncode == 0, up.stderr[-3000:]
    assert mcap.stat().st_size > 0 and rrd.stat().st_size > 0
    ev = subprocess.run(CLI + ["evaluate", str(mcap), "--out", str(again), "--no-plots"],
                        capture_output=True, text=True, timeout=120)
    assert ev.returncode == 0, ev.stderr[-3000:]
    live, replayed = json.loads((out / "metrics.json").read_text()), json.loads((again / "metrics.json").read_text())
    differ = [k for k in set(live) | set(replayed) if k != "wall_s" and live.get(k) != replayed.get(k)]
    assert differ == [] and live["methods"]["mp"]["landmark_rmse_m"] == replayed["methods"]["mp"]["landmark_rmse_m"]
    trust = "off" if wire == "compact" else "on"
    assert (replayed["feedback"], replayed["peer_trust"]) == ("off", trust) == (live["feedback"], live["peer_trust"])
    assert read_metadata(mcap)["trust"] == trust and read_metadata(mcap)["feedback"] == "off"
    channels = _channels(mcap)
    maps = {s for t, names in channels.items() if t.endswith("/map/r1") for s in names}
    assert maps == {"cslam.MapUpdate" if wire == "compact" else "cslam.MapSummary"}, channels
    assert "cslam.MapView" in channels.get("/view/r1/map", set())  # the views decode compact maps too
    chaos = {s for t, names in channels.items() if t.endswith("/chaos") for s in names}
    assert chaos == ({"cslam.ChaosEvent"} if wire == "compact" else set()), channels
    _check_rrd(rrd, wire)


def test_evaluate_takes_the_robots_flags_from_flags_metadata_or_their_status(tmp_path, capsys):
    """This command's flag > the recording's metadata > what every robot's Status extra says
    (robots disagreeing, or saying nothing: left out, with a note)."""
    import argparse

    from protocol.messages import Status
    from swarm.cli.evaluate import robot_flags
    from swarm.node.evaluate import Recorded, load
    from tests.view_support import record

    def status(r: str, **extra) -> tuple:
        return ("reply", f"cslam/v/status/robot/{r}", Status(role="robot", id=r, pid=1, step=1, extra=extra), 1)

    mcap = tmp_path / "s.mcap"
    record(mcap, [status("r1", feedback="ci", peer_trust="off"), status("r2", feedback="ci", peer_trust="on")])
    said = load(mcap).status_flags()
    assert said == {"feedback": "ci"}  # the robots disagree on peer_trust
    none = argparse.Namespace(feedback=None, trust=None)
    assert robot_flags(none, Recorded(), said) == {"feedback": "ci"}
    assert "metrics.json has no peer_trust" in capsys.readouterr().err
    meta = Recorded(meta={"feedback": "off", "trust": "off"})
    assert robot_flags(none, meta, said) == {"feedback": "off", "peer_trust": "off"}
    given = argparse.Namespace(feedback="ci", trust="on")
    assert robot_flags(given, meta, said) == {"feedback": "ci", "peer_trust": "on"}
