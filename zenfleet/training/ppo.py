"""PPO with a centralised critic (CTDE), in the CleanRL spirit: the math of one update, readable top to bottom.

The actor is the paper's shared policy (zenfleet.policy.network.PolicyNet): each robot acts on its own 81-dim
observation. The critic sees the global state (FleetBatch.states(): N x 81 observations, zeros for dropped
robots, and the flattened N x N adjacency; 910 inputs for N = 10) and values the team's return. The team
reward is shared, so one advantage per fleet step is credited to every live robot of that step; dropped
robots (variable agents) are masked out of the policy loss.

Reward (SPEC leaves it open; built from the score's terms, the same for every condition): per control step,
    r_t = w_trans * (boxes delivered now - before) + w_map * (mean map accuracy % now - before)
          - w_energy * (message energy J spent in the step),
so an episode's undiscounted return is its final score minus the score at reset. Energy is what the
topology costs; it does not depend on the actions (every robot sends every tick), so the critic learns it
from the adjacency and it cancels out of the advantages."""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from zenfleet.config.schema import TrainConfig
from zenfleet.policy.network import seeded_init


def condition_seed(master_seed: int, topology: str, hidden: int) -> int:
    """The seed of one training condition, derived from the master seed (42) and the condition."""
    ss = np.random.SeedSequence([master_seed, zlib.crc32(topology.encode()), hidden])
    return int(ss.generate_state(1, dtype=np.uint32)[0] & 0x7FFFFFFF)


class Critic(nn.Module):
    """state -> hidden -> hidden -> 1 (ReLU)."""

    def __init__(self, state_dim: int, hidden: int = 512):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(state_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                                 nn.Linear(hidden, 1))

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return self.net(state).squeeze(-1)


def init_critic(state_dim: int, hidden: int, seed: int) -> Critic:
    return seeded_init(Critic(state_dim, hidden), seed)


def state_dim(n_robots: int, obs_dim: int) -> int:
    return n_robots * obs_dim + n_robots * n_robots


def lr_factor(done: float, n_updates: int, warmup_frac: float) -> float:
    """The policy rate's factor once `done` updates are done (fractional within one: its minibatches so far):
    a linear warm-up over warmup_frac of the updates, but at least one whole update whatever the budget, so
    the first steps from fresh weights are small (a shorter warm-up let H = 4096's first update diverge),
    then a cosine to 0. A warm-up of 0 starts at the full rate."""
    warmup = max(warmup_frac * n_updates, 1.0) if warmup_frac > 0 else 0.0
    if done < warmup:
        return min(1.0, done / warmup)
    span = max(n_updates - warmup, 1e-9)
    progress = min(max((done - warmup) / span, 0.0), 1.0)
    return 0.5 * (1.0 + math.cos(math.pi * progress))


def gae(rewards: np.ndarray, values: np.ndarray, dones: np.ndarray, last_values: np.ndarray, gamma: float,
        lam: float) -> tuple[np.ndarray, np.ndarray]:
    """Generalised advantage estimation over (T, B) arrays. dones[t] says the episode ended with step t
    (terminal: the reward of a truncated step already includes gamma * V(final state)), so nothing flows
    back across it; last_values (B,) values the states after the last step. Returns (advantages, returns)."""
    steps = len(rewards)
    adv = np.zeros_like(rewards, dtype=np.float64)
    running = np.zeros(rewards.shape[1:], dtype=np.float64)
    for t in reversed(range(steps)):
        next_value = last_values if t == steps - 1 else values[t + 1]
        live = 1.0 - dones[t]
        delta = rewards[t] + gamma * next_value * live - values[t]
        running = delta + gamma * lam * live * running
        adv[t] = running
    return adv, adv + values


def policy_loss(new_logp: torch.Tensor, old_logp: torch.Tensor, adv: torch.Tensor, mask: torch.Tensor,
                clip: float) -> tuple[torch.Tensor, dict]:
    """The clipped surrogate, averaged over live agents (mask 1), with approximate KL and clip fraction."""
    log_ratio = new_logp - old_logp
    ratio = log_ratio.exp()
    unclipped = ratio * adv
    clipped = ratio.clamp(1.0 - clip, 1.0 + clip) * adv
    n = mask.sum().clamp(min=1.0)
    loss = -(torch.min(unclipped, clipped) * mask).sum() / n
    with torch.no_grad():
        approx_kl = (((ratio - 1.0) - log_ratio) * mask).sum() / n
        clipfrac = (((ratio - 1.0).abs() > clip).float() * mask).sum() / n
    return loss, {"approx_kl": float(approx_kl), "clipfrac": float(clipfrac)}


def value_loss(values: torch.Tensor, returns: torch.Tensor) -> torch.Tensor:
    return 0.5 * ((values - returns) ** 2).mean()


@dataclass
class Batch:
    """One rollout, flattened over (T x B) fleet steps: M = T * B samples of N agents each."""

    obs: np.ndarray  # (M, N, 81)
    actions: np.ndarray  # (M, N)
    logp: np.ndarray  # (M, N)
    mask: np.ndarray  # (M, N) 1 for live agents
    states: np.ndarray  # (M, S)
    advantages: np.ndarray  # (M,)
    returns: np.ndarray  # (M,)


def make_optimizer(policy: nn.Module, critic: nn.Module, cfg: TrainConfig) -> torch.optim.Adam:
    """Adam over two groups: the policy at policy_lr (scheduled), the critic at value_lr (constant)."""
    return torch.optim.Adam([{"params": policy.parameters(), "lr": cfg.policy_lr, "name": "policy"},
                             {"params": critic.parameters(), "lr": cfg.value_lr, "name": "critic"}],
                            betas=(cfg.adam_beta1, cfg.adam_beta2), eps=cfg.adam_eps, fused=True)


# float32's largest subnormal: hardshrink(x, it) zeroes exactly the subnormals and keeps every normal float.
_LARGEST_SUBNORMAL = float(np.nextafter(np.finfo(np.float32).tiny, np.float32(0)))


def flush_subnormals(opt: torch.optim.Optimizer) -> None:
    """Zero the subnormal floats (|x| < 1.2e-38) in Adam's moment estimates, as a flush-to-zero CPU would.

    A critic unit that stops firing gets exactly-zero gradients, so its exp_avg decays by beta1 per step
    into the subnormals and sticks there (4 ulps times 0.9 rounds back to 4 ulps). Arithmetic on subnormals
    takes the CPU's slow path (x86 does not flush them by default): six updates into a run, 3/4 of exp_avg
    was stuck at 4 ulps, opt.step cost 4 ms instead of 0.5 and the update 2-3x its fresh cost. What they add
    to a parameter step, lr * m / (sqrt(v) + eps) < 1e-33, is below any weight's rounding, and to a moment
    below its rounding once the unit fires again: the parameters stay bit-identical."""
    for state in opt.state.values():
        for key in ("exp_avg", "exp_avg_sq", "max_exp_avg_sq"):
            if key in state:
                torch.hardshrink(state[key], _LARGEST_SUBNORMAL, out=state[key])


def update(policy: nn.Module, critic: nn.Module, opt: torch.optim.Optimizer, batch: Batch, cfg: TrainConfig,
           rng: np.random.Generator, policy_lr: Callable[[float], float] | None = None,
           anchor: tuple[torch.Tensor, torch.Tensor, float] | None = None) -> dict:
    """cfg.epochs passes over the batch in minibatches of cfg.minibatch agent samples (whole fleet steps:
    minibatch // N of them); loss = clipped surrogate - entropy_coef * entropy + value_coef * value loss,
    gradients clipped to max_grad_norm. `policy_lr(f)` sets the policy's rate before each minibatch, f the
    share of the update's minibatches done once it is (so a warm-up rises within an update). The KL guard:
    once a minibatch's approximate KL from the rollout's policy passes cfg.target_kl (> 0), the update stops
    there, before that minibatch's step. `anchor` = (observations, actions, weight): demonstrations whose
    cross-entropy, on as many samples as the minibatch holds, joins each minibatch's loss at that weight (the
    demonstration term of DAPG, Rajeswaran et al. 2018). Returns the update's statistics."""
    m, n = batch.mask.shape
    per_mb = max(1, cfg.minibatch // n)
    planned = cfg.epochs * math.ceil(m / per_mb)
    adv = batch.advantages
    adv = (adv - adv.mean()) / (adv.std() + 1e-8)  # per-batch normalisation, as CleanRL
    t = {name: torch.as_tensor(getattr(batch, name)) for name in ("obs", "actions", "logp", "mask", "states",
                                                                   "returns")}
    t["mask"] = t["mask"].float()
    t["adv"] = torch.as_tensor(adv, dtype=torch.float32)
    params = [*policy.parameters(), *critic.parameters()]
    stats = {"policy_loss": 0.0, "value_loss": 0.0, "entropy": 0.0, "approx_kl": 0.0, "clipfrac": 0.0,
             "bc_loss": 0.0}
    count, stopped_kl = 0, None
    for _ in range(cfg.epochs):
        if stopped_kl is not None:
            break
        flush_subnormals(opt)  # 0.2 ms; once an epoch, so none stays subnormal longer than an epoch
        order = torch.from_numpy(rng.permutation(m))
        for start in range(0, m, per_mb):
            idx = order[start:start + per_mb]
            mb = {name: x.index_select(0, idx) for name, x in t.items()}
            logits = policy(mb["obs"])
            logp_all = torch.log_softmax(logits, dim=-1)
            new_logp = logp_all.gather(-1, mb["actions"].unsqueeze(-1)).squeeze(-1)
            mask = mb["mask"]
            pg, info = policy_loss(new_logp, mb["logp"], mb["adv"].unsqueeze(-1), mask, cfg.clip)
            if cfg.target_kl > 0 and info["approx_kl"] > cfg.target_kl:
                stopped_kl = info["approx_kl"]
                break
            entropy = (-(logp_all.exp() * logp_all).sum(-1) * mask).sum() / mask.sum().clamp(min=1.0)
            v = value_loss(critic(mb["states"]), mb["returns"])
            loss = pg - cfg.entropy_coef * entropy + cfg.value_coef * v
            if anchor is not None and anchor[2] > 0:
                pick = torch.from_numpy(rng.integers(0, len(anchor[1]), size=per_mb * n))
                bc = nn.functional.cross_entropy(policy(anchor[0].index_select(0, pick)),
                                                 anchor[1].index_select(0, pick))
                loss = loss + anchor[2] * bc
                stats["bc_loss"] += bc.item()
            if policy_lr is not None:
                opt.param_groups[0]["lr"] = policy_lr((count + 1) / planned)
            opt.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(params, cfg.max_grad_norm)
            opt.step()
            stats["policy_loss"] += pg.item()
            stats["value_loss"] += v.item()
            stats["entropy"] += entropy.item()
            stats["approx_kl"] += info["approx_kl"]
            stats["clipfrac"] += info["clipfrac"]
            count += 1
    out = {k: v / max(count, 1) for k, v in stats.items()}
    with torch.no_grad():
        values = critic(t["states"]).numpy()
    var = float(np.var(batch.returns))
    out["explained_variance"] = 1.0 - float(np.var(batch.returns - values)) / var if var > 0 else float("nan")
    out["minibatches"] = count
    out["epochs_done"] = round(count / (planned / cfg.epochs), 3)
    out["kl_stop"] = "" if stopped_kl is None else round(stopped_kl, 5)  # the KL that stopped it
    out["policy_lr"] = opt.param_groups[0]["lr"]  # the last step's
    return out
