"""What the world node sends and keeps of its steps: the outgoing burst and each robot's frame archive.

A world sends a burst's frames per robot as one ``SensorFrames`` (one put and one decode per robot
and burst, not per step: a paced world's ``--burst`` seconds, a lockstep world's ``--lockstep-batch``
steps); with bursts of one step it sends one ``SensorFrame`` per step, as the archive answers
(``swarm.node.world_queries``). The archive keeps a frame sent in a batch as a reference
into the batch's payload (one payload shared by its frames: ~200 bytes a frame against ~320 for
its own ``SensorFrame``) and encodes its ``SensorFrame`` only when a query asks for it.
"""
from __future__ import annotations

from typing import Any, Callable

from protocol.codec import decode, encode
from protocol.framebatch import SensorFrames
from protocol.messages import SensorFrame
from swarm.core.frames import Frame


def frame_payload(frame: Frame) -> bytes:
    """The encoded ``SensorFrame`` of ``frame`` (what the archive replies, and a world sends one step at a time)."""
    return encode(SensorFrame.from_frame(frame))


class FrameArchive:
    """One robot's frames by frame number (1-based): ``len``, and slices of encoded payloads."""

    def __init__(self) -> None:
        self._items: list[bytes | tuple[bytes, int]] = []  # a payload, or (batch payload, index in it)

    def __len__(self) -> int:
        return len(self._items)

    def append(self, payload: bytes) -> None:
        """Keep the next frame as its encoded ``SensorFrame``."""
        self._items.append(payload)

    def extend_batch(self, payload: bytes, n: int) -> None:
        """Keep the next ``n`` frames as the ``SensorFrames`` payload that carried them."""
        self._items += [(payload, i) for i in range(n)]

    def __getitem__(self, span: slice) -> list[bytes]:
        """``SensorFrame`` payloads of the frames in ``span`` (indices: frame number - 1)."""
        out, batch, frames = [], None, []
        for item in self._items[span]:
            if isinstance(item, bytes):
                out.append(item)
                continue
            if item[0] is not batch:  # each batch decoded once per slice
                batch, frames = item[0], decode(item[0], SensorFrames).frames()
            out.append(frame_payload(frames[item[1]]))
        return out


class Burst:
    """A world's outgoing messages until ``send``: CommGraph payloads in step order, then each robot's frames.

    pubs : robot -> its frames publisher; batch : send a robot's frames as one ``SensorFrames``
    (else one ``SensorFrame`` per frame). What is sent is archived as well.
    """

    def __init__(self, pubs: dict[str, Any], archive: dict[str, FrameArchive], batch: bool) -> None:
        self.pubs, self.archive, self.batch = pubs, archive, batch
        self.graphs: list[tuple[Any, bytes]] = []
        self.frames: dict[str, list[Frame]] = {}
        self.singles: list[tuple[Any, bytes]] = []

    def add_graph(self, pub: Any, payload: bytes) -> None:
        self.graphs.append((pub, payload))

    def add_frame(self, robot: str, frame: Frame) -> None:
        """Queue ``frame`` for ``robot`` (archived as it is sent: a batch when ``send`` encodes it)."""
        if self.batch:
            self.frames.setdefault(robot, []).append(frame)
        else:
            payload = frame_payload(frame)
            self.archive[robot].append(payload)
            self.singles.append((self.pubs[robot], payload))

    def send(self, put: Callable[[Any, bytes], None]) -> None:
        """Put everything queued (graphs first: a step's graph goes before its frames) and forget it."""
        for pub, payload in self.graphs:
            put(pub, payload)
        for pub, payload in self.singles:
            put(pub, payload)
        for robot, frames in self.frames.items():
            payload = encode(SensorFrames.from_frames(frames))
            self.archive[robot].extend_batch(payload, len(frames))
            put(self.pubs[robot], payload)
        self.graphs, self.singles, self.frames = [], [], {}
