"""Robot checkpoints: everything a restarted robot needs to go on as if it never stopped.

A checkpoint holds the robot core's ``state_dict()`` (``swarm.core.robot.RobotCore``: the
filter's arrays and rng state, the frames applied, the record) plus the node's own
position: the frame sequencer's next step and the map and fused seq counters. It is written atomically (temp file in the
same directory, fsync, ``os.replace``, fsync of the directory), so a crash at any moment
leaves either the previous checkpoint or the new one, never a torn file.

A running robot checkpoints through a ``CheckpointWriter``: the checkpoint then holds the
recorder's head (``Recorder.head_state``) and names an append-only journal beside it, which holds
the maps of every fusion round in chunks (``Recorder.history_since``). A save appends the rounds
since the last save to the journal (fsync) before it replaces the checkpoint, so the cost of a save
no longer grows with the run (a 32-robot swarm spent 27% of a robot's CPU pickling whole histories
of fused maps, 14 MB a robot every 2.5 s by 200 s). A writer's first save starts a new journal with
the whole history and removes the robot's older journals once the checkpoint names the new one.

The files are pickles: local files the robot itself wrote into its ``--state-dir``
(trusted input, never read from the network).
"""
from __future__ import annotations

import itertools
import os
import pickle
from pathlib import Path

from swarm.core.record import Recorder

FORMAT = 2


class CheckpointError(Exception):
    """A checkpoint is missing, unreadable or belongs to another run."""


def path_for(state_dir: str | Path, robot: str) -> Path:
    """The checkpoint file of ``robot`` in ``state_dir``."""
    return Path(state_dir) / f"{robot}.ckpt"


def identity(cfg) -> dict:
    """What must match between the checkpoint and the resuming robot's configuration."""
    core = cfg.core
    return {"robot": core.robot, "seed": core.seed, "scenario": cfg.scenario.name, "frames": core.schedule.frames,
            "particles": core.params.particles, "every": core.schedule.every, "last_round": core.schedule.last_round}


def snapshot(node) -> dict:
    """The state of a RobotNode to checkpoint; call from the filter thread (or once it stopped)."""
    return {"format": FORMAT, "identity": identity(node.cfg), "core": node.core.state_dict(),
            "next_step": node.loop.sequencer.next_step, "map_seq": node.link.map_seq,
            "fused_seq": node.link.fused_seq}


def write(path: str | Path, data: dict) -> None:
    """Write ``data`` to ``path`` atomically (temp file, fsync, rename, directory fsync)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as fh:
        pickle.dump(data, fh, protocol=pickle.HIGHEST_PROTOCOL)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    dfd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)


_journals = itertools.count()


class CheckpointWriter:
    """Checkpoints of one robot at ``path``: the checkpoint file plus its append-only journal."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.journal: Path | None = None  # this writer's journal, made at its first save
        self.size = 0  # [bytes] of the journal the last checkpoint names
        self.mark = (0, 0)  # Recorder.history_since cursor of the last save

    def save(self, node) -> None:
        """Checkpoint ``node`` (from its filter thread, or once it stopped): journal first, then the head."""
        data = snapshot(node)  # before the journal's chunk: the chunk holds every round the head counts
        recorder = node.core.recorder
        data["core"]["recorder"] = recorder.head_state()
        chunk, mark = recorder.history_since(self.mark)
        first = self.journal is None
        if first:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.journal = self.path.with_name(f"{self.path.name}.j{os.getpid()}-{next(_journals)}")
        try:
            with open(self.journal, "ab") as fh:
                pickle.dump(chunk, fh, protocol=pickle.HIGHEST_PROTOCOL)
                fh.flush()
                os.fsync(fh.fileno())
                size = fh.tell()
            data["journal"] = {"file": self.journal.name, "bytes": size}
            write(self.path, data)  # its directory fsync also makes a new journal's name durable
        except OSError:
            self.journal, self.mark = None, (0, 0)  # a torn append: the next save starts a whole new journal
            raise
        self.size, self.mark = size, mark
        if first:
            for old in self.path.parent.glob(f"{self.path.name}.j*"):
                if old != self.journal:
                    old.unlink(missing_ok=True)


def _with_journal(path: Path, data: dict) -> dict:
    """``data`` with its recorder rebuilt from the journal it names (CheckpointError if short)."""
    ref = data.pop("journal", None)
    if ref is None:
        return data
    chunks, journal, end = [], path.with_name(ref["file"]), 0
    try:
        with open(journal, "rb") as fh:
            while end < ref["bytes"]:
                chunks.append(pickle.load(fh))
                end = fh.tell()
    except (OSError, pickle.UnpicklingError, EOFError) as exc:
        raise CheckpointError(f"{path}: its journal {journal.name} is unreadable: {exc}") from None
    if end != ref["bytes"]:
        raise CheckpointError(f"{path}: its journal {journal.name} does not end where the checkpoint says")
    data["core"]["recorder"] = Recorder.with_history(data["core"]["recorder"], chunks)
    return data


def read(path: str | Path, cfg) -> dict:
    """Load the checkpoint at ``path`` (and its journal) and check it belongs to ``cfg``'s run (CheckpointError)."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            data = pickle.load(fh)
    except FileNotFoundError:
        raise CheckpointError(f"no checkpoint at {path}") from None
    except (OSError, pickle.UnpicklingError, EOFError, AttributeError) as exc:
        raise CheckpointError(f"unreadable checkpoint {path}: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a cslam robot checkpoint (format {FORMAT})")
    want = identity(cfg)
    if data["identity"] != want:
        diff = {k: (data["identity"].get(k), v) for k, v in want.items() if data["identity"].get(k) != v}
        raise CheckpointError(f"{path} is from another run: (checkpoint, now) differ in {diff}")
    return _with_journal(path, data)


def restore(node, data: dict) -> int:
    """Put checkpoint ``data`` back into a freshly built RobotNode; returns the restored step."""
    node.core.load_state_dict(data["core"])
    node.loop.sequencer.next_step = data["next_step"]
    node.loop.sequencer.newest = data["next_step"] - 1
    node.link.map_seq, node.link.fused_seq = data["map_seq"], data["fused_seq"]
    return node.core.recorder.step
