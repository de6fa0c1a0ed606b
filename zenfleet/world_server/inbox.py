"""The world's inbox: whatever reaches the world server over the bus, checked and sorted where it belongs."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from zenfleet.comm import keys
from zenfleet.comm.messages import ActionCommand, ControlMessage, Rejected, decode_action, decode_control, decode_report
from zenfleet.comm.zenoh_session import Bus
from zenfleet.world_server.presence import Presence
from zenfleet.world_server.reports import FleetReports


class Inbox:
    """Subscribes the world to its keys and sorts what arrives: each robot's action of the current tick
    (`action_for`), its latest report (into `reports`), control commands (to `control`), liveliness tokens of
    the robots in the run (`expected`) and the world's own link state (to `presence`). A message that is
    malformed, or outside the tick window, is dropped and counted in `invalid` by reason."""

    def __init__(self, bus: Bus, run_id: str, world, presence: Presence, reports: FleetReports,
                 expected: np.ndarray, control: Callable[[ControlMessage], None]):
        self.bus, self.run_id, self.world, self.presence, self.reports = bus, run_id, world, presence, reports
        self.n = len(expected)
        self.expected, self.control = expected, control
        self.actions: dict[int, ActionCommand] = {}
        self.invalid: dict[str, int] = {}
        self.check_stop: Callable[[], None] = lambda: None  # raises Stop once a stop signal came (main sets it)
        # One subscriber per robot key, not robot/*/action: a robot learns of a subscription only through its
        # own ACL rules, and a wildcard one is not wholly covered by them (delivery then became erratic).
        for i in range(self.n):
            bus.subscribe(keys.action(run_id, i))
            bus.subscribe(keys.report(run_id, i))
        bus.subscribe(keys.control(run_id))
        bus.watch_alive(keys.alive(run_id, "*"))
        bus.declare_alive(keys.alive(run_id, "world"))

    def pump(self, timeout_s: float) -> None:
        """Handle whatever arrives within timeout_s (at least one message if any comes)."""
        self.check_stop()
        self.bus.drain(timeout_s, self._handle)
        self.presence.settle()

    def action_for(self, robot: int, tick: int) -> ActionCommand | None:
        """Robot `robot`'s action of `tick`, if it came."""
        cmd = self.actions.get(int(robot))
        return cmd if cmd is not None and cmd.tick == tick else None

    def count_invalid(self, reason: str) -> None:
        self.invalid[reason] = self.invalid.get(reason, 0) + 1

    def _handle(self, m) -> None:
        if m.kind in ("link_up", "link_down"):
            self.presence.link(m.kind == "link_up")
            return
        key = keys.parse(self.run_id, m.key)
        if key is None:
            return
        robot = key.robot
        if m.kind in ("alive", "gone"):
            if key.kind == "alive" and robot is not None and robot < self.n and self.expected[robot]:
                self.presence.token(robot, m.kind == "alive", self.bus.connected)
            return
        if key.kind == "control":
            msg = decode_control(m.payload)
            if isinstance(msg, Rejected):
                self.count_invalid(msg.reason)
            else:
                self.control(msg)
            return
        if robot is None or robot >= self.n:
            return
        if key.kind == "action":
            self._action(robot, m.payload)
        elif key.kind == "report":
            self._report(robot, m.payload)

    def _action(self, robot: int, payload: bytes) -> None:
        cmd = decode_action(payload, robot, self.n)
        if isinstance(cmd, Rejected):
            self.count_invalid(cmd.reason)
        elif cmd.tick > self.world.tick:  # no robot acts on a tick it has not sensed
            self.count_invalid("tick_window")
        elif cmd.tick == self.world.tick:  # an earlier tick's is a resend that came late: nothing to do
            self.actions[robot] = cmd

    def _report(self, robot: int, payload: bytes) -> None:
        report = decode_report(payload, robot, self.n, self.reports.n_cells)
        if isinstance(report, Rejected):
            self.count_invalid(report.reason)
        elif report.tick > max(self.world.tick, 0):
            self.count_invalid("tick_window")
        else:
            self.reports.latest[robot] = report
