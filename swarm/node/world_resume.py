"""The world process' start and restart (a mixin of ``swarm.node.world.WorldNode``).

A new run waits for every robot of the scenario. A restarted world (``WorldConfig.resume``) is
deterministic for a scenario and seed: it waits for the robots alive, asks their steps, and
re-simulates (archiving, not publishing) up to the furthest one, counting each robot as having
acked its own step.
"""
from __future__ import annotations

import time

from protocol import keys
from protocol.messages import Status
from swarm.node.collect import query

RESUME_SETTLE_S = 2.0  # a resumed world waits this long for every robot's token after the first


class WorldResume:
    """Start-up waits and the restart's fast-forward (it uses the node's world, archive, config, acks)."""

    def _robots_here(self) -> bool:
        """A new run waits (``wait_robots_s``) for every robot of the scenario. A resumed one goes on
        with the robots alive: it waits for one, then ``RESUME_SETTLE_S`` for the others' tokens
        (liveliness history), so a robot lost before the restart does not stop the run; a robot
        that comes later catches up from the archive."""
        every = set(self.ids)
        if not self.cfg.resume:
            return self._wait(lambda: self.alive >= every, self.cfg.wait_robots_s)
        if not self._wait(lambda: bool(self.alive), self.cfg.wait_robots_s):
            return False
        if not self._wait(lambda: self.alive >= every, RESUME_SETTLE_S):
            self._log(f"resume: going on with the robots alive {sorted(self.alive)} (of {self.ids})")
        return True

    def _robot_steps(self) -> dict[str, int]:
        """Each live robot's step, from its Status (asked until all live robots answered)."""
        got: dict[str, int] = {}
        deadline = time.monotonic() + self.cfg.resume_wait_s
        while time.monotonic() < deadline and not self.stop.is_set():
            for st in query(self.session, keys.status_all(self.cfg.swarm), Status, timeout=1.0):
                if st.role == "robot" and st.id in self.acked:
                    got[st.id] = st.step
            self._wait(lambda: False, 0.05)
            if set(got) >= self.alive:
                break
        if set(got) < self.alive:
            self._log(f"resume: no status from {sorted(self.alive - set(got))}")
        return got

    def _fast_forward(self, robot_steps: dict[str, int]) -> None:
        """Re-simulate (archive only) until every robot's archive holds the frame it is at; count acks.

        A robot's step is its frame number (a scenario: the world step; a dataset: the
        robot's own frame count), so this reaches the furthest robot in either case.
        """
        while self.world.step < self.cfg.scenario.steps and any(
                len(self.archive[r]) < k for r, k in robot_steps.items() if r in self.archive):
            self._advance(None)
        for r, k in robot_steps.items():
            self.acked[r] = max(self.acked[r], k)
        self.resumed_from = self.world.step
        self._log(f"resumed: re-simulated {self.world.step} steps (robots at {robot_steps})")
