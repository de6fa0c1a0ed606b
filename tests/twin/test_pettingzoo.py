"""FleetEnv as a PettingZoo ParallelEnv: spaces, the API and seed tests, dropout, and a TorchRL rollout."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.test import parallel_api_test, parallel_seed_test

from zenfleet.config import load_config
from zenfleet.robot_agent.controllers import N_UNIFORMS, make_controller, robot_rng
from zenfleet.robot_io.observation_spec import LAYOUT, SLICES
from zenfleet.twin.fleet_env import FleetEnv

SHORT = "world.episode_steps=60"  # parallel_api_test plays whole episodes: short ones keep it cheap
KILL_2_AT_10 = 'faults.schedule=[{tick = 10, action = "kill", target = "2"}]'


def _env(*overrides: str) -> FleetEnv:
    return FleetEnv(load_config(None, [SHORT, *overrides]))


def test_spaces_are_the_documented_boxes_and_five_actions():
    env = _env()
    assert isinstance(env, ParallelEnv) and env.max_num_agents == 10
    low = np.concatenate([np.full(f.size, f.low) for f in LAYOUT])  # straight from the layout table
    high = np.concatenate([np.full(f.size, f.high) for f in LAYOUT])
    for a in env.possible_agents:
        box = env.observation_space(a)
        assert box is env.observation_space(a) and env.action_space(a) is env.action_space(a)
        assert box.shape == (81,) and box.dtype == np.float32
        assert np.array_equal(box.low, low) and np.array_equal(box.high, high)
        assert env.action_space(a) == spaces.Discrete(5)
    assert env.observation_space("robot_0") is not env.observation_space("robot_1")  # seeded one by one
    state = env.state_space
    assert state.shape == (910,) and state.dtype == np.float32
    assert np.array_equal(state.low[:810], np.tile(low, 10)) and np.array_equal(state.high[:810], np.tile(high, 10))
    assert (state.low[810:] == 0).all() and (state.high[810:] == 1).all()
    obs, _ = env.reset(seed=3, options={"dropped": [4]})
    assert env.num_agents == 9 and all(o.dtype == np.float32 and env.observation_space(a).contains(o)
                                       for a, o in obs.items())
    assert env.state_space.contains(env.state())


def test_observations_stay_within_the_documented_bounds_over_a_baseline_episode():
    cfg = load_config(None, ["policy.kind=baseline", "world.episode_steps=300", "topology.name=mh"])
    env = FleetEnv(cfg)
    obs, _ = env.reset(seed=4)
    ctrl = make_controller(cfg, env.n)
    rngs = [robot_rng(4, i) for i in range(env.n)]
    seen, states = [np.stack(list(obs.values()))], [env.state()]
    while env.agents:
        d = ctrl.decide(env.brains.view(), env.obs, np.stack([r.random(N_UNIFORMS) for r in rngs]))
        obs, *_ = env.step_arrays(d.actions, d.intents, d.forget)
        seen.append(np.stack(list(obs.values())))
        states.append(env.state())
    seen = np.stack(seen)
    assert len(seen) == 301 and seen.dtype == np.float32
    outside = {f.name: (float(seen[..., SLICES[f.name]].min()), float(seen[..., SLICES[f.name]].max()))
               for f in LAYOUT
               if seen[..., SLICES[f.name]].min() < f.low or seen[..., SLICES[f.name]].max() > f.high}
    assert not outside, f"observation entries outside their documented range (min, max seen): {outside}"
    assert seen[-1, :, SLICES["episode_clock"]].max() == 1.0  # the clock reaches its bound, no further
    assert all(env.state_space.contains(s) for s in states)


@pytest.mark.parametrize("overrides", [(), (KILL_2_AT_10,)], ids=["plain", "kill_mid_episode"])
def test_parallel_api_and_seed_tests_pass(overrides):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the API test's soft checks (keys of live agents) are warnings
        parallel_api_test(_env(*overrides), num_cycles=100)
        parallel_seed_test(lambda: _env(*overrides), num_cycles=100)


def test_a_robot_killed_mid_episode_is_terminated_then_leaves_agents():
    env = _env(KILL_2_AT_10)
    env.reset(seed=1)
    rng = np.random.default_rng(1)
    for _ in range(10):  # ticks 0-9: everyone live
        obs, rewards, terms, truncs, infos = env.step({a: rng.integers(5) for a in env.agents})
        assert set(obs) == set(env.possible_agents) and not any(terms.values())
    obs, rewards, terms, truncs, infos = env.step({a: 0 for a in env.agents})  # the kill takes effect at tick 10
    assert all(set(d) == set(env.possible_agents) for d in (obs, rewards, terms, truncs, infos))
    assert [a for a, t in terms.items() if t] == ["robot_2"] and not any(truncs.values())
    assert env.observation_space("robot_2").contains(obs["robot_2"])  # its last observation
    assert "robot_2" not in env.agents and env.num_agents == 9
    assert env.possible_agents == [f"robot_{i}" for i in range(10)] and env.max_num_agents == 10
    assert (env.state()[2 * 81:3 * 81] == 0).all()
    obs, *_ = env.step({a: 0 for a in env.agents})
    assert "robot_2" not in obs and set(obs) == set(env.agents)


def test_drop_between_steps_is_reported_by_the_next_step():
    env = _env()
    env.reset(seed=0)
    env.step({a: 0 for a in env.agents})
    env.drop([5, 7])
    assert env.agents == [f"robot_{i}" for i in range(10) if i not in (5, 7)] and len(env.possible_agents) == 10
    obs, _, terms, _, _ = env.step({a: 0 for a in env.agents})
    assert set(obs) == set(env.possible_agents) and sorted(a for a, t in terms.items() if t) == ["robot_5", "robot_7"]
    obs, _, terms, _, _ = env.step({a: 0 for a in env.agents})
    assert set(obs) == set(env.agents) and not any(terms.values())


@pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested")
def test_torchrl_wraps_the_env_and_rolls_out():
    pytest.importorskip("torchrl", reason="torchrl (the dev extra's PettingZoo consumer) is not installed")
    import torch
    from torchrl.envs import PettingZooWrapper
    from torchrl.envs.utils import check_env_specs

    env = PettingZooWrapper(_env(), return_state=True)  # robot_0..robot_9: one group "robot"
    check_env_specs(env)
    td = env.rollout(5)  # random actions from the action spec
    assert td["robot", "observation"].shape == (5, 10, 81) and td["robot", "observation"].dtype == torch.float32
    assert td["robot", "action"].shape == (5, 10) and int(td["robot", "action"].max()) < 5
    assert td["next", "robot", "reward"].shape == (5, 10, 1) and td["next", "state"].shape == (5, 910)
    box = env.observation_spec["robot", "observation"].space
    nxt = td["next", "robot", "observation"]
    assert ((nxt >= box.low) & (nxt <= box.high)).all() and not td["next", "done"].any()
    rewards = td["next", "robot", "reward"]
    assert (rewards == rewards[:, :1]).all()  # the team reward, the same for every robot


@pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested")
def test_torchrl_masks_a_robot_that_drops_out():
    pytest.importorskip("torchrl", reason="torchrl (the dev extra's PettingZoo consumer) is not installed")
    import torch
    from torchrl.envs import PettingZooWrapper
    from torchrl.envs.utils import step_mdp

    env = PettingZooWrapper(_env(KILL_2_AT_10), return_state=True, use_mask=True)
    td, steps = env.reset(), []
    for _ in range(14):  # stepped by hand: rollout() would reset the whole env once any robot is done
        out = env.step(env.rand_action(td))  # an action for every robot, the dropped one's ignored
        steps.append(out["next"])
        td = step_mdp(out)
    mask = torch.stack([s["robot", "mask"] for s in steps])  # which robots are live after each step
    assert mask.shape == (14, 10) and mask[:10].all()
    assert not mask[10:, 2].any() and mask[10:, [0, 1, *range(3, 10)]].all()
    terminated = torch.stack([s["robot", "terminated"][:, 0] for s in steps])
    assert terminated[10, 2] and not terminated[:10].any() and not terminated[:, [0, 1, *range(3, 10)]].any()
