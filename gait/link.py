"""The planner's side of its links, without the bus: whether the legs answer, starting again from
where they are after they lost the planner, and which bus commands are fresh. The node hands in
what arrives and the time (the planner's clock); these say what it does.

`LegLink`: every targets message a leg node takes is answered with its state. No state from a
leg for ``timeout_s`` (it answered before) means the planner halts until the leg answers again.
A leg that says ``planner_lost`` has put its foot down on its own and waits (leg.loss): the planner
then starts again from where the legs say their feet are (``resync``), under a new ``sync`` on its
targets (the leg follows only those), every foot and the body held still, until all four answer
those targets; then it waits, still holding, for a fresh command (``fresh``): nothing moves after
a partition until someone asks again. An estop's release starts again the same way (`restart`):
the legs held where they were while the planner's model stood still, and what they say is where
the feet are.

`CommandGate`: a command stream that starts after more than a lease of silence (a commander
starting, or one whose link just came back) is taken from its second message, when that comes
at a commander's pace: a link that comes back delivers what was queued during the partition all
at once, and none of that is fresh.
"""

from __future__ import annotations

from core import messages as m

MODES = ("ok", "silent", "resync", "fresh")
BURST_S = 0.015  # commands closer than this are one burst (a commander repeats every 50..100 ms)


class LegLink:
    def __init__(self, timeout_s: float):
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be positive, got {timeout_s}")
        self.timeout_s = timeout_s
        self.mode = "ok"
        self.last: dict[str, tuple[m.LegState, float]] = {}
        self.resync_seq = -1  # the first targets seq of the current resync
        self.silent: set[str] = set()

    def heard(self, leg: str, state: m.LegState, now: float) -> None:
        self.last[leg] = (state, now)

    def feet_rad(self) -> dict[str, tuple]:
        """Each leg's joint angles as it last said (what a resync starts from)."""
        return {n: s.joint_rad for n, (s, _) in self.last.items() if s.joint_rad is not None}

    def commanded(self) -> list:
        """A fresh command came: after a resync, the planner goes on."""
        if self.mode == "fresh":
            self.mode = "ok"
            return [("resumed", "info", "a fresh command: the planner goes on", {})]
        return []

    def restart(self, next_seq: int, why: str) -> list:
        """Start again from where the legs say their feet are (an estop's release), from the
        targets seq next_seq on; with no leg heard, there is nothing to start from: wait for a
        fresh command. Returns the events."""
        if not self.last:
            self.mode = "fresh"
            return [("resynced", "info", f"{why}: holding until a fresh command", {})]
        self.mode, self.resync_seq = "resync", next_seq
        return [("resync", "warning", f"{why}: starting again from where the feet are", {"legs": []})]

    def step(self, now: float, next_seq: int) -> list:
        """The mode for the tick that publishes targets seq next_seq; returns its events."""
        events = []
        silent = {n for n, (_, t) in self.last.items() if now - t > self.timeout_s}
        for n in sorted(silent - self.silent):
            events.append(("leg_lost", "error", f"no state from leg node {n} for {self.timeout_s:g} s: halting",
                           {"leg": n, "why": "silent"}))
        self.silent = silent
        lost = sorted(n for n, (s, t) in self.last.items() if s.status == "planner_lost" and n not in silent)
        if lost and self.mode != "resync":
            self.mode, self.resync_seq = "resync", next_seq
            events.append(("resync", "warning", f"leg(s) {', '.join(lost)} lost the planner and put their feet down: "
                           "starting again from where the feet are", {"legs": lost}))
        elif self.mode == "resync":
            if all(n in self.last and n not in silent and self.last[n][0].status in ("ok", "clamped")
                   and self.last[n][0].targets_seq >= self.resync_seq for n in m.LEGS):
                self.mode = "fresh"
                events.append(("resynced", "info", "every leg follows the planner again, from where its foot is; "
                               "holding until a fresh command", {}))
        elif silent and self.mode == "ok":
            self.mode = "silent"
        elif not silent and self.mode == "silent":
            self.mode = "ok"
        return events


class CommandGate:
    def __init__(self, lease_s: float, burst_s: float = BURST_S):
        self.lease_s, self.burst_s = lease_s, burst_s
        self._last: dict[str, float] = {}
        self._steady: dict[str, bool] = {}

    def arrived(self, key: str, t: float) -> bool:
        """A command on key arrived at t: take it?"""
        last = self._last.get(key)
        self._last[key] = t
        if last is None or t - last > self.lease_s:
            self._steady[key] = False  # a new stream: wait for its second message
            return False
        if not self._steady[key]:
            self._steady[key] = t - last >= self.burst_s
        return self._steady[key]
