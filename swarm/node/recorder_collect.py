"""End of a recorded run (mixin of ``swarm.node.recorder.RunRecorder``, main thread only).

The robots' RobotResult and the world's TruthLog replies are kept (latest per robot) as
they come and written to the recording once, as one complete set: every robot of the truth
log answered ``done`` (or, at a forced end, whatever answered). The world's frame archive
is asked once for the frames sent before the recorder joined.
"""
from __future__ import annotations

import sys
import time

from protocol import keys
from protocol.codec import decode
from protocol.errors import ProtocolError
from protocol.results import result_all, truth_log
from swarm.node.mcap_record import Origin


def log(text: str) -> None:
    """One ``cslam record:`` line on stderr."""
    print(f"cslam record: {text}", file=sys.stderr, flush=True)


def origin_of(sample) -> tuple[int | None, str | None]:
    """(publish time [ns] or None, publisher id or None) of a Zenoh sample (cheap reads only)."""
    ts, si = sample.timestamp, sample.source_info
    pub_ns = ts.get_time_as_ntp64().as_nanos() if ts is not None else None
    if si is not None:
        return pub_ns, str(si.source_id.zid)
    return pub_ns, str(ts.get_id()) if ts is not None else None


def decode_or_none(payload: bytes):
    """The decoded message, or None if ``payload`` is not a valid wire message."""
    try:
        return decode(payload)
    except ProtocolError:
        return None


class EndOfRun:
    """Collection of results and truth, archive backfill (uses the recorder's queue, writer, _ask)."""

    def _backfill(self) -> None:
        """Ask the world's archive for the frames sent before we joined (recorded as archive replies)."""
        self.backfilled = True
        for robot, first in sorted(self.first_frame.items()):
            if first > 1:
                self._ask(f"archive/{robot}", keys.frame_archive_selector(self.cfg.swarm, robot, 1, first - 1),
                          timeout=self.cfg.collect_timeout_s)

    def _maybe_collected(self, force: bool = False) -> None:
        """Record the result and truth-log replies once complete (or whatever there is, ``force``)."""
        truth = self.replies.get("truthlog")
        done = truth is not None and truth[0].done and all(
            f"result/{r}" in self.replies and self.replies[f"result/{r}"][0].done for r in truth[0].robots)
        if self.collected or not (done or force):
            return
        for name in sorted(self.replies):
            _msg, key, payload, recv_ns, pub_ns, publisher = self.replies[name]
            self.writer.raw(key, payload, recv_ns, pub_ns, publisher, Origin.REPLY)
        self.collected = done
        robots = sorted(k.split("/", 1)[1] for k in self.replies if k.startswith("result/"))
        log(f"{'collected' if done else 'run not finished: recorded partial'} results of {robots}"
            f" and {'the' if truth else 'no'} truth log")

    def _final_collect(self) -> None:
        """Ask for results and truth once more (the run may be cut short) and record what answers."""
        self.in_flight.discard("results")
        self.in_flight.discard("truthlog")
        self._ask("results", result_all(self.cfg.swarm), timeout=self.cfg.final_timeout_s)
        self._ask("truthlog", truth_log(self.cfg.swarm), timeout=self.cfg.final_timeout_s)
        deadline = time.monotonic() + self.cfg.final_timeout_s + 0.5
        while self.in_flight & {"results", "truthlog"} and time.monotonic() < deadline:
            self._step()
        if not self.collected:
            self._maybe_collected(force=bool(self.replies))
