"""The world's hand in fault injection: live commands, the fault timeline broadcast, robot faults carried out."""

from __future__ import annotations

import json
import time
from collections.abc import Callable

import numpy as np

from zenfleet.comm import keys
from zenfleet.comm.messages import ControlMessage
from zenfleet.comm.zenoh_session import Bus
from zenfleet.config import Config
from zenfleet.fault_injection.coordinator import FaultCoordinator
from zenfleet.fault_injection.outages import HUNG, KILL, RobotChange, RobotConditions, RobotFaultExecutor
from zenfleet.fault_injection.plan import robot_faults
from zenfleet.run_record import _jsonable
from zenfleet.world_server.presence import Presence

KILL_TIMEOUT_S = 5.0  # SIGKILL to the token gone takes milliseconds (docs/faults.md): seconds mean it failed


class WorldFaults:
    """Live commands come in through `control` and queue for the next tick boundary, where `boundary` applies
    them with the schedule's: a new fault timeline goes out to every robot, link changes are recorded, and the
    robot-fault executor's decisions are carried out by the fleet's launcher (it owns the processes, and takes
    the requests on world/process). A kill, revive or a hang's end is awaited until the robot's liveliness
    token shows it, so lockstep stays deterministic; a hang shows only when the robot's lease runs out
    (robot_lost). Every live command is acknowledged on world/ack/<seq>.

    `pump(timeout_s)` handles incoming messages while a fault is awaited; `event(kind, tick, **fields)` records."""

    def __init__(self, cfg: Config, bus: Bus, run_id: str, world, presence: Presence, dropped: list[int],
                 pump: Callable[[float], None], event: Callable[..., None]):
        n = cfg.world.n_robots
        self.cfg, self.bus, self.run_id, self.world, self.presence = cfg, bus, run_id, world, presence
        self.dropped, self.pump, self.event = dropped, pump, event
        self.coordinator = FaultCoordinator(cfg.faults, n, cfg.fleet.mode)
        self.executor = RobotFaultExecutor(tuple(robot_faults(cfg.faults, n)), cfg.world.ctrl_dt_s)
        self.conditions = RobotConditions(absent=frozenset(dropped))

    @property
    def timeline(self):
        """The link-fault timeline as it stands (live commands extend it)."""
        return self.coordinator.timeline

    def control(self, msg: ControlMessage) -> None:
        """A live command: `status` is answered at once, any other queued for the next boundary (or refused)."""
        if msg.command == "status":
            self._ack({"seq": msg.seq, "ok": True, "alive": np.flatnonzero(self.presence.alive).tolist(),
                       "dropped": self.dropped, **self.coordinator.status(self.world.tick)})
            return
        refusal = self.coordinator.submit(msg)
        self.event("fault_requested", max(self.world.tick, 0), seq=msg.seq, command=msg.command, args=msg.args,
                   accepted=refusal is None)
        if refusal is not None:
            self._ack(refusal)

    def boundary(self, tick: int) -> None:
        """The faults due at `tick`'s boundary, before its sensors go out."""
        b = self.coordinator.boundary(tick)
        if b.timeline_changed:
            update = {"tick": tick, "timeline": self.coordinator.timeline.to_list()}
            self.bus.put(keys.world(self.run_id, "faults"), json.dumps(update).encode())
        for change in b.link_changes:
            self.event("fault", tick, **{k: v for k, v in change.items() if k != "tick"})
        self.conditions, changes = self.executor.boundary(tick, self.conditions, b.robot_commands)
        for change in changes:
            ok, detail = self._carry_out(change)
            if change.seq is not None:
                self._ack({"seq": change.seq, "ok": ok, "effective_tick": tick, **detail})
        for ack in b.acks:
            self._ack(ack)

    def _carry_out(self, change: RobotChange) -> tuple[bool, dict]:
        """Ask the launcher for the change's process operation and await its effect; (ok, ack detail)."""
        if change.operation is None:  # refused: nothing to do to any process
            self.event(**change.event())
            return False, {"error": change.reason}
        r = change.robot
        if change.operation == KILL:
            self.presence.killing.add(r)  # the loss of its token is the one the world asked for
        sent = time.monotonic()
        self.bus.put(keys.world(self.run_id, "process"), json.dumps(
            {"seq": change.seq, "operation": change.operation, "robot": r, "tick": change.tick}).encode())
        if change.kind == HUNG:  # noticed when its lease runs out (robot_lost)
            self.event(**change.event())
            return True, {}
        timeout = KILL_TIMEOUT_S if change.operation == KILL else self.cfg.fleet.startup_timeout_s
        while self.presence.alive[r] != change.active:
            if time.monotonic() - sent > timeout:
                self.event("robot_fault_failed", change.tick, robot=r, action=change.action,
                           operation=change.operation)
                return False, {"error": f"robot {r} not {'back' if change.active else 'gone'} within {timeout} s"}
            self.pump(0.005)
        latency_ms = round((time.monotonic() - sent) * 1e3, 3)
        self.event(**change.event(), latency_ms=latency_ms)
        return True, {"latency_ms": latency_ms}

    def _ack(self, ack: dict) -> None:
        self.bus.put(keys.world(self.run_id, f"ack/{ack['seq']}"), json.dumps(ack, default=_jsonable).encode())
