"""The world's side of live faults: hostile or malformed commands are refused at once, and change nothing."""

from __future__ import annotations

import math

import pytest

from zenfleet.comm.messages import ControlMessage, Rejected, decode_control, encode_control
from zenfleet.config import load_config
from zenfleet.fault_injection.coordinator import FaultCoordinator


def coordinator(n: int = 10) -> FaultCoordinator:
    return FaultCoordinator(load_config(None, [f"world.n_robots={n}"]).faults, n)


def msg(command: str, target="", args=(), **extra) -> ControlMessage:
    return ControlMessage(7, command, {"target": target, "args": list(args), **extra})


@pytest.mark.parametrize("m,fragment", [
    (msg("explode"), "unknown command"),
    (msg("loss", args=[math.nan]), "probability"),
    (msg("loss", args=[math.inf]), "probability"),
    (msg("loss", args=[1.5]), "probability"),
    (msg("loss"), "takes 1..1 numbers"),
    (msg("loss", args=[0.1, 0.2]), "takes 1..1 numbers"),
    (msg("loss", "3-99", [0.1]), "robot 99 is not in this fleet"),
    (msg("burst", args=[0.2, 0.5]), "burst length"),
    (msg("burst", args=[0.2, math.inf]), "burst length"),
    (msg("delay", args=[-1]), "delay"),
    (msg("delay", args=[math.nan]), "delay"),
    (msg("delay", args=[2, 1e18]), "delay jitter"),
    (msg("delay", "3", [2]), "takes no target"),
    (msg("cut"), "needs a target"),
    (msg("cut", "0-99"), "robot 99"),
    (msg("cut", "4-4"), "joins two robots"),
    (msg("partition", "0-4/5-99999999999"), "robot 99999999999"),
    (msg("partition", "0-4/4-9"), "overlap"),
    (msg("partition", "0-9"), "two groups"),
    (msg("silence", "10"), "not in this fleet of 10"),
    (msg("kill", "99"), "not in this fleet"),
    (msg("kill", "-1"), "not a robot id"),
    (msg("kill", "2", [1.0]), "takes 0..0 numbers"),
    (msg("hang", "2", [math.inf]), "hang seconds"),
    (msg("hang", "2", [-1.0]), "hang seconds"),
    (msg("hang", "2", [0.0]), "hang seconds"),
    (msg("revive", ""), "needs a target"),
    (ControlMessage(7, "kill", {"target": 3}), "string target"),
    (ControlMessage(7, "loss", {"args": [True]}), "list of numbers"),
    (ControlMessage(7, "loss", {"args": "0.5"}), "list of numbers"),
    (ControlMessage(7, "kill", {"target": "1", "how": "slowly"}), "only a string target"),
])
def test_bad_live_commands_are_refused_and_change_nothing(m, fragment):
    c = coordinator()
    before = c.timeline.to_list()
    ack = c.submit(m)
    assert ack is not None and ack["seq"] == 7 and not ack["ok"] and fragment in ack["error"], ack
    b = c.boundary(3)
    assert not b.timeline_changed and not b.robot_commands and not b.acks
    assert c.timeline.to_list() == before


def test_good_live_commands_are_queued_for_the_boundary():
    c = coordinator()
    for m in (msg("loss", "3-8", [0.25]), msg("delay", args=[2, 1]), msg("hang", "4", [1.5]), msg("kill", "9"),
              msg("partition", "0-4/5-9"), msg("heal")):
        assert c.submit(m) is None
    assert c.submit(msg("status")) is None  # the world answers status itself
    b = c.boundary(5)
    assert b.timeline_changed and [(seq, f.action) for seq, f in b.robot_commands] == [(7, "hang"), (7, "kill")]
    state = c.timeline.state_at(5)
    assert state.delay == 2 and state.jitter == 1 and state.link_p(3, 8) == 0.25 and not state.partition


def test_what_comes_over_the_wire_meets_the_same_checks():
    """decode_control refuses what is not a control message (non-finite numbers among them); what it lets
    through is judged by the coordinator."""
    wire = encode_control(ControlMessage(9, "hang", {"target": "0", "args": [math.inf]}))
    assert isinstance(decode_control(wire), Rejected)
    decoded = decode_control(encode_control(ControlMessage(9, "partition", {"target": "0-4/5-" + "9" * 200})))
    assert isinstance(decoded, ControlMessage)
    ack = coordinator().submit(decoded)
    assert ack is not None and not ack["ok"] and "not in this fleet" in ack["error"]
