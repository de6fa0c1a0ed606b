"""Presence: robot losses against the world's own link to the router (a router restart is a gap, not N losses)."""

from __future__ import annotations

import pytest

from zenfleet.world_server.presence import LINK_RACE_S, Presence


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def fleet():
    clock, events = Clock(), []
    p = Presence(3, rejoin_s=10.0, event=lambda kind, **f: events.append((kind, f.get("robot"))), clock=clock)
    for r in range(3):
        p.token(r, True, connected=True)
    p.started = True
    return p, clock, events


def test_tokens_before_the_start_are_quiet(fleet):
    p, _, events = fleet
    assert p.alive.all() and p.ever_alive.all() and events == []


def test_a_lost_token_counts_once_the_race_window_passed_with_the_link_up(fleet):
    p, clock, events = fleet
    p.token(1, False, connected=True)
    p.settle()
    assert p.alive[1] and events == []  # not yet: the link may be what went
    clock.t += 1.01 * LINK_RACE_S
    p.settle()
    assert not p.alive[1] and p.restarted[1] and events == [("robot_lost", 1)]
    p.token(1, True, connected=True)
    assert p.alive[1] and events[-1] == ("robot_back", 1)


def test_a_kill_the_world_asked_for_counts_at_once(fleet):
    p, _, events = fleet
    p.killing.add(2)
    p.token(2, False, connected=True)
    assert not p.alive[2] and events == [("robot_lost", 2)] and not p.killing


def test_tokens_gone_just_before_the_link_went_are_the_link_not_the_robots(fleet):
    p, clock, events = fleet
    p.token(0, False, connected=True)  # zenoh told of the tokens first...
    p.token(1, False, connected=True)
    clock.t += LINK_RACE_S / 2
    p.link(False)  # ...then of the link
    clock.t += 1.0
    p.settle()
    p.token(2, False, connected=False)
    assert p.alive.all() and not p.restarted.any() and p.in_gap() and p.link_gaps == 1
    assert [k for k, _ in events] == ["router_link_lost"]


def test_after_a_gap_the_run_waits_for_every_robot_to_show_again(fleet):
    p, clock, events = fleet
    p.link(False)
    clock.t += 0.5
    p.link(True)
    assert p.in_gap()  # back, but no robot seen yet
    p.token(0, True, connected=True)
    p.token(1, True, connected=True)
    assert p.in_gap()
    p.token(2, True, connected=True)
    assert not p.in_gap() and p.gap is None and p.alive.all() and not p.restarted.any()
    assert [k for k, _ in events] == ["router_link_lost", "router_link_back"]


def test_a_robot_that_does_not_come_back_after_a_gap_is_lost(fleet):
    p, clock, events = fleet
    p.link(False)
    p.link(True)
    p.token(0, True, connected=True)
    p.token(2, True, connected=True)
    clock.t += 10.0
    assert not p.in_gap()
    assert list(p.alive) == [True, False, True] and p.restarted[1] and events[-1] == ("robot_lost", 1)


def test_a_router_that_never_comes_back_is_an_error(fleet):
    p, clock, _ = fleet
    p.link(False)
    clock.t += 20.5
    with pytest.raises(TimeoutError, match="no router"):
        p.in_gap()
