"""Faults in the in-process twin: loss and the ledger, scheduled robot faults, cuts, pre-run dropout."""

from __future__ import annotations

import numpy as np
import pytest

from zenfleet.config import load_config
from zenfleet.topologies import build_topology
from zenfleet.twin.fleet_env import FleetEnv


def _run(*overrides: str, ticks: int = 60, seed: int = 2) -> FleetEnv:
    env = FleetEnv(load_config(None, ["policy.kind=random", *overrides]))
    env.reset(seed)
    rng = np.random.default_rng(seed)
    for _ in range(ticks):
        env.step_arrays(rng.integers(0, 5, env.n))
    env.finish()
    return env


def test_loss_drops_its_share_and_the_ledger_balances():
    env = _run("faults.packet_loss=0.3", "topology.name=fc", ticks=100)
    m = env.metrics()["messages"]
    assert m["sent"] == 100 * 90 and m["delivered"] + m["dropped_fault"] == m["sent"]
    assert m["dropped_fault"] / m["sent"] == pytest.approx(0.3, abs=3 * (0.21 / 9000) ** 0.5)
    assert env.ledger.check() and env.metrics()["energy_j"] == pytest.approx(0.01 * m["delivered"])


def test_delay_holds_messages_and_the_rest_is_lost_in_flight():
    env = _run("faults.delay_ticks=2", "faults.jitter_ticks=1", "topology.name=ring", ticks=30)
    led = env.ledger
    assert led.check() and led.dropped_fault.sum() > 0  # the last ticks' messages were still on their way
    assert led.dropped_fault.sum() <= 20 * 3  # at most three ticks' worth


def test_a_cut_stops_delivery_on_that_edge_only():
    env = _run('faults.schedule=[{tick = 10, action = "cut", target = "3-8"}]', ticks=40)
    led = env.ledger
    assert led.dropped_fault[3, 8] == 30 and led.dropped_fault[8, 3] == 30 and led.delivered[3, 8] == 10
    others = led.dropped_fault.copy()
    others[3, 8] = others[8, 3] = 0
    assert others.sum() == 0 and led.check()


def test_scheduled_kill_hang_revive_and_silence():
    env = _run('faults.schedule=[{tick = 5, action = "kill", target = "2"}, {tick = 15, action = "revive", '
               'target = "2"}, {tick = 20, action = "hang", target = "4", args = [1.0]}, '
               '{tick = 30, action = "silence", target = "7"}]', "topology.name=fc", ticks=40)
    kinds = [(e["kind"], e["tick"], e.get("robot")) for e in env.events if "robot" in e]
    assert ("robot_killed", 5, 2) in kinds and ("robot_revived", 15, 2) in kinds
    assert ("robot_hung", 20, 4) in kinds and ("robot_resumed", 25, 4) in kinds  # 1 s = 5 ticks
    led = env.ledger
    # Sends go to live receivers only: robot 2 is dead for ticks 5-14, robot 4 hung for ticks 20-24.
    assert led.sent[2].sum() == 30 * 9 - 5  # 30 live ticks, none to robot 4 while it hangs
    assert led.sent[4].sum() == 35 * 9 - 10  # 35 live ticks, none to robot 2 while it is dead
    assert led.sent[7].sum() == 30 * 9 - 10 - 5  # silent from tick 30
    assert led.sent[2, 4] == 25 and led.sent[7, 2] == 20  # 7 -> 2: ticks 15-29 only
    assert led.check()


def test_pre_run_dropout_gives_the_survivor_graph_in_both_modes():
    for mode in ("preserve", "none"):
        env = FleetEnv(load_config(None, ["faults.dropout=0.3", f"topology.dropout_mode={mode}", "topology.name=ring"]))
        env.reset(5)
        dead = [i for i in range(10) if not env.alive[i]]
        assert len(dead) == 3 and len(env.agents) == 7
        alive = np.ones(10, dtype=bool)
        alive[dead] = False
        expected = build_topology(env.cfg.topology, 10).after_dropout(alive, mode)
        assert np.array_equal(env.adjacency, expected)
        assert any(e["kind"] == "dropout" and e["robots"] == dead for e in env.events)
