"""Rollout collection for PPO from batched twin fleets (FleetBatch): episodes reset as they end, dropout."""

from __future__ import annotations

from dataclasses import fields, replace

import numpy as np
import torch

from zenfleet.config.schema import Config
from zenfleet.policy.runtime import sample_actions
from zenfleet.training.ppo import Batch, gae
from zenfleet.twin.fleet_batch import FleetBatch


def training_config(cfg: Config) -> Config:
    """The world as training sees it: episodes of train.episode_steps (0: the world's own length)."""
    steps = cfg.train.episode_steps or cfg.world.episode_steps
    return replace(cfg, world=replace(cfg.world, episode_steps=steps))


def worker_rng(condition_seed: int, worker: int) -> np.random.Generator:
    """Rollout worker k's stream (its training episodes and action sampling), derived from the condition seed;
    worker 0's is the stream of a run with one worker, so one worker anywhere trains exactly the same."""
    return np.random.default_rng([condition_seed, 2] if worker == 0 else [condition_seed, 2, worker])


def worker_config(cfg: Config) -> Config:
    """One rollout worker's share of the fleets: train.n_envs / train.workers of them."""
    tc = cfg.train
    return replace(cfg, train=replace(tc, n_envs=tc.n_envs // tc.workers))


def merge(parts: list[tuple[Batch, dict]]) -> tuple[Batch, dict]:
    """The workers' rollouts as one: their samples in worker order, the means of their (equal-sized) statistics."""
    if len(parts) == 1:
        return parts[0]
    batch = Batch(*(np.concatenate([getattr(b, f.name) for b, _ in parts]) for f in fields(Batch)))
    return batch, {k: float(np.mean([info[k] for _, info in parts])) for k in parts[0][1]}


class Collectors:
    """train.workers Collectors, each with its share of the fleets and its own stream, played one after the other
    in this process: what that many rollout workers on a cluster (zenfleet.cluster.RayCollectors) compute."""

    def __init__(self, cfg: Config, policy: torch.nn.Module, critic: torch.nn.Module,
                 rngs: list[np.random.Generator]):
        share = worker_config(cfg)
        self.rngs = rngs
        self.parts = [Collector(share, policy, critic, rng) for rng in rngs]
        self.episodes: list[dict] = []

    def collect(self, steps: int) -> tuple[Batch, dict]:
        results = [c.collect(steps) for c in self.parts]
        self.episodes = [e for c in self.parts for e in c.episodes]
        return merge(results)

    def rng_states(self) -> list[dict]:
        return [r.bit_generator.state for r in self.rngs]


class Collector:
    """B fleets played by the current policy; `collect(T)` returns the next T fleet steps as a Batch.

    Training episodes draw their seeds from `rng` (so a condition's seed fixes them); with train.dropout_max,
    each episode drops a uniform [0, dropout_max] share of its robots (rounded down) before it starts. A
    truncated episode (step limit) is bootstrapped with gamma * V(its last state); a terminated one (every
    box delivered) is not."""

    def __init__(self, cfg: Config, policy: torch.nn.Module, critic: torch.nn.Module, rng: np.random.Generator):
        self.cfg = training_config(cfg)
        self.tc = cfg.train
        self.policy, self.critic, self.rng = policy, critic, rng
        self.env = FleetBatch(self.cfg, n_envs=self.tc.n_envs, n_threads=self.tc.threads)
        self.n = self.env.n
        self.returns = np.zeros(self.tc.n_envs)
        self.episodes: list[dict] = []  # finished since the last collect
        self._reset(list(range(self.tc.n_envs)))

    def _reset(self, ids: list[int]) -> None:
        seeds = self.rng.integers(0, 2**31 - 1, size=len(ids))
        dropped = None
        if self.tc.dropout_max > 0:
            counts = np.floor(self.rng.random(len(ids)) * self.tc.dropout_max * self.n).astype(int)
            dropped = [sorted(self.rng.choice(self.n, k, replace=False).tolist()) for k in counts]
        self.env.reset([int(s) for s in seeds], ids, dropped=dropped)
        self.returns[ids] = 0.0

    def _values(self, states: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return self.critic(torch.from_numpy(states)).numpy().astype(np.float64)

    def collect(self, steps: int) -> tuple[Batch, dict]:
        b, n, obs_dim = self.tc.n_envs, self.n, self.env.obs.shape[-1]
        obs = np.zeros((steps, b, n, obs_dim), np.float32)
        states = np.zeros((steps, b, self.env.states().shape[1]), np.float32)
        actions = np.zeros((steps, b, n), np.int64)
        logp = np.zeros((steps, b, n), np.float32)
        mask = np.zeros((steps, b, n), bool)
        rewards = np.zeros((steps, b))
        terms = np.zeros((steps, b, 3))
        dones = np.zeros((steps, b))
        values = np.zeros((steps, b))
        self.episodes = []
        for t in range(steps):
            obs[t], states[t], mask[t] = self.env.obs, self.env.states(), self.env.alive
            with torch.no_grad():
                logits = self.policy(torch.from_numpy(obs[t].reshape(b * n, obs_dim)))
                logp_all = torch.log_softmax(logits, dim=-1).numpy()
            values[t] = self._values(states[t])
            acts = sample_actions(logits.numpy(), self.rng.random(b * n))
            actions[t] = acts.reshape(b, n)
            logp[t] = np.take_along_axis(logp_all, acts[:, None], axis=1).reshape(b, n)
            out = self.env.step(actions[t])
            rewards[t], terms[t] = out.reward, out.reward_terms
            self.returns += out.reward
            ended = np.flatnonzero(out.terminated | out.truncated)
            cut = np.flatnonzero(out.truncated & ~out.terminated)
            if len(cut):  # the step limit is not the end of the task: bootstrap from the last state
                rewards[t, cut] += self.tc.gamma * self._values(self.env.states()[cut])
            dones[t, ended] = 1.0
            for e in ended:
                self.env.finish(int(e))
                transport, map_pct, energy_j = self.env.score_terms(int(e))
                self.episodes.append({"return": float(self.returns[e]), "score": self.env.score(int(e)),
                                      "transport": transport, "map_accuracy": map_pct, "energy_j": energy_j,
                                      "alive": int(self.env.alive[e].sum())})
            if len(ended):
                self._reset([int(e) for e in ended])
        last_values = self._values(self.env.states())
        adv, ret = gae(rewards, values, dones, last_values, self.tc.gamma, self.tc.gae_lambda)
        m = steps * b
        batch = Batch(obs.reshape(m, n, obs_dim), actions.reshape(m, n), logp.reshape(m, n),
                      mask.reshape(m, n), states.reshape(m, -1), adv.reshape(m).astype(np.float32),
                      ret.reshape(m).astype(np.float32))
        info = {"reward_mean": float(terms.sum(-1).mean()), "reward_transport": float(terms[..., 0].mean()),
                "reward_map": float(terms[..., 1].mean()), "reward_energy": float(terms[..., 2].mean()),
                "live_agents": float(mask.mean())}
        return batch, info
