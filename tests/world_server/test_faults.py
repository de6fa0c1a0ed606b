"""The world's hand in fault injection, against a launcher stand-in: what it asks for on world/process, what it
awaits, what it records and acknowledges."""

from __future__ import annotations

import json

import pytest

from zenfleet.comm.messages import ControlMessage
from zenfleet.config import load_config
from zenfleet.world_server import faults as faults_module
from zenfleet.world_server.faults import WorldFaults
from zenfleet.world_server.presence import Presence

RUN = "test"


class Bus:
    """Keeps what the world puts, by key's last part ("process", "ack/7", "faults")."""

    def __init__(self):
        self.puts: list[tuple[str, dict]] = []

    def put(self, key: str, payload: bytes) -> None:
        self.puts.append((key.split(f"{RUN}/world/", 1)[1], json.loads(payload)))

    def sent(self, what: str) -> list[dict]:
        return [p for k, p in self.puts if k == what or k.startswith(what + "/")]


class World:
    tick = 0


class Fleet:
    """WorldFaults over a launcher stand-in: each pump carries out the process requests so far (unless told to
    do nothing), as the robots' liveliness tokens would show it."""

    def __init__(self, *overrides: str, n: int = 3, dropped: tuple[int, ...] = (), launcher_works: bool = True):
        self.events: list[dict] = []
        self.bus, self.world = Bus(), World()
        self.presence = Presence(n, 1.0, lambda kind, **f: None)
        for r in range(n):
            if r not in dropped:
                self.presence.token(r, True, connected=True)
        self.presence.started = True
        self.done = 0
        self.launcher_works = launcher_works
        cfg = load_config(None, [f"world.n_robots={n}", *overrides])
        self.faults = WorldFaults(cfg, self.bus, RUN, self.world, self.presence, list(dropped), self.pump,
                                  lambda kind, tick, **f: self.events.append({"kind": kind, "tick": tick, **f}))

    def pump(self, timeout_s: float) -> None:
        requests = self.bus.sent("process")
        for req in requests[self.done:] if self.launcher_works else []:
            self.presence.token(req["robot"], req["operation"] in ("continue", "respawn"), connected=True)
        self.done = len(requests)

    def kinds(self) -> list[tuple[str, int]]:
        return [(e["kind"], e["tick"]) for e in self.events]


def test_a_scheduled_kill_and_revive_are_asked_for_and_awaited():
    fleet = Fleet('faults.schedule=[{tick = 2, action = "kill", target = "1"}, '
                  '{tick = 4, action = "revive", target = "1"}]')
    fleet.faults.boundary(2)
    assert [(p["operation"], p["robot"], p["tick"]) for p in fleet.bus.sent("process")] == [("kill", 1, 2)]
    assert not fleet.presence.alive[1] and fleet.kinds() == [("robot_killed", 2)]
    assert fleet.events[0]["robot"] == 1 and fleet.events[0]["latency_ms"] >= 0
    fleet.faults.boundary(4)
    assert fleet.bus.sent("process")[-1]["operation"] == "respawn" and fleet.presence.alive[1]
    assert fleet.events[-1]["kind"] == "robot_revived" and fleet.events[-1]["fresh"] is True
    assert fleet.bus.sent("ack") == []  # scheduled: nobody to acknowledge


def test_a_hang_is_not_awaited_and_its_end_continues_the_robot():
    fleet = Fleet('faults.schedule=[{tick = 3, action = "hang", target = "0", args = [0.4]}]')
    fleet.faults.boundary(3)
    assert fleet.bus.sent("process")[-1]["operation"] == "stop"
    assert fleet.events == [{"kind": "robot_hung", "tick": 3, "robot": 0, "source": "schedule", "until_tick": 5}]
    fleet.faults.boundary(4)
    assert len(fleet.bus.sent("process")) == 1
    fleet.faults.boundary(5)
    assert fleet.bus.sent("process")[-1]["operation"] == "continue" and fleet.presence.alive[0]
    assert fleet.events[-1]["kind"] == "robot_resumed" and fleet.events[-1]["tick"] == 5


def test_a_live_revive_of_a_running_robot_is_refused_and_acknowledged_so():
    fleet = Fleet()
    fleet.faults.control(ControlMessage(7, "revive", {"target": "1", "args": []}))
    fleet.faults.boundary(0)
    assert fleet.bus.sent("process") == []
    assert fleet.bus.sent("ack") == [{"seq": 7, "ok": False, "effective_tick": 0, "error": "robot 1 is running"}]
    assert [e["kind"] for e in fleet.events] == ["fault_requested", "robot_fault_refused"]
    assert fleet.events[1]["source"] == "live" and fleet.events[1]["seq"] == 7


def test_a_dropped_robot_cannot_be_killed():
    fleet = Fleet('faults.schedule=[{tick = 1, action = "kill", target = "2"}]', dropped=(2,))
    fleet.faults.boundary(1)
    assert fleet.bus.sent("process") == [] and fleet.events[0]["reason"] == "robot 2 is not in this run"


def test_a_kill_that_never_shows_fails_and_the_live_command_says_so(monkeypatch):
    monkeypatch.setattr(faults_module, "KILL_TIMEOUT_S", 0.05)
    fleet = Fleet(launcher_works=False)
    fleet.faults.control(ControlMessage(9, "kill", {"target": "0", "args": []}))
    fleet.faults.boundary(6)
    [ack] = fleet.bus.sent("ack")
    assert not ack["ok"] and "not gone within" in ack["error"] and ack["effective_tick"] == 6
    assert fleet.events[-1] == {"kind": "robot_fault_failed", "tick": 6, "robot": 0, "action": "kill",
                                "operation": "kill"}


def test_status_is_answered_at_once_with_who_is_alive():
    fleet = Fleet(dropped=(1,))
    fleet.faults.control(ControlMessage(3, "status", {}))
    [ack] = fleet.bus.sent("ack")
    assert ack["ok"] and ack["alive"] == [0, 2] and ack["dropped"] == [1] and fleet.events == []


@pytest.mark.parametrize("command", ["cut", "heal"])
def test_a_live_link_change_goes_out_as_a_new_timeline(command):
    fleet = Fleet()
    fleet.faults.control(ControlMessage(5, command, {"target": "0-1", "args": []}))
    fleet.faults.boundary(8)
    [update] = fleet.bus.sent("faults")
    assert update["tick"] == 8 and update["timeline"][-1][0] == 8
    assert fleet.bus.sent("ack") == [{"seq": 5, "ok": True, "effective_tick": 8}]
    assert fleet.events[-1]["kind"] == "fault" and fleet.events[-1]["action"] == command
