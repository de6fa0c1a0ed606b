"""The robot process's own rules (its behaviour over Zenoh is tested in tests/fleet)."""

from __future__ import annotations

from zenfleet.robot_agent.process import starts_a_step


def test_a_resent_bundle_does_not_step_a_tick_twice():
    assert starts_a_step(5, 4, [])
    assert not starts_a_step(5, 5, [])  # the tick being stepped now (the world re-sent it while we waited)
    assert not starts_a_step(4, 5, [])  # an older one
    assert not starts_a_step(6, 5, [6])  # already waiting
    assert starts_a_step(7, 5, [6])
