"""World cost per control step (physics, LiDAR, other sensors) at N = 10 and 50, episodes/s, and box pushing.

Prints one JSON object (the keys in KEYS). Usage: python bench/world_step.py [--ticks 1500] [--repeats 3] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import mujoco  # noqa: E402  # the LiDAR alternatives below call MuJoCo directly, for comparison only
import numpy as np  # noqa: E402

from zenfleet.config import load_config  # noqa: E402
from zenfleet.robot_agent.controllers import N_UNIFORMS, robot_rng  # noqa: E402
from zenfleet.robot_agent.wanderer import wander_actions  # noqa: E402
from zenfleet.robot_io.actions import Action  # noqa: E402
from zenfleet.world_server.mjcf import GROUP_SOLID  # noqa: E402
from zenfleet.world_server.world import PHASES, World  # noqa: E402

KEYS = ("machine", "ticks_n10", "world_ms_per_tick_n10", "physics_ms_per_tick_n10", "lidar_ms_per_tick_n10",
        "other_sensors_ms_per_tick_n10", "task_ms_per_tick_n10", "world_ms_per_tick_n50", "physics_ms_per_tick_n50",
        "lidar_ms_per_tick_n50", "other_sensors_ms_per_tick_n50", "episodes_per_s_n10", "episodes_per_s_n50",
        "world_ms_per_tick_n10_sim_dt_10ms", "target_world_ms_per_tick_n10", "lidar_methods_n10",
        "box_push_speed_mps_one_robot", "box_push_speed_mps_two_robots")
# --quick: the same figures from a few ticks, in seconds (bench/smoke.py runs it).
QUICK = {"ticks": 60, "ticks_n50": 20, "repeats": 1, "lidar_rounds": 2}
EPISODE_STEPS = 1500


def episode_cost(n_robots: int, ticks: int, seed: int, overrides: tuple[str, ...] = ()) -> dict:
    """Drive a wandering fleet for `ticks` control steps; world.step time split into its phases."""
    cfg = load_config(None, [f"world.n_robots={n_robots}", f"world.episode_steps={ticks}", *overrides]).world
    world = World(cfg)
    frame = world.reset(seed)
    # The robots' own streams, drawn as the twin's runner draws them.
    rngs = [robot_rng(seed, i) for i in range(n_robots)]
    step_s = 0.0
    for _ in range(ticks):
        actions = wander_actions(frame.lidar_m, np.stack([r.random(N_UNIFORMS) for r in rngs]))
        t0 = time.perf_counter()
        result = world.step(actions)
        step_s += time.perf_counter() - t0
        frame = result.sensors
        if world.done:
            break
    n = world.profile["ticks"]
    out = {f"{p}_ms": world.profile[p] / n * 1e3 for p in PHASES}
    out["world_ms"] = step_s / n * 1e3
    return out


def best_of(repeats: int, fn, *args) -> dict:
    """Per key, the minimum over repeats: the least disturbed figure on a shared machine."""
    runs = [fn(*args) for _ in range(repeats)]
    return {k: min(r[k] for r in runs) for k in runs[0]}


def lidar_methods(rounds: int = 8, ticks: int = 40) -> dict:
    """LiDAR for 10 robots x 360 beams (+ 4 line-of-sight rays): the kernel the World uses
    (zenfleet.world_server.raycast), against MuJoCo's batched ray call, one mj_multiRay per robot and mj_ray per
    beam. Rounds alternate; the best round counts."""
    cfg = load_config(None, ["world.n_robots=10"]).world
    world = World(cfg)
    world.reset(0)
    inner = world._batch
    m = world.model
    d = inner.batch.get_data(0)
    mujoco.mj_forward(m, d)
    poses = world.robot_poses()
    box_xy = world.box_poses()[:, :2]
    groups = np.zeros(6, dtype=np.uint8)
    groups[GROUP_SOLID] = 1
    bodies = inner._robot_body
    beams = np.arange(360) * 2 * np.pi / 360
    dist = np.zeros(364)
    geom = np.zeros(364, np.int32)
    geomid = np.zeros(1, np.int32)
    exclude = np.repeat(bodies, 364)[None]

    def kernel():
        inner._cast(poses[None], box_xy[None])

    def batch_ray():  # what the World used before its own kernel: one batched MuJoCo ray call
        a = beams + poses[:, 2:3]
        to_box = box_xy[None] - poses[:, None, :2]
        vec = np.zeros((10, 364, 3))
        vec[:, :360, 0], vec[:, :360, 1] = np.cos(a), np.sin(a)
        vec[:, 360:, :2] = to_box / np.linalg.norm(to_box, axis=-1, keepdims=True)
        pnt = np.full((10, 364, 3), cfg.lidar.height_m)
        pnt[..., :2] = poses[:, None, :2]
        inner.batch.ray(pnt.reshape(1, -1, 3), vec.reshape(1, -1, 3), geomgroup=groups, bodyexclude=exclude)

    def multiray():
        for i in range(10):
            a = beams + poses[i, 2]
            to_box = box_xy - poses[i, :2]
            to_box /= np.linalg.norm(to_box, axis=1, keepdims=True)
            vec = np.zeros((364, 3))
            vec[:360, 0], vec[:360, 1], vec[360:, :2] = np.cos(a), np.sin(a), to_box
            pnt = np.array([poses[i, 0], poses[i, 1], cfg.lidar.height_m])
            mujoco.mj_multiRay(m, d, pnt, vec.ravel(), groups, 1, int(bodies[i]), geom, dist, None, 364, 8.0)

    def ray_loop():
        for i in range(10):
            pnt = np.array([poses[i, 0], poses[i, 1], cfg.lidar.height_m])
            for a in beams + poses[i, 2]:
                mujoco.mj_ray(m, d, pnt, np.array([np.cos(a), np.sin(a), 0.0]), groups, 1, int(bodies[i]), geomid)

    methods = {"kernel_used_ms": (kernel, ticks), "mujoco_batch_ray_ms": (batch_ray, ticks),
               "multiray_per_robot_ms": (multiray, ticks),
               "mj_ray_loop_ms": (ray_loop, max(1, ticks // 10))}
    best = {name: float("inf") for name in methods}
    for _ in range(rounds):
        for name, (fn, n) in methods.items():
            t0 = time.perf_counter()
            for _ in range(n):
                fn()
            best[name] = min(best[name], (time.perf_counter() - t0) / n * 1e3)
    return best


def push_speeds(steps: int = 30) -> dict:
    """Box travel in 6 s pushed by one robot and by two side by side (1.5 kg box, floor friction 0.5)."""
    out = {}
    for n in (1, 2):
        cfg = load_config(None, ["world.n_robots=2"]).world
        world = World(cfg)
        behind = -1.5 - cfg.box.size_m / 2 - cfg.robot.radius_m - 0.002
        poses = np.array([[-4.0, -4.7, 0.0], [-3.5, -4.7, 0.0]])
        poses[:n] = [(behind, 0.0, 0.0)] if n == 1 else [(behind, -0.11, 0.0), (behind, 0.11, 0.0)]
        boxes = np.array([[-1.5, 0.0, 0.0], [3.0, 4.5, 0], [2.0, 4.5, 0], [1.0, 4.5, 0]])
        world.reset(0, robot_poses=poses, box_poses=boxes)
        acts = [Action.FORWARD if i < n else Action.STOP for i in range(2)]
        for _ in range(5):  # first second: contact and acceleration
            world.step(acts)
        x1 = world.box_poses()[0, 0]
        for _ in range(steps - 5):
            world.step(acts)
        out[f"box_push_speed_mps_{'one' if n == 1 else 'two'}_robot{'s' if n == 2 else ''}"] = (
            (world.box_poses()[0, 0] - x1) / ((steps - 5) * cfg.ctrl_dt_s))
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--ticks", type=int, default=1500)
    parser.add_argument("--ticks-n50", type=int, help="ticks at N = 50 (default: a third of --ticks, at least 300)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--lidar-rounds", type=int, default=8)
    parser.add_argument("--quick", action="store_true", help="a few ticks: the same keys in seconds")
    args = parser.parse_args()
    if args.quick:  # defaults only: explicit flags still win
        parser.set_defaults(**QUICK)
        args = parser.parse_args()
    n10 = best_of(args.repeats, episode_cost, 10, args.ticks, 1)
    n50 = best_of(max(1, args.repeats - 1), episode_cost, 50, args.ticks_n50 or max(300, args.ticks // 3), 1)
    n10_10ms = best_of(args.repeats, episode_cost, 10, args.ticks, 1, ("world.sim_dt_s=0.01",))
    result = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cpus, mujoco {mujoco.__version__}",
        "ticks_n10": args.ticks,
        "world_ms_per_tick_n10": n10["world_ms"],
        "physics_ms_per_tick_n10": n10["physics_ms"],
        "lidar_ms_per_tick_n10": n10["lidar_ms"],
        "other_sensors_ms_per_tick_n10": n10["sensors_ms"],
        "task_ms_per_tick_n10": n10["task_ms"],
        "world_ms_per_tick_n50": n50["world_ms"],
        "physics_ms_per_tick_n50": n50["physics_ms"],
        "lidar_ms_per_tick_n50": n50["lidar_ms"],
        "other_sensors_ms_per_tick_n50": n50["sensors_ms"],
        "episodes_per_s_n10": 1e3 / (n10["world_ms"] * EPISODE_STEPS),
        "episodes_per_s_n50": 1e3 / (n50["world_ms"] * EPISODE_STEPS),
        "world_ms_per_tick_n10_sim_dt_10ms": n10_10ms["world_ms"],
        "target_world_ms_per_tick_n10": 4.0,
        "lidar_methods_n10": lidar_methods(args.lidar_rounds),
        **push_speeds(),
    }
    result = {k: round(v, 4) if isinstance(v, float) else v for k, v in result.items()}
    result["lidar_methods_n10"] = {k: round(v, 4) for k, v in result["lidar_methods_n10"].items()}
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
