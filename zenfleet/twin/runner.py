"""Run one in-process episode: FleetEnv + a controller, recorded into a run folder."""

from __future__ import annotations

import time

import numpy as np

from zenfleet.config.schema import Config
from zenfleet.robot_agent.controllers import N_UNIFORMS, make_controller, robot_rng
from zenfleet.run_record import METRICS_EVERY_TICKS, RunRecord
from zenfleet.topologies.graphs import edges_of
from zenfleet.twin.fleet_env import FleetEnv


def run_episode(cfg: Config, record: RunRecord | None = None, steps: int | None = None,
                options: dict | None = None) -> dict:
    """Play `steps` control steps (default: the whole episode) with the configured controller; returns the
    final metrics (also written to the run folder, with a snapshot every 50 ticks)."""
    env = FleetEnv(cfg)
    controller = make_controller(cfg, env.n)
    rngs = [robot_rng(cfg.seed, i) for i in range(env.n)]
    env.reset(cfg.seed, options)
    controller.reset()
    steps = cfg.world.episode_steps if steps is None else steps
    world = env.world
    if record is not None:
        record.event("episode_started", 0, seed=cfg.seed, topology=env.topology.name,
                     edges=edges_of(env.adjacency), robot_poses=world.robot_poses(), box_poses=world.box_poses())
        for event in env.events:
            record.event(event["kind"], event["tick"], **{k: v for k, v in event.items() if k not in ("kind", "tick")})
    seen_events = len(env.events)
    started = time.perf_counter()
    control_s = 0.0
    for _ in range(steps):
        uniforms = np.stack([r.random(N_UNIFORMS) for r in rngs])
        t0 = time.perf_counter()
        actions, intents = controller.act(env.brains, env.frame, env.obs, uniforms)
        control_s += time.perf_counter() - t0
        if record is not None:
            record.trajectory(world.tick, world.robot_poses(), world.robot_velocities(), actions)
        env.step_arrays(actions, intents)
        if record is not None:
            for event in env.events[seen_events:]:
                record.event(event["kind"], event["tick"],
                             **{k: v for k, v in event.items() if k not in ("kind", "tick")})
            seen_events = len(env.events)
            if world.tick % METRICS_EVERY_TICKS == 0:
                record.write_metrics(_metrics(env, cfg, started, control_s))
        if world.done:
            break
    env.finish()
    metrics = _metrics(env, cfg, started, control_s)
    if record is not None:
        record.write_metrics(metrics)
    return metrics


def _metrics(env: FleetEnv, cfg: Config, started: float, control_s: float) -> dict:
    wall = time.perf_counter() - started
    world = env.world
    ticks = max(world.profile["ticks"], 1)
    return env.metrics() | {
        "controller": cfg.policy.kind,
        "terminated": bool(world.delivered.all()),
        "wall_time_s": round(wall, 4),
        "real_time_factor": round(world.time_s / wall, 2) if wall > 0 else None,
        "controller_ms_per_tick": round(control_s / ticks * 1e3, 4),
        "world_ms_per_tick": {k: round(world.profile[k] / ticks * 1e3, 4) for k in ("physics", "lidar", "sensors",
                                                                                   "task")},
    }
