"""Launcher events on the wire (additive to ``protocol.messages`` / ``protocol.keys``, like ``protocol.results``).

Key (``S`` swarm)::

    cslam/S/chaos        ChaosEvent    cslam up -> watchers: a chaos action it has just fired

``cslam up --chaos`` puts one ChaosEvent each time it kills, freezes or restarts a node, so a
viewer shows it and a recorder keeps it. No robot or world subscribes to the key.
``protocol.codec.MESSAGE_TYPES`` lists the model, so ``decode`` handles it like every other
message. The ``cli`` rights of ``protocol.acl`` include no put, so in a ``--secure`` swarm the
ACL is expected to drop it (not tested).
"""
from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from protocol import keys
from protocol.base import Message
from protocol.fields import Name

Uint = Annotated[int, Field(ge=0, le=2**63 - 1)]
NonNeg = Annotated[float, Field(ge=0.0)]


def chaos(swarm: str) -> str:
    """Key of the ChaosEvents ``cslam up`` puts."""
    return f"{keys.ROOT}/{keys.check_name(swarm, 'swarm')}/chaos"


class ChaosEvent(Message):
    """``cslam up --chaos`` fired ``action`` on ``target`` (a robot id or ``world``).

    step: the world step the spec named; fired_step: the world step up had seen when it
    fired; seconds: how long a freeze lasts [s] (None for kill and restart).
    """

    kind: Literal["chaos_event"] = "chaos_event"
    action: Literal["kill", "freeze", "restart"]
    target: Name
    step: Uint
    fired_step: Uint
    seconds: NonNeg | None = None

    def text(self) -> str:
        """``"chaos kill r2 at world step 301 (planned 300)"``: one line for a log."""
        held = f" for {self.seconds:g} s" if self.seconds else ""
        return f"chaos {self.action} {self.target}{held} at world step {self.fired_step} (planned {self.step})"
