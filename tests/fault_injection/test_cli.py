"""`zenfleet fault` words: the grammar they follow, and the world's own check applied before anything is sent."""

from __future__ import annotations

import pytest

from zenfleet.fault_injection.cli import check_command, parse_words
from zenfleet.fault_injection.state import FaultError


@pytest.mark.parametrize("words,command,target,args", [
    (["loss", "0.2"], "loss", "", [0.2]),
    (["loss", "0.2", "3-8"], "loss", "3-8", [0.2]),
    (["burst", "0.3", "4"], "burst", "", [0.3, 4.0]),
    (["burst", "0.3"], "burst", "", [0.3]),
    (["delay", "2"], "delay", "", [2.0]),
    (["delay", "2", "1"], "delay", "", [2.0, 1.0]),
    (["cut", "1>2"], "cut", "1>2", []),
    (["heal"], "heal", "", []),
    (["heal", "1-2"], "heal", "1-2", []),
    (["partition", "0-4/5-9"], "partition", "0-4/5-9", []),
    (["hang", "3"], "hang", "3", []),
    (["hang", "3", "1.5"], "hang", "3", [1.5]),
    (["kill", "3"], "kill", "3", []),
    (["status"], "status", "", []),
])
def test_words_become_the_control_message(words, command, target, args):
    m = parse_words(words)
    assert (m.command, m.args) == (command, {"target": target, "args": args})
    check_command(m, 10)  # and the world would take it


@pytest.mark.parametrize("words,fragment", [
    ([], "unknown command"),
    (["frob"], "unknown command"),
    (["loss"], "takes 1..2 arguments"),
    (["loss", "0.1", "1-2", "x"], "takes 1..2 arguments"),
    (["loss", "lots"], "numbers expected"),
    (["status", "now"], "takes 0..0 arguments"),
    (["kill"], "takes 1..1 arguments"),
])
def test_malformed_words(words, fragment):
    with pytest.raises(ValueError, match=fragment):
        parse_words(words)


@pytest.mark.parametrize("words,fragment", [
    (["loss", "nan"], "probability"),
    (["delay", "-1"], "delay"),
    (["hang", "0", "inf"], "hang seconds"),
    (["kill", "10"], "not in this fleet of 10"),
    (["cut", "0-99"], "robot 99"),
    (["partition", "0-4/5-999"], "robot 999"),
])
def test_commands_the_world_would_refuse_are_refused_here(words, fragment):
    with pytest.raises(FaultError, match=fragment):
        check_command(parse_words(words), 10)
