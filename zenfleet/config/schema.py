"""Typed, frozen configuration schema: the dataclass defaults are the paper's setup (SPEC, World)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

# The world's tables live in their own module; the schema re-exports them (and the checks) as one namespace.
from zenfleet.config.errors import (  # noqa: F401
    FRACTION,
    PROBABILITY,
    SEED,
    WAIT_S,
    ConfigError,
    Range,
    require,
    require_int,
    require_non_negative,
    require_positive,
    require_probability,
)
from zenfleet.config.world import (  # noqa: F401
    DEFAULT_GOAL_ZONES,
    DEFAULT_OBSTACLES,
    EPISODE_STEPS,
    MAX_EPISODE_STEPS,
    MAX_ROBOTS,
    PALETTE,
    ROBOTS,
    TICKS,
    ArenaConfig,
    BoxConfig,
    BoxDetectorConfig,
    GoalZoneConfig,
    ImuConfig,
    LidarConfig,
    ObstacleConfig,
    OdometryConfig,
    Rect,
    RobotConfig,
    WorldConfig,
    _require_inside,
    require_number_fields,
    start_zone_capacity,
)

MAX_HIDDEN = 8192  # a hidden layer of H units holds H^2 weights: 8192 is 256 MB of float32
HIDDEN = Range(1, MAX_HIDDEN, integer=True)
MAX_AGENT_SAMPLES = 10**7  # per PPO update: n_envs x rollout_steps x n_robots observations are held at once


@dataclass(frozen=True)
class TopologyConfig:
    """Who hears whom. `sw` is Watts-Strogatz k=2 (pinned edge list at N=10), `sw4` its k=4 reading; `mh` has
    `modules` complete modules in a chain of `bridges` links each; `rgg` is a random geometric graph (range-
    limited links among seeded virtual positions in the arena, fixed for the run: the router's ACL is static);
    `custom` reads `path`. After dropout the topology is rebuilt over the survivors (`preserve`) or the dead
    are just removed (`none`)."""

    name: Literal["fc", "ring", "sw", "sw4", "mh", "rgg", "custom"] = "mh"
    path: str = ""
    modules: int = 2
    bridges: int = 1  # links between consecutive MH modules
    rgg_degree: float = 4.0  # rgg: expected neighbours (sets the radius)
    rgg_seed: int = 1
    sw_p: float = 0.1
    sw_seed: int = 1
    dropout_mode: Literal["preserve", "none"] = "preserve"

    def validate(self) -> None:
        require_number_fields(self, ("modules", "bridges"), ROBOTS)
        require_positive(self.rgg_degree, "rgg_degree", MAX_ROBOTS)
        require_number_fields(self, ("rgg_seed", "sw_seed"), SEED)
        PROBABILITY.check(self.sw_p, "sw_p")
        require(self.name != "custom" or bool(self.path), "path", "topology 'custom' needs an adjacency file path")


@dataclass(frozen=True)
class MappingConfig:
    """Each robot's log-odds occupancy map (cells of world.map_cell_m) and what of it is worth sharing."""

    l_occ: float = 0.85  # a return: p = 0.7
    l_free: float = -0.4  # a pass-through: p = 0.4
    l_max: float = 4.0  # clamp (p = 0.982), and the scale of the int8 values on the wire
    class_threshold: float = 0.2  # |L| above this classifies a cell free / occupied; else unknown
    share_threshold: float = 0.3  # a cell is re-sent when its log-odds moved this much since last sent

    def validate(self) -> None:
        require_positive(self.l_occ, "l_occ", 100.0)
        Range(-100.0, 0.0, hi_open=True).check(self.l_free, "l_free")
        require_positive(self.l_max, "l_max", 100.0)
        require(self.l_max >= max(self.l_occ, -self.l_free), "l_max", "must be at least |l_occ| and |l_free|")
        Range(0.0, self.l_max, hi_open=True).check(self.class_threshold, "class_threshold")
        require_positive(self.share_threshold, "share_threshold", 100.0)


@dataclass(frozen=True)
class CommConfig:
    """Robot-to-robot messages: one per control step to the neighbours (SPEC, Communication)."""

    budget_bytes: int = 600  # ~250 kbps shared by 10 robots at 5 Hz
    energy_per_message_j: float = 0.01  # charged per message received
    neighbour_memory_ticks: int = 5  # the observation forgets a neighbour not heard from for this long

    def validate(self) -> None:
        require_int(self.budget_bytes, "budget_bytes", 128, 65536)
        require_non_negative(self.energy_per_message_j, "energy_per_message_j", 1000.0)
        require_int(self.neighbour_memory_ticks, "neighbour_memory_ticks", 1, 10_000)


@dataclass(frozen=True)
class PolicyConfig:
    """What drives the robots: the scripted `baseline`, `wander`, `random`, or a `network` (a checkpoint at
    `path`, or freshly initialised weights of width `hidden` when path is empty)."""

    kind: Literal["baseline", "wander", "random", "network"] = "baseline"
    path: str = ""
    hidden: int = 128
    sampling: Literal["sample", "greedy"] = "sample"

    def validate(self) -> None:
        HIDDEN.check(self.hidden, "hidden")


@dataclass(frozen=True)
class ScoreConfig:
    """score = transport * w_trans + map_accuracy_pct * w_map - energy_j * w_energy (paper 4.8)."""

    w_trans: float = 10.0
    w_map: float = 1.0
    w_energy: float = 1.0

    def validate(self) -> None:
        require_number_fields(self, ("w_trans", "w_map", "w_energy"), Range(0.0, 1e6))


@dataclass(frozen=True)
class FleetConfig:
    """The distributed fleet (`zenfleet run`): lockstep (tick t+1 starts when every live robot has acted for
    tick t; deterministic) or real time (paced at `rtf` x real time; late robots keep their last action)."""

    mode: Literal["lockstep", "realtime"] = "lockstep"
    rtf: float = 1.0
    backend: Literal["numpy", "torch"] = "numpy"  # policy inference in robot processes
    startup_timeout_s: float = 60.0  # for every process to be ready
    action_timeout_s: float = 10.0  # lockstep: a live robot silent this long is recorded as missing the tick
    message_timeout_s: float = 5.0  # lockstep: how long a robot waits for a live neighbour's message
    resend_s: float = 0.5  # lockstep: sensors are re-sent to a robot that has not acted after this long
    report_timeout_s: float = 15.0  # end of run: how long the world waits for the robots' reports
    report_every_ticks: int = 25  # robots report map and counts (timeline.csv, partial metrics)
    progress_every_ticks: int = 25

    def validate(self) -> None:
        Range(0.01, 100.0).check(self.rtf, "rtf")  # the world sleeps ctrl_dt_s / rtf between ticks
        require_number_fields(self, ("startup_timeout_s", "action_timeout_s", "message_timeout_s", "resend_s",
                                     "report_timeout_s"), WAIT_S)
        require_number_fields(self, ("progress_every_ticks", "report_every_ticks"), EPISODE_STEPS)


@dataclass(frozen=True)
class LinkLossConfig:
    """A per-link loss override: `link` is "A-B" (both directions) or "A>B" (A to B only)."""

    link: str
    loss: float

    def validate(self) -> None:
        PROBABILITY.check(self.loss, "loss")


@dataclass(frozen=True)
class ScheduledFaultConfig:
    """A fault applied at a tick boundary: e.g. {tick = 100, action = "cut", target = "3-8"},
    {tick = 200, action = "loss", args = [0.2]}, {tick = 300, action = "kill", target = "4"}."""

    tick: int
    action: Literal["loss", "burst", "delay", "cut", "heal", "partition", "silence", "unsilence", "kill", "hang",
                    "revive"]
    target: str = ""
    args: tuple[float, ...] = ()

    def validate(self) -> None:
        TICKS.check(self.tick, "tick")  # target and args: check_faults, with the fleet's size


@dataclass(frozen=True)
class FaultsConfig:
    """Faults (SPEC, Faults): receiver-side loss (Bernoulli, or Gilbert-Elliott bursts), delay, per-link
    overrides, pre-run dropout of a fraction of the robots, and a schedule of faults at given ticks."""

    packet_loss: float = 0.0
    burst_loss: float = 0.0  # mean loss of the burst model (0: Bernoulli packet_loss instead)
    burst_length: float = 1.0  # mean burst length, messages
    delay_ticks: int = 0  # lockstep: extra ticks before a message is delivered
    jitter_ticks: int = 0  # lockstep: uniform extra 0..jitter_ticks
    delay_ms: float = 0.0  # real time: extra milliseconds
    jitter_ms: float = 0.0
    dropout: float = 0.0  # fraction of robots removed before the run (seeded, uniform without replacement)
    links: tuple[LinkLossConfig, ...] = ()
    schedule: tuple[ScheduledFaultConfig, ...] = ()

    def validate(self) -> None:
        from zenfleet.fault_injection.state import BURST_LENGTH, DELAY  # the rules of live commands too

        require_number_fields(self, ("packet_loss", "burst_loss"), PROBABILITY)
        require(not (self.packet_loss > 0 and self.burst_loss > 0), "burst_loss",
                "use either packet_loss (Bernoulli) or burst_loss (Gilbert-Elliott), not both")
        BURST_LENGTH.check(self.burst_length, "burst_length")
        require_number_fields(self, ("delay_ticks", "jitter_ticks"), Range(DELAY.lo, DELAY.hi, integer=True))
        require_number_fields(self, ("delay_ms", "jitter_ms"), DELAY)
        FRACTION.check(self.dropout, "dropout")
        require(len(self.links) <= MAX_ROBOTS**2, "links", "more overrides than links")
        require(len(self.schedule) <= 10_000, "schedule", f"at most 10000 entries (got {len(self.schedule)})")


@dataclass(frozen=True)
class VizConfig:
    """Rerun (`--viz none|save|spawn|connect URL|serve`) and the PNG figures written after a run."""

    mode: Literal["none", "save", "spawn", "connect", "serve"] = "none"
    url: str = ""  # for connect: e.g. rerun+http://127.0.0.1:9876/proxy
    lidar_every_ticks: int = 5  # 0: no LiDAR hits
    lidar_stride: int = 8  # every stride-th beam
    map_every_ticks: int = 25  # robots' maps
    figures: bool = True

    def validate(self) -> None:
        require(self.mode != "connect" or bool(self.url), "url", "--viz connect needs a URL")
        TICKS.check(self.lidar_every_ticks, "lidar_every_ticks")
        require_int(self.lidar_stride, "lidar_stride", 1, 10_000)
        EPISODE_STEPS.check(self.map_every_ticks, "map_every_ticks")


@dataclass(frozen=True)
class TrainConfig:
    """PPO with a centralised critic (`zenfleet train`): the paper's hyperparameters (SPEC, Policy and
    training). An env step is one control step of one fleet (N agent steps)."""

    steps: int = 2_000_000  # env steps per condition
    n_envs: int = 16  # fleets stepped together (over all rollout workers)
    workers: int = 1  # rollout workers, each with n_envs / workers fleets and its own stream (on Ray: --cluster)
    threads: int = 2  # MuJoCo batch threads (and torch's)
    rollout_steps: int = 50  # control steps per fleet between updates
    episode_steps: int = 0  # training episodes truncated here (0: world.episode_steps), value bootstrapped
    epochs: int = 10
    minibatch: int = 256  # agent samples per minibatch (whole fleet steps: minibatch // N of them)
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.2
    entropy_coef: float = 0.01
    value_coef: float = 0.5
    max_grad_norm: float = 0.5
    policy_lr: float = 3e-4  # linear warm-up over warmup_frac of the updates, then cosine to 0
    value_lr: float = 1e-3  # constant
    warmup_frac: float = 0.1
    adam_beta1: float = 0.9
    adam_beta2: float = 0.999
    adam_eps: float = 1e-8
    critic_hidden: int = 512  # state -> critic_hidden -> critic_hidden -> 1
    master_seed: int = 42  # condition seeds derive from it and (topology, hidden)
    dropout_max: float = 0.0  # each training episode drops a uniform [0, dropout_max] share of robots
    eval_every_steps: int = 100_000  # evaluation on fixed seeds (0: only at the end)
    eval_seeds: tuple[int, ...] = (1000, 1001, 1002)
    eval_episode_steps: int = 0  # 0: world.episode_steps
    checkpoint_every_steps: int = 50_000

    def validate(self) -> None:
        require_int(self.steps, "steps", 1, 10**12)
        require_int(self.n_envs, "n_envs", 1, 1024)
        require_int(self.workers, "workers", 1, 1024)
        require(self.n_envs % self.workers == 0, "workers",
                f"must divide n_envs (the fleets are split between the workers): {self.n_envs} by {self.workers}")
        require_int(self.threads, "threads", 1, 256)
        require_int(self.rollout_steps, "rollout_steps", 1, 100_000)
        require_int(self.epochs, "epochs", 1, 1000)
        require_int(self.minibatch, "minibatch", 1, MAX_AGENT_SAMPLES)
        HIDDEN.check(self.critic_hidden, "critic_hidden")
        require_number_fields(self, ("episode_steps", "eval_episode_steps"), Range(0, MAX_EPISODE_STEPS, integer=True))
        require_number_fields(self, ("eval_every_steps", "checkpoint_every_steps"), Range(0, 10**12, integer=True))
        SEED.check(self.master_seed, "master_seed")
        require_number_fields(self, ("gamma", "gae_lambda", "warmup_frac", "adam_beta1", "adam_beta2"),
                              Range(0.0, 1.0))
        FRACTION.check(self.dropout_max, "dropout_max")
        require_number_fields(self, ("clip", "policy_lr", "value_lr", "adam_eps"), Range(0.0, 10.0, lo_open=True))
        require_positive(self.max_grad_norm, "max_grad_norm", 1e6)
        require_number_fields(self, ("entropy_coef", "value_coef"), Range(0.0, 1000.0))
        require(1 <= len(self.eval_seeds) <= 1000, "eval_seeds", f"needs 1 to 1000 seeds (got {len(self.eval_seeds)})")
        for i, seed in enumerate(self.eval_seeds):
            SEED.check(seed, f"eval_seeds.{i}")


@dataclass(frozen=True)
class Config:
    """Root of the configuration: everything a run needs, saved resolved into every run folder."""

    seed: int = 0
    world: WorldConfig = field(default_factory=WorldConfig)
    topology: TopologyConfig = field(default_factory=TopologyConfig)
    comm: CommConfig = field(default_factory=CommConfig)
    mapping: MappingConfig = field(default_factory=MappingConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    score: ScoreConfig = field(default_factory=ScoreConfig)
    fleet: FleetConfig = field(default_factory=FleetConfig)
    faults: FaultsConfig = field(default_factory=FaultsConfig)
    viz: VizConfig = field(default_factory=VizConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def validate(self) -> None:
        SEED.check(self.seed, "seed")
        samples = self.train.n_envs * self.train.rollout_steps * self.world.n_robots
        require(samples <= MAX_AGENT_SAMPLES, "train.rollout_steps",
                f"train.n_envs x train.rollout_steps x world.n_robots = {samples} agent samples per update; at most "
                f"{MAX_AGENT_SAMPLES:.0e}")
        from zenfleet.fault_injection.plan import check_faults  # the fault grammar lives with the faults

        check_faults(self.faults, self.world.n_robots)
