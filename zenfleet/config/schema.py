"""Typed, frozen configuration schema: the dataclass defaults are the paper's setup (SPEC, World)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

# The world's tables live in their own module; the schema re-exports them (and the checks) as one namespace.
from zenfleet.config.errors import (  # noqa: F401
    ConfigError,
    require,
    require_non_negative,
    require_positive,
    require_probability,
)
from zenfleet.config.world import (  # noqa: F401
    DEFAULT_GOAL_ZONES,
    DEFAULT_OBSTACLES,
    PALETTE,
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
    start_zone_capacity,
)

TOPOLOGY_NAMES = ("fc", "ring", "sw", "sw4", "mh", "rgg", "custom")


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
        require(self.modules >= 1, "modules", f"must be >= 1 (got {self.modules})")
        require(self.bridges >= 1, "bridges", f"must be >= 1 (got {self.bridges})")
        require_positive(self.rgg_degree, "rgg_degree")
        require(self.rgg_seed >= 0, "rgg_seed", f"must be >= 0 (got {self.rgg_seed})")
        require_probability(self.sw_p, "sw_p")
        require(self.sw_seed >= 0, "sw_seed", f"must be >= 0 (got {self.sw_seed})")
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
        require_positive(self.l_occ, "l_occ")
        require(self.l_free < 0, "l_free", f"must be < 0 (got {self.l_free})")
        require(self.l_max >= max(self.l_occ, -self.l_free), "l_max", "must be at least |l_occ| and |l_free|")
        require(0 <= self.class_threshold < self.l_max, "class_threshold", "must be in [0, l_max)")
        require_positive(self.share_threshold, "share_threshold")


@dataclass(frozen=True)
class CommConfig:
    """Robot-to-robot messages: one per control step to the neighbours (SPEC, Communication)."""

    budget_bytes: int = 600  # ~250 kbps shared by 10 robots at 5 Hz
    energy_per_message_j: float = 0.01  # charged per message received
    neighbour_memory_ticks: int = 5  # the observation forgets a neighbour not heard from for this long

    def validate(self) -> None:
        require(self.budget_bytes >= 128, "budget_bytes", f"must be >= 128 (got {self.budget_bytes})")
        require_non_negative(self.energy_per_message_j, "energy_per_message_j")
        require(self.neighbour_memory_ticks >= 1, "neighbour_memory_ticks", "must be >= 1")


@dataclass(frozen=True)
class PolicyConfig:
    """What drives the robots: the scripted `baseline`, `wander`, `random`, or a `network` (a checkpoint at
    `path`, or freshly initialised weights of width `hidden` when path is empty)."""

    kind: Literal["baseline", "wander", "random", "network"] = "baseline"
    path: str = ""
    hidden: int = 128
    sampling: Literal["sample", "greedy"] = "sample"

    def validate(self) -> None:
        require(self.hidden >= 1, "hidden", f"must be >= 1 (got {self.hidden})")


@dataclass(frozen=True)
class ScoreConfig:
    """score = transport * w_trans + map_accuracy_pct * w_map - energy_j * w_energy (paper 4.8)."""

    w_trans: float = 10.0
    w_map: float = 1.0
    w_energy: float = 1.0

    def validate(self) -> None:
        for name in ("w_trans", "w_map", "w_energy"):
            require_non_negative(getattr(self, name), name)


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
        require_positive(self.rtf, "rtf")
        for name in ("startup_timeout_s", "action_timeout_s", "message_timeout_s", "resend_s", "report_timeout_s"):
            require_positive(getattr(self, name), name)
        require(self.progress_every_ticks >= 1, "progress_every_ticks", "must be >= 1")
        require(self.report_every_ticks >= 1, "report_every_ticks", "must be >= 1")


FAULT_ACTIONS = ("loss", "burst", "delay", "cut", "heal", "partition", "silence", "unsilence", "kill", "hang",
                 "revive")


@dataclass(frozen=True)
class LinkLossConfig:
    """A per-link loss override: `link` is "A-B" (both directions) or "A>B" (A to B only)."""

    link: str
    loss: float

    def validate(self) -> None:
        require_probability(self.loss, "loss")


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
        require(self.tick >= 0, "tick", f"must be >= 0 (got {self.tick})")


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
        require_probability(self.packet_loss, "packet_loss")
        require_probability(self.burst_loss, "burst_loss")
        require(not (self.packet_loss > 0 and self.burst_loss > 0), "burst_loss",
                "use either packet_loss (Bernoulli) or burst_loss (Gilbert-Elliott), not both")
        require(self.burst_length >= 1.0, "burst_length", f"must be >= 1 message (got {self.burst_length})")
        for name in ("delay_ticks", "jitter_ticks"):
            require(getattr(self, name) >= 0, name, "must be >= 0")
        require_non_negative(self.delay_ms, "delay_ms")
        require_non_negative(self.jitter_ms, "jitter_ms")
        require(0.0 <= self.dropout < 1.0, "dropout", f"must be in [0, 1) (got {self.dropout})")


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
        require(self.lidar_every_ticks >= 0, "lidar_every_ticks", "must be >= 0")
        require(self.lidar_stride >= 1, "lidar_stride", "must be >= 1")
        require(self.map_every_ticks >= 1, "map_every_ticks", "must be >= 1")


@dataclass(frozen=True)
class TrainConfig:
    """PPO with a centralised critic (`zenfleet train`): the paper's hyperparameters (SPEC, Policy and
    training). An env step is one control step of one fleet (N agent steps)."""

    steps: int = 2_000_000  # env steps per condition
    n_envs: int = 16  # fleets stepped together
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
        for name in ("steps", "n_envs", "threads", "rollout_steps", "epochs", "minibatch", "critic_hidden"):
            require(getattr(self, name) >= 1, name, f"must be >= 1 (got {getattr(self, name)})")
        for name in ("episode_steps", "eval_every_steps", "eval_episode_steps", "checkpoint_every_steps",
                     "master_seed"):
            require(getattr(self, name) >= 0, name, f"must be >= 0 (got {getattr(self, name)})")
        for name in ("gamma", "gae_lambda", "warmup_frac", "adam_beta1", "adam_beta2"):
            require(0.0 <= getattr(self, name) <= 1.0, name, f"must be in [0, 1] (got {getattr(self, name)})")
        require(0.0 <= self.dropout_max < 1.0, "dropout_max", f"must be in [0, 1) (got {self.dropout_max})")
        for name in ("clip", "policy_lr", "value_lr", "adam_eps", "max_grad_norm"):
            require_positive(getattr(self, name), name)
        for name in ("entropy_coef", "value_coef"):
            require_non_negative(getattr(self, name), name)
        require(len(self.eval_seeds) >= 1, "eval_seeds", "needs at least one seed")
        require(all(s >= 0 for s in self.eval_seeds), "eval_seeds", "seeds must be >= 0")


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
        require(self.seed >= 0, "seed", f"must be >= 0 (got {self.seed})")
        from zenfleet.fault_injection.plan import check_faults  # the fault grammar lives with the faults

        check_faults(self.faults, self.world.n_robots)
