"""The world's side of fault injection: scheduled and live faults applied at tick boundaries (no I/O here).

Link-level faults become a new FaultState in the timeline from the boundary's tick on (robots receive the
timeline and apply it in their receive paths); live robot-level commands (kill, hang, revive) are handed on
for the robot-fault executor (outages.py, which holds the schedule's own) to decide. Live commands queue
until the next boundary, so they take effect by the next tick, and every one is acknowledged."""

from __future__ import annotations

from dataclasses import dataclass, field

from zenfleet.comm.messages import ControlMessage
from zenfleet.fault_injection.plan import RobotFault, build_timeline
from zenfleet.fault_injection.state import ACTIONS, LINK_ACTIONS, FaultError, apply, parse_robot


@dataclass
class Boundary:
    """What happens at one tick boundary."""

    tick: int
    timeline_changed: bool = False
    link_changes: list[dict] = field(default_factory=list)  # applied link-level commands, for events.jsonl
    robot_commands: list[tuple[int, RobotFault]] = field(default_factory=list)  # live (seq, fault), in order
    acks: list[dict] = field(default_factory=list)


class FaultCoordinator:
    def __init__(self, faults, n: int, mode: str = "lockstep"):
        self.n = n
        self.timeline = build_timeline(faults, n, mode)
        self.scheduled_links = scheduled_link_changes(faults)
        self._queued: list[ControlMessage] = []

    def submit(self, msg: ControlMessage) -> dict | None:
        """Queue a live command for the next boundary; an invalid one gets its (negative) ack now."""
        if msg.command == "status":
            return None
        if msg.command not in ACTIONS:
            return {"seq": msg.seq, "ok": False, "error": f"unknown command {msg.command!r}"}
        try:
            target, args = _target_args(msg)
            apply(self.timeline.states[-1], msg.command, target, args, self.n)
        except FaultError as exc:
            return {"seq": msg.seq, "ok": False, "error": str(exc)}
        self._queued.append(msg)
        return None

    def boundary(self, tick: int) -> Boundary:
        """Apply what is due at `tick`: every queued live command (the schedule's link changes are already in
        the timeline: listed here as they take effect)."""
        out = Boundary(tick)
        out.link_changes = [c for c in self.scheduled_links if c["tick"] == tick]  # already in the timeline
        queued, self._queued = self._queued, []
        for msg in queued:
            target, args = _target_args(msg)
            if msg.command in LINK_ACTIONS:
                state = apply(self.timeline.state_at(tick), msg.command, target, args, self.n)
                self.timeline.change(tick, state)
                out.timeline_changed = True
                out.link_changes.append({"seq": msg.seq, "action": msg.command, "target": target, "args": list(args),
                                         "source": "live"})
                out.acks.append({"seq": msg.seq, "ok": True, "effective_tick": tick})
            else:
                out.robot_commands.append((msg.seq, RobotFault(tick, msg.command, parse_robot(target, self.n), args)))
        return out

    def status(self, tick: int) -> dict:
        return {"tick": tick, "faults": self.timeline.state_at(max(tick, 0)).to_dict(),
                "timeline": self.timeline.to_list()}


def scheduled_link_changes(faults) -> list[dict]:
    """The config schedule's link-level entries, as the events they become at their ticks."""
    return [{"tick": e.tick, "action": e.action, "target": e.target, "args": list(e.args), "source": "schedule"}
            for e in faults.schedule if e.action in LINK_ACTIONS]


def _target_args(msg: ControlMessage) -> tuple[str, tuple[float, ...]]:
    """A live command's target and numbers, as sent over the wire (by anyone who holds the operator's key)."""
    unknown = sorted(set(msg.args) - {"target", "args"})
    target = msg.args.get("target", "")
    args = msg.args.get("args", [])
    if unknown or not isinstance(target, str) or not isinstance(args, list) or not all(
            isinstance(a, int | float) and not isinstance(a, bool) for a in args):
        raise FaultError("a fault command has only a string target and a list of numbers as args")
    return target, tuple(float(a) for a in args)
