"""`zenfleet sim`: run the world in one process with a scripted controller and summarise the episode."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from zenfleet.config.cli import add_config_args, config_from_args, report_config_error
from zenfleet.config.errors import ConfigError
from zenfleet.robot_agent.wanderer import random_actions, stop_actions, wander_actions
from zenfleet.run_record import RunRecord, interrupt_on_sigterm

CONTROLLERS = ("wander", "random", "stop")
METRICS_EVERY_TICKS = 50


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="zenfleet sim", description=__doc__)
    add_config_args(parser)
    parser.add_argument("--controller", choices=CONTROLLERS, default="wander", help="scripted controller")
    parser.add_argument("--steps", type=int, help="stop after this many control steps (default: a full episode)")
    parser.add_argument("--runs-dir", default="runs", help="where run folders go (default: ./runs)")
    parser.add_argument("--run-id", help="name of the run folder (default: timestamp-sim-seed-random)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        cfg = config_from_args(args)
    except ConfigError as exc:
        return report_config_error(parser.prog, exc)
    if args.steps is not None and args.steps < 1:
        parser.error("--steps must be >= 1")
    # MuJoCo is imported only once the config is known to be good.
    from zenfleet.world_server.world import World

    interrupt_on_sigterm()
    world = World(cfg.world)
    rng = np.random.default_rng(np.random.SeedSequence(cfg.seed).spawn(4)[3])
    steps = args.steps or cfg.world.episode_steps
    try:
        record = RunRecord(args.runs_dir, "sim", cfg, ["sim", *(argv if argv is not None else sys.argv[1:])],
                           args.run_id)
    except FileExistsError:
        print(f"{parser.prog}: run folder {args.runs_dir}/{args.run_id} already exists", file=sys.stderr)
        return 2
    with record:
        summary = _run(world, cfg.seed, steps, args.controller, rng, record)
        record.manifest["summary"] = summary
    summary["run_dir"] = str(record.path)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        _print_summary(summary)
    return 0


def _run(world, seed: int, steps: int, controller: str, rng, record: RunRecord) -> dict:
    frame = world.reset(seed)
    start = world.robot_poses()
    record.event("episode_started", tick=0, seed=seed, robot_poses=start, box_poses=world.box_poses())
    distance = np.zeros(world.n_robots)
    prev_xy = start[:, :2]
    wall_start = time.perf_counter()
    result = None
    metrics = {}
    for _ in range(steps):
        if controller == "wander":
            actions = wander_actions(frame.lidar_m, rng)
        elif controller == "random":
            actions = random_actions(world.n_robots, rng)
        else:
            actions = stop_actions(world.n_robots)
        result = world.step(actions)
        frame = result.sensors
        xy = world.robot_poses()[:, :2]
        distance += np.linalg.norm(xy - prev_xy, axis=1)
        prev_xy = xy
        for event in result.events:
            record.event(**event)
        if world.tick % METRICS_EVERY_TICKS == 0 or world.done:
            metrics = _metrics(world, distance, time.perf_counter() - wall_start)
            record.write_metrics(metrics)
        if world.done:
            break
    metrics = _metrics(world, distance, time.perf_counter() - wall_start)
    record.write_metrics(metrics)
    metrics["terminated"] = bool(result.terminated) if result else False
    metrics["truncated"] = bool(result.truncated) if result else False
    metrics["controller"] = controller
    return metrics


def _metrics(world, distance: np.ndarray, wall_s: float) -> dict:
    ticks = max(world.profile["ticks"], 1)
    delivered = world.delivered
    return {
        "tick": world.tick,
        "sim_time_s": round(world.time_s, 6),
        "wall_time_s": round(wall_s, 4),
        "real_time_factor": round(world.time_s / wall_s, 2) if wall_s > 0 else None,
        "boxes_delivered": int(delivered.sum()),
        "delivered_boxes": [c for c, d in zip(world.box_colours, delivered, strict=True) if d],
        "distance_m_per_robot": [round(float(d), 4) for d in distance],
        "mean_distance_m": round(float(distance.mean()), 4),
        "world_ms_per_tick": {k: round(world.profile[k] / ticks * 1e3, 4) for k in ("physics", "lidar", "sensors",
                                                                                   "task")},
    }


def _print_summary(s: dict) -> None:
    ms = s["world_ms_per_tick"]
    print(f"zenfleet sim: {s['tick']} control steps ({s['sim_time_s']:.1f} s simulated) in {s['wall_time_s']:.2f} s "
          f"wall, {s['real_time_factor']}x real time, controller {s['controller']}")
    print(f"  boxes delivered: {s['boxes_delivered']} {s['delivered_boxes']}")
    print(f"  mean distance driven per robot: {s['mean_distance_m']:.2f} m")
    print(f"  world cost per step: physics {ms['physics']:.2f} ms, lidar {ms['lidar']:.2f} ms, "
          f"other sensors {ms['sensors']:.2f} ms, task {ms['task']:.2f} ms")
    print(f"  run folder: {s['run_dir']}")


if __name__ == "__main__":
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    raise SystemExit(main())
