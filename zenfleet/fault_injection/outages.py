"""Robot outages: which robots go down and come back at each tick boundary, the same in both transports (pure)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from zenfleet.fault_injection.plan import RobotFault

KILLED, HUNG, REVIVED, RESUMED, REFUSED = ("robot_killed", "robot_hung", "robot_revived", "robot_resumed",
                                           "robot_fault_refused")
RUNNING, HANGING, DEAD, ABSENT = "running", "hung", "killed", "not in this run"
UNTIL_REVIVED = 2**40  # the end tick of a hang given no seconds: no episode gets there

# What the fleet's launcher does to a robot's process to carry out a change (the twin has no processes).
KILL, STOP, CONTINUE, RESPAWN = "kill", "stop", "continue", "respawn"


@dataclass(frozen=True)
class RobotConditions:
    """What fault injection has left each robot in: killed, hung (with the tick the hang ends) or absent from
    the run (pre-run dropout); every other robot runs."""

    killed: frozenset[int] = frozenset()
    hangs: tuple[tuple[int, int], ...] = ()  # (robot, tick its hang ends), by robot
    absent: frozenset[int] = frozenset()

    def condition(self, robot: int) -> str:
        if robot in self.absent:
            return ABSENT
        if robot in self.killed:
            return DEAD
        return HANGING if any(r == robot for r, _ in self.hangs) else RUNNING

    def with_condition(self, robot: int, condition: str, hang_end: int = UNTIL_REVIVED) -> RobotConditions:
        """The same with `robot` running, hung until `hang_end`, or killed."""
        hangs = tuple(h for h in self.hangs if h[0] != robot)
        if condition == HANGING:
            hangs = tuple(sorted((*hangs, (robot, hang_end))))
        return replace(self, killed=self.killed | {robot} if condition == DEAD else self.killed - {robot},
                       hangs=hangs)

    @classmethod
    def from_flags(cls, alive: np.ndarray, killed: np.ndarray, hung_until: np.ndarray) -> RobotConditions:
        """From per-robot arrays as FleetBatch keeps them (hung_until -1: not hung); a robot neither alive,
        killed nor hung is absent."""
        hung = hung_until >= 0
        return cls(frozenset(int(i) for i in np.flatnonzero(killed)),
                   tuple((int(i), int(hung_until[i])) for i in np.flatnonzero(hung)),
                   frozenset(int(i) for i in np.flatnonzero(~alive & ~killed & ~hung)))

    def flags(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(killed, hung_until) arrays of n robots, as from_flags reads them."""
        killed = np.zeros(n, dtype=bool)
        killed[list(self.killed)] = True
        hung_until = np.full(n, -1, dtype=np.int64)
        for robot, end in self.hangs:
            hung_until[robot] = end
        return killed, hung_until


@dataclass(frozen=True)
class RobotChange:
    """One robot going down, coming back, or a fault refused, at a tick boundary. The twin carries it out by
    switching the robot off or on in FleetBatch, the world server by asking the fleet's launcher for the
    `operation` on the robot's process; both record its `event()`, the robot as an int id:

      robot_killed         a kill took effect (the robot's process and memory are gone)
      robot_hung           a hang took effect; `until_tick` when it ends by itself (none: until revived)
      robot_revived        a revive took effect; `fresh`: it was killed, so it starts with an empty memory
      robot_resumed        a hang's time ran out
      robot_fault_refused  a kill, hang or revive that cannot apply to the robot as it is; `action`, `reason`

    Every kind but robot_resumed carries `source` ("schedule", or "live" with the command's `seq`)."""

    tick: int
    kind: str  # KILLED, HUNG, REVIVED, RESUMED or REFUSED
    robot: int
    action: str  # the fault carried out: kill, hang or revive (a hang's end: revive)
    seq: int | None = None  # the live command's; None: scheduled, or a hang's end
    until_tick: int = UNTIL_REVIVED  # a hang's end
    fresh: bool = False  # revived from a kill: an empty memory
    reason: str = ""  # why it was refused

    @property
    def active(self) -> bool | None:
        """Whether the robot runs after the change (None: a refusal changes nothing)."""
        return {KILLED: False, HUNG: False, REVIVED: True, RESUMED: True}.get(self.kind)

    @property
    def operation(self) -> str | None:
        """What the fleet's launcher does to the robot's process (None: nothing, a refusal)."""
        if self.kind == REVIVED:
            return RESPAWN if self.fresh else CONTINUE
        return {KILLED: KILL, HUNG: STOP, RESUMED: CONTINUE}.get(self.kind)

    def event(self) -> dict:
        """The events.jsonl record: kind, tick, robot and what else says what happened."""
        out: dict = {"kind": self.kind, "tick": self.tick, "robot": self.robot}
        if self.kind != RESUMED:
            out["source"] = "schedule" if self.seq is None else "live"
        if self.seq is not None:
            out["seq"] = self.seq
        if self.kind == HUNG and self.until_tick != UNTIL_REVIVED:
            out["until_tick"] = self.until_tick
        if self.kind == REVIVED:
            out["fresh"] = self.fresh
        if self.kind == REFUSED:
            out |= {"action": self.action, "reason": self.reason}
        return out


@dataclass(frozen=True)
class RobotFaultExecutor:
    """Decides, at each tick boundary, what the scheduled robot faults (plan.robot_faults) and the live ones
    queued for it do: first the hangs whose time ran out, then the schedule's faults of the tick, then the live
    ones in their order. A kill applies to a running or hung robot, a hang to a running one, a revive to a
    killed or hung one; anything else is refused. A hang of S seconds lasts round(S / ctrl_dt_s) ticks, at
    least one."""

    schedule: tuple[RobotFault, ...]
    ctrl_dt_s: float

    def boundary(self, tick: int, conditions: RobotConditions,
                 live: Sequence[tuple[int, RobotFault]] = ()) -> tuple[RobotConditions, list[RobotChange]]:
        """The conditions after `tick`'s boundary and the changes that led there, in order."""
        changes = []
        for robot, end in conditions.hangs:
            if end <= tick:
                conditions = conditions.with_condition(robot, RUNNING)
                changes.append(RobotChange(tick, RESUMED, robot, "revive"))
        due = [(None, f) for f in self.schedule if f.tick == tick]
        for seq, fault in [*due, *live]:
            conditions, change = self._apply(tick, conditions, seq, fault)
            changes.append(change)
        return conditions, changes

    def _apply(self, tick: int, conditions: RobotConditions, seq: int | None,
               fault: RobotFault) -> tuple[RobotConditions, RobotChange]:
        robot, now = fault.robot, conditions.condition(fault.robot)
        if fault.action == "kill" and now in (RUNNING, HANGING):
            return conditions.with_condition(robot, DEAD), RobotChange(tick, KILLED, robot, "kill", seq)
        if fault.action == "hang" and now == RUNNING:
            end = tick + max(1, round(fault.args[0] / self.ctrl_dt_s)) if fault.args else UNTIL_REVIVED
            return (conditions.with_condition(robot, HANGING, end),
                    RobotChange(tick, HUNG, robot, "hang", seq, until_tick=end))
        if fault.action == "revive" and now in (DEAD, HANGING):
            return (conditions.with_condition(robot, RUNNING),
                    RobotChange(tick, REVIVED, robot, "revive", seq, fresh=now == DEAD))
        return conditions, RobotChange(tick, REFUSED, robot, fault.action, seq, reason=f"robot {robot} is {now}")
