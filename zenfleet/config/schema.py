"""Typed, frozen configuration schema: the dataclass defaults are the paper's setup (SPEC, World)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

# The world's tables live in their own module; the schema re-exports them (and the checks) as one namespace.
from zenfleet.config.errors import (  # noqa: F401
    BURST_LENGTH,
    DELAY,
    FRACTION,
    PROBABILITY,
    SEED,
    WAIT_S,
    ConfigError,
    Range,
    require,
)
from zenfleet.config.setting import setting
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
    start_zone_capacity,
)

DELAY_TICKS = Range(DELAY.lo, DELAY.hi, integer=True)

MAX_HIDDEN = 8192  # a hidden layer of H units holds H^2 weights: 8192 is 256 MB of float32
HIDDEN = Range(1, MAX_HIDDEN, integer=True)
MAX_AGENT_SAMPLES = 10**7  # per PPO update: n_envs x rollout_steps x n_robots observations are held at once
WEIGHT = Range(0.0, 1e6)
UNIT_INTERVAL = Range(0.0, 1.0)
RATE = Range(0.0, 10.0, lo_open=True)  # a learning rate, a clip or an epsilon
STEPS_OR_0 = Range(0, MAX_EPISODE_STEPS, integer=True)  # control steps, 0 meaning "the episode's"
STEP_PERIOD = Range(0, 10**12, integer=True)  # env steps between two events, 0 meaning "never"


@dataclass(frozen=True)
class TopologyConfig:
    """Who hears whom. `sw` is Watts-Strogatz k=2 (pinned edge list at N=10), `sw4` its k=4 reading; `mh` has
    `modules` complete modules in a chain of `bridges` links each; `rgg` is a random geometric graph (range-
    limited links among seeded virtual positions in the arena, fixed for the run: the router's ACL is static);
    `custom` reads `path`. After dropout the topology is rebuilt over the survivors (`preserve`) or the dead
    are just removed (`none`)."""

    name: Literal["fc", "ring", "sw", "sw4", "mh", "rgg", "custom"] = setting("mh", "the communication graph")
    path: str = setting("", "adjacency file for `custom`: an N x N 0/1 matrix (.npy, .csv; A[i, j] = 1: i receives "
                            "j) or an undirected edge list (.edges, .txt)", bound="needed by `custom`")
    modules: int = setting(2, "MH: complete modules of contiguous ids", rule=ROBOTS)
    bridges: int = setting(1, "MH: links between consecutive modules", rule=ROBOTS)
    rgg_degree: float = setting(4.0, "rgg: expected neighbours (sets the radius)",
                                rule=Range(0.0, MAX_ROBOTS, lo_open=True))
    rgg_seed: int = setting(1, "rgg: seed of the virtual positions", rule=SEED)
    sw_p: float = setting(0.1, "SW: Watts-Strogatz rewiring probability", rule=PROBABILITY)
    sw_seed: int = setting(1, "SW: rewiring seed (N = 10, p 0.1, seed 1: a pinned edge list)", rule=SEED)
    dropout_mode: Literal["preserve", "none"] = setting(
        "preserve", "after dropout: rebuild the topology over the survivors (`preserve`) or just remove the dead")

    def validate(self) -> None:
        require(self.name != "custom" or bool(self.path), "path", "topology 'custom' needs an adjacency file path")


@dataclass(frozen=True)
class MappingConfig:
    """Each robot's log-odds occupancy map (cells of world.map_cell_m) and what of it is worth sharing."""

    l_occ: float = setting(0.85, "log-odds added by a return (p = 0.7)", rule=Range(0.0, 100.0, lo_open=True))
    l_free: float = setting(-0.4, "log-odds added by a pass-through (p = 0.4)", rule=Range(-100.0, 0.0, hi_open=True))
    l_max: float = setting(4.0, "clamp (p = 0.982), and the scale of the int8 values on the wire",
                           rule=Range(0.0, 100.0, lo_open=True), bound="at least l_occ and -l_free")
    class_threshold: float = setting(0.2, "|L| above it classifies a cell free or occupied; else unknown",
                                     bound="in [0, l_max)")
    share_threshold: float = setting(0.3, "a cell is re-sent when its log-odds moved this much since last sent",
                                     rule=Range(0.0, 100.0, lo_open=True))

    def validate(self) -> None:
        require(self.l_max >= max(self.l_occ, -self.l_free), "l_max", "must be at least |l_occ| and |l_free|")
        Range(0.0, self.l_max, hi_open=True).check(self.class_threshold, "class_threshold")


@dataclass(frozen=True)
class CommConfig:
    """Robot-to-robot messages: one per control step to the neighbours (SPEC, Communication)."""

    budget_bytes: int = setting(600, "bytes per robot message (~250 kbps shared by 10 robots at 5 Hz)",
                                rule=Range(128, 65536, integer=True))
    energy_per_message_j: float = setting(0.01, "charged per message delivered", rule=Range(0.0, 1000.0))
    neighbour_memory_ticks: int = setting(5, "the observation forgets a neighbour not heard from for this long",
                                          rule=Range(1, 10_000, integer=True))


@dataclass(frozen=True)
class PolicyConfig:
    """What drives the robots: the scripted `baseline`, `wander`, `random`, or a `network` (a checkpoint at
    `path`, or freshly initialised weights of width `hidden` when path is empty)."""

    kind: Literal["baseline", "wander", "random", "network"] = setting("baseline", "the controller")
    path: str = setting("", "network: a checkpoint (.npz); empty: fresh weights")
    hidden: int = setting(128, "network: width H of fresh weights (a checkpoint has its own)", rule=HIDDEN,
                          unit="units")
    sampling: Literal["sample", "greedy"] = setting("sample", "network: sample actions or take the most likely")
    target_box: Literal["nearest", "assigned"] = setting(
        "assigned", "the observation's box: the nearest known undelivered one (layout v1), or the nearest that is "
                   "not crewed by nearer neighbours (v2; robot_io/observation_spec.py); a checkpoint must match")


@dataclass(frozen=True)
class ScoreConfig:
    """score = transport * w_trans + map_accuracy_pct * w_map - energy_j * w_energy (paper 4.8)."""

    w_trans: float = setting(10.0, "per box delivered", rule=WEIGHT)
    w_map: float = setting(1.0, "per map accuracy point (%)", rule=WEIGHT)
    w_energy: float = setting(1.0, "per joule of message energy", rule=WEIGHT)


@dataclass(frozen=True)
class FleetConfig:
    """The distributed fleet (`zenfleet run`): lockstep (tick t+1 starts when every live robot has acted for
    tick t; deterministic) or real time (paced at `rtf` x real time; late robots keep their last action)."""

    mode: Literal["lockstep", "realtime"] = setting("lockstep", "lockstep (deterministic) or realtime")
    rtf: float = setting(1.0, "realtime: real-time factor (the world sleeps ctrl_dt_s / rtf between ticks)",
                         rule=Range(0.01, 100.0), unit="x")
    backend: Literal["numpy", "torch"] = setting("numpy", "policy inference in robot processes")
    startup_timeout_s: float = setting(60.0, "for every process to be ready", rule=WAIT_S)
    action_timeout_s: float = setting(10.0, "lockstep: a live robot silent this long misses the tick (keeps its "
                                            "action)", rule=WAIT_S)
    message_timeout_s: float = setting(5.0, "lockstep: how long a robot waits for a live neighbour's message",
                                       rule=WAIT_S)
    resend_s: float = setting(0.5, "lockstep: sensors are re-sent to a robot that has not acted after this long",
                              rule=WAIT_S)
    report_timeout_s: float = setting(15.0, "end of run: how long the world waits for the robots' reports",
                                      rule=WAIT_S)
    report_every_ticks: int = setting(25, "robots report map and counts (timeline.csv rows, partial metrics)",
                                      rule=EPISODE_STEPS)
    progress_every_ticks: int = setting(25, "progress line period", rule=EPISODE_STEPS)


@dataclass(frozen=True)
class LinkLossConfig:
    """A per-link loss override: `link` is "A-B" (both directions) or "A>B" (A to B only)."""

    link: str = setting(doc='"A-B" both ways or "A>B" one way', bound="robot ids of the fleet")
    loss: float = setting(doc="Bernoulli loss on that link", rule=PROBABILITY)


@dataclass(frozen=True)
class ScheduledFaultConfig:
    """A fault applied at a tick boundary: e.g. {tick = 100, action = "cut", target = "3-8"},
    {tick = 200, action = "loss", args = [0.2]}, {tick = 300, action = "kill", target = "4"}."""

    tick: int = setting(doc="applied before this tick's sensors go out", rule=TICKS)
    action: Literal["loss", "burst", "delay", "cut", "heal", "partition", "silence", "unsilence", "kill", "hang",
                    "revive"] = setting(doc="what `zenfleet fault` would send live")
    target: str = setting("", "a link (3-8, 3>8), groups (0-4/5-9) or a robot id, as the action needs",
                          bound="checked against the fleet")
    args: tuple[float, ...] = setting((), "the action's numbers (loss P, burst L B, delay D J, hang S)",
                                      bound="checked per action")


@dataclass(frozen=True)
class FaultsConfig:
    """Faults (SPEC, Faults): receiver-side loss (Bernoulli, or Gilbert-Elliott bursts), delay, per-link
    overrides, pre-run dropout of a fraction of the robots, and a schedule of faults at given ticks."""

    packet_loss: float = setting(0.0, "Bernoulli loss per message, receiver side", rule=PROBABILITY)
    burst_loss: float = setting(0.0, "Gilbert-Elliott mean loss (0: Bernoulli packet_loss instead)",
                                rule=PROBABILITY, bound="not with packet_loss")
    burst_length: float = setting(1.0, "Gilbert-Elliott mean burst length", rule=BURST_LENGTH, unit="messages")
    delay_ticks: int = setting(0, "lockstep: extra ticks before a message is delivered", rule=DELAY_TICKS)
    jitter_ticks: int = setting(0, "lockstep: uniform extra 0..jitter_ticks", rule=DELAY_TICKS)
    delay_ms: float = setting(0.0, "real time: extra delivery delay", rule=DELAY)
    jitter_ms: float = setting(0.0, "real time: uniform extra 0..jitter_ms", rule=DELAY)
    dropout: float = setting(0.0, "fraction of robots removed before the run (seeded, uniform without "
                                  "replacement)", rule=FRACTION)
    links: tuple[LinkLossConfig, ...] = setting((), "per-link loss overrides")
    schedule: tuple[ScheduledFaultConfig, ...] = setting((), "faults at tick boundaries, at most 10000")

    def validate(self) -> None:
        require(not (self.packet_loss > 0 and self.burst_loss > 0), "burst_loss",
                "use either packet_loss (Bernoulli) or burst_loss (Gilbert-Elliott), not both")
        require(len(self.links) <= MAX_ROBOTS**2, "links", "more overrides than links")
        require(len(self.schedule) <= 10_000, "schedule", f"at most 10000 entries (got {len(self.schedule)})")


@dataclass(frozen=True)
class VizConfig:
    """Rerun (`--viz none|save|spawn|connect URL|serve`) and the PNG figures written after a run."""

    mode: Literal["none", "save", "spawn", "connect", "serve"] = setting(
        "none", "none, save (recording.rrd), spawn (a viewer), connect (to url) or serve (a web viewer)")
    url: str = setting("", "connect: e.g. rerun+http://127.0.0.1:9876/proxy", bound="needed by connect")
    lidar_every_ticks: int = setting(5, "LiDAR hits are logged this often (0: none)", rule=TICKS)
    lidar_stride: int = setting(8, "every stride-th beam is logged", rule=Range(1, 10_000, integer=True),
                                unit="beams")
    map_every_ticks: int = setting(25, "robots log their maps this often", rule=EPISODE_STEPS)
    figures: bool = setting(True, "PNG figures after the run")

    def validate(self) -> None:
        require(self.mode != "connect" or bool(self.url), "url", "--viz connect needs a URL")


@dataclass(frozen=True)
class TrainConfig:
    """PPO with a centralised critic (`zenfleet train`): the paper's hyperparameters (SPEC, Policy and
    training). An env step is one control step of one fleet (N agent steps)."""

    steps: int = setting(2_000_000, "env steps per condition", rule=Range(1, 10**12, integer=True),
                         unit="env steps")
    n_envs: int = setting(16, "fleets stepped together (over all rollout workers)",
                          rule=Range(1, 1024, integer=True), unit="fleets")
    workers: int = setting(1, "rollout workers, each with n_envs / workers fleets and its own episode stream (Ray "
                              "actors with --cluster)", rule=Range(1, 1024, integer=True), bound="divides n_envs")
    threads: int = setting(2, "MuJoCo batch threads and torch's (per worker)", rule=Range(1, 256, integer=True))
    rollout_steps: int = setting(50, "control steps per fleet between updates", rule=Range(1, 100_000, integer=True),
                                 unit="control steps", bound="n_envs x rollout_steps x N at most 1e7")
    episode_steps: int = setting(0, "training episodes are truncated here, the value bootstrapped (0: "
                                    "world.episode_steps)", rule=STEPS_OR_0, unit="control steps")
    epochs: int = setting(10, "PPO epochs per update", rule=Range(1, 1000, integer=True))
    minibatch: int = setting(256, "agent samples per minibatch (whole fleet steps: minibatch // N of them)",
                             rule=Range(1, MAX_AGENT_SAMPLES, integer=True), unit="agent samples")
    gamma: float = setting(0.99, "discount", rule=UNIT_INTERVAL)
    gae_lambda: float = setting(0.95, "GAE lambda", rule=UNIT_INTERVAL)
    clip: float = setting(0.2, "PPO clip", rule=RATE)
    entropy_coef: float = setting(0.01, "entropy bonus weight", rule=Range(0.0, 1000.0))
    value_coef: float = setting(0.5, "value loss weight", rule=Range(0.0, 1000.0))
    max_grad_norm: float = setting(0.5, "gradient clipping", rule=Range(0.0, 1e6, lo_open=True))
    policy_lr: float = setting(3e-4, "Adam: linear warm-up over warmup_frac of the updates, then cosine to 0",
                               rule=RATE)
    value_lr: float = setting(1e-3, "Adam, constant", rule=RATE)
    warmup_frac: float = setting(0.1, "share of the updates over which the policy rate rises linearly, minibatch "
                                      "by minibatch; at least one whole update (0: no warm-up)", rule=UNIT_INTERVAL)
    init: Literal["fresh", "bc"] = setting(
        "fresh", "what PPO starts from: fresh weights of the condition seed, or `bc`, a clone of the scripted "
                 "baseline's demonstrations on this topology (behaviour cloning; policy.path must be empty)")
    bc_episodes: int = setting(48, "bc: demonstration episodes of the baseline (of train.episode_steps)",
                               rule=Range(1, 100_000, integer=True), unit="episodes")
    bc_epochs: int = setting(200, "bc: at most this many passes over the demonstrations",
                             rule=Range(1, 10_000, integer=True))
    bc_patience: int = setting(10, "bc: early stopping: the fit ends once the held-out loss has not improved for "
                                   "this many passes, and keeps the weights of its best pass (0: all bc_epochs, "
                                   "the last weights)", rule=Range(0, 10_000, integer=True), unit="epochs")
    bc_lr: float = setting(1e-3, "bc: Adam's rate for the cross-entropy fit", rule=RATE)
    bc_minibatch: int = setting(1024, "bc: robot steps per minibatch", rule=Range(1, MAX_AGENT_SAMPLES, integer=True),
                                unit="agent samples")
    bc_holdout: int = setting(8, "bc: every bc_holdout-th demonstration episode is held out to measure the fit "
                                 "(1: none)", rule=Range(1, 1000, integer=True), unit="episodes")
    dagger_rounds: int = setting(0, "bc: DAgger rounds after the first fit: the clone acts, the baseline labels what "
                                    "its robots observe, and the clone is refitted on all rounds so far (0: none)",
                                 rule=Range(0, 100, integer=True), unit="rounds")
    dagger_episodes: int = setting(16, "bc: episodes per DAgger round", rule=Range(1, 100_000, integer=True),
                                   unit="episodes")
    bc_coef: float = setting(1.0, "bc: weight of the demonstrations' cross-entropy in every PPO minibatch's loss, "
                                  "keeping the clone's skill while PPO moves it (DAPG's term; 0: none, plain PPO)",
                             rule=Range(0.0, 1000.0))
    bc_coef_decay: float = setting(1.0, "bc: bc_coef is multiplied by this after every update (1: constant)",
                                   rule=Range(0.0, 1.0, lo_open=True))
    target_kl: float = setting(0.02, "KL guard: an update stops its epochs at the first minibatch whose "
                                     "approximate KL from the rollout's policy passes this (0: never)",
                               rule=Range(0.0, 100.0))
    adam_beta1: float = setting(0.9, "Adam: first-moment decay", rule=UNIT_INTERVAL)
    adam_beta2: float = setting(0.999, "Adam: second-moment decay", rule=UNIT_INTERVAL)
    adam_eps: float = setting(1e-8, "Adam: denominator epsilon", rule=RATE)
    critic_hidden: int = setting(512, "critic width: state -> critic_hidden -> critic_hidden -> 1", rule=HIDDEN,
                                 unit="units")
    master_seed: int = setting(42, "condition seeds derive from it, the topology and H", rule=SEED)
    dropout_max: float = setting(0.0, "each training episode drops a uniform [0, dropout_max] share of robots",
                                 rule=FRACTION)
    eval_every_steps: int = setting(100_000, "evaluation on the fixed seeds this often (0: only at the end)",
                                    rule=STEP_PERIOD, unit="env steps")
    eval_seeds: tuple[int, ...] = setting((1000, 1001, 1002), "the evaluation's fixed seeds", rule=SEED,
                                          bound="1 to 1000 seeds")
    eval_episode_steps: int = setting(0, "evaluation episode length (0: world.episode_steps)", rule=STEPS_OR_0,
                                      unit="control steps")
    checkpoint_every_steps: int = setting(50_000, "checkpoints/policy_<steps>.npz this often (0: none)",
                                          rule=STEP_PERIOD, unit="env steps")

    def validate(self) -> None:
        require(self.n_envs % self.workers == 0, "workers",
                f"must divide n_envs (the fleets are split between the workers): {self.n_envs} by {self.workers}")
        require(1 <= len(self.eval_seeds) <= 1000, "eval_seeds", f"needs 1 to 1000 seeds (got {len(self.eval_seeds)})")
        require(self.bc_patience == 0 or self.bc_holdout > 1, "bc_patience",
                "early stopping needs held-out episodes: set train.bc_holdout above 1, or train.bc_patience=0")


@dataclass(frozen=True)
class Config:
    """Root of the configuration: everything a run needs, saved resolved into every run folder."""

    seed: int = setting(0, "run seed: layout, sensor noise, drift, controller randomness", rule=SEED)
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
        samples = self.train.n_envs * self.train.rollout_steps * self.world.n_robots
        require(samples <= MAX_AGENT_SAMPLES, "train.rollout_steps",
                f"train.n_envs x train.rollout_steps x world.n_robots = {samples} agent samples per update; at most "
                f"{MAX_AGENT_SAMPLES:.0e}")
        require(self.train.init != "bc" or not self.policy.path, "train.init",
                "bc clones the baseline into fresh weights: it cannot start from policy.path")
        from zenfleet.fault_injection.plan import check_faults  # the fault grammar lives with the faults

        check_faults(self.faults, self.world.n_robots)
