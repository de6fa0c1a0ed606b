"""Evaluation of a policy on fixed seeds in batched twin fleets, exactly as `zenfleet sim --policy` plays it."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from zenfleet.config.schema import Config
from zenfleet.policy.runtime import NumpyPolicy
from zenfleet.robot_agent.controllers import N_UNIFORMS, make_controller, robot_rng
from zenfleet.twin.fleet_batch import FleetBatch

SUMMARY = ("transport", "map_accuracy", "energy_j", "score")


def evaluate(cfg: Config, policy: NumpyPolicy | None, seeds, steps: int | None = None,
             n_threads: int = 1) -> list[dict]:
    """One episode per seed (B = len(seeds) fleets stepped together), the robots' own random streams and the
    numpy runtime, so fleet b's metrics equal those of a lone `zenfleet sim --seed seeds[b]` run with the
    same config and checkpoint (`policy` None: cfg.policy.kind's controller, the scripted baseline say).
    Returns each seed's final metrics (fleet_metrics)."""
    seeds = [int(s) for s in seeds]
    steps = steps or cfg.world.episode_steps
    kind = "network" if policy is not None else cfg.policy.kind
    cfg = replace(cfg, world=replace(cfg.world, episode_steps=steps), policy=replace(cfg.policy, kind=kind))
    env = FleetBatch(cfg, n_envs=len(seeds), n_threads=n_threads)
    env.reset(seeds)
    n = env.n
    controller = make_controller(cfg, len(seeds) * n, policy)
    rngs = [robot_rng(seed, i) for seed in seeds for i in range(n)]
    results: list[dict | None] = [None] * len(seeds)
    while any(r is None for r in results):
        uniforms = np.stack([r.random(N_UNIFORMS) for r in rngs])
        decision = controller.decide(env.brains.view(), env.obs.reshape(len(seeds) * n, -1), uniforms)
        out = env.step(decision.actions.reshape(len(seeds), n), decision.intents.reshape(len(seeds), n),
                       decision.forget)
        ended = [int(b) for b in np.flatnonzero(out.terminated | out.truncated)]
        for b in ended:
            if results[b] is None:
                env.finish(b)
                results[b] = env.metrics(b)
        if ended and any(r is None for r in results):  # the batch steps together: replay finished ones idly
            env.reset([seeds[b] for b in ended], ended)
    return results  # type: ignore[return-value]


def summarise(results: list[dict]) -> dict:
    """Mean and standard deviation over seeds of transport, map accuracy, energy and score."""
    out = {}
    for key in SUMMARY:
        values = np.array([r[key] for r in results], dtype=float)
        out[key] = float(values.mean())
        out[f"{key}_std"] = float(values.std(ddof=1)) if len(values) > 1 else 0.0
    return out
