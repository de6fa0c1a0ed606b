"""Training speed: env and agent steps/s of PPO (rollouts of B = 16 twin fleets plus updates) at H = 128, and
the cost of an update for H = 32 ... 4096; then the same training with K rollout workers as Ray actors (`--cluster`,
default a private local Ray; each worker one torch and MuJoCo thread, its n_envs / K fleets) beside K workers
in this process (the same weights, one after the other). Prints one JSON object (the keys in KEYS).
Usage: python bench/train_throughput.py [--updates 8] [--hidden-max 4096] [--workers 2] [--cluster local] [--quick]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from zenfleet.cluster import RayCollectors, connect  # noqa: E402
from zenfleet.config import load_config  # noqa: E402
from zenfleet.policy.network import init_policy, n_parameters  # noqa: E402
from zenfleet.training.imitation import clone, collect_demonstrations  # noqa: E402
from zenfleet.training.ppo import (  # noqa: E402
    Batch,
    condition_seed,
    init_critic,
    make_optimizer,
    state_dim,
    update,
)
from zenfleet.training.rollout import Collectors, worker_rng  # noqa: E402

KEYS = ("machine", "torch", "n_envs", "n_robots", "env_steps_per_s_h128", "agent_steps_per_s_h128", "h128",
        "target_env_steps_per_s_h128", "hours_for_2e6_env_steps_h128", "update_cost", "workers", "cluster",
        "workers_in_process_h128", "workers_on_cluster_h128", "cluster_speedup_over_local_trainer",
        "bc_demo_samples_per_s", "bc_samples_per_s", "bc", "condition_wall_s_projected_max")
# --quick: one small update (4 fleets x 10 steps, 2 epochs) and H = 32, 64 only, in seconds (bench/smoke.py).
QUICK = {"updates": 1, "hidden_max": 64, "envs": 4, "rollout_steps": 10, "epochs": 2, "bc_episodes": 2,
         "bc_steps": 20}
PPO_STEPS_PER_CONDITION = 200_000  # issue 16's budget per paper condition after cloning


def training_rate(hidden: int, updates: int, *extra: str, on_cluster: bool = False) -> dict:
    """PPO as the trainer runs it: train.workers Collectors (in this process, or as Ray actors) and updates."""
    cfg = load_config(None, [f"policy.hidden={hidden}", *extra])
    tc = cfg.train
    torch.set_num_threads(tc.threads)
    seed = condition_seed(tc.master_seed, cfg.topology.name, hidden)
    policy = init_policy(hidden, seed)
    critic = init_critic(state_dim(cfg.world.n_robots, 81), tc.critic_hidden, seed + 1)
    opt = make_optimizer(policy, critic, tc)
    rng = np.random.default_rng(seed)
    rngs = [worker_rng(seed, k) for k in range(tc.workers)]
    collector = (RayCollectors if on_cluster else Collectors)(cfg, policy, critic, rngs)
    collector.rng_states()  # on a cluster: waits for the actors to start (their fleets built), as here
    collect_s = update_s = 0.0
    for _ in range(updates):
        t0 = time.perf_counter()
        batch, _ = collector.collect(tc.rollout_steps)
        t1 = time.perf_counter()
        update(policy, critic, opt, batch, tc, rng)
        collect_s += t1 - t0
        update_s += time.perf_counter() - t1
    env_steps = updates * tc.rollout_steps * tc.n_envs
    return {"env_steps": env_steps, "collect_s": round(collect_s, 2), "update_s": round(update_s, 2),
            "env_steps_per_s": round(env_steps / (collect_s + update_s), 1),
            "env_steps_per_s_collect_only": round(env_steps / collect_s, 1),
            "agent_steps_per_s": round(env_steps * cfg.world.n_robots / (collect_s + update_s), 1)}


def cloning_rate(episodes: int, steps: int, *extra: str) -> dict:
    """Behaviour cloning's two halves at H = 128: demonstrations of the baseline (robot steps per second of
    train.n_envs fleets) and the cross-entropy fit (robot steps per second per epoch), then what the default
    train.bc_episodes and at most train.bc_epochs passes take at those rates (early stopping, train.bc_patience,
    usually ends the fit sooner: a training run's bc.json has the passes it took)."""
    cfg = load_config(None, ["policy.hidden=128", f"train.episode_steps={steps}", *extra])
    torch.set_num_threads(cfg.train.threads)
    demos = collect_demonstrations(cfg, episodes, np.random.default_rng(0))
    policy = init_policy(128, 0)
    t0 = time.perf_counter()
    clone(policy, demos, load_config(None, ["train.bc_epochs=2"]), np.random.default_rng(1))
    fit_rate = 2 * len(demos.actions) / (time.perf_counter() - t0)
    full = load_config(None, extra).train
    samples = full.bc_episodes * load_config(None).world.episode_steps * cfg.world.n_robots
    return {"episodes": episodes, "episode_steps": steps, "samples": len(demos.actions),
            "demo_samples_per_s": round(demos.samples_per_s, 1), "bc_samples_per_s": round(fit_rate, 1),
            "default_bc_passes_max": full.bc_epochs,
            "default_bc_s_max": round(samples / demos.samples_per_s + full.bc_epochs * samples / fit_rate, 1)}


def update_cost(hidden: int, minibatches: int) -> dict:
    """Time of PPO minibatches (25 fleet steps x 10 robots, policy + 910-512-512-1 critic, Adam) at width H,
    and of a whole update (10 epochs over a 16 x 50 rollout) extrapolated from them."""
    cfg = load_config(None, ["train.epochs=1", "train.target_kl=0"]).train  # compute cost: every minibatch
    torch.set_num_threads(cfg.threads)
    n, per_mb = 10, cfg.minibatch // 10
    m = per_mb * minibatches
    rng = np.random.default_rng(0)
    batch = Batch(rng.normal(size=(m, n, 81)).astype(np.float32), rng.integers(0, 5, (m, n)),
                  np.full((m, n), -1.6, np.float32), np.ones((m, n), bool),
                  rng.normal(size=(m, state_dim(n, 81))).astype(np.float32), rng.normal(size=m).astype(np.float32),
                  rng.normal(size=m).astype(np.float32))
    policy, critic = init_policy(hidden, 0), init_critic(state_dim(n, 81), cfg.critic_hidden, 1)
    opt = make_optimizer(policy, critic, cfg)
    update(policy, critic, opt, Batch(*(getattr(batch, f)[:per_mb] for f in Batch.__dataclass_fields__)), cfg, rng)
    t0 = time.perf_counter()
    stats = update(policy, critic, opt, batch, cfg, rng)
    per = (time.perf_counter() - t0) / stats["minibatches"]
    full = load_config(None).train
    per_update = math.ceil(full.rollout_steps * full.n_envs / per_mb) * full.epochs
    return {"params": n_parameters(hidden), "ms_per_minibatch": round(per * 1e3, 2),
            "s_per_update": round(per * per_update, 2), "minibatches_measured": stats["minibatches"]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--updates", type=int, default=8, help="collect + update rounds (a few in, the cost of an "
                        "update settles: it grew over the first rounds while Adam's moments went subnormal)")
    parser.add_argument("--hidden-max", type=int, default=4096)
    parser.add_argument("--envs", type=int, help="fleets per rollout (default: train.n_envs)")
    parser.add_argument("--rollout-steps", type=int, help="steps per fleet between updates (default: train's)")
    parser.add_argument("--epochs", type=int, help="epochs per update in the rate (default: train.epochs)")
    parser.add_argument("--workers", type=int, default=2, help="rollout workers for the cluster comparison")
    parser.add_argument("--cluster", default="local", help="Ray address for the workers (default: local)")
    parser.add_argument("--bc-episodes", type=int, default=4, help="baseline episodes timed for cloning")
    parser.add_argument("--bc-steps", type=int, default=1500, help="their length in control steps")
    parser.add_argument("--quick", action="store_true", help="one small update: the same keys in seconds")
    args = parser.parse_args()
    if args.quick:  # defaults only: explicit flags still win
        parser.set_defaults(**QUICK)
        args = parser.parse_args()
    extra = [f"train.{key}={value}" for key, value in (("n_envs", args.envs), ("rollout_steps", args.rollout_steps),
                                                       ("epochs", args.epochs)) if value is not None]
    cfg = load_config(None, extra)
    rate = training_rate(128, args.updates, *extra)
    result = {"machine": f"{platform.machine()}, {os.cpu_count()} cpus", "torch": torch.__version__,
              "n_envs": cfg.train.n_envs, "n_robots": cfg.world.n_robots,
              "env_steps_per_s_h128": rate["env_steps_per_s"], "agent_steps_per_s_h128": rate["agent_steps_per_s"],
              "h128": rate,
              "target_env_steps_per_s_h128": 400,
              "hours_for_2e6_env_steps_h128": round(2e6 / rate["env_steps_per_s"] / 3600, 2)}
    costs = {}
    hidden = 32
    while hidden <= args.hidden_max:
        costs[str(hidden)] = update_cost(hidden, 8 if hidden <= 1024 else 2)
        hidden *= 2
    result["update_cost"] = costs
    # K workers of one thread each: on a 2-core machine as many threads as the local trainer's 2
    workers = [*extra, f"train.workers={args.workers}", "train.threads=1"]
    result["workers"], result["cluster"] = args.workers, args.cluster
    result["workers_in_process_h128"] = training_rate(128, args.updates, *workers)
    with connect(args.cluster):
        result["workers_on_cluster_h128"] = training_rate(128, args.updates, *workers, on_cluster=True)
    result["cluster_speedup_over_local_trainer"] = round(
        result["workers_on_cluster_h128"]["env_steps_per_s"] / rate["env_steps_per_s"], 3)
    bc = cloning_rate(args.bc_episodes, args.bc_steps, *extra)
    result["bc"] = bc
    result["bc_demo_samples_per_s"], result["bc_samples_per_s"] = bc["demo_samples_per_s"], bc["bc_samples_per_s"]
    # one paper condition end to end, from the measured rates: cloning at its defaults (every pass the cap
    # allows: an upper bound), then PPO's budget (evaluations not included: 3 full episodes at 0, every
    # 100 000 steps and at the end)
    result["condition_wall_s_projected_max"] = round(bc["default_bc_s_max"]
                                                     + PPO_STEPS_PER_CONDITION / rate["env_steps_per_s"])
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
