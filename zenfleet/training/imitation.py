"""Behaviour cloning: the scripted baseline's demonstrations in the twin (DAgger rounds), and a policy fitted."""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass, replace

import numpy as np
import torch
from torch import nn

from zenfleet.config.schema import Config
from zenfleet.policy.runtime import NumpyPolicy
from zenfleet.robot_agent.baseline import BaselineController
from zenfleet.robot_agent.controllers import N_UNIFORMS, make_controller
from zenfleet.training.rollout import training_config
from zenfleet.twin.fleet_batch import FleetBatch


@dataclass
class Demonstrations:
    """What the baseline did, robot step by robot step: the 81 floats a policy sees and the action it took.
    Samples of one episode are contiguous; `episode` says which (live robots only)."""

    obs: np.ndarray  # (M, 81) float32
    actions: np.ndarray  # (M,) int64
    episode: np.ndarray  # (M,) int32
    boxes: np.ndarray  # (episodes,) boxes delivered in each, by whoever acted (the baseline, or the learner)
    collect_s: float

    @property
    def samples_per_s(self) -> float:
        return len(self.actions) / max(self.collect_s, 1e-9)

    def __add__(self, other: Demonstrations) -> Demonstrations:
        """Both sets, as DAgger aggregates its rounds (episode ids must not overlap)."""
        return Demonstrations(np.concatenate([self.obs, other.obs]), np.concatenate([self.actions, other.actions]),
                              np.concatenate([self.episode, other.episode]), np.concatenate([self.boxes, other.boxes]),
                              self.collect_s + other.collect_s)


def collect_demonstrations(cfg: Config, episodes: int, rng: np.random.Generator, learner: NumpyPolicy | None = None,
                           first_episode: int = 0) -> Demonstrations:
    """`episodes` episodes of the scripted baseline on cfg's topology, train.n_envs fleets at a time, each of
    train.episode_steps (0: the world's). The observations are the policy's own (the same brains, messages
    and faults), so what a robot sees of its neighbours is what this topology lets it hear. Episode seeds
    and the controller's random draws come from `rng`; a fleet that delivers every box stops contributing.

    With a `learner` (a DAgger round, Ross et al. 2011) the learner acts, as a deployed network does (its
    sampling, no intents), and the baseline only labels: it decides in the background on what the learner's
    robots observe, so the labels cover the states the learner's own mistakes lead to. Episodes are numbered
    from `first_episode`."""
    cfg = training_config(cfg)
    tc = cfg.train
    b = min(tc.n_envs, episodes)
    env = FleetBatch(cfg, n_envs=b, n_threads=tc.threads)
    n, steps = env.n, cfg.world.episode_steps
    controller = BaselineController(cfg, b * n)
    deployed = replace(cfg, policy=replace(cfg.policy, kind="network"))  # as a robot process plays a checkpoint
    actor = make_controller(deployed, b * n, learner) if learner is not None else None
    obs, actions, episode, boxes = [], [], [], []
    t0 = time.perf_counter()
    for first in range(0, episodes, b):
        k = min(b, episodes - first)
        env.reset([int(s) for s in rng.integers(0, 2**31 - 1, size=b)])
        controller.reset()
        running = np.arange(b) < k  # the last round may need fewer fleets than it steps
        ended = np.zeros(b, dtype=int)  # boxes each fleet's episode delivered
        for _ in range(steps):
            flat = env.obs.reshape(b * n, -1)
            uniforms = rng.random((b * n, N_UNIFORMS))
            view = env.brains.view()
            d = controller.decide(view, flat, uniforms)
            take = (env.alive & running[:, None]).reshape(-1)
            obs.append(flat[take].copy())
            actions.append(d.actions[take].astype(np.int64))
            episode.append(np.repeat(first_episode + first + np.arange(b), n)[take].astype(np.int32))
            if actor is not None:
                d = actor.decide(view, flat, uniforms)  # the same view: deciding changes no brain
            out = env.step(d.actions, d.intents, d.forget)
            done = np.flatnonzero(out.terminated)
            if len(done):  # every box delivered: the world stops there; it idles in a fresh episode, unrecorded
                finished = done[running[done]]
                ended[finished] = env.world.delivered()[finished].sum(axis=1)
                running[done] = False
                env.reset([int(s) for s in rng.integers(0, 2**31 - 1, size=len(done))], done.tolist())
            if not running.any():
                break
        still = np.flatnonzero(running)
        ended[still] = env.world.delivered()[still].sum(axis=1)
        boxes += ended[:k].tolist()
    episode_ids = np.concatenate(episode)
    order = np.argsort(episode_ids, kind="stable")  # fleets step together: regroup their samples by episode
    return Demonstrations(np.concatenate(obs)[order], np.concatenate(actions)[order], episode_ids[order],
                          np.array(boxes), time.perf_counter() - t0)


def clone(policy: nn.Module, demos: Demonstrations, cfg: Config, rng: np.random.Generator) -> list[dict]:
    """Fit `policy` to the demonstrations by cross-entropy (Adam at train.bc_lr, at most train.bc_epochs passes
    in minibatches of train.bc_minibatch robot steps). Every train.bc_holdout-th episode is held out: its loss
    stops the fit once it has not improved for train.bc_patience passes, and the policy keeps the weights of its
    best pass (the same rule for every condition, rather than an epoch count that suits one size). Returns one
    row of statistics per pass, the kept one marked `best`."""
    tc = cfg.train
    held = (demos.episode % tc.bc_holdout == tc.bc_holdout - 1) & (tc.bc_holdout > 1)
    x, y = torch.from_numpy(demos.obs[~held]), torch.from_numpy(demos.actions[~held])
    xh, yh = torch.from_numpy(demos.obs[held]), torch.from_numpy(demos.actions[held])
    opt = torch.optim.Adam(policy.parameters(), lr=tc.bc_lr)
    rows, best, best_state = [], None, None
    for epoch in range(tc.bc_epochs):
        t0 = time.perf_counter()
        policy.train()
        order = torch.from_numpy(rng.permutation(len(y)))
        loss_sum = correct = 0.0
        for start in range(0, len(y), tc.bc_minibatch):
            idx = order[start:start + tc.bc_minibatch]
            logits = policy(x.index_select(0, idx))
            target = y.index_select(0, idx)
            loss = nn.functional.cross_entropy(logits, target)
            opt.zero_grad()
            loss.backward()
            opt.step()
            loss_sum += loss.item() * len(idx)
            correct += float((logits.argmax(-1) == target).sum())
        fit_s = time.perf_counter() - t0
        holdout_loss, holdout_accuracy = _held_out(policy, xh, yh)
        rows.append({"epoch": epoch + 1, "loss": loss_sum / len(y), "accuracy": correct / len(y),
                     "holdout_loss": holdout_loss, "holdout_accuracy": holdout_accuracy,
                     "samples_per_s": round(len(y) / max(fit_s, 1e-9), 1), "best": 0})
        if not tc.bc_patience or not len(yh):
            continue
        if best is None or holdout_loss < rows[best]["holdout_loss"]:
            best, best_state = epoch, copy.deepcopy(policy.state_dict())
        elif epoch - best >= tc.bc_patience:
            break
    if best_state is not None:
        policy.load_state_dict(best_state)
    rows[len(rows) - 1 if best is None else best]["best"] = 1
    policy.eval()
    return rows


def best_fit(rows: list[dict]) -> dict:
    """The row of the pass whose weights the clone kept."""
    return next(r for r in rows if r["best"])


def action_shares(actions: np.ndarray) -> list[float]:
    """How often each of the five actions was taken (the clone's prior: the baseline mostly drives forward)."""
    return (np.bincount(actions, minlength=5) / max(len(actions), 1)).round(4).tolist()


def _held_out(policy: nn.Module, x: torch.Tensor, y: torch.Tensor) -> tuple[float | str, float | str]:
    """Loss and accuracy on the held-out samples, from one forward pass ("" when none are held out)."""
    if not len(y):
        return "", ""
    with torch.no_grad():
        logits = policy(x)
        return float(nn.functional.cross_entropy(logits, y)), float((logits.argmax(-1) == y).float().mean())
