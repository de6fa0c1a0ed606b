"""FleetEnv: PettingZoo parallel-API semantics, the critic state, dropout, determinism, energy and ledger."""

from __future__ import annotations

import numpy as np
import pytest

from zenfleet.config import load_config
from zenfleet.robot_agent.controllers import N_UNIFORMS, make_controller, robot_rng
from zenfleet.twin.fleet_batch import FleetBatch
from zenfleet.twin.fleet_env import FleetEnv


def test_parallel_api_shapes():
    env = FleetEnv(load_config(None))
    obs, infos = env.reset(seed=2)
    assert env.possible_agents == [f"robot_{i}" for i in range(10)] and env.agents == env.possible_agents
    assert set(obs) == set(env.agents) and all(o.shape == (81,) for o in obs.values()) and set(infos) == set(obs)
    assert env.state().shape == (910,) and env.state_dim == 910
    out = env.step({a: 0 for a in env.agents})
    assert len(out) == 5 and all(set(d) == set(env.agents) for d in out)
    obs2, rewards, terms, truncs, infos = out
    assert all(np.isfinite(r) for r in rewards.values()) and not any(terms.values()) and not any(truncs.values())


def test_state_is_observations_then_adjacency():
    env = FleetEnv(load_config(None, ["topology.name=ring"]))
    env.reset(seed=0, options={"dropped": [4]})
    state = env.state()
    obs, adj = state[:810].reshape(10, 81), state[810:].reshape(10, 10)
    assert "robot_4" not in env.agents and len(env.agents) == 9
    assert (obs[4] == 0).all() and np.array_equal(obs[0], env.obs[0])
    assert adj[3, 5] == 1 and adj[4].sum() == 0  # preserve: the ring closed over the survivors
    before = env.world.robot_poses()[4].copy()
    env.step({a: 1 for a in env.possible_agents})  # a dropped robot's action is ignored (TorchRL sends them)
    assert np.array_equal(env.world.robot_poses()[4], before)
    with pytest.raises(ValueError, match="not one of"):
        env.step({"robot_10": 0})
    with pytest.raises(ValueError, match=r"action of robot_0 must be an integer in \[0, 5\)"):
        env.step({"robot_0": 5})


def test_dropout_mid_run_stops_a_robot_and_its_messages():
    env = FleetEnv(load_config(None, ["topology.name=fc", "topology.dropout_mode=none"]))
    env.reset(seed=0)
    env.step({a: 0 for a in env.agents})
    env.drop([2])
    before = env.ledger.sent.copy()
    for _ in range(3):
        env.step({a: 0 for a in env.agents})
    sent = env.ledger.sent - before
    assert sent[2].sum() == 0 and sent[:, 2].sum() == 0 and sent.sum() == 3 * 9 * 8
    assert any(e["kind"] == "dropout" and e["robots"] == [2] for e in env.events)


def _episode(seed: int, ticks: int = 80, topology: str = "mh"):
    cfg = load_config(None, [f"topology.name={topology}"])
    env = FleetEnv(cfg)
    env.reset(seed)
    ctrl = make_controller(cfg, env.n)
    rngs = [robot_rng(seed, i) for i in range(env.n)]
    trace = []
    for _ in range(ticks):
        d = ctrl.decide(env.brains.view(), env.obs, np.stack([r.random(N_UNIFORMS) for r in rngs]))
        env.step_arrays(d.actions, d.intents, d.forget)
        trace.append((d.actions.copy(), env.obs.copy()))
    return env, trace


def test_same_seed_gives_a_bit_identical_episode():
    a, ta = _episode(5)
    b, tb = _episode(5)
    assert a.world.state_hash() == b.world.state_hash()
    assert all(np.array_equal(x[0], y[0]) and np.array_equal(x[1], y[1]) for x, y in zip(ta, tb, strict=True))
    assert np.array_equal(a.brains.maps.logodds, b.brains.maps.logodds)
    assert a.metrics()["messages"] == b.metrics()["messages"]
    c, _ = _episode(6, ticks=10)
    assert c.world.state_hash() != a.world.state_hash()


def test_a_fleet_in_a_batch_matches_the_fleet_alone():
    cfg = load_config(None, ["policy.kind=random"])
    batch = FleetBatch(cfg, n_envs=3, n_threads=2)
    batch.reset([4, 9, 2])
    alone = FleetEnv(cfg)
    alone.reset(9)
    rng = np.random.default_rng(0)
    for _ in range(25):
        acts = rng.integers(0, 5, (3, 10))
        batch.step(acts)
        alone.step_arrays(acts[1])
    assert np.array_equal(batch.obs[1], alone.obs)
    assert np.array_equal(batch.brains.maps.logodds[10:20], alone.brains.maps.logodds)
    assert batch.metrics(1)["messages"] == alone.metrics()["messages"]


def test_energy_is_charged_per_delivered_message_and_the_ledger_balances():
    env, _ = _episode(1, ticks=30, topology="fc")
    m = env.metrics()
    assert m["messages"]["sent"] == 30 * 90 and m["messages"]["delivered"] == 30 * 90
    assert m["energy_j"] == pytest.approx(0.01 * m["messages"]["delivered"], abs=1e-9)
    assert m["ledger_ok"] and m["messages"]["bytes_sent"] <= 600 * m["messages"]["sent"]
    ring, _ = _episode(1, ticks=30, topology="ring")
    assert ring.metrics()["energy_j"] == pytest.approx(0.01 * 20 * 30)


def test_map_accuracy_rises_as_robots_explore():
    cfg = load_config(None, ["policy.kind=baseline"])
    env = FleetEnv(cfg)
    env.reset(3)
    ctrl = make_controller(cfg, env.n)
    rngs = [robot_rng(3, i) for i in range(env.n)]
    acc = [env.metrics()["map_accuracy"]]
    for t in range(1, 101):
        d = ctrl.decide(env.brains.view(), env.obs, np.stack([r.random(N_UNIFORMS) for r in rngs]))
        env.step_arrays(d.actions, d.intents, d.forget)
        if t in (10, 100):
            acc.append(env.metrics()["map_accuracy"])
    assert acc[0] < acc[1] < acc[2], acc
    assert acc[2] > 80.0


def test_reward_sums_to_the_score_gained():
    cfg = load_config(None, ["policy.kind=random"])
    env = FleetEnv(cfg)
    env.reset(0)
    start = env.metrics()["score"]
    total = 0.0
    for _ in range(20):
        _, rewards, *_ = env.step({a: 1 for a in env.agents})
        total += rewards["robot_0"]
    assert total == pytest.approx(env.metrics()["score"] - start)

