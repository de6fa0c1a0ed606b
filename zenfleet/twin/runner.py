"""Run one in-process episode: FleetEnv + a controller, recorded into a run folder (and Rerun, if asked)."""

from __future__ import annotations

import time

import numpy as np

from zenfleet.config.schema import Config
from zenfleet.metrics import timeline_row
from zenfleet.robot_agent.controllers import N_UNIFORMS, make_controller, robot_rng
from zenfleet.run_record import METRICS_EVERY_TICKS, RunRecord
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
    world, core = env.world, env.core
    viz = _viz(cfg, record, env) if record is not None else None
    if record is not None:
        record.event("episode_started", 0, seed=cfg.seed, topology=env.topology.name,
                     edges=edges_of(env.adjacency), robot_poses=world.robot_poses(), box_poses=world.box_poses())
    seen_events = 0
    started = time.perf_counter()
    control_s = 0.0
    for _ in range(steps):
        tick = world.tick
        seen_events = _record_events(record, viz, env, seen_events)
        uniforms = np.stack([r.random(N_UNIFORMS) for r in rngs])
        t0 = time.perf_counter()
        actions, intents = controller.act(env.brains, env.frame, env.obs, uniforms)
        control_s += time.perf_counter() - t0
        if record is not None:
            poses = world.robot_poses()
            record.trajectory(tick, poses, world.robot_velocities(), actions)
            if tick % cfg.fleet.report_every_ticks == 0:
                _timeline(record, viz, env, tick)
            if viz is not None:
                viz.tick(tick, poses, world.box_poses(), world.delivered, env.alive, env.frame.lidar_m,
                         core.faults[0].edges(env.adjacency, env.alive, tick))
                if tick % cfg.viz.map_every_ticks == 0:
                    classes = env.brains.maps.classes()
                    for i in np.flatnonzero(env.alive):
                        viz.robot_map(int(i), classes[i])
        env.step_arrays(actions, intents)
        if record is not None and world.tick % METRICS_EVERY_TICKS == 0:
            record.write_metrics(_metrics(env, cfg, started, control_s) | {"partial": True})
        if world.done:
            break
    env.finish()
    metrics = _metrics(env, cfg, started, control_s)
    if record is not None:
        _record_events(record, viz, env, seen_events)
        _timeline(record, viz, env, world.tick)
        record.write_metrics(metrics)
        record.save_maps(env.brains.maps.logodds, world.ground_truth_map, core.grid, env.alive)
        _finish_viz(cfg, record, viz)
    return metrics


def _record_events(record, viz, env, seen: int) -> int:
    if record is None:
        return seen
    new = env.events[seen:]
    for event in new:
        record.event(event["kind"], event["tick"], **{k: v for k, v in event.items() if k not in ("kind", "tick")})
    if viz is not None and new:
        viz.events(env.world.tick, new, env.world.robot_poses())
    return seen + len(new)


def _timeline(record, viz, env, tick: int) -> None:
    row = timeline_row(env.cfg, tick=tick, logodds=env.brains.maps.logodds, ground_truth=env.world.ground_truth_map,
                       alive=env.alive, delivered=env.world.delivered, ledger=env.ledger)
    record.timeline(row)
    if viz is not None:
        viz.metrics(row)


def _viz(cfg: Config, record: RunRecord, env: FleetEnv):
    if cfg.viz.mode == "none":
        return None
    from zenfleet.viz.session import VizPlan, WorldViz

    record.viz_plan = VizPlan(cfg, record.path, single_process=True)
    record.viz_plan.start()
    return WorldViz(cfg, record.run_id, record.viz_plan.target("world"), env.world.ground_truth_map, env.core.grid)


def _finish_viz(cfg: Config, record: RunRecord, viz) -> None:
    if viz is not None:
        viz.close()
        record.viz_plan.finish()
    if cfg.viz.figures:
        from zenfleet.viz.figures import write_figures

        write_figures(record.path)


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
