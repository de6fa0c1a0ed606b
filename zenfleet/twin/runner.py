"""Run one in-process episode: FleetEnv + a controller, recorded into a run folder (and Rerun, if asked)."""

from __future__ import annotations

import time

import numpy as np

from zenfleet.config.schema import Config
from zenfleet.episode_record import EpisodeRecorder
from zenfleet.metrics import timeline_row
from zenfleet.robot_agent.controllers import N_UNIFORMS, make_controller, robot_rng
from zenfleet.run_record import RunRecord
from zenfleet.topologies.graphs import edges_of
from zenfleet.twin.fleet_env import FleetEnv


def run_episode(cfg: Config, record: RunRecord | None = None, steps: int | None = None,
                options: dict | None = None) -> dict:
    """Play `steps` control steps (default: the whole episode) with the configured controller; returns the
    final metrics (also written to the run folder, with a snapshot every 50 ticks, timeline.csv, maps.npz and
    figures)."""
    env = FleetEnv(cfg)
    controller = make_controller(cfg, env.n)
    rngs = [robot_rng(cfg.seed, i) for i in range(env.n)]
    env.reset(cfg.seed, options)
    controller.reset()
    steps = cfg.world.episode_steps if steps is None else steps
    world = env.world
    started = time.perf_counter()
    control_s = 0.0

    def metrics() -> dict:
        return _metrics(env, cfg, started, control_s)

    plan, recorder = _recorder(cfg, record, env, metrics) if record is not None else (None, None)
    if recorder is not None:
        recorder.event("episode_started", 0, seed=cfg.seed, topology=env.topology.name,
                       edges=edges_of(env.adjacency), robot_poses=world.robot_poses(), box_poses=world.box_poses())
    seen_events = 0
    for _ in range(steps):
        tick = world.tick
        if recorder is not None:  # the last step's events (faults at its boundary, the task's)
            recorder.events(env.events[seen_events:])
            seen_events = len(env.events)
        uniforms = np.stack([r.random(N_UNIFORMS) for r in rngs])
        t0 = time.perf_counter()
        decision = controller.decide(env.brains.view(), env.obs, uniforms)
        actions = decision.actions
        control_s += time.perf_counter() - t0
        if recorder is not None:
            recorder.tick(tick, actions, env.alive, env.frame.lidar_m,
                          lambda t: env.core.faults[0].edges(env.adjacency, env.alive, t), env.brains.maps.classes)
        env.step_arrays(actions, decision.intents, decision.forget)
        if recorder is not None:
            recorder.stepped()
        if world.done:
            break
    env.finish()
    final = metrics()
    if recorder is not None:
        recorder.events(env.events[seen_events:])
        recorder.finish(final, env.brains.maps.logodds, env.alive)
        if plan is not None:
            plan.finish()
    return final


def _recorder(cfg: Config, record: RunRecord, env: FleetEnv, metrics):
    """(the viz plan or None, the episode's recorder) of a twin run into `record`."""
    plan = viz = None
    if cfg.viz.mode != "none":
        from zenfleet.viz.session import VizPlan, WorldViz

        plan = VizPlan(cfg, record.path, single_process=True)
        plan.start()
        viz = WorldViz(cfg, record.run_id, plan.target("world"), env.world.ground_truth_map, env.core.grid)

    def row(tick: int) -> dict:
        return timeline_row(cfg, tick=tick, logodds=env.brains.maps.logodds, ground_truth=env.world.ground_truth_map,
                            alive=env.alive, delivered=env.world.delivered, ledger=env.ledger)

    return plan, EpisodeRecorder(cfg, record, env.world, env.core.grid, row, lambda: metrics() | {"partial": True},
                                 viz)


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
