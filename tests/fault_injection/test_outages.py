"""The robot-fault executor: what kills, hangs and revives do at tick boundaries, what it refuses, its events."""

from __future__ import annotations

import numpy as np
import pytest

from zenfleet.fault_injection.outages import (
    CONTINUE,
    KILL,
    RESPAWN,
    STOP,
    UNTIL_REVIVED,
    RobotConditions,
    RobotFaultExecutor,
)
from zenfleet.fault_injection.plan import RobotFault

DT_S = 0.2


def executor(*faults: RobotFault) -> RobotFaultExecutor:
    return RobotFaultExecutor(tuple(faults), DT_S)


def kinds(changes) -> list[tuple[str, int]]:
    return [(c.kind, c.robot) for c in changes]


def test_a_timed_hang_ends_by_itself_after_its_ticks():
    ex = executor(RobotFault(10, "hang", 1, (1.5,)))
    state, changes = ex.boundary(10, RobotConditions())
    assert kinds(changes) == [("robot_hung", 1)] and changes[0].until_tick == 18  # 1.5 s = 7.5 -> 8 ticks
    assert state.condition(1) == "hung" and changes[0].active is False and changes[0].operation == STOP
    state, changes = ex.boundary(17, state)
    assert changes == [] and state.condition(1) == "hung"
    state, changes = ex.boundary(18, state)
    assert kinds(changes) == [("robot_resumed", 1)] and changes[0].operation == CONTINUE
    assert state == RobotConditions() and changes[0].event() == {"kind": "robot_resumed", "tick": 18, "robot": 1}


def test_a_hang_lasts_at_least_one_tick_and_without_seconds_until_revived():
    state, [short] = executor(RobotFault(3, "hang", 0, (0.01,))).boundary(3, RobotConditions())
    assert short.until_tick == 4
    state, [forever] = executor(RobotFault(3, "hang", 0)).boundary(3, RobotConditions())
    assert forever.until_tick == UNTIL_REVIVED and "until_tick" not in forever.event()
    state, [revived] = executor(RobotFault(9, "revive", 0)).boundary(9, state)
    assert revived.kind == "robot_revived" and not revived.fresh and revived.operation == CONTINUE
    assert state == RobotConditions()


def test_kill_then_revive_comes_back_fresh():
    ex = executor(RobotFault(5, "kill", 2), RobotFault(15, "revive", 2))
    state, [killed] = ex.boundary(5, RobotConditions())
    assert killed.operation == KILL and state.condition(2) == "killed"
    state, [revived] = ex.boundary(15, state)
    assert revived.fresh and revived.active and revived.operation == RESPAWN
    assert revived.event() == {"kind": "robot_revived", "tick": 15, "robot": 2, "source": "schedule", "fresh": True}


def test_a_hung_robot_can_be_killed_and_then_does_not_resume():
    ex = executor(RobotFault(1, "hang", 3, (1.0,)), RobotFault(2, "kill", 3))
    state, _ = ex.boundary(1, RobotConditions())
    state, [killed] = ex.boundary(2, state)
    assert killed.kind == "robot_killed" and state.condition(3) == "killed" and state.hangs == ()
    assert ex.boundary(6, state)[1] == []


@pytest.mark.parametrize("setup,fault,reason", [
    (RobotConditions(), RobotFault(4, "revive", 1), "robot 1 is running"),
    (RobotConditions(absent=frozenset({1})), RobotFault(4, "revive", 1), "robot 1 is not in this run"),
    (RobotConditions(absent=frozenset({1})), RobotFault(4, "kill", 1), "robot 1 is not in this run"),
    (RobotConditions(killed=frozenset({1})), RobotFault(4, "kill", 1), "robot 1 is killed"),
    (RobotConditions(killed=frozenset({1})), RobotFault(4, "hang", 1), "robot 1 is killed"),
    (RobotConditions(hangs=((1, 9),)), RobotFault(4, "hang", 1), "robot 1 is hung"),
])
def test_faults_that_cannot_apply_are_refused_and_change_nothing(setup, fault, reason):
    state, [refused] = executor(fault).boundary(4, setup)
    assert state == setup and refused.kind == "robot_fault_refused" and refused.reason == reason
    assert refused.active is None and refused.operation is None
    assert refused.event() == {"kind": "robot_fault_refused", "tick": 4, "robot": 1, "source": "schedule",
                               "action": fault.action, "reason": reason}


def test_order_at_a_boundary_hang_ends_then_schedule_then_live_commands():
    ex = executor(RobotFault(8, "kill", 0))
    start = RobotConditions(hangs=((0, 8),))
    state, changes = ex.boundary(8, start, live=[(41, RobotFault(8, "revive", 0)), (42, RobotFault(8, "kill", 0))])
    assert kinds(changes) == [("robot_resumed", 0), ("robot_killed", 0), ("robot_revived", 0), ("robot_killed", 0)]
    assert [c.seq for c in changes] == [None, None, 41, 42] and state.condition(0) == "killed"
    assert changes[2].event()["source"] == "live" and changes[2].event()["seq"] == 41


def test_only_the_tick_s_faults_apply():
    ex = executor(RobotFault(5, "kill", 0), RobotFault(6, "kill", 1))
    state, changes = ex.boundary(5, RobotConditions())
    assert kinds(changes) == [("robot_killed", 0)] and state.condition(1) == "running"


def test_arrays_round_trip_as_fleet_batch_keeps_them():
    alive = np.array([True, False, False, False])
    killed = np.array([False, True, False, False])
    hung_until = np.array([-1, -1, 12, -1])
    state = RobotConditions.from_flags(alive, killed, hung_until)
    assert [state.condition(i) for i in range(4)] == ["running", "killed", "hung", "not in this run"]
    back_killed, back_hung = state.flags(4)
    assert back_killed.tolist() == killed.tolist() and back_hung.tolist() == hung_until.tolist()
