"""In-process twin speed: a 10-robot 1500-step episode with the baseline and with an H=128 network, the same
episode's world alone (physics and sensors replaying its actions) and its robots' core per tick, batched env
steps/s (B = 16, H = 128, inference included), and the baseline's delivery rate over seeds.

Prints one JSON object (the keys in KEYS). Usage: python bench/episode_inprocess.py [--seeds 5] [--batch-steps 60]
[--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from zenfleet.config import load_config  # noqa: E402
from zenfleet.policy.checkpoint import PolicyMeta, torch_weights  # noqa: E402
from zenfleet.policy.network import init_policy  # noqa: E402
from zenfleet.policy.runtime import NumpyPolicy, sample_actions  # noqa: E402
from zenfleet.robot_agent.controllers import N_UNIFORMS, make_controller, robot_rng  # noqa: E402
from zenfleet.twin.fleet_batch import FleetBatch  # noqa: E402
from zenfleet.twin.fleet_env import FleetEnv  # noqa: E402
from zenfleet.twin.runner import run_episode  # noqa: E402
from zenfleet.world_server.world_batch import WorldBatch  # noqa: E402

KEYS = ("machine", "episode_steps", "episode_s_baseline", "episode_s_baseline_per_seed", "episode_s_h128",
        "episode_s_h128_sim_dt_10ms", "target_episode_s", "n_envs", "batched_env_steps_per_s",
        "batched_env_steps_per_s_sim_dt_10ms", "target_batched_env_steps_per_s", "baseline_boxes_delivered_per_seed",
        "baseline_seeds_delivering_at_least_one", "baseline_mean_boxes", "baseline_map_accuracy_pct",
        "h128_world_ms_per_tick", "h128_controller_ms_per_tick", "baseline_controller_ms_per_tick",
        "world_only_episode_s", "episode_over_world_only", "target_episode_over_world_only",
        "robot_core_ms_per_tick_n10", "target_robot_core_ms_per_tick_n10")
# --quick: short episodes and few batched steps, in seconds (bench/smoke.py runs it); delivery figures from a
# 100-step episode say little, the timings are still per-step honest.
QUICK = {"seeds": 2, "episode_steps": 100, "batch_steps": 5, "envs": 4}
EPISODE_STEPS = 1500


def episode(kind: str, seed: int, steps: int, *extra: str) -> dict:
    """One episode of `steps`; the wall time is scaled to 1500 steps (a full episode, or one whose boxes were all
    delivered earlier)."""
    cfg = load_config(None, [f"policy.kind={kind}", f"seed={seed}", f"world.episode_steps={steps}", *extra])
    m = run_episode(cfg)
    return {"ticks": m["tick"], "wall_s": m["wall_time_s"], "episode_s": m["wall_time_s"] * EPISODE_STEPS / m["tick"],
            "transport": m["transport"], "map_accuracy": m["map_accuracy"], "world_ms_per_tick": m["world_ms_per_tick"],
            "controller_ms_per_tick": m["controller_ms_per_tick"]}


def world_only(seed: int, steps: int) -> dict:
    """The baseline episode of `seed` played once for its actions (and its robots' core time per tick), then its
    world alone (physics, LiDAR, sensors, task rules) replaying them: what the robots add on top of the world."""
    cfg = load_config(None, ["policy.kind=baseline", f"seed={seed}", f"world.episode_steps={steps}"])
    env = FleetEnv(cfg)
    env.reset(seed)
    controller = make_controller(cfg, env.n)
    rngs = [robot_rng(seed, i) for i in range(env.n)]
    actions = []
    for _ in range(steps):
        d = controller.decide(env.brains.view(), env.obs, np.stack([r.random(N_UNIFORMS) for r in rngs]))
        actions.append(np.where(env.alive, d.actions, 3))
        env.step_arrays(d.actions, d.intents, d.forget)
        if env.world.done:
            break
    profile = env.core.profile
    world = WorldBatch(cfg.world, 1)
    world.reset([seed])
    t0 = time.perf_counter()
    for a in actions:
        world.step(a[None])
    wall = time.perf_counter() - t0
    return {"world_only_episode_s": wall * EPISODE_STEPS / len(actions),
            "robot_core_ms_per_tick": profile["robot_core_s"] / env.world.profile["ticks"] * 1e3}


def batched_steps_per_s(n_envs: int, hidden: int, steps: int, n_threads: int, *extra: str) -> float:
    cfg = load_config(None, [f"policy.hidden={hidden}", *extra])
    batch = FleetBatch(cfg, n_envs=n_envs, n_threads=n_threads)
    policy = NumpyPolicy(torch_weights(init_policy(hidden, 0)), PolicyMeta(hidden=hidden, obs_layout_version=1))
    obs = batch.reset(list(range(n_envs)))
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    for _ in range(steps):
        logits = policy.logits(obs.reshape(-1, obs.shape[-1]))
        actions = sample_actions(logits, rng.random(len(logits))).reshape(n_envs, -1)
        obs = batch.step(actions).obs
    return n_envs * steps / (time.perf_counter() - t0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, default=5, help="baseline episodes for the delivery rate")
    parser.add_argument("--episode-steps", type=int, default=EPISODE_STEPS)
    parser.add_argument("--batch-steps", type=int, default=60)
    parser.add_argument("--envs", type=int, default=16, help="fleets stepped as one batch")
    parser.add_argument("--quick", action="store_true", help="short episodes: the same keys in seconds")
    args = parser.parse_args()
    if args.quick:  # defaults only: explicit flags still win
        parser.set_defaults(**QUICK)
        args = parser.parse_args()
    runs = [episode("baseline", s, args.episode_steps) for s in range(args.seeds)]
    bare = world_only(0, args.episode_steps)
    h128 = episode("network", 0, args.episode_steps, "policy.hidden=128")
    h128_10ms = episode("network", 0, args.episode_steps, "policy.hidden=128", "world.sim_dt_s=0.01")
    batched = batched_steps_per_s(args.envs, 128, args.batch_steps, 2)
    batched_10ms = batched_steps_per_s(args.envs, 128, args.batch_steps, 2, "world.sim_dt_s=0.01")
    delivered = [r["transport"] for r in runs]
    result = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cpus",
        "episode_steps": args.episode_steps,
        "episode_s_baseline": round(float(np.median([r["episode_s"] for r in runs])), 3),
        "episode_s_baseline_per_seed": [round(r["episode_s"], 3) for r in runs],
        "episode_s_h128": round(h128["episode_s"], 3),
        "episode_s_h128_sim_dt_10ms": round(h128_10ms["episode_s"], 3),
        "target_episode_s": 6.0,
        "n_envs": args.envs,
        "batched_env_steps_per_s": round(batched, 1),
        "batched_env_steps_per_s_sim_dt_10ms": round(batched_10ms, 1),
        "target_batched_env_steps_per_s": 600,
        "baseline_boxes_delivered_per_seed": delivered,
        "baseline_seeds_delivering_at_least_one": f"{sum(d >= 1 for d in delivered)}/{len(delivered)}",
        "baseline_mean_boxes": round(float(np.mean(delivered)), 2),
        "baseline_map_accuracy_pct": [round(r["map_accuracy"], 2) for r in runs],
        "h128_world_ms_per_tick": h128["world_ms_per_tick"],
        "h128_controller_ms_per_tick": h128["controller_ms_per_tick"],
        "baseline_controller_ms_per_tick": round(float(np.median([r["controller_ms_per_tick"] for r in runs])), 3),
        "world_only_episode_s": round(bare["world_only_episode_s"], 3),
        "episode_over_world_only": round(runs[0]["episode_s"] / bare["world_only_episode_s"], 3),  # seed 0's
        "target_episode_over_world_only": 1.5,
        "robot_core_ms_per_tick_n10": round(bare["robot_core_ms_per_tick"], 4),
        "target_robot_core_ms_per_tick_n10": 0.8,
    }
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
