"""PPO's math on hand-checked examples: GAE, the clipped objective, the value loss, the schedule, the seeds."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from zenfleet.config import load_config
from zenfleet.policy.network import init_policy
from zenfleet.training.ppo import (
    Batch,
    condition_seed,
    flush_subnormals,
    gae,
    init_critic,
    lr_factor,
    make_optimizer,
    policy_loss,
    state_dim,
    update,
    value_loss,
)


def test_gae_matches_a_hand_computed_example():
    # One env, three steps, gamma 0.9, lambda 0.8, no episode end.
    r, v, last = np.array([[1.0], [0.0], [2.0]]), np.array([[0.5], [1.0], [0.2]]), np.array([0.4])
    d0 = 1.0 + 0.9 * 1.0 - 0.5  # 1.4
    d1 = 0.0 + 0.9 * 0.2 - 1.0  # -0.82
    d2 = 2.0 + 0.9 * 0.4 - 0.2  # 2.16
    a2 = d2
    a1 = d1 + 0.9 * 0.8 * a2
    a0 = d0 + 0.9 * 0.8 * a1
    adv, ret = gae(r, v, np.zeros((3, 1)), last, 0.9, 0.8)
    np.testing.assert_allclose(adv[:, 0], [a0, a1, a2])
    np.testing.assert_allclose(ret, adv + v)


def test_gae_does_not_flow_across_an_episode_end():
    r, v = np.array([[1.0], [1.0]]), np.array([[0.0], [5.0]])
    adv, _ = gae(r, v, np.array([[1.0], [0.0]]), np.array([100.0]), 0.99, 0.95)
    assert adv[0, 0] == pytest.approx(1.0)  # ended at step 0: neither V(s1) nor later rewards count
    assert adv[1, 0] == pytest.approx(1.0 + 0.99 * 100.0 - 5.0)


def test_gae_with_lambda_one_gives_discounted_returns():
    rng = np.random.default_rng(0)
    r, v = rng.normal(size=(6, 2)), rng.normal(size=(6, 2))
    _, ret = gae(r, v, np.zeros((6, 2)), np.zeros(2), 0.5, 1.0)
    expected = [sum(0.5 ** k * r[t + k] for k in range(6 - t)) for t in range(6)]
    np.testing.assert_allclose(ret, np.array(expected))


def test_clipped_objective_on_tiny_tensors():
    old = torch.log(torch.tensor([0.5, 0.5, 0.5]))
    new = torch.log(torch.tensor([0.8, 0.3, 0.55]))  # ratios 1.6, 0.6, 1.1
    adv = torch.tensor([1.0, -1.0, 2.0])
    mask = torch.ones(3)
    loss, info = policy_loss(new, old, adv, mask, clip=0.2)
    # min(1.6*1, 1.2*1) = 1.2; min(0.6*-1, 0.8*-1) = -0.8; min(1.1*2, 1.1*2) = 2.2
    assert float(loss) == pytest.approx(-(1.2 - 0.8 + 2.2) / 3)
    assert info["clipfrac"] == pytest.approx(2 / 3)
    masked, _ = policy_loss(new, old, adv, torch.tensor([1.0, 0.0, 1.0]), clip=0.2)  # a dropped robot
    assert float(masked) == pytest.approx(-(1.2 + 2.2) / 2)


def test_clipping_stops_the_gradient_beyond_the_trust_region():
    new = torch.log(torch.tensor([0.8])).requires_grad_()
    loss, _ = policy_loss(new, torch.log(torch.tensor([0.5])), torch.tensor([1.0]), torch.ones(1), clip=0.2)
    loss.backward()
    assert float(new.grad) == 0.0


def test_value_loss_is_half_the_mean_squared_error():
    assert float(value_loss(torch.tensor([1.0, 3.0]), torch.tensor([0.0, 1.0]))) == pytest.approx(0.5 * (1 + 4) / 2)


def test_learning_rate_warms_up_linearly_then_follows_a_cosine_to_zero():
    n = 100
    f = [lr_factor(u + 1, n, 0.1) for u in range(n)]  # at the end of each update
    np.testing.assert_allclose(f[:10], np.arange(1, 11) / 10)
    assert f[10] == pytest.approx(0.5 * (1 + math.cos(math.pi * 1 / 90)))
    assert f[54] == pytest.approx(0.5 * (1 + math.cos(math.pi * 45 / 90)))
    assert f[-1] == pytest.approx(0.0, abs=1e-12)
    assert all(a >= b for a, b in zip(f[9:], f[10:], strict=False))
    assert lr_factor(0.5, 100, 0.1) == pytest.approx(0.05)  # within an update, minibatch by minibatch
    assert lr_factor(0, 10, 0.0) == pytest.approx(1.0)  # no warm-up


@pytest.mark.parametrize("n_updates", [1, 3, 5, 9])
def test_the_warm_up_lasts_at_least_one_whole_update_at_any_budget(n_updates):
    """10 % of 5 updates is half an update: the first update still starts small and reaches the full rate only
    at its end (H = 4096's first update, at the full rate from its first step, diverged)."""
    within_first = [lr_factor(k / 320, n_updates, 0.1) for k in range(1, 321)]
    assert within_first[0] == pytest.approx(1 / 320) and within_first[-1] == pytest.approx(1.0)
    assert all(a < b for a, b in zip(within_first, within_first[1:], strict=False))


def test_condition_seeds_derive_from_the_master_seed_and_differ_by_condition():
    seeds = {condition_seed(42, t, h) for t in ("fc", "ring", "sw", "mh") for h in (32, 128, 512)}
    assert len(seeds) == 12
    assert condition_seed(42, "mh", 128) == condition_seed(42, "mh", 128) != condition_seed(43, "mh", 128)


def test_the_critic_takes_the_910_dim_state_for_ten_robots():
    assert state_dim(10, 81) == 910
    critic = init_critic(910, 512, seed=0)
    assert critic(torch.zeros(3, 910)).shape == (3,)
    assert [m.out_features for m in critic.modules() if isinstance(m, torch.nn.Linear)] == [512, 512, 1]


def test_an_update_moves_the_policy_towards_advantaged_actions():
    cfg = load_config(None, ["train.epochs=4", "train.minibatch=40", "train.target_kl=0"]).train
    rng = np.random.default_rng(0)
    m, n = 64, 4
    obs = rng.normal(size=(m, n, 81)).astype(np.float32)
    actions = rng.integers(0, 5, size=(m, n))
    policy, critic = init_policy(32, 0), init_critic(state_dim(n, 81), 64, 1)
    with torch.no_grad():
        logp = torch.log_softmax(policy(torch.from_numpy(obs)), -1).gather(-1, torch.from_numpy(actions)[..., None])
    adv = np.where((actions == 0).any(axis=1), 1.0, -1.0).astype(np.float32)  # steps where someone chose 0
    mask = np.ones((m, n), bool)
    mask[:, 3] = False  # a dropped robot's samples do not count
    batch = Batch(obs, actions, logp[..., 0].numpy(), mask, rng.normal(size=(m, state_dim(n, 81))).astype(np.float32),
                  adv, rng.normal(size=m).astype(np.float32))
    opt = make_optimizer(policy, critic, cfg)
    before = torch.softmax(policy(torch.from_numpy(obs)), -1)[..., 0].mean()
    stats = update(policy, critic, opt, batch, cfg, rng)
    after = torch.softmax(policy(torch.from_numpy(obs)), -1)[..., 0].mean()
    assert after > before
    assert stats["minibatches"] == 4 * math.ceil(m / (40 // n)) and stats["approx_kl"] >= 0


def test_flushing_subnormal_adam_moments_zeroes_only_them_and_leaves_the_parameters_unchanged():
    tiny = torch.finfo(torch.float32).tiny
    flushed, kept = (torch.nn.Parameter(torch.tensor([0.5, -0.25, 0.125, 1.0, -2.0])) for _ in range(2))
    opts = [torch.optim.Adam([w], lr=1e-3, fused=True) for w in (flushed, kept)]
    for w, opt in zip((flushed, kept), opts, strict=True):
        w.grad = torch.ones(5)
        opt.step()
        # subnormals of both signs (4 ulps: where a dead unit's exp_avg sticks), the smallest normal, a zero
        opt.state[w]["exp_avg"].copy_(torch.tensor([4 * 2.0**-149, -3e-39, tiny, -tiny, 0.0]))
        opt.state[w]["exp_avg_sq"].copy_(torch.tensor([1e-40, 1e-20, 1e-39, tiny, 0.0]))
    flush_subnormals(opts[0])
    state = opts[0].state[flushed]
    assert state["exp_avg"].tolist() == [0.0, 0.0, tiny, -tiny, 0.0]
    assert state["exp_avg_sq"].tolist() == pytest.approx([0.0, 1e-20, 0.0, tiny, 0.0], abs=0, rel=1e-6)
    for _ in range(5):  # a dead unit: no gradient, then one that fires again
        for w, opt in zip((flushed, kept), opts, strict=True):
            w.grad = torch.zeros(5)
            opt.step()
    for w, opt in zip((flushed, kept), opts, strict=True):
        w.grad = torch.full((5,), 1e-3)
        opt.step()
    assert torch.equal(flushed, kept)


def _random_batch(m: int = 64, n: int = 4, seed: int = 0) -> tuple:
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(m, n, 81)).astype(np.float32)
    actions = rng.integers(0, 5, size=(m, n))
    policy, critic = init_policy(32, 0), init_critic(state_dim(n, 81), 64, 1)
    with torch.no_grad():
        logp = torch.log_softmax(policy(torch.from_numpy(obs)), -1).gather(-1, torch.from_numpy(actions)[..., None])
    batch = Batch(obs, actions, logp[..., 0].numpy(), np.ones((m, n), bool),
                  rng.normal(size=(m, state_dim(n, 81))).astype(np.float32), rng.normal(size=m).astype(np.float32),
                  rng.normal(size=m).astype(np.float32))
    return policy, critic, batch


def test_the_kl_guard_stops_an_update_whose_policy_moved_too_far():
    """At a rate far too high the policy leaves the rollout's behind within an epoch: the guard stops the
    update at the first minibatch past target_kl, before its step, and says so; without it all run."""
    for target, stops in ((0.02, True), (0.0, False)):
        cfg = load_config(None, ["train.epochs=10", "train.minibatch=40", "train.policy_lr=0.05",
                                 f"train.target_kl={target}"]).train
        policy, critic, batch = _random_batch()
        opt = make_optimizer(policy, critic, cfg)
        stats = update(policy, critic, opt, batch, cfg, np.random.default_rng(1))
        planned = 10 * math.ceil(64 / (40 // 4))
        if stops:
            assert 1 <= stats["minibatches"] < planned and stats["kl_stop"] > 0.02
            assert stats["epochs_done"] == pytest.approx(stats["minibatches"] / (planned / 10), abs=1e-3)
        else:
            assert stats["minibatches"] == planned and stats["kl_stop"] == "" and stats["epochs_done"] == 10


def test_the_policy_rate_is_set_before_every_minibatch():
    cfg = load_config(None, ["train.epochs=2", "train.minibatch=40", "train.target_kl=0"]).train
    policy, critic, batch = _random_batch()
    opt = make_optimizer(policy, critic, cfg)
    seen = []
    stats = update(policy, critic, opt, batch, cfg, np.random.default_rng(1), lambda f: seen.append(f) or 1e-4 * f)
    assert seen == pytest.approx([(k + 1) / stats["minibatches"] for k in range(stats["minibatches"])])
    assert stats["policy_lr"] == pytest.approx(1e-4)


def test_the_demonstration_term_pulls_the_policy_towards_the_demonstrated_actions():
    cfg = load_config(None, ["train.epochs=2", "train.minibatch=40", "train.target_kl=0"]).train
    policy, critic, batch = _random_batch()
    demo_obs = torch.from_numpy(np.random.default_rng(3).normal(size=(200, 81)).astype(np.float32))
    demo_actions = torch.full((200,), 2, dtype=torch.int64)
    before = torch.softmax(policy(demo_obs), -1)[:, 2].mean().item()
    stats = update(policy, critic, make_optimizer(policy, critic, cfg), batch, cfg, np.random.default_rng(1),
                   anchor=(demo_obs, demo_actions, 5.0))
    after = torch.softmax(policy(demo_obs), -1)[:, 2].mean().item()
    assert after > before + 0.05 and stats["bc_loss"] > 0
    policy, critic, batch = _random_batch()
    stats = update(policy, critic, make_optimizer(policy, critic, cfg), batch, cfg, np.random.default_rng(1),
                   anchor=(demo_obs, demo_actions, 0.0))
    assert stats["bc_loss"] == 0.0
