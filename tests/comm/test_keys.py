"""keys.parse: exact, chunk by chunk, for any run id (including ones named like key chunks)."""

from __future__ import annotations

import pytest

from zenfleet.comm import keys
from zenfleet.comm.keys import Key


@pytest.mark.parametrize("run", ["r1", "control", "comm", "robot", "alive", "world", "sensors", "7"])
def test_every_key_of_a_run_parses_back_exactly(run):
    assert keys.parse(run, keys.sensors(run, 3)) == Key("sensors", 3)
    assert keys.parse(run, keys.action(run, 12)) == Key("action", 12)
    assert keys.parse(run, keys.report(run, 0)) == Key("report", 0)
    assert keys.parse(run, keys.comm(run, 4)) == Key("comm", 4)
    assert keys.parse(run, keys.alive(run, 5)) == Key("alive", 5, "5")
    assert keys.parse(run, keys.alive(run, "world")) == Key("alive", None, "world")
    assert keys.parse(run, keys.control(run, "loss")) == Key("control", None, "loss")
    assert keys.parse(run, keys.world(run, "ack/17")) == Key("world", None, "ack/17")
    assert keys.parse(run, keys.world(run, "status")) == Key("world", None, "status")


@pytest.mark.parametrize("key", [
    "zenfleet/other/robot/1/sensors",  # another run
    "zenfleet/control/robot/1/sensors/x",  # a sub-key
    "zenfleet/control/robot/x/action",  # not an id
    "zenfleet/control/robot/1/delete",  # not a robot key kind
    "zenfleet/control/comm/1/2",
    "zenfleet/control/comm/-1",
    "zenfleet/control/comm/\u0663",  # a non-ASCII digit
    "zenfleet/control/comm/12345678901234567890",  # no id that large
    "zenfleet/control/alive/robot",
    "zenfleet/control/control",
    "zenfleet/control/world/",
    "zenfleet/control",
    "",
])
def test_anything_else_is_not_a_key_of_the_run(key):
    assert keys.parse("control", key) is None


def test_a_run_named_control_is_not_taken_for_its_control_key():
    run = "control"
    assert "/control/" in keys.action(run, 1)  # what substring dispatch got wrong
    assert keys.parse(run, keys.action(run, 1)).kind == "action"
