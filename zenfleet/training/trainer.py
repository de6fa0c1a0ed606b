"""The training loop around ppo.update: rollouts, schedule, evaluation, logs, checkpoints and resume."""

from __future__ import annotations

import csv
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from zenfleet.config import config_to_dict
from zenfleet.config.schema import Config
from zenfleet.policy.checkpoint import PolicyMeta, load_checkpoint, save_checkpoint, torch_weights
from zenfleet.policy.network import PolicyNet, init_policy
from zenfleet.policy.runtime import NumpyPolicy
from zenfleet.robot_io.observation_spec import OBS_DIM
from zenfleet.run_record import RunRecord
from zenfleet.training.evaluate import SUMMARY, evaluate, summarise
from zenfleet.training.imitation import action_shares, best_fit, clone, collect_demonstrations
from zenfleet.training.ppo import condition_seed, init_critic, lr_factor, make_optimizer, state_dim, update
from zenfleet.training.rollout import Collectors, worker_rng

POLICY = "policy.npz"  # the latest checkpoint: `zenfleet sim/run --policy RUN/policy.npz`
STATE = "train_state.pt"  # everything resume needs
BC_POLICY = "policy_bc.npz"  # train.init = "bc": the cloned policy PPO starts from
BC_CSV = "bc.csv"
BC_SUMMARY = "bc.json"
BC_ROUND = "policy_bc_round{}.npz"  # the clone that acted in DAgger round k (kept: a resume replays the rounds)
BC_COLUMNS = ("round", "epoch", "loss", "accuracy", "holdout_loss", "holdout_accuracy", "samples_per_s", "best")
TRAIN_CSV = "train.csv"
EVAL_CSV = "eval.csv"
TRAIN_COLUMNS = ("update", "env_steps", "agent_steps", "episodes", "wall_s", "env_steps_per_s", "collect_s",
                 "update_s", "policy_lr", "policy_loss", "value_loss", "entropy", "approx_kl", "clipfrac",
                 "epochs_done", "kl_stop", "bc_loss",
                 "explained_variance", "reward_mean", "reward_transport", "reward_map", "reward_energy",
                 "live_agents", "episode_return", "episode_score")
EVAL_COLUMNS = ("env_steps", "seed", "transport", "map_accuracy", "energy_j", "score", "messages_delivered")


class Trainer:
    """One condition (topology, hidden width) trained with ppo.update on batched twin fleets.

    Seeds: the condition seed derives from train.master_seed and the condition; the policy, the critic, the
    training episodes and the minibatch order each take their own stream of it. Evaluation plays the fixed
    train.eval_seeds (disjoint from training's random episode seeds) at env step 0, every
    train.eval_every_steps and at the end."""

    def __init__(self, cfg: Config, record: RunRecord, recorder=None, progress: bool = True, cluster: bool = False):
        """`cluster`: the rollout workers are Ray actors (this process a driver of zenfleet.cluster.connect)."""
        self.cfg, self.tc, self.record, self.recorder, self.show = cfg, cfg.train, record, recorder, progress
        self.seed = condition_seed(self.tc.master_seed, cfg.topology.name, cfg.policy.hidden)
        torch.manual_seed(self.seed)
        torch.set_num_threads(self.tc.threads)
        self.policy = self._initial_policy()
        n = cfg.world.n_robots
        self.critic = init_critic(state_dim(n, OBS_DIM), self.tc.critic_hidden, self.seed + 1)
        self.opt = make_optimizer(self.policy, self.critic, self.tc)
        self.steps_per_update = self.tc.rollout_steps * self.tc.n_envs
        self.n_updates = math.ceil(self.tc.steps / self.steps_per_update)
        self.update_idx = self.env_steps = self.episodes = 0
        self.wall_s = 0.0
        self.rng = np.random.default_rng([self.seed, 1])  # minibatch order
        # training episodes and action sampling: a stream per rollout worker
        self.env_rngs = [worker_rng(self.seed, k) for k in range(self.tc.workers)]
        self.curve: list[dict] = []  # evaluation summaries
        self.demos = None  # train.init = "bc": the baseline's demonstrations, once collected
        self.path = Path(record.path)
        if (self.path / STATE).is_file():
            self._load_state()
        if cluster:
            from zenfleet.cluster import RayCollectors

            self.collector = RayCollectors(cfg, self.policy, self.critic, self.env_rngs)
        else:
            self.collector = Collectors(cfg, self.policy, self.critic, self.env_rngs)

    def _initial_policy(self) -> PolicyNet:
        """Fresh weights of the condition seed, or (fine-tuning) the checkpoint in policy.path."""
        if not self.cfg.policy.path:
            return init_policy(self.cfg.policy.hidden, self.seed)
        state, meta = _checkpoint_state(self.cfg.policy.path, self.cfg.policy.target_box)
        net = PolicyNet(meta.hidden)
        net.load_state_dict(state)
        return net

    # --- the loop --------------------------------------------------------------------------------------

    def train(self) -> dict:
        if self.update_idx == 0 and not self.curve:
            if self.tc.init == "bc":
                self._clone()
            self._evaluate()  # env step 0: the policy PPO starts from (the clone, with init = "bc")
        while self.update_idx < self.n_updates:
            t0 = time.perf_counter()
            self.policy.eval()
            batch, info = self.collector.collect(self.tc.rollout_steps)
            t1 = time.perf_counter()
            self.policy.train()
            stats = update(self.policy, self.critic, self.opt, batch, self.tc, self.rng, self._policy_lr,
                           self._anchor())
            t2 = time.perf_counter()
            before = self.env_steps
            self.update_idx += 1
            self.env_steps += self.steps_per_update
            self.episodes += len(self.collector.episodes)
            self.wall_s += t2 - t0
            self._log_update(info, stats, t1 - t0, t2 - t1)
            every = self.tc.eval_every_steps
            if every and self.env_steps // every > before // every and self.update_idx < self.n_updates:
                self._evaluate()
            ck = self.tc.checkpoint_every_steps
            if ck and self.env_steps // ck > before // ck:
                self.save()
        if not self.curve or self.curve[-1]["env_steps"] != self.env_steps:
            self._evaluate()
        self.save()
        if self.show:
            print(file=sys.stderr)
        return {"env_steps": self.env_steps, "updates": self.update_idx, "episodes": self.episodes,
                "wall_s": round(self.wall_s, 2), "condition_seed": self.seed, "final_eval": self.curve[-1],
                "policy": str(self.path / POLICY)}

    def _clone(self) -> None:
        """Behaviour cloning before PPO: the baseline's demonstrations on this topology, a cross-entropy fit,
        saved as policy_bc.npz with bc.csv (per epoch) and bc.json (summary). A run stopped after it reloads
        policy_bc.npz rather than cloning again (the same bits: its streams derive from the condition seed)."""
        if (self.path / BC_POLICY).is_file():
            self.policy.load_state_dict(_checkpoint_state(self.path / BC_POLICY, self.cfg.policy.target_box)[0])
            return
        (self.path / BC_CSV).unlink(missing_ok=True)
        demos, rounds, fit, fit_s, fitted = None, [], [], 0.0, 0
        for k in range(self.tc.dagger_rounds + 1):
            if k:  # the clone so far acts, kept so that a resume can replay this round
                weights, meta = torch_weights(self.policy), PolicyMeta.of(self.cfg.policy)
                _atomic(self.path / BC_ROUND.format(k), lambda p, w=weights, m=meta: save_checkpoint(p, w, m))
            new = self._round(k)
            demos = new if demos is None else demos + new
            rounds.append({"round": k, "actor": "clone" if k else "baseline", "episodes": len(new.boxes),
                           "samples": len(new.actions), "boxes_mean": float(new.boxes.mean()),
                           "collect_s": round(new.collect_s, 2)})
            t0 = time.perf_counter()
            minibatch_order = np.random.default_rng([self.seed, 4] if k == 0 else [self.seed, 4, k])
            fit = [{"round": k, **r} for r in clone(self.policy, demos, self.cfg, minibatch_order)]
            fit_s += time.perf_counter() - t0
            fitted += len(demos.actions) * len(fit)
            self._append(BC_CSV, BC_COLUMNS, fit)
        self.demos = demos
        summary = {"episodes": len(demos.boxes), "samples": len(demos.actions),
                   "baseline_boxes_mean": rounds[0]["boxes_mean"], "action_shares": action_shares(demos.actions),
                   "rounds": rounds, "collect_s": round(demos.collect_s, 2),
                   "demo_samples_per_s": round(demos.samples_per_s, 1), "fit_s": round(fit_s, 2),
                   "bc_samples_per_s": round(fitted / max(fit_s, 1e-9), 1),
                   "epochs_done": len(fit), "best_epoch": best_fit(fit)["epoch"],
                   **{k: best_fit(fit)[k] for k in ("loss", "accuracy", "holdout_loss", "holdout_accuracy")}}
        self.wall_s += demos.collect_s + fit_s
        _atomic(self.path / BC_SUMMARY, lambda p: Path(p).write_text(json.dumps(summary, indent=2) + "\n"))
        meta = PolicyMeta.of(self.cfg.policy, topology=self.cfg.topology.name, training_seed=self.seed,
                          extra={"env_steps": 0, "run_id": self.record.run_id, "bc": summary})
        _atomic(self.path / BC_POLICY, lambda p: save_checkpoint(p, torch_weights(self.policy), meta))
        self.record.event("behaviour_cloned", 0, **summary)
        if self.show:
            print(f"behaviour cloning: {summary['samples']:,} baseline robot steps ({summary['episodes']} episodes, "
                  f"{summary['baseline_boxes_mean']:.2f} boxes each) in {summary['collect_s']:.0f} s, fitted in "
                  f"{summary['fit_s']:.0f} s ({summary['epochs_done']} passes, kept pass {summary['best_epoch']}): "
                  f"accuracy {summary['accuracy']:.3f}, held out {summary['holdout_accuracy']}", file=sys.stderr)

    def _round(self, k: int):
        """Demonstration round k: the baseline's own episodes (k = 0) or a DAgger round with the clone kept for
        it acting, each round's episodes and draws from its own stream of the condition seed."""
        tc = self.tc
        learner = NumpyPolicy.load(self.path / BC_ROUND.format(k)) if k else None
        episodes, first = (tc.bc_episodes, 0) if k == 0 else (tc.dagger_episodes,
                                                              tc.bc_episodes + (k - 1) * tc.dagger_episodes)
        rng = np.random.default_rng([self.seed, 3] if k == 0 else [self.seed, 3, k])
        return collect_demonstrations(self.cfg, episodes, rng, learner, first)

    def _demonstrations(self):
        """Every round's demonstrations of this condition (a resumed run replays them: the same streams, and
        the clones that acted, kept in the run folder)."""
        if self.demos is None:
            for k in range(self.tc.dagger_rounds + 1):
                new = self._round(k)
                self.demos = new if self.demos is None else self.demos + new
        return self.demos

    def _anchor(self) -> tuple | None:
        """The demonstration term of this update's loss (train.bc_coef, decayed per update), if any."""
        if self.tc.init != "bc" or self.tc.bc_coef <= 0:
            return None
        demos = self._demonstrations()
        return (torch.from_numpy(demos.obs), torch.from_numpy(demos.actions),
                self.tc.bc_coef * self.tc.bc_coef_decay ** self.update_idx)

    def _policy_lr(self, share: float) -> float:
        """The policy's rate once `share` of this update's minibatches are done (ppo.lr_factor)."""
        return self.tc.policy_lr * lr_factor(self.update_idx + share, self.n_updates, self.tc.warmup_frac)

    def _log_update(self, info: dict, stats: dict, collect_s: float, update_s: float) -> None:
        episodes = self.collector.episodes
        row = {"update": self.update_idx, "env_steps": self.env_steps,
               "agent_steps": self.env_steps * self.cfg.world.n_robots, "episodes": self.episodes,
               "wall_s": round(self.wall_s, 3),
               "env_steps_per_s": round(self.steps_per_update / (collect_s + update_s), 2),
               "collect_s": round(collect_s, 4), "update_s": round(update_s, 4),
               **stats, **info,
               "episode_return": np.mean([e["return"] for e in episodes]) if episodes else "",
               "episode_score": np.mean([e["score"] for e in episodes]) if episodes else ""}
        self._append(TRAIN_CSV, TRAIN_COLUMNS, [row])
        for e in episodes:
            self.record.event("training_episode", self.update_idx, env_steps=self.env_steps, **e)
        if self.recorder is not None:
            self.recorder.log(self.env_steps, {k: float(v) for k, v in row.items()
                                               if k not in ("update", "env_steps") and v != ""}, "train")
        if self.show:
            self._progress(row)

    def _progress(self, row: dict) -> None:
        done = self.update_idx / self.n_updates
        rate = self.env_steps / max(self.wall_s, 1e-9)
        eta = (self.n_updates - self.update_idx) * self.steps_per_update / max(rate, 1e-9)
        bar = "#" * int(done * 30)
        last = self.curve[-1]["score"] if self.curve else float("nan")
        line = (f"[{bar:<30}] {done * 100:5.1f}% {self.env_steps:,}/{self.n_updates * self.steps_per_update:,} "
                f"env steps {rate:6.1f}/s ETA {_hms(eta)} | reward/step {row['reward_mean']:+.3f} "
                f"entropy {row['entropy']:.2f} kl {row['approx_kl']:.4f} | eval score {last:.1f}")
        end = "\r" if sys.stderr.isatty() else "\n"
        if sys.stderr.isatty() or self.update_idx % 10 == 0 or self.update_idx == self.n_updates:
            print(line, end=end, file=sys.stderr, flush=True)

    def _evaluate(self) -> dict:
        steps = self.tc.eval_episode_steps or self.cfg.world.episode_steps
        results = evaluate(self.cfg, self.numpy_policy(), self.tc.eval_seeds, steps, self.tc.threads)
        rows = [{"env_steps": self.env_steps, "seed": seed, **{k: r[k] for k in SUMMARY},
                 "messages_delivered": r["messages"]["delivered"]} for seed, r in zip(self.tc.eval_seeds, results,
                                                                                      strict=True)]
        self._append(EVAL_CSV, EVAL_COLUMNS, rows)
        summary = {"env_steps": self.env_steps, **summarise(results)}
        self.curve.append(summary)
        self.record.event("evaluation", self.update_idx, **summary)
        self.record.write_metrics({"env_steps": self.env_steps, "updates": self.update_idx,
                                   "episodes": self.episodes, "eval": summary, "curve": self.curve})
        if self.recorder is not None:
            self.recorder.log(self.env_steps, {k: v for k, v in summary.items() if k != "env_steps"}, "eval")
        return summary

    # --- checkpoints -----------------------------------------------------------------------------------

    def numpy_policy(self) -> NumpyPolicy:
        return NumpyPolicy(torch_weights(self.policy), PolicyMeta.of(self.cfg.policy))

    def meta(self) -> PolicyMeta:
        return PolicyMeta.of(self.cfg.policy, topology=self.cfg.topology.name, training_seed=self.seed,
                          extra={"env_steps": self.env_steps, "updates": self.update_idx, "episodes": self.episodes,
                                 "run_id": self.record.run_id, "wall_s": round(self.wall_s, 1),
                                 "config": config_to_dict(self.cfg), "curve": self.curve,
                                 **({"bc": json.loads((self.path / BC_SUMMARY).read_text())}
                                    if (self.path / BC_SUMMARY).is_file() else {})})

    def save(self) -> None:
        """policy.npz (a checkpoint robots load: weights, metadata, resolved config, evaluation curve), a copy
        under checkpoints/, and the resume state; each written to a temporary file and renamed."""
        meta = self.meta()
        _atomic(self.path / POLICY, lambda p: save_checkpoint(p, torch_weights(self.policy), meta))
        (self.path / "checkpoints").mkdir(exist_ok=True)
        _atomic(self.path / "checkpoints" / f"policy_{self.env_steps:09d}.npz",
                lambda p: save_checkpoint(p, torch_weights(self.policy), meta))
        state = {"policy": self.policy.state_dict(), "critic": self.critic.state_dict(),
                 "optimizer": self.opt.state_dict(), "update_idx": self.update_idx, "env_steps": self.env_steps,
                 "episodes": self.episodes, "wall_s": self.wall_s, "curve": self.curve,
                 "rng": self.rng.bit_generator.state, "env_rngs": self.collector.rng_states()}
        _atomic(self.path / STATE, lambda p: torch.save(state, p))
        self.record.event("checkpoint", self.update_idx, env_steps=self.env_steps)

    def _load_state(self) -> None:
        """Continue where the last save left off: weights, optimiser, counters, curves and random streams.
        The fleets start fresh episodes (a rollout in flight is not saved)."""
        state = torch.load(self.path / STATE, weights_only=True)  # plain data: a resume state runs no code
        self.policy.load_state_dict(state["policy"])
        self.critic.load_state_dict(state["critic"])
        self.opt.load_state_dict(state["optimizer"])
        self.update_idx, self.env_steps, self.episodes = state["update_idx"], state["env_steps"], state["episodes"]
        self.wall_s, self.curve = state["wall_s"], state["curve"]
        self.rng.bit_generator.state = state["rng"]
        saved = state["env_rngs"] if "env_rngs" in state else [state["env_rng"]]  # older states: one stream
        if len(saved) != len(self.env_rngs):
            raise ValueError(f"the run was trained with {len(saved)} rollout workers, not {len(self.env_rngs)}")
        for rng, saved_state in zip(self.env_rngs, saved, strict=True):
            rng.bit_generator.state = saved_state
        for name in (TRAIN_CSV, EVAL_CSV):  # rows logged after the saved state are logged again
            _truncate_after(self.path / name, self.env_steps)

    def _append(self, name: str, columns: tuple[str, ...], rows: list[dict]) -> None:
        path = self.path / name
        new = not path.is_file()
        with open(path, "a", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore")
            if new:
                writer.writeheader()
            for row in rows:
                writer.writerow({k: _fmt(v) for k, v in row.items()})


def _checkpoint_state(path, target_box: str | None = None) -> tuple[dict, PolicyMeta]:
    """A checkpoint as a torch state dict, and its metadata."""
    weights, meta = load_checkpoint(path, target_box)
    return {k: torch.from_numpy(v.copy()) for k, v in weights.items()}, meta


def _fmt(value):
    if isinstance(value, float | np.floating):
        return f"{float(value):.6g}"
    return value


def _hms(seconds: float) -> str:
    seconds = int(seconds)
    return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m{seconds % 60:02d}s"


def _atomic(path: Path, write) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    write(tmp)
    os.replace(tmp, path)


def _truncate_after(path: Path, env_steps: int) -> None:
    if not path.is_file():
        return
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        return
    col = rows[0].index("env_steps")
    keep = [rows[0]] + [r for r in rows[1:] if int(r[col]) <= env_steps]
    with open(path, "w", newline="") as fh:
        csv.writer(fh).writerows(keep)
