"""Traffic/rejection counters of a node and the robot ``Status`` built from them."""
from __future__ import annotations

import os
import threading

from protocol.errors import REASONS, ProtocolError
from protocol.messages import Status
from swarm.node.log import RejectLog


class Counters:
    """Bytes/messages in and out, and rejected messages by reason (thread-safe).

    Every rejection is counted; its log line is rate-limited (``swarm.node.log.RejectLog``:
    the first of each reason in full, then a summary per ``log_every`` seconds). Pass
    ``reject_log`` to choose where and how often (tests: a fake clock and a StringIO).
    """

    def __init__(self, who: str, reject_log: RejectLog | None = None) -> None:
        self.who = who
        self.bytes_in = self.bytes_out = self.msgs_in = self.msgs_out = 0
        self.rejected = {r: 0 for r in REASONS}
        self.reject_log = RejectLog(who) if reject_log is None else reject_log
        self._lock = threading.Lock()

    def inbound(self, n: int) -> None:
        """Count one received message of ``n`` bytes."""
        with self._lock:
            self.bytes_in += n
            self.msgs_in += 1

    def outbound(self, n: int) -> None:
        """Count one sent message of ``n`` bytes."""
        with self._lock:
            self.bytes_out += n
            self.msgs_out += 1

    def reject(self, key: str, exc: ProtocolError, now: float | None = None) -> None:
        """Count a rejected message; log it (first of its reason) or fold it into a summary line."""
        with self._lock:
            self.rejected[exc.reason] += 1
        self.reject_log.rejected(key, exc, now)

    def flush_log(self, now: float | None = None) -> None:
        """Write the summary lines of rejections that are due (call it now and then, e.g. each loop)."""
        self.reject_log.flush(now)

    def ignore(self, reason: str) -> None:
        """Count a well-formed message dropped on purpose (e.g. ``out_of_range``), no log line."""
        with self._lock:
            self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def snapshot(self) -> dict:
        """The counts as ``Status`` fields (bytes/msgs in/out, rejected by reason)."""
        with self._lock:
            return {"bytes_in": self.bytes_in, "bytes_out": self.bytes_out, "msgs_in": self.msgs_in,
                    "msgs_out": self.msgs_out, "rejected": dict(self.rejected)}


def trust_text(trust) -> str:
    """``"r2:trusted,r3:excluded"``: every judged peer's state (``PeerTrust``), "" without trust."""
    return "" if trust is None else ",".join(f"{p}:{s.value}" for p, s in trust.states.items())


def robot_status(node, now: float):
    """The robot's ``Status`` (see ``protocol.messages.Status``) from a RobotNode's parts.

    extra: done, world_step, steps, fusion_rounds, fusion_waits_timed_out, archive_queries, map_pulls (asks for
    peers' maps a push did not bring), map_duplicates (second copies of a map held),
    world_alive, world_lost_at (when the world's token last went [s since the epoch], or None),
    lost (comma-separated lost peers), unverified (live tokens not yet heard
    from; not in peers_alive), fused_with (robots of the last fusion round),
    checkpoint_step, old_frames (frames of steps already applied or buffered: replays,
    archive duplicates; dropped, not rejected), rejoins (new sessions this process
    opened, ``swarm.node.rejoin``), and after a resume or rejoin resumed_from /
    catchup_s / catchup_steps; trust (``trust_text``: each peer's trust state, "" when the
    robot does not judge its peers); feedback / peer_trust (its ``--feedback`` / ``--trust``, so a
    recording holds them). ``peer_map_age_s`` covers lost peers too (their age keeps growing).
    """
    cfg, rec, fw, loop, inbox = node.cfg, node.core.recorder, node.fusion, node.loop, node.inbox
    node.counters.flush_log(now)
    newest = loop.sequencer.newest
    unverified = inbox.unverified()
    peers = [p for p in node.core.peers.peers() if p not in unverified]
    lost = node.core.peers.lost_peers()
    ages = {p: round(a, 3) for p in peers + lost if (a := inbox.admission.age(p, now)) is not None}
    lag = max(0, newest - rec.step) * cfg.scenario.params.dt
    extra = {"done": node.is_done(), "world_step": newest, "steps": cfg.steps,
             "fusion_rounds": fw.rounds, "fusion_waits_timed_out": fw.waits_timed_out,
             "archive_queries": node.link.archive_queries, "map_pulls": node.link.map_pulls,
             "map_duplicates": node.inbox.duplicates, "world_alive": bool(node.world.alive),
             "world_lost_at": None if node.world.last_lost_wall is None else round(node.world.last_lost_wall, 3),
             "lost": ",".join(lost), "unverified": ",".join(unverified), "fused_with": ",".join(fw.fused_with),
             "checkpoint_step": node.checkpoint_step, "old_frames": loop.old_frames,
             "rejoins": node.rejoins, "seq_reanchored": inbox.admission.reanchored,
             "trust": trust_text(node.core.trust), "feedback": cfg.core.feedback.value,
             "peer_trust": "off" if cfg.core.trust is None else "on", **sighting_status(node.core)}
    if loop.catchup is not None:
        extra.update({k: v for k, v in loop.catchup.items() if k != "t0"})
    return Status(role="robot", id=cfg.robot, pid=os.getpid(), step=rec.step, lag_s=lag,
                  landmarks_local=int(node.core.filter.state.seen.sum()), landmarks_fused=fw.landmarks,
                  neff=float(node.core.filter.neff()), peers_alive=peers, peer_map_age_s=ages,
                  fusion_round_ms=fw.last_round_ms, **node.counters.snapshot(), extra=extra)


def sighting_status(core) -> dict:
    """``sightings`` on / off and, when on, how many of the robot's sightings were held, applied and
    left out (``swarm.core.sightings.OUTCOMES``)."""
    if core.cfg.sightings is None:
        return {"sightings": "off"}
    c = core.sightings.counts if core.sightings is not None else {}  # empty: a robot that does not fuse
    return {"sightings": "on", "sightings_held": c.get("held", 0), "sightings_applied": c.get("applied", 0),
            "sightings_left_out": sum(v for k, v in c.items() if k not in ("held", "applied"))}
